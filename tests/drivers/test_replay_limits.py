"""What a replay holds in memory: a preloaded recording keeps its good frames and nothing
of its bad ones, and is preloaded only when it fits the budget and the machine."""

from __future__ import annotations

import gc
import json
import math
import os
import struct
import tracemalloc
import zlib
from pathlib import Path

import cv2
import numpy as np
import pytest
from helpers import free_port

from drivers.recording import RecordingWriter
from drivers.replay_camera import ReplayCamera
from tracker.errors import InputError
from tracker.sim.scenes import demo_camera

CAM = demo_camera(64, 48)


def write_recording(path: Path, n: int = 5) -> Path:
    rng = np.random.default_rng(2)
    with RecordingWriter(path, CAM) as w:
        for i in range(n):
            w.write(rng.integers(0, 255, (48, 64, 3), dtype=np.uint8), 1_000 + i * 10_000_000)
    return path


def test_a_preloaded_replay_keeps_nothing_of_a_bad_frame(tmp_path):
    rec = write_recording(tmp_path / "rec")
    # A decodable 3000×3000 colour frame (27 MB decoded, 30 kB on disk) of the wrong size.
    assert cv2.imwrite(str(rec / "frames" / "000001.png"), np.zeros((3000, 3000, 3), np.uint8))
    gc.collect()
    tracemalloc.start()
    try:
        cam = ReplayCamera(rec, preload=True)
        gc.collect()
        held, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    # Four 64×48 frames are 37 kB: neither decoded nor kept, the big one costs nothing.
    assert held < 2e6 and peak < 5e6, (held, peak)
    cam.open()
    frames = [cam.read_next(1.0) for _ in range(4)]
    assert [f.seq for f in frames] == [0, 2, 3, 4]
    h = cam.health()
    assert h.dropped == 1 and "size 3000×3000, camera is 64×48" in h.last_error


def _chunk(kind: bytes, body: bytes) -> bytes:
    return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))


def junk_png(path: Path, junk: int) -> None:
    """A 64×48 PNG header, then ``junk`` bytes that are no image: it fails in the decoder."""
    ihdr = struct.pack(">IIBBBBB", 64, 48, 8, 2, 0, 0, 0)
    idat = np.random.default_rng(3).integers(0, 256, junk, dtype=np.uint8).tobytes()
    path.write_bytes(
        b"\x89PNG\r\n\x1a\n" + _chunk(b"IHDR", ihdr) + _chunk(b"IDAT", idat) + _chunk(b"IEND", b"")
    )


def test_cached_errors_hold_neither_a_traceback_nor_the_file(tmp_path):
    # A raised error's traceback holds the reader's locals (the file's bytes, or a
    # decoded image); a preloaded one is kept for the daemon's life.
    rec = write_recording(tmp_path / "rec", n=8)
    bad = [1, 2, 3, 4, 5]
    for i in bad:
        junk_png(rec / "frames" / f"{i:06d}.png", 1_000_000)
    gc.collect()
    tracemalloc.start(32)
    try:
        cam = ReplayCamera(rec, preload=True)
        gc.collect()
        snap = tracemalloc.take_snapshot()
    finally:
        tracemalloc.stop()
    # Only what the reader allocated: threads left by earlier tests (Zenoh, loggers)
    # allocate in the same window.
    mine = snap.filter_traces([tracemalloc.Filter(True, "*replay_camera.py", all_frames=True)])
    held = sum(s.size for s in mine.statistics("filename"))
    assert held < 1e6, held  # five 1 MB files were read
    cam.open()
    assert [cam.read_next(1.0).seq for _ in range(3)] == [0, 6, 7]
    assert cam.health().dropped == 5 and "cannot decode" in cam.health().last_error
    for i in bad:
        err = cam._cache[i]
        assert isinstance(err, InputError) and f"seq {i}" in str(err)
        assert err.__traceback__ is None and err.__context__ is None


def test_a_frame_name_too_long_for_the_file_system_is_a_bad_frame(tmp_path):
    rec = write_recording(tmp_path / "rec", n=3)
    fp = rec / "frames.jsonl"
    lines = fp.read_text().splitlines()
    line = json.loads(lines[1])
    line["image"] = "frames/" + "a" * 300 + ".png"  # NAME_MAX is 255
    lines[1] = json.dumps(line)
    fp.write_text("\n".join(lines) + "\n")
    cam = ReplayCamera(rec, preload=False)
    cam.open()
    assert [cam.read_next(1.0).seq for _ in range(2)] == [0, 2]
    assert "cannot read" in cam.health().last_error


def huge_recording(path: Path, frames: int) -> Path:
    """A recording of 16384×16384 frames (805 MB each, decoded) whose PNGs are absent:
    only its size is looked at."""
    path.mkdir()
    side = 16384
    camera = {
        "image_width": side, "image_height": side, "camera_name": "huge",
        "camera_matrix": {"rows": 3, "cols": 3,
                          "data": [8000.0, 0, side / 2, 0, 8000.0, side / 2, 0, 0, 1]},
        "distortion_model": "plumb_bob",
        "distortion_coefficients": {"rows": 1, "cols": 5, "data": [0.0] * 5},
    }  # fmt: skip
    meta = {"format": "tracker-recording/1", "camera": camera, "T_base_cam": None,
            "T_tcp_tool": None, "source": "test"}  # fmt: skip
    (path / "recording.json").write_text(json.dumps(meta))
    lines = [
        json.dumps({"seq": i, "t_ns": 1 + i, "image": f"frames/{i:06d}.png"}) for i in range(frames)
    ]
    (path / "frames.jsonl").write_text("\n".join(lines) + "\n")
    return path


def test_a_budget_larger_than_the_machine_does_not_preload(tmp_path):
    from tracker.app.config import load
    from tracker.app.service import build_camera

    try:
        mem = os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError):
        pytest.skip("this system does not say how much memory it has")
    frames = math.ceil(mem / 2 / (16384 * 16384 * 3)) + 1  # just over half the memory
    rec = huge_recording(tmp_path / "huge", frames)
    budget_mb = 1 << 20  # 1 TiB, the largest the config takes: more than this machine
    assert frames * 16384 * 16384 * 3 < budget_mb * 2**20
    cfg = tmp_path / "c.toml"
    cfg.write_text(
        f'[camera]\nname = "h"\ndriver = "replay"\n[camera.replay]\npath = "{rec}"\n'
        f'preload_mb = {budget_mb}\n[marker]\n[extrinsics]\nsource = "none"\n'
        f'[prior]\nsource = "none"\n[zenoh]\nlisten = ["tcp/127.0.0.1:{free_port()}"]\n'
    )
    assert build_camera(load(cfg)).camera.preloaded is False
