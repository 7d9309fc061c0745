import json
import shutil

import numpy as np
import pytest

from drivers.recording import Marker, Recording, RecordingWriter
from tracker.errors import InputError
from tracker.sim.scenes import demo_camera
from tracker.transforms import T_from_rotvec

CAM = demo_camera(64, 48)


def _write(path, n=5, **kw):
    rng = np.random.default_rng(0)
    images = [rng.integers(0, 255, (48, 64, 3), dtype=np.uint8) for _ in range(n)]
    poses = [T_from_rotvec([0.1 * i, 0, 0], [0, 0, 0.5 + i * 0.01]) for i in range(n)]
    with RecordingWriter(
        path, CAM, marker=Marker(np.eye(3), (1, 2, 3)), T_base_cam=np.eye(4), **kw
    ) as w:
        for i in range(n):
            assert w.write(
                images[i], 1_000_000 + i * 16_666_667, T_base_tcp=poses[i], T_cam_tool_true=poses[i]
            )
    return images, poses


def test_round_trip(tmp_path):
    images, poses = _write(tmp_path / "r")
    rec = Recording(tmp_path / "r")
    assert len(rec) == 5 and rec.source == "render"
    assert rec.camera.width == 64 and np.array_equal(rec.camera.K, CAM.K)
    assert rec.marker.color_bgr == (1, 2, 3) and np.array_equal(rec.T_base_cam, np.eye(4))
    assert rec.T_tcp_tool is None
    for i, (fr, img) in enumerate(rec):
        assert fr.seq == i and fr.t_ns == 1_000_000 + i * 16_666_667
        assert np.array_equal(img, images[i])  # lossless
        assert np.allclose(fr.T_base_tcp, poses[i], atol=0, rtol=0)
    meta = json.loads((tmp_path / "r" / "recording.json").read_text())
    assert meta["format"] == "tracker-recording/1" and "created" in meta


def test_several_encoders_keep_the_index_in_the_order_frames_came(tmp_path):
    # Big noisy frames between small flat ones: the encoders finish out of order.
    rng = np.random.default_rng(3)
    cam = demo_camera(320, 240)
    images = [
        rng.integers(0, 255, (240, 320, 3), dtype=np.uint8)
        if k % 3 == 0
        else np.full((240, 320, 3), k, np.uint8)
        for k in range(24)
    ]
    with RecordingWriter(tmp_path / "e", cam, encoders=3) as w:
        for k, img in enumerate(images):
            assert w.write(img, 1000 + k, seq=2 * k, block=True)  # seq with gaps, as a camera's
    rec = Recording(tmp_path / "e")
    assert [fr.seq for fr, _ in rec] == [2 * k for k in range(24)] and w.written == 24
    assert all(np.array_equal(img, images[k]) for k, (_, img) in enumerate(rec))  # lossless


def test_the_queue_is_bounded_in_bytes_and_a_frame_past_it_is_dropped(tmp_path):
    big = np.zeros((720, 1280, 3), np.uint8)  # 2.76 MB
    w = RecordingWriter(tmp_path / "b", CAM, encoders=1, queue_mb=6.0)
    kept = [w.write(big, 10 + k) for k in range(40)]  # far faster than it can encode
    w.close()
    assert w.dropped == kept.count(False) > 0 and w.written == kept.count(True) >= 2
    assert w._queue_bytes == 0  # every queued frame's bytes returned
    assert len(Recording(tmp_path / "b")) == w.written


def test_grey_images_round_trip(tmp_path):
    with RecordingWriter(tmp_path / "g", CAM) as w:
        w.write(np.full((48, 64), 7, np.uint8), 10)
    rec = Recording(tmp_path / "g")
    assert rec.image(0).shape == (48, 64) and rec.image(0)[0, 0] == 7


def test_a_crash_leaves_a_readable_prefix(tmp_path):
    _write(tmp_path / "r")
    fp = tmp_path / "r" / "frames.jsonl"
    data = fp.read_bytes()
    fp.write_bytes(data[: len(data) - 40])  # the last line cut mid-way
    assert len(Recording(tmp_path / "r")) == 4


def test_writer_drops_instead_of_blocking(tmp_path):
    w = RecordingWriter(tmp_path / "d", CAM, queue_size=1)
    img = np.zeros((48, 64, 3), np.uint8)
    results = [w.write(img, 10 + i) for i in range(200)]
    w.close()
    assert w.dropped == results.count(False)
    assert w.written == results.count(True) == len(Recording(tmp_path / "d"))


def test_writer_refuses_time_going_backwards(tmp_path):
    with RecordingWriter(tmp_path / "b", CAM) as w:
        w.write(np.zeros((48, 64, 3), np.uint8), 100)
        with pytest.raises(ValueError, match="increase"):
            w.write(np.zeros((48, 64, 3), np.uint8), 100)


def _edit_line(path, k, **changes):
    fp = path / "frames.jsonl"
    lines = fp.read_text().splitlines()
    obj = json.loads(lines[k])
    obj.update(changes)
    lines[k] = json.dumps(obj)
    fp.write_text("\n".join(lines) + "\n")


BAD = {
    "missing recording.json": (
        lambda p: (p / "recording.json").unlink(),
        "recording.json: missing",
    ),
    "wrong format tag": (
        lambda p: (p / "recording.json").write_text(
            (p / "recording.json").read_text().replace("tracker-recording/1", "tracker-recording/9")
        ),
        "format",
    ),
    "missing png": (lambda p: (p / "frames" / "000003.png").unlink(), "seq 3"),
    "corrupt png": (
        lambda p: (p / "frames" / "000002.png").write_bytes(b"\x89PNG garbage"),
        "seq 2",
    ),
    "timestamps going back": (lambda p: _edit_line(p, 3, t_ns=5), "t_ns"),
    "matrix of wrong shape": (
        lambda p: _edit_line(p, 1, T_base_tcp=[[1, 0, 0], [0, 1, 0]]),
        "T_base_tcp",
    ),
    "bad camera": (
        lambda p: (p / "recording.json").write_text(
            (p / "recording.json").read_text().replace('"image_width": 64', '"image_width": -1')
        ),
        "image_width",
    ),
}


@pytest.mark.parametrize("case", list(BAD))
def test_bad_recordings_give_one_clear_line(tmp_path, case, run_cli):
    _write(tmp_path / "r")
    damage, needle = BAD[case]
    damage(tmp_path / "r")
    with pytest.raises(InputError) as e:
        Recording(tmp_path / "r").check_images()
    assert needle in str(e.value) and "\n" not in str(e.value)
    # And through the command line: one line on stderr, exit code 2.
    p = run_cli("inspect", tmp_path / "r", "--check-images")
    assert p.returncode == 2
    assert needle in p.stderr and len(p.stderr.strip().splitlines()) == 1


def test_render_cli_prints_its_cost_and_leaves_nothing_half_written(tmp_path, run_cli):
    out = tmp_path / "rec"
    cmd = ["render", "--preset", "test", "--out", out, "--frames", 6, "--width", 160]
    cmd += ["--height", 120]
    p = run_cli(*cmd, timeout=120)
    assert p.returncode == 0, p.stderr
    assert "frames/s" in p.stdout
    rec = Recording(out)
    assert len(rec) == 6 and all(f.T_cam_tool_true is not None for f in rec.frames)
    assert rec.T_base_cam is not None and rec.T_tcp_tool is not None
    assert [x.name for x in tmp_path.iterdir()] == ["rec"]
    # Refuses to overwrite without --force, and a bad option leaves nothing behind.
    assert run_cli(*cmd).returncode == 2
    shutil.rmtree(out)
    bad = run_cli(*cmd, "--trajectory", "zigzag")
    assert bad.returncode == 2 and "trajectory" in bad.stderr
    assert list(tmp_path.iterdir()) == []


def test_record_command_writes_a_camera_as_a_recording(tmp_path, small_recording, run_cli):
    cfg = tmp_path / "rec.toml"
    cfg.write_text(
        f'[camera]\nname = "r"\ndriver = "replay"\n[camera.replay]\npath = "{small_recording}"\n'
        "speed = 0\nloop = false\n[marker]\ncolor_bgr = [20, 110, 240]\n"
    )
    out = tmp_path / "copy"
    cmd = ["record", "--config", cfg, "--out", out]
    p = run_cli(*cmd)
    assert p.returncode == 0, p.stderr
    src, copy = Recording(small_recording), Recording(out)
    assert len(copy) == len(src) and copy.source == "replay"
    assert np.array_equal(copy.image(7), src.image(7))
    assert np.allclose(copy.frames[7].T_base_tcp, src.frames[7].T_base_tcp)
    assert np.allclose(copy.T_base_cam, src.T_base_cam)
    again = run_cli(*cmd)
    assert again.returncode == 2 and "exists" in again.stderr
