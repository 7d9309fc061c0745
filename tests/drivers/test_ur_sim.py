"""The simulated UR controller driven by the real, unmodified ur-rtde library.

The simulator always runs in its own process (`tracker sim-robot`): the library's pybind
constructors hold the GIL while they connect, so a simulator in this process would
deadlock. Each simulator binds its own 127.0.0.x (the ports are fixed by the library).
Every test has a hard (thread-method) timeout, because a hang inside the C++ library is
not interruptible by a signal.
"""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
import rtde_control
import rtde_receive
from helpers import CB3, ESERIES, URSim, start_ursim
from helpers import wait_until as _wait

Sim = URSim
_start = start_ursim


@pytest.fixture(params=[CB3, ESERIES])
def sim(request, tmp_path) -> Sim:
    return _start(request.param, tmp_path, request)


@pytest.fixture
def sim5(request, tmp_path) -> Sim:
    return _start(ESERIES, tmp_path, request)


def _control(sim: Sim):
    c = rtde_control.RTDEControlInterface(sim.host)
    return c


@pytest.mark.timeout(20, method="thread")
def test_receive_reads_pose_modes_and_streams_at_the_version_rate(sim):
    r = rtde_receive.RTDEReceiveInterface(sim.host)
    try:
        assert r.isConnected()
        np.testing.assert_allclose(r.getActualTCPPose(), sim.true_pose(), atol=1e-12)
        assert r.getRobotMode() == 7
        assert r.getSafetyMode() == 1
        assert r.getRuntimeState() == 1
        t0, h0 = r.getTimestamp(), time.monotonic()
        time.sleep(0.5)
        t1, h1 = r.getTimestamp(), time.monotonic()
        assert (t1 - t0) == pytest.approx(h1 - h0, abs=0.05)
    finally:
        r.disconnect()
    outputs = [e for e in sim.events() if e["msg"] == "rtde outputs"]
    assert outputs[0]["frequency"] == (125.0 if sim.version.startswith("3") else 500.0)
    assert any(e["msg"] == "client connected" for e in sim.events())


@pytest.mark.timeout(30, method="thread")
def test_control_speed_l_servo_l_and_stops_move_the_arm(sim):
    c = _control(sim)
    r = rtde_receive.RTDEReceiveInterface(sim.host)
    try:
        assert c.isProgramRunning()
        p0 = np.array(r.getActualTCPPose())
        assert c.speedL([0.1, 0, 0, 0, 0, 0], 1.0, 0.0)
        time.sleep(0.6)
        assert r.getActualTCPSpeed()[0] == pytest.approx(0.1)
        assert c.speedStop(2.0)
        assert _wait(lambda: not any(r.getActualTCPSpeed()))
        moved = np.array(r.getActualTCPPose()) - p0
        # 0.6 s + the stop's ramp at 0.1 m/s, less the ramps; loose for scheduling.
        assert 0.04 < moved[0] < 0.09
        np.testing.assert_allclose(moved[1:], 0, atol=1e-9)

        start = np.array(r.getActualTCPPose())
        target = start + np.array([0, 0, 0.02, 0, 0, 0])
        dt = 1 / (125 if sim.version.startswith("3") else 500)
        for _ in range(round(0.4 / dt)):
            t = c.initPeriod()
            c.servoL(target.tolist(), 0.5, 0.5, dt, 0.1, 300)
            c.waitPeriod(t)
        assert c.servoStop(3.0)
        assert _wait(lambda: not any(r.getActualTCPSpeed()))
        z = r.getActualTCPPose()[2]
        assert start[2] + 0.01 < z < target[2] + 1e-6
        assert c.isProgramRunning()

        assert c.stopScript() is None
        assert _wait(lambda: not c.isProgramRunning())
        assert r.getRuntimeState() == 1
    finally:
        c.disconnect()
        r.disconnect()
    msgs = [(e["msg"], e.get("reason")) for e in sim.events()]
    assert ("program stopped", "stopScript") in msgs


@pytest.mark.timeout(20, method="thread")
def test_watchdog_stops_the_program_when_the_kicks_stop(sim):
    c = _control(sim)
    try:
        assert c.setWatchdog(20.0)  # 50 ms
        for _ in range(10):
            c.kickWatchdog()
            time.sleep(0.02)
        assert c.isProgramRunning()
        assert _wait(lambda: not c.isProgramRunning(), 1.0)
    finally:
        c.disconnect()
    assert ("program stopped", "watchdog") in [(e["msg"], e.get("reason")) for e in sim.events()]


@pytest.mark.timeout(20, method="thread")
def test_protective_stop_shows_in_safety_mode_and_bits_until_unlocked(sim):
    c = _control(sim)
    r = rtde_receive.RTDEReceiveInterface(sim.host)
    try:
        c.speedL([0.05, 0, 0, 0, 0, 0], 1.0, 0.0)
        time.sleep(0.1)
        assert sim.cmd("sim protective_stop") == "ok"
        assert _wait(lambda: r.getSafetyMode() == 3)
        assert r.getSafetyStatusBits() & (1 << 2)
        # The control interface reads its own stream, which can be a cycle behind r's.
        assert _wait(lambda: not c.isProgramRunning())
        assert not c.speedL([0.05, 0, 0, 0, 0, 0], 1.0, 0.0)  # refused by the client
        assert not any(r.getActualTCPSpeed())
        pose = sim.true_pose()
        time.sleep(0.1)
        np.testing.assert_array_equal(sim.true_pose(), pose)
        assert sim.cmd("safetystatus") == "Safetystatus: PROTECTIVE_STOP"
        assert sim.cmd("unlock protective stop") == "Protective stop releasing"
        assert _wait(lambda: r.getSafetyMode() == 1)
        assert c.reuploadScript()
        assert _wait(c.isProgramRunning)
    finally:
        c.disconnect()
        r.disconnect()


@pytest.mark.timeout(20, method="thread")
def test_emergency_stop_needs_power_on_and_brake_release(sim):
    r = rtde_receive.RTDEReceiveInterface(sim.host)
    try:
        sim.cmd("sim estop")
        assert _wait(lambda: r.getSafetyStatusBits() & (1 << 7))
        assert r.getRobotMode() == 3
        sim.cmd("sim estop_release")
        assert sim.cmd("power on") == "Powering on"
        assert sim.cmd("brake release") == "Brake releasing"
        assert _wait(lambda: r.getRobotMode() == 7 and r.getSafetyMode() == 1)
        assert sim.cmd("robotmode") == "Robotmode: RUNNING"
    finally:
        r.disconnect()


@pytest.mark.timeout(20, method="thread")
def test_a_nan_servo_target_stops_the_program_and_does_not_move(sim):
    c = _control(sim)
    try:
        pose = sim.true_pose()
        c.servoL([math.nan, 0, 0, 0, 0, 0], 0.5, 0.5, 0.002, 0.1, 300)
        assert _wait(lambda: not c.isProgramRunning())
        np.testing.assert_array_equal(sim.true_pose(), pose)
    finally:
        c.disconnect()
    assert any(e["msg"] == "program stopped" and "fault" in e["reason"] for e in sim.events())


@pytest.mark.timeout(20, method="thread")
def test_reported_pose_is_the_true_pose_plus_the_offset(sim):
    r = rtde_receive.RTDEReceiveInterface(sim.host)
    try:
        assert sim.cmd("sim offset 0.001 -0.002 0.003 0 0 0") == "ok"
        time.sleep(0.05)
        diff = np.array(r.getActualTCPPose()) - sim.true_pose()
        np.testing.assert_allclose(diff[:3], [0.001, -0.002, 0.003], atol=1e-12)
    finally:
        r.disconnect()


@pytest.mark.timeout(20, method="thread")
def test_teleport_puts_the_true_tcp_anywhere_at_rest_and_is_refused_in_motion(sim5):
    sim = sim5
    assert sim.cmd("sim teleport 0.25 -0.1 0.35 0 3.0 0.1") == "ok"
    np.testing.assert_allclose(sim.true_pose(), [0.25, -0.1, 0.35, 0, 3.0, 0.1], atol=1e-9)
    c = _control(sim)
    try:
        assert c.speedL([0.05, 0, 0, 0, 0, 0], 1.0, 0.0)
        time.sleep(0.1)
        assert sim.cmd("sim teleport 0.3 -0.2 0.4 0 3.14 0") == "error: teleport only at rest"
        assert sim.true_pose()[0] > 0.25  # it went on moving from where it was
        c.speedStop(2.0)
    finally:
        c.stopScript()
        c.disconnect()


@pytest.mark.timeout(20, method="thread")
def test_a_dropped_connection_and_a_frozen_stream_are_seen_by_the_client(sim):
    r = rtde_receive.RTDEReceiveInterface(sim.host)
    try:
        assert sim.cmd("sim freeze 0.5").startswith("ok")
        time.sleep(0.05)
        t0 = r.getTimestamp()
        time.sleep(0.3)
        assert r.getTimestamp() == t0  # nothing arrives while frozen
        assert _wait(lambda: r.getTimestamp() > t0 + 0.3, 1.0)  # and it resumes
        assert r.isConnected()

        assert sim.cmd("sim drop_connection").startswith("ok dropped 1")
        assert _wait(lambda: not r.isConnected(), 2.0)
        assert r.reconnect()
        t1 = r.getTimestamp()
        assert _wait(lambda: r.getTimestamp() > t1, 1.0)
    finally:
        r.disconnect()


@pytest.mark.timeout(20, method="thread")
def test_data_rate_and_period_jitter_at_500_hz(sim5):
    """Sample what the real client sees: each new controller timestamp and host time."""
    r = rtde_receive.RTDEReceiveInterface(sim5.host)
    try:
        seen: list[tuple[float, float]] = []
        last = r.getTimestamp()
        end = time.monotonic() + 1.0
        while time.monotonic() < end:
            t = r.getTimestamp()
            if t != last:
                seen.append((t, time.monotonic()))
                last = t
    finally:
        r.disconnect()
    ctl = np.diff([s[0] for s in seen])
    host = np.diff([s[1] for s in seen])
    # Controller timestamps follow the host clock, one period a step (to its jitter);
    # the host sees ~500 of them a second.
    assert np.median(ctl) == pytest.approx(0.002, abs=0.0002)
    assert len(seen) > 400
    assert np.percentile(host, 50) == pytest.approx(0.002, abs=0.0005)
