"""Never stuck but alive, never silent (issue 12, groups 1 and 6): the daemon with stderr
nobody reads or on a full disk, a stalled pipeline and its liveliness token, shutdown
that always closes Zenoh, signals at any time, and the faults that used to pass without
a word. Real Zenoh sessions on 127.0.0.1, the daemon in process or as `tracker run`."""

import fcntl
import json
import os
import shutil
import signal
import subprocess
import sys
import termios
import threading
import time
from pathlib import Path

import pytest
from helpers import free_port, wait_until

from tracker.client import TrackerClient

CAM = "alivecam"
FPS = 60.0  # small_recording's rate


def _config(tmp_path: Path, recording: Path, port: int, replay: str = "", extra: str = "") -> Path:
    replay = replay or "speed = 1.0\nloop = true"
    p = tmp_path / "tracker.toml"
    p.write_text(
        f'[camera]\nname = "{CAM}"\ndriver = "replay"\n'
        f'[camera.replay]\npath = "{recording}"\n{replay}\n'
        "[marker]\npoints = [[0.0, 0.0, 0.0], [-0.025, 0.04, 0.0], [0.025, 0.04, 0.0]]\n"
        "color_bgr = [20, 110, 240]\n"
        f'[zenoh]\nmode = "peer"\nlisten = ["tcp/127.0.0.1:{port}"]\n'
        "[daemon]\nstatus_interval_s = 0.1\n" + extra
    )
    return p


def _in_process(tmp_path, recording, replay: str = "", **kw):
    from tracker.app import config
    from tracker.app.service import Daemon

    port = free_port()
    return Daemon(config.load(_config(tmp_path, recording, port, replay, **kw))), port


def _spawn(cfg: Path, stderr) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "tracker.app.cli", "run", "--config", str(cfg)],
        stdout=subprocess.DEVNULL, stderr=stderr,
    )  # fmt: skip


class Watcher:
    """A client session that timestamps every pose and liveliness change of CAM."""

    def __init__(self, port: int) -> None:
        self.client = TrackerClient(connect=[f"tcp/127.0.0.1:{port}"])
        self.poses: list[float] = []
        self.tokens: list[tuple[str, float]] = []  # ("PUT" | "DELETE", t)
        self.status: list[dict] = []
        s = self.client.session
        self._subs = [
            s.declare_subscriber(f"tracker/{CAM}/pose", lambda _: self.poses.append(self._t())),
            s.declare_subscriber(
                f"tracker/{CAM}/status",
                lambda m: self.status.append(json.loads(m.payload.to_bytes())),
            ),
            s.liveliness().declare_subscriber(
                f"tracker/{CAM}/alive",
                lambda m: self.tokens.append((str(m.kind).rsplit(".", 1)[-1], self._t())),
                history=True,
            ),
        ]

    @staticmethod
    def _t() -> float:
        return time.monotonic()

    def count_for(self, seconds: float) -> int:
        n0 = len(self.poses)
        time.sleep(seconds)
        return len(self.poses) - n0

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()
        self.client.close()


@pytest.fixture
def watch():
    made = []

    def make(port: int) -> Watcher:
        made.append(Watcher(port))
        return made[-1]

    yield make
    for w in made:
        w.close()


def _run_in_thread(d) -> threading.Thread:
    th = threading.Thread(target=d.run, daemon=True)
    th.start()
    return th


def _lines(stream) -> list[dict]:
    return [json.loads(x) for x in stream.getvalue().splitlines()]


def _msgs(stream, msg: str) -> list[dict]:
    return [x for x in _lines(stream) if x["msg"] == msg]


# ---------------------------------------------------------------- group 1: stderr


def _terminate_within_a_second(proc: subprocess.Popen) -> None:
    t0 = time.monotonic()
    proc.send_signal(signal.SIGTERM)
    try:
        rc = proc.wait(timeout=5)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(5)
        raise AssertionError("SIGTERM was ignored") from None
    assert rc == 0 and time.monotonic() - t0 < 1.0, (rc, time.monotonic() - t0)


def test_with_stderr_unread_poses_keep_flowing_and_sigterm_exits_0(
    tmp_path, small_recording, watch
):
    r, w = os.pipe()
    fcntl.fcntl(w, fcntl.F_SETPIPE_SZ, 4096)  # full after a few status lines
    port = free_port()
    proc = _spawn(_config(tmp_path, small_recording, port), stderr=w)
    os.close(w)
    try:
        watcher = watch(port)
        assert wait_until(lambda: watcher.poses, 30.0), "no pose"
        time.sleep(1.0)  # ten status lines a second: the pipe is long full
        buffered = bytearray(4)
        fcntl.ioctl(r, termios.FIONREAD, buffered)
        assert int.from_bytes(buffered, sys.byteorder) > 2048
        # The source's rate, while nobody reads the log.
        assert watcher.count_for(2.0) >= 0.8 * FPS * 2.0
        assert watcher.tokens[-1][0] == "PUT"
        _terminate_within_a_second(proc)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)
        os.close(r)


def test_with_stderr_on_a_full_disk_poses_keep_flowing_and_sigterm_exits_0(
    tmp_path, small_recording, watch
):
    port = free_port()
    with open("/dev/full", "w") as full:
        proc = _spawn(_config(tmp_path, small_recording, port), stderr=full)
    try:
        watcher = watch(port)
        assert wait_until(lambda: watcher.poses, 30.0), "no pose"
        time.sleep(0.5)
        assert watcher.count_for(2.0) >= 0.8 * FPS * 2.0
        assert watcher.status[-1]["log_lost"] > 0  # said where it can be seen
        _terminate_within_a_second(proc)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)


# ---------------------------------------------------------------- group 1: watchdog


def _assert_withdrawn_and_back(watcher: Watcher, stall_s: float) -> None:
    kinds = [k for k, _ in watcher.tokens]
    assert kinds[:3] == ["PUT", "DELETE", "PUT"], watcher.tokens
    t_delete, t_back = watcher.tokens[1][1], watcher.tokens[2][1]
    before = [t for t in watcher.poses if t < t_delete]
    after = [t for t in watcher.poses if t > t_delete]
    # Withdrawn within 0.5 s of the last pose, back with the first pose after the stall.
    assert t_delete - before[-1] < 0.5, t_delete - before[-1]
    assert after and after[0] - before[-1] > 0.8 * stall_s
    assert abs(t_back - after[0]) < 0.3, t_back - after[0]
    assert len([t for t in watcher.poses if t > t_back]) > 10  # and they go on


def test_a_camera_that_stops_delivering_withdraws_the_token_until_frames_flow(
    tmp_path, small_recording, json_log, watch
):
    from drivers.faults import CameraFaults, FaultyCamera
    from drivers.replay_camera import ReplayCamera

    d, port = _in_process(tmp_path, small_recording)
    d.camera = FaultyCamera(
        ReplayCamera(small_recording, loop=True), CameraFaults(stall_at=45, stall_s=1.0)
    )
    watcher = watch(port)
    th = _run_in_thread(d)
    try:
        assert wait_until(lambda: len(watcher.tokens) >= 2, 10.0), watcher.tokens
        # Meanwhile the latest pose is not served as current, and the status says why.
        assert watcher.client.latest(CAM, timeout=1.0) is None
        stalled = [m for m in watcher.status if m["alive"] is False]
        assert stalled and stalled[0]["stalls"] == 1 and stalled[0]["pose_age_ms"] > 300
        assert wait_until(lambda: len(watcher.tokens) >= 3, 10.0), watcher.tokens
        time.sleep(0.5)
    finally:
        d.stop()
        th.join(timeout=5)
    _assert_withdrawn_and_back(watcher, 1.0)
    assert _msgs(json_log, "stalled: no pose, liveliness token withdrawn")
    back = _msgs(json_log, "poses flowing")
    assert len(back) == 2 and back[1]["after_s"] > 0.8  # the first pose, then the recovery


def test_a_stuck_processing_step_withdraws_the_token_too(
    tmp_path, small_recording, json_log, watch
):
    d, port = _in_process(tmp_path, small_recording)
    real = d.pipeline.process
    once = []

    def stuck(image, t_ns, seq, prior=None):
        if seq == 45 and not once:
            once.append(seq)
            time.sleep(1.0)  # the frame path hangs; the watchdog's thread does not
        return real(image, t_ns, seq, prior)

    d.pipeline.process = stuck
    watcher = watch(port)
    th = _run_in_thread(d)
    try:
        assert wait_until(lambda: len(watcher.tokens) >= 3, 10.0), watcher.tokens
        time.sleep(0.5)
    finally:
        d.stop()
        th.join(timeout=5)
    _assert_withdrawn_and_back(watcher, 1.0)


def test_an_exception_during_shutdown_still_closes_the_zenoh_session(
    tmp_path, small_recording, json_log, watch
):
    d, port = _in_process(tmp_path, small_recording)

    def broken():
        raise RuntimeError("close failed")

    d.camera.close = broken
    if hasattr(d, "watchdog"):  # the commit before had none
        d.watchdog.stop = broken
    watcher = watch(port)
    th = _run_in_thread(d)
    assert wait_until(lambda: watcher.tokens, 10.0)
    d.stop()
    th.join(timeout=5)
    assert not th.is_alive()
    assert d.sink("zenoh").session.is_closed()
    assert wait_until(lambda: watcher.tokens[-1][0] == "DELETE", 5.0), watcher.tokens
    failed = {m["msg"] for m in _lines(json_log) if m["level"] == "error"}
    assert {"camera close failed", "watchdog stop failed"} <= failed
    assert _msgs(json_log, "final status") and _msgs(json_log, "tracker stopped")


# ---------------------------------------------------------------- group 6: signals


def _caught(pid: int, sig: int) -> bool:
    """Whether process ``pid`` has a handler for ``sig`` (Linux: /proc/pid/status)."""
    try:
        text = Path(f"/proc/{pid}/status").read_text()
    except FileNotFoundError:
        return False
    mask = int(next(x for x in text.splitlines() if x.startswith("SigCgt:")).split()[1], 16)
    return bool(mask & (1 << (sig - 1)))


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT, signal.SIGHUP])
def test_a_signal_during_start_up_is_a_clean_stop_with_a_final_status(
    tmp_path, small_recording, sig
):
    # A robot that never answers, waited for 10 s: start-up is long for sure.
    robot = (
        '[prior]\nsource = "robot"\n[robot]\nhost = "127.0.0.9"\nconnect_timeout_s = 10\n'
        'on_unreachable = "wait"\n'
    )
    cfg = _config(tmp_path, small_recording, free_port(), extra=robot)
    log = tmp_path / "daemon.log"
    with log.open("w") as err:
        proc = _spawn(cfg, stderr=err)
    try:
        # The handlers are the first thing `tracker run` installs.
        assert wait_until(lambda: _caught(proc.pid, signal.SIGTERM), 15.0, 0.005)
        proc.send_signal(sig)
        rc = proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)
    lines = [json.loads(x) for x in log.read_text().splitlines()]
    msgs = [x["msg"] for x in lines]
    assert rc == 0, log.read_text()
    assert "tracker started" not in msgs
    assert {"stop requested", "stopped during start-up", "final status"} <= set(msgs)
    assert lines[-1]["msg"] == "stopped by signal" and lines[-1]["signal"] == sig.name


def test_sighup_while_running_stops_cleanly_within_a_second(tmp_path, small_recording, watch):
    port = free_port()
    log = tmp_path / "daemon.log"
    with log.open("w") as err:
        proc = _spawn(_config(tmp_path, small_recording, port), stderr=err)
    try:
        watcher = watch(port)
        assert wait_until(lambda: watcher.poses, 30.0)
        t0 = time.monotonic()
        proc.send_signal(signal.SIGHUP)
        assert proc.wait(timeout=5) == 0
        assert time.monotonic() - t0 < 1.0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)
    lines = [json.loads(x) for x in log.read_text().splitlines()]
    assert [x["msg"] for x in lines][-3:] == [
        "final status",
        "tracker stopped",
        "stopped by signal",
    ]
    assert lines[-1]["signal"] == "SIGHUP"


# ---------------------------------------------------------------- group 6: said, not silent


def _corrupt(tmp_path, recording, frames) -> Path:
    rec = tmp_path / "rec"
    shutil.copytree(recording, rec)
    for i in frames:
        (rec / "frames" / f"{i:06d}.png").write_bytes(b"garbage")
    return rec


def test_bad_recorded_frames_are_logged_first_then_summarised(
    tmp_path, small_recording, json_log, monkeypatch
):
    from tracker.app import service

    monkeypatch.setattr(service, "SUMMARY_EVERY_S", 0.3, raising=False)
    rec = _corrupt(tmp_path, small_recording, [5, 6])
    d, _ = _in_process(tmp_path, rec)
    th = _run_in_thread(d)
    time.sleep(1.6)  # three passes: six bad frames
    d.stop()
    th.join(timeout=5)
    said = _msgs(json_log, "camera lost frames")
    # At once (frames 5 and 6 go in one read: one line), naming the file.
    assert said[0]["level"] == "warning" and said[0]["count"] in (1, 2)
    assert "000005.png" in said[0]["error"] or "000006.png" in said[0]["error"]
    # Fewer lines than bad frames, and every one of them counted in some line.
    dropped = d.camera.health().dropped
    assert dropped >= 6 and len(said) < dropped
    assert sum(x["count"] for x in said) == dropped == said[-1]["total"]


def test_frames_the_pipeline_cannot_process_are_summarised_not_logged_each(
    tmp_path, small_recording, json_log, monkeypatch
):
    from tracker.app import service

    monkeypatch.setattr(service, "SUMMARY_EVERY_S", 0.4, raising=False)
    d, _ = _in_process(tmp_path, small_recording)

    def always_fails(image, t_ns, seq, prior=None):
        raise RuntimeError("simulated failure")

    d.pipeline.process = always_fails
    th = _run_in_thread(d)
    time.sleep(1.0)
    d.stop()
    th.join(timeout=5)
    said = _msgs(json_log, "bad frame skipped")
    assert d.stats.bad_frames >= 40 and len(said) <= 4
    assert "simulated failure" in said[0]["error"]
    assert sum(x["count"] for x in said) == d.stats.bad_frames


@pytest.mark.parametrize("loop", [False, True])
def test_a_recording_of_only_bad_frames_is_warned_about(tmp_path, small_recording, json_log, loop):
    rec = _corrupt(tmp_path, small_recording, range(30))
    d, _ = _in_process(tmp_path, rec, replay=f"speed = 1.0\nloop = {str(loop).lower()}")
    th = _run_in_thread(d)
    th.join(timeout=2.6)  # past FIRST_POSE_S
    d.stop()
    th.join(timeout=5)
    assert d.stats.frames == 0
    warned = {x["msg"] for x in _lines(json_log) if x["level"] == "warning"}
    assert "camera lost frames" in warned
    # A finite one ends saying it had nothing; a looped one is a stall.
    assert ("the stream ended without a pose" if not loop else
            "stalled: no pose, liveliness token withdrawn") in warned  # fmt: skip


def test_a_camera_that_does_not_come_back_is_said_while_it_is_retried(
    tmp_path, small_recording, json_log, monkeypatch
):
    from drivers.faults import CameraFaults, FaultyCamera
    from drivers.replay_camera import ReplayCamera
    from tracker.app import service

    monkeypatch.setattr(service, "SUMMARY_EVERY_S", 0.4, raising=False)
    d, _ = _in_process(tmp_path, small_recording)
    d.camera = FaultyCamera(
        ReplayCamera(small_recording, loop=True), CameraFaults(disconnect_at=10, disconnect_s=1.5)
    )
    th = _run_in_thread(d)
    assert wait_until(lambda: len(_msgs(json_log, "camera open")) >= 2, 10.0)
    d.stop()
    th.join(timeout=5)
    failed = _msgs(json_log, "camera reopen failed")
    assert failed and failed[0]["level"] == "warning" and "injected" in failed[0]["error"]
    assert len(failed) >= 2 and failed[-1]["total"] >= 3  # the first, then summaries
    reopened = _msgs(json_log, "camera open")[-1]
    assert reopened["after_s"] >= 1.4


# ---------------------------------------------------------------- group 6: replay timing


@pytest.mark.parametrize("loop", [False, True])
def test_at_speed_0_the_capture_waits_for_the_processor(tmp_path, small_recording, json_log, loop):
    d, _ = _in_process(tmp_path, small_recording, replay=f"speed = 0\nloop = {str(loop).lower()}")
    th = _run_in_thread(d)
    th.join(timeout=1.0 if loop else 20.0)
    d.stop()
    th.join(timeout=5)
    s, h = d.stats, d.camera.health()
    assert s.drops == 0
    # Every frame read was processed (at most the one in hand when it stopped was not).
    assert 0 <= h.delivered - s.frames <= 1
    if not loop:
        assert s.frames == 30


def _truncate(tmp_path, recording, n: int) -> Path:
    rec = tmp_path / f"rec{n}"
    shutil.copytree(recording, rec)
    lines = (rec / "frames.jsonl").read_text().splitlines()[:n]
    (rec / "frames.jsonl").write_text("\n".join(lines) + "\n")
    return rec


@pytest.mark.parametrize("n", [1, 2])
def test_a_looped_one_or_two_frame_recording_plays_at_its_rate_with_flat_latency(
    tmp_path, small_recording, json_log, n
):
    rec = _truncate(tmp_path, small_recording, n)
    d, _ = _in_process(tmp_path, rec, replay="speed = 0.5\nloop = true")
    th = _run_in_thread(d)
    time.sleep(2.0)
    d.stop()
    th.join(timeout=5)
    rate = (30.0 if n == 1 else FPS) * 0.5  # one frame: LOOP_INTERVAL_S
    s = d.stats
    assert s.drops == 0 and d.camera.health().skipped == 0
    assert 0.7 * rate * 2.0 <= s.frames <= 1.1 * rate * 2.0 + 2, s.frames
    # Each frame is processed when it is due: latency does not grow with the loops.
    lat_ms = [x / 1e6 for x in s.latency_ns]
    assert max(lat_ms[-5:]) < 100, lat_ms
