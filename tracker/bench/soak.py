"""`tracker bench soak`: the daemon as a user runs it, for a long time, watched from outside.

`tracker run` in its own process replays a rendered recording in a loop at ``fps``
(a 60-frame recording, speed = fps / 60), Zenoh peer on 127.0.0.1; this process
subscribes to every pose through the client (a bounded queue that counts what it drops)
and to the status, and samples the daemon's resident memory (``/proc/PID/status``
VmRSS) every ``interval`` s. At the end: SIGTERM, the exit code and how long it took.

The table: RSS over time (growth from the first sample after the warm-up), poses received
against the replay's rate, the daemon's own counters from its last status, and every
log line at warning or above (the daemon logs JSON lines to stderr, here a file, so a
full pipe cannot stall it).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from tracker.app.rendering import render_recording
from tracker.bench.ports import free_port
from tracker.client import TrackerClient, TrackerUnavailable
from tracker.sim import scenes

#: Recording length (frames at 60 fps): looped.
_FRAMES = 60
#: RSS samples before this are the warm-up (imports, preload, JIT-free but lazy caches).
WARMUP_S = 60.0


def rss_kb(pid: int) -> int:
    """Resident set size of process ``pid``, kB (Linux /proc)."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    raise RuntimeError(f"no VmRSS for pid {pid}")


class _Counter:
    """Every pose the client hands out, counted in a thread."""

    def __init__(self, port: int, camera: str) -> None:
        self.received = self.dropped = 0
        self.errors: list[str] = []
        self._stop = threading.Event()
        self._client = TrackerClient(connect=[f"tcp/127.0.0.1:{port}"])
        self._thread = threading.Thread(target=self._run, args=(camera,), daemon=True)

    def start(self) -> None:
        self._thread.start()

    def _run(self, camera: str) -> None:
        while not self._stop.is_set():
            stream = self._client.poses(camera, every=True, queue=100_000, timeout=5.0)
            try:
                for _ in stream:
                    self.received += 1
                    if self._stop.is_set():
                        break
            except TrackerUnavailable as e:
                if not self._stop.is_set():
                    self.errors.append(str(e))
            finally:
                self.dropped += getattr(stream, "dropped", 0)

    def stopping(self) -> None:
        """The daemon is about to be stopped: its token going is no error then."""
        self._stop.set()

    def stop(self) -> None:
        self._stop.set()
        self._client.close()
        self._thread.join(timeout=5)


def main(fps: float = 200.0, seconds: float = 600.0, interval: float = 30.0) -> str:
    from tracker.app.progress import Progress

    with tempfile.TemporaryDirectory() as tmp:
        tmpd = Path(tmp)
        with Progress("bench soak", seconds, "s") as progress:
            progress.note = "rendering"
            rec = tmpd / "rec"
            render_recording(rec, scenes.RenderOptions(frames=_FRAMES, fps=60.0, seed=9))
            port = free_port()
            cfg = tmpd / "soak.toml"
            cfg.write_text(
                f'[camera]\nname = "soak"\ndriver = "replay"\n[camera.replay]\npath = "{rec}"\n'
                f"speed = {fps / 60.0}\nloop = true\n[marker]\ncolor_bgr = [20, 110, 240]\n"
                f'[zenoh]\nlisten = ["tcp/127.0.0.1:{port}"]\n[daemon]\n'
                f'status_interval_s = 1.0\nlog_level = "info"\n'
            )
            err_path = tmpd / "stderr.jsonl"
            with open(err_path, "w") as err:
                daemon = subprocess.Popen(
                    [sys.executable, "-m", "tracker.app.cli", "run", "--config", str(cfg)],
                    stdout=subprocess.DEVNULL, stderr=err,
                )  # fmt: skip
            status: dict = {}
            with TrackerClient(connect=[f"tcp/127.0.0.1:{port}"]) as watcher:
                deadline = time.monotonic() + 30
                while not watcher.alive("soak", timeout=1.0):
                    if time.monotonic() > deadline or daemon.poll() is not None:
                        daemon.kill()
                        raise RuntimeError(f"the daemon did not start: {err_path.read_text()}")
                sub = watcher.session.declare_subscriber(
                    "tracker/soak/status",
                    lambda s: status.update(json.loads(s.payload.to_bytes())),
                )
                counter = _Counter(port, "soak")
                counter.start()
                progress.note = f"{fps:.0f} fps"
                t0 = time.monotonic()
                samples = []  # (t s, rss kB, received)
                next_t = t0
                while (now := time.monotonic()) < t0 + seconds:
                    if now >= next_t:
                        samples.append((now - t0, rss_kb(daemon.pid), counter.received))
                        next_t += interval
                    progress.set(now - t0)
                    if daemon.poll() is not None:
                        break
                    time.sleep(min(1.0, max(0.0, next_t - time.monotonic())))
                samples.append((time.monotonic() - t0, rss_kb(daemon.pid), counter.received))
                counter.stopping()
                t_stop = time.monotonic()
                daemon.send_signal(signal.SIGTERM)
                try:
                    rc = daemon.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    daemon.kill()
                    rc = "killed"
                stop_s = time.monotonic() - t_stop
                counter.stop()
                sub.undeclare()
            log = [json.loads(x) for x in err_path.read_text().splitlines() if x.startswith("{")]
    return _table(fps, seconds, samples, counter, status, log, rc, stop_s)


def _table(fps, seconds, samples, counter, status, log, rc, stop_s) -> str:
    after = [s for s in samples if s[0] >= WARMUP_S] or samples
    base = after[0][1]
    lines = [
        f"soak: `tracker run` replaying at {fps:.0f} fps for {seconds:.0f} s, a subscriber "
        "for every pose in this process, RSS of the daemon",
        f"{'t s':>8s} {'RSS MB':>8s} {'growth MB':>10s} {'poses':>9s} {'rate /s':>8s}",
    ]
    prev = None
    for t, rss, n in samples:
        rate = (n - prev[2]) / (t - prev[0]) if prev and t > prev[0] else float("nan")
        growth = (rss - base) / 1024 if t >= after[0][0] else float("nan")
        lines.append(f"{t:8.0f} {rss / 1024:8.1f} {growth:10.2f} {n:9d} {rate:8.1f}")
        prev = (t, rss, n)
    elapsed = samples[-1][0]
    bad = [r for r in log if r.get("level") in ("warning", "error", "critical")]
    lines += [
        f"RSS growth after the {WARMUP_S:.0f} s warm-up: {(after[-1][1] - base) / 1024:+.2f} MB "
        f"(max {max(s[1] for s in after) / 1024:.1f} MB)",
        f"poses received {counter.received} in {elapsed:.0f} s = "
        f"{counter.received / max(elapsed, 1e-9):.1f}/s (replay {fps:.0f}/s); client queue "
        f"drops {counter.dropped}; client errors {len(counter.errors)}",
        "daemon's last status: "
        + ", ".join(
            f"{k} {status.get(k)}" for k in ("frames", "drops", "by_status") if k in status
        ),
        f"log lines at warning or above: {len(bad)}"
        + "".join(f"\n  {r.get('level')}: {r.get('msg')} {r}" for r in bad[:10]),
        f"SIGTERM → exit {rc} in {stop_s:.2f} s",
    ]
    return "\n".join(lines)


if __name__ == "__main__":  # pragma: no cover - `tracker bench soak` is the entry
    print(main(float(os.environ.get("FPS", 200)), float(os.environ.get("SECONDS", 120))))
