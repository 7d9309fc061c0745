"""`tracker bench pipeline`: capture → pose on a subscriber in another process.

A rendered recording is replayed at a fixed rate through the daemon's real path
(capture thread, one-frame mailbox, pipeline, JSON, Zenoh publisher) inside this process;
a subscriber in a separate process stamps each sample on arrival with the same
monotonic clock. Latency is receipt − ``t_capture_ns`` (when the replay camera made the
frame available). Prints the latency distribution, per-stage times, achieved rate and
drops (mailbox drops, frames never received).

First, for scale, the same subscriber receives bare messages of a pose message's size
published at the same rate from the daemon's session with no processing at all: the
floor that Zenoh and the two Python processes set on this machine.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import textwrap
import threading
import time
from pathlib import Path

import numpy as np
import zenoh

from tracker import jit
from tracker.app.config import load
from tracker.app.rendering import render_recording
from tracker.bench.ports import free_port
from tracker.sim import scenes

_SUBSCRIBER = textwrap.dedent(
    """
    import json, sys, time
    from tracker.client import TrackerClient
    port, n_expected, timeout = int(sys.argv[1]), int(sys.argv[2]), float(sys.argv[3])
    with TrackerClient(connect=[f"tcp/127.0.0.1:{port}"]) as c:
        sub = c.session.declare_subscriber("tracker/bench/pose", lambda s: out.append(
            (time.monotonic_ns(), s.payload.to_bytes())))
        fsub = c.session.declare_subscriber("tracker/bench/floor", lambda s: out.append(
            (time.monotonic_ns(), s.payload.to_bytes())))
        out = []
        print("ready", flush=True)
        t_end = time.monotonic() + timeout
        while time.monotonic() < t_end and len(out) < n_expected:
            time.sleep(0.01)
        sub.undeclare()
        fsub.undeclare()
    for t, b in out:
        m = json.loads(b)
        print(json.dumps([m["seq"], m["t_capture_ns"], m["t_publish_ns"], t, "floor" in m]))
    """
)


def _row(name: str, v: np.ndarray, digits: int) -> str:
    f = f"{{:9.{digits}f}}"
    return f"{name:28s} " + " ".join(
        f.format(x) for x in (np.median(v), np.percentile(v, 99), v.max())
    )


def _publish_floor(session, fps: float, n: int) -> None:
    """n messages the size of a pose message, at fps, stamped at the put."""
    from drivers.replay_camera import sleep_until

    pub = session.declare_publisher(
        "tracker/bench/floor",
        congestion_control=zenoh.CongestionControl.DROP,
        priority=zenoh.Priority.REAL_TIME,
        express=True,
    )
    pad = "x" * 2700  # about a pose message's size (2.5–3 kB with its covariances)
    t_next = time.monotonic_ns()
    for i in range(n):
        t_next += int(1e9 / fps)
        sleep_until(t_next)
        t = time.monotonic_ns()
        pub.put(json.dumps({"seq": i, "t_capture_ns": t, "t_publish_ns": t, "floor": pad}))
    pub.undeclare()


def _stages(r) -> dict:
    """Stage times (ns) of one frame: the pipeline's own, encoding, publishing, and the
    wait between capture and the start of processing."""
    work = sum(r.result.stage_ns.values())
    return {
        **r.result.stage_ns,
        "encode": r.t_publish_ns - r.t_encode_ns,
        "publish": r.t_done_ns - r.t_publish_ns,
        "wait": r.t_encode_ns - r.frame.t_ns - work,
    }


def main(fps: float = 200.0, seconds: float = 3.0) -> str:
    from tracker.app import logs
    from tracker.app.progress import Progress
    from tracker.app.service import Daemon

    n = int(fps * seconds)
    with tempfile.TemporaryDirectory() as tmp, Progress("bench pipeline", 4, "stages") as progress:
        progress.stage(f"rendering {n} frames")
        rec = Path(tmp) / "rec"
        render_recording(rec, scenes.RenderOptions(frames=n, fps=fps, seed=5))
        # Compiled now, not in the daemon's start while the subscriber's clock runs: a
        # cold cache compiles for a minute or more.
        jit.warm_up()
        progress.stage("starting the daemon and the subscriber")
        port = free_port()
        cfg_path = Path(tmp) / "bench.toml"
        cfg_path.write_text(
            f'[camera]\nname = "bench"\ndriver = "replay"\n[camera.replay]\npath = "{rec}"\n'
            f"speed = 1.0\nloop = false\n[marker]\ncolor_bgr = [20, 110, 240]\n"
            f'[zenoh]\nlisten = ["tcp/127.0.0.1:{port}"]\n[daemon]\nstatus_interval_s = 100\n'
            f'log_level = "warning"\n'
        )
        cfg = load(cfg_path)
        sub = subprocess.Popen(
            [sys.executable, "-c", _SUBSCRIBER, str(port), str(n + int(fps)), str(seconds + 25)],
            stdout=subprocess.PIPE, text=True,
        )  # fmt: skip
        logs.configure("warning")
        daemon = Daemon(cfg)
        stages: list[dict] = []
        daemon.observers.append(lambda r: stages.append(_stages(r)))
        pub = daemon.sink("zenoh")
        # The subscriber connects to the daemon's listener: wait until it is there.
        assert sub.stdout.readline().strip() == "ready"
        deadline = time.monotonic() + 10
        while not pub.has_subscribers() and time.monotonic() < deadline:
            time.sleep(0.01)
        progress.stage(f"the floor: {int(fps)} bare messages")
        n_floor = int(fps)
        _publish_floor(pub.session, fps, n_floor)
        progress.stage(f"replay at {fps:.0f} fps through the daemon ({seconds:g} s)")
        t0 = time.monotonic()
        th = threading.Thread(target=daemon.run)
        th.start()
        th.join()
        elapsed = time.monotonic() - t0
        out, _ = sub.communicate(timeout=60)
    rows = [json.loads(x) for x in out.splitlines() if x.startswith("[")]
    floor_rows = [r for r in rows if r[4]]
    rows = [r for r in rows if not r[4]]
    floor_lat = np.array([r[3] - r[1] for r in floor_rows] or [np.nan]) / 1e6
    lat = np.array([r[3] - r[1] for r in rows]) / 1e6
    to_publish = np.array([r[2] - r[1] for r in rows]) / 1e6
    st = daemon.stats
    by_stage = {
        k: np.array([s.get(k, 0) for s in stages]) / 1e3
        for k in ("wait", "detect", "pose", "p3p", "choose", "map", "quality", "encode", "publish")
    }
    received = len(rows)
    published = pub.health().published
    lines = [
        f"pipeline, replay at {fps:.0f} fps for {seconds:.0f} s ({n} frames 640×480), daemon "
        "in this process, subscriber in another, Zenoh peer on 127.0.0.1",
        f"{'':28s} {'p50':>9s} {'p99':>9s} {'max':>9s}",
        _row("floor: bare put → sub, ms", floor_lat, 3)
        + f"   ({len(floor_rows)}/{n_floor} received)",
        _row("capture → subscriber, ms", lat, 3),
        _row("capture → publish, ms", to_publish, 3),
    ]
    lines += [_row(f"  stage {k}, µs", v, 1) for k, v in by_stage.items() if v.size]
    lines.append(
        f"achieved {st.frames / elapsed:.1f} frames/s processed; published "
        f"{published}, received {received}; mailbox drops {st.drops}, camera skipped "
        f"{daemon.camera.health().skipped}, lost on the way {published - received}; "
        f"status " + ", ".join(f"{k} {v}" for k, v in st.by_status.items())
    )
    return "\n".join(lines)
