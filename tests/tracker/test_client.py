"""The client facade against the real daemon (`tracker run` as a subprocess on the
rendered recording, Zenoh on 127.0.0.1, one port per test): it keeps up, it notices the
daemon stop, a restart shows as a new run id, the status message has its header, and
the README's example runs with and without a daemon."""

import os
import re
import signal
import subprocess
import sys
import time

import pytest
from helpers import REPO, free_port

from tracker.client import Pose, TrackerClient, TrackerUnavailable
from tracker.schema import validate_status


def _config(tmp_path, recording, port: int, camera: str) -> str:
    p = tmp_path / f"{camera}.toml"
    p.write_text(
        f'[camera]\nname = "{camera}"\ndriver = "replay"\n'
        f'[camera.replay]\npath = "{recording}"\nspeed = 1.0\nloop = true\n'
        "[marker]\npoints = [[0.0, 0.0, 0.0], [-0.025, 0.04, 0.0], [0.025, 0.04, 0.0]]\n"
        "color_bgr = [20, 110, 240]\n"
        f'[zenoh]\nmode = "peer"\nlisten = ["tcp/127.0.0.1:{port}"]\n'
        "[daemon]\nstatus_interval_s = 0.3\n"
    )
    return str(p)


class Daemon:
    """`tracker run` in a subprocess, its log in a file; started when its token is up."""

    def __init__(self, config: str, log_path) -> None:
        self._log = open(log_path, "w")  # noqa: SIM115 (closed in stop())
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "tracker.app.cli", "run", "--config", config],
            stdout=subprocess.DEVNULL, stderr=self._log,
        )  # fmt: skip
        self.log_path = log_path
        deadline = time.monotonic() + 20
        while '"tracker started"' not in log_path.read_text():
            if self.proc.poll() is not None or time.monotonic() > deadline:
                self.stop()
                raise AssertionError(f"daemon did not start: {log_path.read_text()}")
            time.sleep(0.02)

    def stop(self, sig: int = signal.SIGKILL) -> None:
        if self.proc.poll() is None:
            os.kill(self.proc.pid, sig)
        self.proc.wait(timeout=10)
        self._log.close()


@pytest.fixture
def cell(tmp_path, small_recording, request):
    """start(camera) → a running daemon on this test's port (stopped at the end)."""
    port, started = free_port(), []

    def start(camera: str = "cam") -> Daemon:
        d = Daemon(_config(tmp_path, small_recording, port, camera),
                   tmp_path / f"daemon{len(started)}.log")  # fmt: skip
        started.append(d)
        return d

    yield port, start
    for d in started:
        if d.proc.poll() is None:
            d.stop()


def test_the_client_keeps_up_with_a_daemon_and_reads_its_status(cell):
    port, start = cell
    start()
    with TrackerClient(connect=[f"tcp/127.0.0.1:{port}"]) as c:
        assert c.alive("cam")
        latest = c.latest("cam")
        assert isinstance(latest, Pose) and re.fullmatch("[0-9a-f]{16}", latest.run_id)
        ages_ms = []
        t_end = time.monotonic() + 1.5
        with c.poses("cam") as stream:
            for pose in stream:  # 10 poses/s against the daemon's 60
                ages_ms.append((time.monotonic_ns() - pose.t_publish_ns) / 1e6)
                assert pose.run_id == latest.run_id
                if time.monotonic() > t_end:
                    break
                time.sleep(0.1)
        assert len(ages_ms) >= 10 and max(ages_ms) < 100, ages_ms  # a queue: > 1 s by now
        assert stream.skipped >= 40
        status = next(c.messages("tracker/cam/status", timeout=3.0))
        assert validate_status(status) == [] and status["run_id"] == latest.run_id
        # Same host: its monotonic clock is ours; the wall clock is for other hosts.
        assert 0 < time.monotonic_ns() - status["t_ns"] < 1e9
        assert abs(time.time_ns() - status["time_unix_ns"]) < 1e9


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL], ids=["SIGTERM", "SIGKILL"])
def test_a_daemon_stopped_mid_stream_ends_poses_promptly(cell, sig):
    port, start = cell
    d = start()
    with TrackerClient(connect=[f"tcp/127.0.0.1:{port}"]) as c:
        stream = c.poses("cam", timeout=30.0)  # far longer than the wait allowed below
        next(stream)
        t0 = time.monotonic()
        d.stop(sig)
        with pytest.raises(TrackerUnavailable, match="stopped"):
            for _ in stream:
                pass
        assert time.monotonic() - t0 < 3.0
        assert not c.alive("cam", timeout=0.2)


def test_a_restarted_daemon_has_a_new_run_id_and_the_same_client_sees_it(cell):
    port, start = cell
    first = start()
    with TrackerClient(connect=[f"tcp/127.0.0.1:{port}"]) as c:
        before = next(c.poses("cam"))
        first.stop()
        start()
        after = next(c.poses("cam", timeout=10.0))  # the session reconnects meanwhile
        assert after.run_id != before.run_id
        assert c.latest("cam").run_id == after.run_id


def _readme_client_example() -> str:
    text = (REPO / "README.md").read_text()
    block = re.search(r"```python\n(from tracker\.client import .*?)```", text, re.S)
    assert block, "README: no Python client example"
    return block.group(1)


def test_the_readme_client_example_runs_with_and_without_a_daemon(cell, tmp_path):
    port, start = cell
    code = _readme_client_example().replace("tcp/127.0.0.1:7447", f"tcp/127.0.0.1:{port}")
    script = tmp_path / "example.py"
    script.write_text(code)
    alone = subprocess.run([sys.executable, str(script)], capture_output=True, text=True,
                           timeout=30)  # fmt: skip
    assert alone.returncode == 0, alone.stderr
    assert "no tracker" in alone.stdout.lower(), alone.stdout
    start("demo")
    proc = subprocess.Popen([sys.executable, "-u", str(script)], stdout=subprocess.PIPE,
                            stderr=subprocess.DEVNULL, text=True)  # fmt: skip
    try:
        lines = [proc.stdout.readline() for _ in range(3)]
    finally:
        proc.kill()
        proc.wait(10)
        proc.stdout.close()
    assert all(re.match(r"[0-9a-f]{16} \d+ ", line) for line in lines), lines
