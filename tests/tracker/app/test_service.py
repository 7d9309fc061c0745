"""The daemon as a subprocess, real Zenoh sessions on 127.0.0.1, one port per test."""

import json
import os
import queue
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from helpers import REPO, free_port, run_cli

from tracker.client import TrackerClient
from tracker.schema import validate

ROOT = REPO


def write_config(tmp_path, recording, port, **over) -> Path:
    sections = {
        "camera": f'name = "{over.get("name", "testcam")}"\ndriver = "replay"',
        "camera.replay": f'path = "{recording}"\nspeed = 1.0\nloop = true',
        "marker": "points = [[0.0, 0.0, 0.0], [-0.025, 0.04, 0.0], [0.025, 0.04, 0.0]]\n"
        "color_bgr = [20, 110, 240]",
        "zenoh": f'mode = "peer"\nlisten = ["tcp/127.0.0.1:{port}"]',
        "daemon": "status_interval_s = 0.5",
    }
    sections.update(over.get("sections", {}))
    text = "\n".join(f"[{k}]\n{v}\n" for k, v in sections.items() if v is not None)
    text += over.get("extra", "")
    p = tmp_path / "tracker.toml"
    p.write_text(text)
    return p


class Daemon:
    """`tracker run` as a subprocess; stderr is drained by a thread into ``lines``."""

    def __init__(self, config: Path) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "tracker.app.cli", "run", "--config", str(config)],
            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        self.lines: queue.Queue = queue.Queue()
        self._drain = threading.Thread(target=self._read, daemon=True)
        self._drain.start()

    def _read(self) -> None:
        for line in self.proc.stderr:
            self.lines.put(line)
        self.lines.put(None)

    def wait_started(self, timeout: float = 20.0) -> list[str]:
        """The lines up to "tracker started" (AssertionError if it does not come)."""
        deadline = time.monotonic() + timeout
        seen = []
        while (left := deadline - time.monotonic()) > 0:
            try:
                line = self.lines.get(timeout=left)
            except queue.Empty:
                break
            if line is None:
                break
            seen.append(line)
            if '"tracker started"' in line:
                return seen
        raise AssertionError("daemon did not start: " + "".join(seen))

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait(timeout=10)
        self._drain.join(timeout=5)  # EOF first, then close: no read on a closed pipe
        self.proc.stderr.close()


@pytest.fixture
def daemon(tmp_path, small_recording):
    port = free_port()
    d = Daemon(write_config(tmp_path, small_recording, port))
    d.wait_started()
    yield d.proc, port, d
    d.close()


@pytest.mark.parametrize("jit_on", [True, False])
def test_the_daemon_says_which_kernels_run_before_it_starts(tmp_path, small_recording, jit_on):
    from tracker import jit

    extra = "" if jit_on else "jit = false\n"
    cfg = write_config(tmp_path, small_recording, free_port(),
                       sections={"daemon": "status_interval_s = 0.5\n" + extra})  # fmt: skip
    d = Daemon(cfg)
    try:
        lines = [json.loads(x) for x in d.wait_started() if x.startswith("{")]
    finally:
        d.close()
    msgs = [x["msg"] for x in lines]
    if jit_on and jit.enabled():
        k = lines[msgs.index("kernels ready")]
        assert set(k["modules"]) == {m.rsplit(".", 1)[-1] for m in jit.KERNEL_MODULES}
        assert k["seconds"] >= 0
    else:
        k = lines[msgs.index("kernels: the NumPy path")]
        assert "TRACKER_JIT=0" in k["why"] or "numba" in k["why"]
    assert msgs.index(k["msg"]) < msgs.index("tracker started")


def test_poses_reach_a_subscriber_with_the_documented_schema(daemon):
    _, port, _ = daemon
    with TrackerClient(connect=[f"tcp/127.0.0.1:{port}"]) as c:
        msgs = []
        for m in c.messages("tracker/testcam/pose", timeout=5.0):
            msgs.append(m)
            if len(msgs) >= 20:
                break
        assert len(msgs) >= 20
        for m in msgs:
            assert validate(m) == [], validate(m)
            assert m["camera"] == "testcam"
            assert m["t_publish_ns"] >= m["t_capture_ns"]
        assert [m["seq"] for m in msgs] == sorted(m["seq"] for m in msgs)
        ok = [m for m in msgs if m["status"] in ("ok", "degraded")]
        assert ok and all(m["frame"] == "base" and len(m["quaternion_xyzw"]) == 4 for m in ok)
        latest = c.latest("testcam")
        assert latest is not None and latest.seq >= msgs[0]["seq"]
        cal = c.calibration("testcam")
        assert cal["camera_info"]["image_width"] == 320 and cal["T_base_cam"] is not None
        status = next(c.messages("tracker/testcam/status", timeout=3.0))
        assert status["fps"] > 0 and status["frames"] >= 20
        assert status["bad_frames"] == 0 and status["publish_errors"] == 0


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_a_stop_signal_ends_cleanly_within_a_second(daemon, sig):
    proc, _, _ = daemon
    time.sleep(0.3)
    t0 = time.monotonic()
    proc.send_signal(sig)
    assert proc.wait(timeout=5) == 0
    assert time.monotonic() - t0 < 1.0


def test_liveliness_token_goes_when_the_daemon_is_killed(daemon):
    proc, port, _ = daemon
    events = []
    with TrackerClient(connect=[f"tcp/127.0.0.1:{port}"]) as c:
        sub = c.session.liveliness().declare_subscriber(
            "tracker/testcam/alive",
            lambda s: events.append((str(s.kind), time.monotonic())),
            history=True,
        )
        deadline = time.monotonic() + 5
        while not events and time.monotonic() < deadline:
            time.sleep(0.05)
        assert events and "PUT" in events[0][0]
        t_kill = time.monotonic()
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=5)
        while len(events) < 2 and time.monotonic() < t_kill + 5:
            time.sleep(0.02)
        sub.undeclare()
    assert len(events) >= 2 and "DELETE" in events[-1][0]
    assert events[-1][1] - t_kill < 2.0


# The config's every rule is tested in process (test_config.py); these show that the
# command turns a bad config into one line and exit code 2 before opening anything.
BAD = {
    "unknown key": (
        {"sections": {"marker": 'color_bgr = [20, 110, 240]\ncolour = "red"'}},
        "marker.colour",
    ),
    "prior without extrinsics": (
        {"extra": '[extrinsics]\nsource = "none"\n[prior]\nsource = "recording"\n'},
        "prior.source",
    ),
}


@pytest.mark.parametrize(("budget", "preloaded"), [(None, True), (0, False)])
def test_replay_preloads_within_the_configured_budget(tmp_path, small_recording, budget, preloaded):
    from tracker.app.config import load
    from tracker.app.service import build_camera

    replay = f'path = "{small_recording}"' + ("" if budget is None else f"\npreload_mb = {budget}")
    cfg = write_config(tmp_path, small_recording, free_port(), sections={"camera.replay": replay})
    camera = build_camera(load(cfg)).camera
    assert camera.preloaded is preloaded


@pytest.mark.parametrize("case", list(BAD))
def test_bad_configs_exit_2_naming_the_key(tmp_path, small_recording, case):
    over, key = BAD[case]
    cfg = write_config(tmp_path, small_recording, free_port(), **over)
    p = run_cli("run", "--config", cfg, timeout=30)
    assert p.returncode == 2, p.stderr
    assert key in p.stderr and len(p.stderr.strip().splitlines()) == 1, p.stderr


def test_unusable_zenoh_endpoint_and_unreadable_config_exit_2(tmp_path, small_recording):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        busy = s.getsockname()[1]
        cfg = write_config(tmp_path, small_recording, busy)
        p = run_cli("run", "--config", cfg, timeout=30)
    assert p.returncode == 2 and "zenoh" in p.stderr and len(p.stderr.strip().splitlines()) == 1
    p = run_cli("run", "--config", tmp_path, timeout=30)
    assert p.returncode == 2 and str(tmp_path) in p.stderr


def test_the_shipped_depthai_config_without_an_oak_is_one_line_and_exit_2_within_seconds():
    # No device here: the driver's search (DEPTHAI_SEARCH_TIMEOUT, 500 ms by default) fails
    # while reading the device's calibration, before anything else starts.
    env = {k: v for k, v in os.environ.items() if k != "DEPTHAI_SEARCH_TIMEOUT"}
    t0 = time.monotonic()
    p = subprocess.run(
        [sys.executable, "-m", "tracker.app.cli", "run", "--config",
         str(ROOT / "config" / "example-depthai.toml")],
        capture_output=True, text=True, timeout=30, env=env,
    )  # fmt: skip
    took = time.monotonic() - t0
    assert p.returncode == 2, p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and "camera.depthai.device: depthai: no OAK device found" in lines[0]
    assert took < 8.0, took  # interpreter start and imports included


# The shipped example-ur.toml names a robot on a cell network: never run it here.
ROBOT_PRIOR = '[prior]\nsource = "robot"\n[robot]\nhost = "127.0.0.9"\nconnect_timeout_s = 0.5\n'


def test_a_robot_that_does_not_answer_at_start_is_one_line_and_exit_2(tmp_path, small_recording):
    cfg = write_config(tmp_path, small_recording, free_port(), extra=ROBOT_PRIOR)
    t0 = time.monotonic()
    p = run_cli("run", "--config", cfg, timeout=30)
    assert p.returncode == 2, p.stderr
    assert "robot.host" in p.stderr and "127.0.0.9" in p.stderr
    assert len(p.stderr.strip().splitlines()) == 1
    assert time.monotonic() - t0 < 15


def test_with_on_unreachable_wait_the_daemon_starts_and_says_the_robot_is_lost(
    tmp_path, small_recording
):
    extra = ROBOT_PRIOR + 'on_unreachable = "wait"\n'
    port = free_port()
    d = Daemon(write_config(tmp_path, small_recording, port, extra=extra))
    try:
        d.wait_started()
        with TrackerClient(connect=[f"tcp/127.0.0.1:{port}"]) as c:
            robot = next(c.messages("tracker/testcam/robot", timeout=5.0))
            assert robot["connected"] is False and "127.0.0.9" in robot["last_error"]
            msgs = []
            for m in c.messages("tracker/testcam/pose", timeout=5.0):
                msgs.append(m)
                if len(msgs) >= 10:
                    break
            # No robot pose, no prior: nothing is chosen, every frame is honest.
            assert msgs and all(m["status"] in ("ambiguous", "lost") for m in msgs)
            status = next(c.messages("tracker/testcam/status", timeout=3.0))
            assert status["robot"]["prior_missing"].get("disconnected", 0) > 0
    finally:
        d.close()


def test_subscribe_command_prints_json_lines(daemon):
    _, port, _ = daemon
    p = run_cli("subscribe", "--connect", f"tcp/127.0.0.1:{port}", "--count", 3, "--timeout", 5,
                timeout=30)  # fmt: skip
    assert p.returncode == 0, p.stderr
    lines = p.stdout.strip().splitlines()
    assert len(lines) == 3 and all(json.loads(x)["schema"] == "tracker.pose/1" for x in lines)


def test_the_daemon_keeps_going_past_a_corrupt_frame(tmp_path, small_recording):
    import shutil

    rec = tmp_path / "rec"
    shutil.copytree(small_recording, rec)
    (rec / "frames" / "000005.png").write_bytes(b"garbage")
    port = free_port()
    d = Daemon(write_config(tmp_path, rec, port))
    proc = d.proc
    try:
        d.wait_started()
        with TrackerClient(connect=[f"tcp/127.0.0.1:{port}"]) as c:
            seqs = []
            for m in c.messages("tracker/testcam/pose", timeout=5.0):
                seqs.append(m["seq"] % 30)
                if len(seqs) >= 45:  # more than one pass of the 30-frame loop
                    break
            assert len(seqs) >= 45 and 5 not in seqs
            status = next(c.messages("tracker/testcam/status", timeout=3.0))
            assert status["camera_dropped"] >= 1
        assert proc.poll() is None  # still running
    finally:
        d.close()


def test_an_exception_on_one_frame_is_logged_and_skipped(tmp_path, small_recording, json_log):
    log = json_log
    d = _in_process(tmp_path, small_recording)
    real = d.pipeline.process

    def flaky(image, t_ns, seq, prior=None):
        if seq % 30 == 4:
            raise RuntimeError("simulated failure")
        return real(image, t_ns, seq, prior)

    d.pipeline.process = flaky
    th = threading.Thread(target=d.run)
    th.start()
    time.sleep(1.2)  # two passes of the 30-frame loop at 60 fps
    d.stop()
    th.join(timeout=5)
    assert not th.is_alive()
    assert d.stats.bad_frames >= 1 and d.stats.frames >= 40
    assert "bad frame skipped" in log.getvalue() and "simulated failure" in log.getvalue()


def _in_process(tmp_path, recording):
    from tracker.app import config
    from tracker.app.service import Daemon as InProcess

    return InProcess(config.load(write_config(tmp_path, recording, free_port())))


def test_a_slow_processor_drops_stale_frames_instead_of_queueing(
    tmp_path, small_recording, json_log
):
    d = _in_process(tmp_path, small_recording)
    real = d.pipeline.process

    def slow(image, t_ns, seq, prior=None):
        time.sleep(0.04)  # 40 ms per frame against a 60 fps stream
        return real(image, t_ns, seq, prior)

    d.pipeline.process = slow
    th = threading.Thread(target=d.run)
    th.start()
    time.sleep(1.5)
    d.stop()
    th.join(timeout=5)
    s = d.stats
    assert s.drops >= 20  # about a third of 90 frames gets processed
    assert 15 <= s.frames <= 45
    # Never queued: each processed frame is at most one frame interval + one slow step old.
    assert max(s.latency_ns) / 1e6 < 1000 / 60 + 40 + 25


def test_a_lost_camera_is_reopened_and_the_stream_goes_on(tmp_path, small_recording, json_log):
    from drivers.faults import CameraFaults, FaultyCamera
    from drivers.replay_camera import ReplayCamera

    log = json_log
    d = _in_process(tmp_path, small_recording)
    d.camera = FaultyCamera(
        ReplayCamera(small_recording, loop=True), CameraFaults(disconnect_at=10, disconnect_s=0.3)
    )
    th = threading.Thread(target=d.run)
    th.start()
    time.sleep(1.6)
    d.stop()
    th.join(timeout=5)
    h = d.camera.health()
    assert h.reconnects == 1 and "camera lost, reconnecting" in log.getvalue()
    assert d.stats.frames >= 40  # frames before and after the outage
    # ≥ 0.3 s of a 60 fps stream (plus the reconnect backoff) is lost, and counted so.
    assert h.dropped >= 18


@pytest.mark.parametrize("speed", [0.0, 1.0])
def test_a_finite_recording_is_processed_to_its_end_and_every_frame_accounted(
    tmp_path, small_recording, json_log, speed
):
    from tracker.app import config
    from tracker.app.service import Daemon as InProcess

    replay = f'path = "{small_recording}"\nspeed = {speed}\nloop = false'
    cfg = write_config(tmp_path, small_recording, free_port(), sections={"camera.replay": replay})
    d = InProcess(config.load(cfg))
    th = threading.Thread(target=d.run)
    th.start()
    th.join(timeout=20)
    assert not th.is_alive(), "run() did not return at the end of the recording"
    s, h = d.stats, d.camera.health()
    assert h.delivered + h.skipped == 30
    # Every frame the camera delivered was processed, replaced in the mailbox, or bad.
    assert s.frames + s.drops + s.bad_frames == h.delivered
    assert "end of stream" in json_log.getvalue()
    if speed == 1.0:
        assert s.frames >= 25  # paced at 60 fps, the processor keeps up


def test_a_zenoh_prior_with_no_sender_is_said_and_never_used(tmp_path, small_recording, json_log):
    from tracker.app import config
    from tracker.app.service import Daemon as InProcess

    extra = '[prior]\nsource = "zenoh"\nkey = "cell/robot/pose"\n'
    cfg = config.load(write_config(tmp_path, small_recording, free_port(), extra=extra))
    assert cfg.prior == "zenoh" and cfg.prior_key == "cell/robot/pose"
    d = InProcess(cfg)
    seen = []
    d.observers.append(lambda r: seen.append(r.result))
    th = threading.Thread(target=d.run)
    th.start()
    time.sleep(1.0)
    d.stop()
    th.join(timeout=5)
    assert seen and not any(r.selected_by == "prior" for r in seen)
    robot = d._robot_status()
    assert robot["source"] == "cell/robot/pose" and robot["prior_missing"].get("empty", 0) > 0
