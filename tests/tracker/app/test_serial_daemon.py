"""The daemon with the serial sink and the trigger input on real pseudo-terminals: a
stalled device leaves the frame rate as it is, and the trigger pulses written to one
port come back on the other attached to the frames they belong to."""

from __future__ import annotations

import os
import threading
import time

import numpy as np
from helpers import free_port, wait_until
from serial_helpers import pty_pair

from tracker.app import config
from tracker.app.service import Daemon
from tracker.serial_frame import StreamDecoder

SECONDS = 1.5


def _daemon(tmp_path, rec, **sections) -> Daemon:
    """The in-process daemon on the looping 60 fps replay, with extra ``sections``."""
    text = f"""[camera]\nname = "sercam"\ndriver = "replay"
[camera.replay]\npath = "{rec}"\nspeed = 1.0\nloop = true
[marker]\npoints = [[0.0, 0.0, 0.0], [-0.025, 0.04, 0.0], [0.025, 0.04, 0.0]]
[zenoh]\nlisten = ["tcp/127.0.0.1:{free_port()}"]
[daemon]\nstatus_interval_s = 0.5
"""
    for name, kv in sections.items():
        text += f"[{name}]\n" + "".join(f"{k} = {v}\n" for k, v in kv.items())
    cfg = tmp_path / "serial.toml"
    cfg.write_text(text)
    return Daemon(config.load(cfg))


def _run(d: Daemon, seconds: float = SECONDS) -> list:
    reports = []
    d.observers.append(reports.append)
    th = threading.Thread(target=d.run)
    th.start()
    time.sleep(seconds)
    d.stop()
    th.join(timeout=5)
    assert not th.is_alive()
    return reports


def _fps(reports) -> float:
    t = [r.t_done_ns for r in reports]
    return (len(t) - 1) / ((t[-1] - t[0]) / 1e9)


def test_a_stalled_serial_device_leaves_the_frame_rate_unchanged(tmp_path, small_recording):
    plain = _run(_daemon(tmp_path, small_recording))
    with pty_pair() as pty:
        d = _daemon(tmp_path, small_recording,
                    serial={"port": f'"{pty.name}"', "rate_hz": 100})  # fmt: skip
        sink = d.sink("serial")
        assert wait_until(lambda: sink.health().connected)
        assert pty.fill() > 0  # nobody reads: the device takes nothing more
        stalled = _run(d)
        h = sink.health()
    fps_plain, fps_stalled = _fps(plain), _fps(stalled)
    print(f"fps without {fps_plain:.1f}, with a stalled serial device {fps_stalled:.1f}")
    assert fps_stalled >= 0.8 * fps_plain, (fps_plain, fps_stalled)
    assert h.published == 0 and h.dropped + h.rate_limited >= len(stalled) - 2
    # handing a pose to the sinks never waits for the device (a write waits up to 50 ms;
    # the median, since a loaded VM can stall any one frame for that long)
    publish_ms = np.array([(r.t_done_ns - r.t_publish_ns) / 1e6 for r in stalled])
    assert np.median(publish_ms) < 5.0 and np.mean(publish_ms > 45.0) < 0.05, publish_ms.max()
    status = d._status_fields(time.monotonic(), {"frames": 0, "t": 0.0, "detected": 0})
    assert status["serial"]["port"] == pty.name and status["serial"]["dropped"] == h.dropped


def test_trigger_pulses_are_attached_to_the_frames_they_belong_to(tmp_path, small_recording):
    window_s = 0.02
    with pty_pair() as out, pty_pair() as trig:
        d = _daemon(tmp_path, small_recording, serial={"port": f'"{out.name}"'},
                    trigger={"port": f'"{trig.name}"', "window_s": window_s})  # fmt: skip
        assert wait_until(lambda: d.trigger.health().connected)
        sent, stop = [], threading.Event()

        def pulse():  # one byte per exposure, at 60 Hz, as a trigger box would
            while not stop.wait(1 / 60):
                sent.append(time.monotonic_ns())
                os.write(trig.master, b"\x01")

        dec, frames = StreamDecoder(), []

        def read():
            while not stop.is_set():
                frames.extend(dec.feed(out.read(0.05)))

        threads = [threading.Thread(target=f) for f in (pulse, read)]
        for t in threads:
            t.start()
        try:
            _run(d)
        finally:
            stop.set()
            for t in threads:
                t.join(timeout=2)
    assert len(frames) >= 40 and dec.counts.skipped_bytes == 0
    attached = [f for f in frames if f.trigger_seq is not None]
    assert len(attached) >= 0.5 * len(frames)
    seqs = [f.trigger_seq for f in attached]
    assert seqs == sorted(set(seqs))  # one frame per pulse at most, in order
    sent = np.array(sent)
    for f in attached:
        t_pulse = f.t_capture_ns - f.trigger_delay_ns
        assert 0 <= f.trigger_delay_ns <= window_s * 1e9
        k = f.trigger_seq
        # the pulse stamped is the one sent then (a byte-time before, a wake-up after) ...
        assert sent[k] - 200_000 <= t_pulse <= sent[k] + 10_000_000
        # ... and the newest one sent before the capture, unless the next one was still
        # on its way (sent within a wake-up of the capture)
        assert k + 1 >= len(sent) or sent[k + 1] > f.t_capture_ns - 10_000_000
    h = d.trigger.health()
    assert h.pulses >= 60 and h.attached >= len(attached)
