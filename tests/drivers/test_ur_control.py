"""The streaming driver (drivers.ur_control) with the real ur-rtde against the simulated
controller, each in its own process (the simulator: `tracker sim-robot`; the streamer:
the driver's spawned child). Hard thread timeouts: a hang in the C++ library is not
interruptible by a signal."""

from __future__ import annotations

import functools
import json
import os
import signal
import time

import numpy as np
import pytest
from helpers import CB3, ESERIES, URSim, free_sim_host, wait_until
from servo_fakes import ConstantSpeed, Reckless, Scripted

from drivers.protocols import RobotError
from drivers.ur_control import URServo, controller_version, pose_vector
from tracker.servo.command import Command, CommandKind, Measurement
from tracker.transforms import T_from_rotvec


def _sim(version: str, tmp_path, request) -> URSim:
    host = free_sim_host()
    sim = URSim(host, version, tmp_path / f"sim-{host}.log")
    request.addfinalizer(sim.stop)
    return sim


@pytest.fixture
def sim5(request, tmp_path) -> URSim:
    return _sim(ESERIES, tmp_path, request)


def _state(sim: URSim) -> dict:
    return json.loads(sim.cmd("sim state"))


def _servo(sim: URSim, request, factory, **kw) -> URServo:
    # A 5 Hz watchdog but where the watchdog is the test: a loaded 2-core machine can
    # hold a process off its core for 100 ms, and the arm would stop, rightly.
    s = URServo(sim.host, factory, **{"watchdog_hz": 5.0, **kw})
    request.addfinalizer(s.close)
    s.start()
    return s


def _names(events: list[dict]) -> list[str]:
    return [e["event"] for e in events]


class _Events:
    """Everything a URServo reported so far (its events() drains)."""

    def __init__(self, s: URServo) -> None:
        self.s, self.all = s, []

    def names(self) -> list[str]:
        self.all += self.s.events()
        return _names(self.all)

    def wait(self, name: str, timeout: float = 2.0) -> bool:
        return wait_until(lambda: name in self.names(), timeout)


def _wait_report(s: URServo, pred, timeout: float = 3.0) -> dict:
    assert wait_until(lambda: pred(s.report()), timeout), s.report()
    return s.report()


SLOW_X = [0.05, 0, 0, 0, 0, 0]


@pytest.mark.timeout(40, method="thread")
@pytest.mark.parametrize("version", [CB3, ESERIES])
def test_a_constant_speed_moves_the_arm_and_close_stops_it(version, tmp_path, request):
    sim = _sim(version, tmp_path, request)
    assert controller_version(sim.host)[0] == int(version[0])
    p0 = sim.true_pose()
    s = _servo(sim, request, functools.partial(ConstantSpeed, SLOW_X))
    assert wait_until(lambda: _state(sim)["twist"][0] == pytest.approx(0.05), 3.0)
    r = _wait_report(s, lambda r: r.get("commands", {}).get("speed", 0) > 20)
    assert r["frequency_hz"] == (125.0 if version == CB3 else 500.0)
    assert r["latched"] is None and r["controller"]["armed"]
    time.sleep(0.3)
    moved = sim.true_pose() - p0
    assert moved[0] > 0.01
    np.testing.assert_allclose(moved[1:], 0, atol=1e-9)
    s.close()
    st = _state(sim)
    assert not st["program_running"]
    assert wait_until(lambda: not any(_state(sim)["twist"]), 2.0)
    msgs = [(e["msg"], e.get("reason")) for e in sim.events()]
    assert ("program stopped", "stopScript") in msgs


@pytest.mark.timeout(40, method="thread")
def test_kill_9_of_the_streamer_the_watchdog_stops_the_arm(sim5, request):
    wd_hz, v = 10.0, 0.1
    s = _servo(sim5, request, functools.partial(ConstantSpeed, [v, 0, 0, 0, 0, 0]),
               watchdog_hz=wd_hz)  # fmt: skip
    assert wait_until(lambda: _state(sim5)["twist"][0] == pytest.approx(v), 3.0)
    t_kill = time.monotonic()
    os.kill(s.pid, signal.SIGKILL)
    assert wait_until(lambda: not any(_state(sim5)["twist"]), 2.0, step=0.002)
    at_rest = time.monotonic() - t_kill
    # The simulator's program stop decelerates at its limit (2.5 m/s²).
    budget = 1 / wd_hz + v / 2.5
    print(f"arm at rest {at_rest * 1e3:.0f} ms after kill -9 (watchdog + ramp {budget * 1e3:.0f})")
    assert at_rest < budget + 0.15  # + scheduling of a loaded 2-core machine
    stops = [e for e in sim5.events() if e["msg"] == "program stopped"]
    assert stops and stops[0]["reason"] == "watchdog"
    assert wait_until(lambda: "streaming process ended" in _names(s.events()), 2.0)


@pytest.mark.timeout(40, method="thread")
def test_a_protective_stop_stops_streaming_and_is_reported(sim5, request):
    # Reckless commands speedL whatever it sees: the driver's own check must hold it.
    s = _servo(sim5, request, functools.partial(Reckless, SLOW_X))
    assert wait_until(lambda: _state(sim5)["twist"][0] == pytest.approx(0.05), 3.0)
    assert sim5.cmd("sim protective_stop") == "ok"
    r = _wait_report(s, lambda r: r.get("blocked_by") == "protective stop")
    speeds = r["commands"]["speed"]
    time.sleep(0.3)
    r = s.report()
    assert r["commands"]["speed"] == speeds  # no motion command since
    assert r["blocked"] > 50 and r["controller"]["saw_not_normal"]
    pose = sim5.true_pose()
    assert not any(_state(sim5)["twist"])
    ev = _Events(s)
    assert ev.wait("protective stop")
    stop = [e for e in ev.all if e["event"] == "protective stop"]
    assert "protective stop" in stop[0]["message"]

    s.rearm()  # refused while the stop lasts
    assert ev.wait("rearm refused")
    np.testing.assert_array_equal(sim5.true_pose(), pose)
    assert sim5.cmd("unlock protective stop") == "Protective stop releasing"
    time.sleep(0.2)
    assert not any(_state(sim5)["twist"])  # latched: not until re-armed
    s.rearm()  # uploads the script again, sets the watchdog, moves again
    moving = wait_until(lambda: _state(sim5)["twist"][0] == pytest.approx(0.05), 6.0)
    assert moving, json.dumps([ev.all, s.report()], indent=None, default=str)
    assert {"script restarted", "rearmed"} <= set(ev.names())


@pytest.mark.timeout(40, method="thread")
def test_after_a_protective_stop_one_rearm_arms_the_real_servo_loop(sim5, request):
    # The servo loop's safety gate judges a re-arm by the last robot state it saw: the
    # driver must show it one with the restarted script, or the first re-arm is refused.
    from tracker.servo.loop import LoopConfig, ServoLoop

    cfg = LoopConfig(period_s=0.002, T_tcp_tool=np.eye(4))
    s = _servo(sim5, request, functools.partial(ServoLoop, cfg))
    seen: list[dict] = []

    def driver_saw(name: str, timeout: float = 3.0) -> bool:
        def look() -> bool:
            seen.extend(e for e in s.events() if e.get("source") == "driver")
            return name in _names(seen)

        return wait_until(look, timeout)

    s.rearm()
    assert driver_saw("rearmed"), seen
    assert sim5.cmd("sim protective_stop") == "ok"
    assert driver_saw("protective stop"), seen
    assert wait_until(lambda: not _state(sim5)["program_running"], 2.0)
    assert sim5.cmd("sim estop_release") == "ok"
    t = time.monotonic_ns()  # a report made after the release shows it normal
    _wait_report(s, lambda r: r.get("t_ns", 0) > t and r["robot"]["safety_mode"] == 1)
    seen.clear()
    s.rearm()
    assert driver_saw("rearmed", 5.0), [(e["event"], e.get("message")) for e in seen]
    assert "rearm refused" not in _names(seen) and "script restarted" in _names(seen)
    r = _wait_report(s, lambda r: r.get("controller", {}).get("state") == "holding")
    assert r["latched"] is None  # armed (holding: no pose yet), not stopped


@pytest.mark.timeout(60, method="thread")
def test_a_lost_connection_is_reported_and_nothing_moves_until_rearmed(sim5, request):
    s = _servo(sim5, request, functools.partial(ConstantSpeed, SLOW_X))
    assert wait_until(lambda: _state(sim5)["twist"][0] == pytest.approx(0.05), 3.0)
    pid = s.pid
    assert sim5.cmd("sim drop_connection").startswith("ok dropped")
    ev = _Events(s)
    assert ev.wait("link up", 15.0)
    names = ev.names()
    ended = [e for e in ev.all if e["event"] == "streaming process ended"]
    # The child says "link lost" and exits (3); ur-rtde's own reconnect thread may crash
    # it first (a signal): the parent reports the end either way.
    assert ended and ("link lost" in names or ended[0]["exitcode"] != 0), ev.all
    print("lost link:", [(e["event"], e.get("exitcode")) for e in ev.all])
    assert s.pid != pid
    t_up = ev.all[-1]["t_ns"]
    r = _wait_report(s, lambda r: r.get("cycles", 0) > 100 and r["t_ns"] > t_up)
    assert r["latched"] is not None
    assert not any(_state(sim5)["twist"])
    pose = sim5.true_pose()
    time.sleep(0.3)
    np.testing.assert_array_equal(sim5.true_pose(), pose)
    assert s.report()["commands"]["speed"] == 0
    s.rearm()
    assert wait_until(lambda: _state(sim5)["twist"][0] == pytest.approx(0.05), 3.0)
    assert "rearmed" in _names(s.events())


@pytest.mark.timeout(40, method="thread")
@pytest.mark.parametrize("early_step", [True, False])
def test_cycle_rate_late_cycles_and_measurement_latency(sim5, request, early_step):
    s = _servo(sim5, request, functools.partial(ConstantSpeed, [0.0] * 6),
               early_step=early_step)  # fmt: skip
    r0 = _wait_report(s, lambda r: r.get("cycles", 0) > 50)
    T = np.eye(4)
    t_end = time.monotonic() + 2.0
    sent = 0
    while time.monotonic() < t_end:  # a 30 Hz camera's measurements
        s.measure(Measurement(time.monotonic_ns(), "ok", T, seq=sent))
        sent += 1
        time.sleep(1 / 30)
    time.sleep(0.3)
    r1 = s.report()
    rate = (r1["cycles"] - r0["cycles"]) / ((r1["t_ns"] - r0["t_ns"]) / 1e9)
    print(f"early_step={early_step}: {rate:.1f} cycles/s, late {r1['late_cycles']} of "
          f"{r1['cycles']}, cycle {r1['cycle_ms']}, measurement→command {r1['latency_ms']}, "
          f"extra steps {r1['extra_steps']}")  # fmt: skip
    assert rate == pytest.approx(500, rel=0.05)
    assert 0 <= r1["late_cycles"] <= r1["cycles"]
    assert r1["controller"]["measurements"] == sent == r1["measurements"]
    assert r1["latency_ms"]["n"] == sent  # every measurement reached a command
    assert (r1["extra_steps"] > 0) == early_step


@pytest.mark.timeout(40, method="thread")
def test_servo_l_follows_and_a_bad_command_is_refused_not_sent(sim5, request):
    period = 0.002
    up = np.eye(4)
    up[2, 3] = 0.01  # 1 cm up over 0.5 s, held for 0.5 s
    cmds = [Command(CommandKind.SERVO, T_base_tcp=_lift(up, min(i / 250, 1.0)))
            for i in range(500)]  # fmt: skip
    nan = np.eye(4)
    nan[0, 3] = np.nan
    cmds.append(Command(CommandKind.SERVO, T_base_tcp=nan))
    z0 = sim5.true_pose()[2]
    s = _servo(sim5, request, functools.partial(Scripted, cmds), frequency_hz=1 / period)
    ev = _Events(s)
    assert ev.wait("command refused", 5.0), json.dumps([ev.all, s.report()], default=str)
    assert wait_until(lambda: not any(_state(sim5)["twist"]), 2.0)
    assert sim5.true_pose()[2] - z0 == pytest.approx(0.01, abs=1e-3)
    r = _wait_report(s, lambda r: r.get("refused_commands") == 1)
    assert r["commands"]["servo"] == 500, r
    assert r["stops_sent"] >= 1 and r["latched"] is not None
    assert _state(sim5)["program_running"]  # refused here, not a fault on the controller
    assert not any("fault" in str(e.get("reason")) for e in sim5.events())


def _lift(T: np.ndarray, f: float) -> np.ndarray:
    out = np.eye(4)
    out[:3, 3] = T[:3, 3] * f
    return out


@pytest.mark.timeout(20, method="thread")
def test_start_without_a_controller_is_one_clear_error():
    host = free_sim_host()
    s = URServo(host, functools.partial(ConstantSpeed, SLOW_X), connect_timeout_s=5.0)
    with pytest.raises(RobotError, match=f"^{host}: no RTDE controller: ") as e:
        s.start()
    assert "\n" not in str(e.value)
    s.close()
    with pytest.raises(RobotError, match="watchdog_hz must be finite"):
        URServo(host, functools.partial(ConstantSpeed, SLOW_X), watchdog_hz=0.0)


def test_urservo_follows_the_robot_protocol():
    from drivers.protocols import Robot

    assert isinstance(URServo("127.0.0.1", functools.partial(ConstantSpeed, [0.0] * 6)), Robot)


def test_pose_vector_is_the_ur_pose_of_a_transform():
    rv = np.array([0.1, -0.2, 0.3])
    T = T_from_rotvec(rv, np.array([0.3, -0.2, 0.4]))
    np.testing.assert_allclose(pose_vector(T), [0.3, -0.2, 0.4, *rv], atol=1e-12)


@pytest.mark.timeout(30, method="thread")
def test_one_stop_is_repeated_until_the_arm_is_at_rest(sim5, request):
    """A controller asks for one STOP and then only IDLE: the driver sends the zero speedL
    every cycle while the arm still moves (a single one can be overwritten in the
    registers by the next cycle's watchdog kick before the controller reads it), then
    only kicks once it is at rest."""
    cmds = [Command(CommandKind.SPEED, twist=np.array([0.1, 0, 0, 0, 0, 0]), acceleration=1.0)]
    cmds = cmds * 300 + [Command(CommandKind.STOP, acceleration=0.5)]  # 0.2 s to rest
    s = _servo(sim5, request, functools.partial(Scripted, cmds), frequency_hz=500.0)
    assert wait_until(lambda: s.report().get("commands", {}).get("stop", 0) > 0, 5.0)
    assert wait_until(lambda: not any(_state(sim5)["twist"]), 2.0)
    time.sleep(0.15)  # the child sees the arm at rest a report or two later
    r0 = s.report()
    time.sleep(0.3)
    r1 = s.report()
    # Several stops while braking (0.2 s at 500 Hz: tens), none once at rest.
    assert 10 <= r0["stops_sent"] <= 200, r0
    assert r1["stops_sent"] == r0["stops_sent"] and r1["commands"]["idle"] > r0["commands"]["idle"]
