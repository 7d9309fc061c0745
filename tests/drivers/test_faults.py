"""FaultyCamera: drops, stalls and disconnects injected around a real driver (the replay)."""

import time

import numpy as np
import pytest

from drivers.faults import CameraFaults, FaultyCamera
from drivers.protocols import Camera, CameraDisconnected, EndOfStream
from drivers.replay_camera import ReplayCamera


def _drain(cam, timeout=1.0):
    out = []
    while True:
        try:
            f = cam.read_next(timeout)
        except EndOfStream:
            return out
        if f is not None:
            out.append(f)


def test_is_a_camera(small_recording):
    assert isinstance(FaultyCamera(ReplayCamera(small_recording), CameraFaults()), Camera)


def test_no_faults_changes_nothing(small_recording):
    plain = _drain(_opened(ReplayCamera(small_recording, speed=0)))
    wrapped = _drain(_opened(FaultyCamera(ReplayCamera(small_recording, speed=0), CameraFaults())))
    assert [f.seq for f in wrapped] == [f.seq for f in plain]
    assert all(np.array_equal(a.image, b.image) for a, b in zip(plain, wrapped, strict=True))


def _opened(cam):
    cam.open()
    return cam


def test_dropped_frames_never_arrive(small_recording):
    cam = FaultyCamera(ReplayCamera(small_recording, speed=0), CameraFaults(drop={3, 4, 10}))
    cam.open()
    seqs = [f.seq for f in _drain(cam)]
    assert not {3, 4, 10} & set(seqs) and len(seqs) == 27
    assert cam.health().dropped == 3


def test_a_stall_loses_what_was_captured_meanwhile(small_recording):
    cam = FaultyCamera(
        ReplayCamera(small_recording, speed=1.0, preload=True),
        CameraFaults(stall_at=10, stall_s=0.2),
    )
    cam.open()
    got = _drain(cam)
    seqs = [f.seq for f in got]
    k = seqs.index(9)
    gap = (got[k + 1].t_ns - got[k].t_ns) / 1e9
    assert 0.2 <= gap < 0.2 + 0.05
    # 0.2 s at 60 fps: frame 10 and the ≈ 11 after it are gone, and counted.
    lost = seqs[k + 1] - 10
    assert 11 <= lost <= 14
    assert cam.health().dropped == lost
    assert np.all(np.diff([f.t_ns for f in got[k + 1 :]]) / 1e9 < 0.03)


def test_disconnect_then_come_back(small_recording):
    cam = FaultyCamera(
        ReplayCamera(small_recording, speed=1.0, preload=True),
        CameraFaults(disconnect_at=5, disconnect_s=0.2),
    )
    cam.open()
    seqs = []
    with pytest.raises(CameraDisconnected):
        for _ in range(10):
            seqs.append(cam.read_next(1.0).seq)
    assert seqs == [0, 1, 2, 3, 4] and not cam.health().connected
    with pytest.raises(CameraDisconnected):
        cam.read_next(1.0)  # down: no reads
    with pytest.raises(CameraDisconnected):
        cam.open()  # still down
    time.sleep(0.25)
    cam.open()
    f = cam.read_next(1.0)
    h = cam.health()
    assert h.connected and h.reconnects == 1
    assert f.seq >= 5 + 12  # what played during the 0.2 s outage is gone
    assert h.dropped == f.seq - 5


def test_what_read_latest_jumps_over_during_an_outage_counts_as_dropped(small_recording):
    cam = FaultyCamera(
        ReplayCamera(small_recording, speed=1.0, loop=True, preload=True),
        CameraFaults(disconnect_at=5, disconnect_s=0.3),
    )
    cam.open()
    first = cam.read_latest(1.0)
    with pytest.raises(CameraDisconnected):
        for _ in range(10):
            cam.read_latest(1.0)
    time.sleep(0.35)
    cam.open()
    f = cam.read_latest(1.0)
    h = cam.health()
    # 0.35 s at 60 fps: about 21 frames went by; all lost, none merely skipped.
    assert first.seq == 0 and f.seq - 5 >= 18
    assert h.dropped == f.seq - 5 and h.skipped == 0
