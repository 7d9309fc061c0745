"""`tracker bench serial`: the serial sink's cost on the frame path.

On a pseudo-terminal pair (the device: its master, read by a thread, or never read: a
stalled device), with a pose message of each kind: ``publish_pose`` (what the frame path
pays, µs), ``encode_pose`` (the writer thread's encoding, µs) and
``StreamDecoder.feed`` of one frame (a receiver's cost, µs), as p50 / p99 / max.
"""

from __future__ import annotations

import contextlib
import os
import select
import threading
import time

import numpy as np

from tracker.pipeline import PoseResult
from tracker.schema import Status, pose_message
from tracker.serial_frame import StreamDecoder, encode_pose
from tracker.transforms import R_from_rotvec, make_T


def _message(seq: int) -> dict:
    res = PoseResult(seq=seq, t_capture_ns=time.monotonic_ns(), status=Status.OK)
    res.T_cam_tool = make_T(R_from_rotvec([0.3, -0.2, 0.9]), [0.1, -0.05, 0.6])
    res.T_base_tool = res.T_cam_tool
    res.covariance = np.diag([1e-8, 2e-8, 3e-8, 1e-6, 2e-6, 3e-6])
    res.quality = {"selected_by": "prior", "saturated": False}
    return pose_message(res, "bench", res.t_capture_ns + 1000, "3f9c0a7be21d4c58")


def _row(name: str, ns: list[int]) -> str:
    us = np.array(ns) / 1e3
    p50, p99, mx = np.percentile(us, 50), np.percentile(us, 99), us.max()
    return f"| {name} | {len(us)} | {p50:.2f} | {p99:.2f} | {mx:.1f} |"


def main(n: int = 5000, rate_hz: float = 1000.0) -> str:
    from drivers.serial_sink import SerialSink

    msgs = [_message(i) for i in range(n)]
    rows = ["| what | n | p50 µs | p99 µs | max µs |", "|---|---:|---:|---:|---:|"]
    for stalled in (False, True):
        m, s = os.openpty()
        stop = threading.Event()

        def drain(m=m, stop=stop):
            while not stop.is_set():
                if select.select([m], [], [], 0.05)[0]:
                    os.read(m, 65536)

        reader = threading.Thread(target=drain)
        if not stalled:
            reader.start()
        sink = SerialSink(os.ttyname(s), 4_000_000, rate_hz)
        while not sink.health().connected:
            time.sleep(0.01)
        if stalled:
            os.set_blocking(s, False)
            with contextlib.suppress(BlockingIOError):
                while True:
                    os.write(s, b"\0" * 1024)
        took = []
        for msg in msgs:
            t0 = time.perf_counter_ns()
            sink.publish_pose(msg, b"")
            took.append(time.perf_counter_ns() - t0)
            time.sleep(0.0002)  # a few kHz of poses: the writer thread runs between
        sink.close()
        stop.set()
        if reader.is_alive():
            reader.join()
        h = sink.health()
        what = "stalled device" if stalled else f"reader draining, rate {rate_hz:g} Hz"
        rows.append(_row(f"publish_pose ({what}; written {h.published}, dropped "
                         f"{h.dropped}, rate-limited {h.rate_limited})", took))  # fmt: skip
        os.close(m)
        os.close(s)
    enc, dec = [], []
    frames = []
    for msg in msgs:
        t0 = time.perf_counter_ns()
        frames.append(encode_pose(msg))
        enc.append(time.perf_counter_ns() - t0)
    d = StreamDecoder()
    for f in frames:
        t0 = time.perf_counter_ns()
        d.feed(f)
        dec.append(time.perf_counter_ns() - t0)
    rows.append(_row("encode_pose (writer thread)", enc))
    rows.append(_row("StreamDecoder.feed, one frame", dec))
    return "\n".join(rows)


if __name__ == "__main__":
    print(main())
