"""Resource bombs in recordings, as real files: a small PNG that would decode to
gigabytes, an absurd camera size, numbers and nesting JSON cannot hold, over-long lines, a
symlink out of the folder. Each is one line naming the file (and line or seq) and the
field, exit 2 at start — never a traceback, never the memory."""

from __future__ import annotations

import json
import os
import struct
import subprocess
import sys
import zlib
from pathlib import Path

import cv2
import numpy as np
import pytest
from helpers import free_port
from hypothesis import example, given
from hypothesis import strategies as st

from drivers.recording import Recording, RecordingWriter
from tracker.errors import InputError
from tracker.sim.scenes import demo_camera

CAM = demo_camera(64, 48)


def write_recording(path: Path, n: int = 5) -> Path:
    rng = np.random.default_rng(1)
    with RecordingWriter(path, CAM) as w:
        for i in range(n):
            w.write(rng.integers(0, 255, (48, 64, 3), dtype=np.uint8), 1_000 + i * 10_000_000)
    return path


def _chunk(kind: bytes, body: bytes) -> bytes:
    return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))


def png_bomb(path: Path, side: int = 20_000) -> Path:
    """A grey PNG of side × side zeros (400 MB decoded at 20 000), written without ever
    holding the image: a few hundred kB on disk."""
    z = zlib.compressobj(9)
    rows = b"\0" * ((side + 1) * 1000)  # filter byte + pixels, 1000 rows at a time
    idat = b"".join(z.compress(rows) for _ in range(side // 1000)) + z.flush()
    ihdr = struct.pack(">IIBBBBB", side, side, 8, 0, 0, 0, 0)
    path.write_bytes(
        b"\x89PNG\r\n\x1a\n" + _chunk(b"IHDR", ihdr) + _chunk(b"IDAT", idat) + _chunk(b"IEND", b"")
    )
    return path


def one_line(p: subprocess.CompletedProcess) -> str:
    assert p.returncode == 2, (p.returncode, p.stderr)
    assert "Traceback" not in p.stderr, p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1, p.stderr
    return lines[0]


#: The `tracker` command, then its own peak resident memory (VmHWM, kB) into the file
#: named by TRACKER_HWM. Not wait4's ru_maxrss: a child spawned by vfork from this
#: pytest process records pytest's own peak at its exec, so that measure grows with
#: the test suite instead of with the command.
_MEASURED = (
    "import os, sys\n"
    "from tracker.app.cli import main\n"
    "try:\n"
    "    rc = main(sys.argv[1:])\n"
    "finally:\n"
    "    with open('/proc/self/status') as f:\n"
    "        hwm = next(line.split()[1] for line in f if line.startswith('VmHWM:'))\n"
    "    with open(os.environ['TRACKER_HWM'], 'w') as f:\n"
    "        f.write(hwm)\n"
    "sys.exit(rc)\n"
)


def peak_rss(err_path: Path, *args: object) -> tuple[int, str, int]:
    """(exit code, stderr, peak resident memory in bytes) of the `tracker` command,
    measured by the command's own process at its end (``_MEASURED``)."""
    hwm = err_path.with_suffix(".hwm")
    with open(err_path, "w") as err:
        proc = subprocess.run(
            [sys.executable, "-c", _MEASURED, *map(str, args)],
            stdout=subprocess.DEVNULL, stderr=err, env={**os.environ, "TRACKER_HWM": str(hwm)},
            timeout=120,
        )  # fmt: skip
    return proc.returncode, err_path.read_text(), int(hwm.read_text()) * 1024


def test_a_png_bomb_is_refused_from_its_header_without_decoding(tmp_path):
    rec = write_recording(tmp_path / "rec")
    bomb = png_bomb(tmp_path / "bomb.png")
    assert bomb.stat().st_size < 2_000_000
    os.replace(bomb, rec / "frames" / "000002.png")
    with pytest.raises(InputError) as e:
        Recording(rec).image(2)
    assert "seq 2" in str(e.value) and "size 20000×20000, camera is 64×48" in str(e.value)
    rc, err, rss = peak_rss(tmp_path / "err.txt", "inspect", rec, "--check-images")
    assert rc == 2 and "20000×20000" in err and "Traceback" not in err, err
    # Decoding it would take 400 MB; the command itself (Python, NumPy, OpenCV) ~100 MB.
    assert rss < 250e6, rss


def test_an_absurd_camera_size_is_refused_at_open(tmp_path, run_cli):
    rec = write_recording(tmp_path / "rec")
    meta = json.loads((rec / "recording.json").read_text())
    meta["camera"]["image_width"] = 10**9  # the detector's tables: 7 TiB
    (rec / "recording.json").write_text(json.dumps(meta))
    with pytest.raises(InputError) as e:
        Recording(rec)
    assert str(e.value) == (
        f"{rec / 'recording.json'}: camera: image_width: expected 1–16384 px, got 1000000000"
    )
    assert "image_width" in one_line(run_cli("inspect", rec))


def _line(**over) -> bytes:
    rec = {"seq": 0, "t_ns": 1_000, "image": "frames/000000.png", **over}
    return json.dumps(rec).encode()


def nested(depth: int) -> bytes:
    head = b'{"seq": 0, "t_ns": 1000, "image": "frames/000000.png", "T_base_tcp": '
    return head + b"[" * depth + b"]" * depth + b"}"


# case → (the line that replaces the first, what the error says besides file:1)
JSONL = {
    "400-digit t_ns": (_line(t_ns=int("9" * 400)), "t_ns"),
    "400-digit seq": (_line(seq=int("9" * 400)), "seq"),
    "negative seq": (_line(seq=-1), "seq"),
    "5000-digit integer": (b'{"seq": ' + b"9" * 5000 + b', "t_ns": 1, "image": "x.png"}', "JSON"),
    "100 000 nested [": (nested(100_000), "longer than"),
    "20 000 nested [": (nested(20_000), "not valid JSON (RecursionError)"),
    "400-digit matrix entry": (
        _line(T_base_tcp=[[1, 0, 0, int("9" * 400)], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]),
        "T_base_tcp",
    ),
    "a 1 MB line": (_line(pad="x" * 1_000_000), "longer than 65536 bytes"),
    "image as a 10 kB path": (_line(image="a" * 10_000), "image: expected a relative path"),
    "image with a NUL": (_line(image="frames/a\0.png"), "image: expected a relative path"),
}


def replace_first_line(rec: Path, line: bytes) -> Path:
    fp = rec / "frames.jsonl"
    rest = fp.read_bytes().split(b"\n", 1)[1]
    fp.write_bytes(line + b"\n" + rest)
    return fp


@pytest.mark.parametrize("case", list(JSONL))
def test_bad_lines_of_frames_jsonl_are_one_line_naming_file_and_line(tmp_path, case):
    line, says = JSONL[case]
    fp = replace_first_line(write_recording(tmp_path / "rec"), line)
    with pytest.raises(InputError) as e:
        Recording(tmp_path / "rec")
    msg = str(e.value)
    assert msg.startswith(f"{fp}:1") and says in msg and "\n" not in msg, msg
    assert len(msg) < 300, msg  # the 400 digits are not repeated whole


@pytest.mark.parametrize("case", ["400-digit t_ns", "5000-digit integer", "20 000 nested ["])
def test_the_commands_refuse_them_with_exit_2(tmp_path, run_cli, case):
    rec = write_recording(tmp_path / "rec")
    fp = replace_first_line(rec, JSONL[case][0])
    assert one_line(run_cli("inspect", rec)).startswith(f"tracker: {fp}:1")
    cfg = tmp_path / "replay.toml"
    cfg.write_text(
        f'[camera]\nname = "r"\ndriver = "replay"\n[camera.replay]\npath = "{rec}"\n'
        f'[marker]\n[extrinsics]\nsource = "none"\n[prior]\nsource = "none"\n'
        f'[zenoh]\nlisten = ["tcp/127.0.0.1:{free_port()}"]\n'
    )
    assert one_line(run_cli("run", "--config", cfg, timeout=60)).startswith(f"tracker: {fp}:1")


def _outside_png(tmp_path: Path) -> Path:
    p = tmp_path / "outside.png"
    assert cv2.imwrite(str(p), np.full((48, 64, 3), 7, np.uint8))
    return p


def test_a_symlink_out_of_the_folder_is_refused(tmp_path):
    rec = write_recording(tmp_path / "rec")
    frame = rec / "frames" / "000003.png"
    frame.unlink()
    frame.symlink_to(_outside_png(tmp_path))
    r = Recording(rec)
    with pytest.raises(InputError) as e:
        r.image(3)
    assert str(e.value).startswith(f"{rec}: seq 3: frames/000003.png: outside the recording")
    with pytest.raises(InputError):
        r.check_images()
    assert r.image(2).shape == (48, 64, 3)  # the others are read


def test_a_symlinked_frames_folder_is_outside_too(tmp_path):
    rec = write_recording(tmp_path / "rec")
    os.replace(rec / "frames", tmp_path / "elsewhere")
    (rec / "frames").symlink_to(tmp_path / "elsewhere")
    with pytest.raises(InputError) as e:
        Recording(rec).image(0)
    assert "outside the recording" in str(e.value)


def test_a_symlink_inside_the_folder_is_read(tmp_path):
    rec = write_recording(tmp_path / "rec")
    frame = rec / "frames" / "000003.png"
    frame.unlink()
    frame.symlink_to(rec / "frames" / "000001.png")  # a frame repeated, stored once
    r = Recording(rec)
    assert np.array_equal(r.image(3), r.image(1))


def test_a_frame_of_16_bits_is_refused_before_decoding(tmp_path):
    rec = write_recording(tmp_path / "rec")
    assert cv2.imwrite(str(rec / "frames" / "000001.png"), np.zeros((48, 64), np.uint16))
    with pytest.raises(InputError) as e:
        Recording(rec).image(1)
    assert "16-bit" in str(e.value)


def test_a_frame_that_is_not_a_png_is_refused(tmp_path):
    rec = write_recording(tmp_path / "rec")
    _, jpg = cv2.imencode(".jpg", np.zeros((48, 64, 3), np.uint8))
    (rec / "frames" / "000001.png").write_bytes(jpg.tobytes())
    with pytest.raises(InputError) as e:
        Recording(rec).image(1)
    assert str(e.value).endswith("frames/000001.png: not a PNG")


def test_a_bgra_frame_is_read_as_bgr_without_its_alpha_buffer(tmp_path):
    rec = write_recording(tmp_path / "rec")
    bgra = np.dstack([np.full((48, 64, 3), 9, np.uint8), np.full((48, 64), 255, np.uint8)])
    assert cv2.imwrite(str(rec / "frames" / "000001.png"), bgra)
    img = Recording(rec).image(1)
    assert img.shape == (48, 64, 3) and img.base is None and img.flags.c_contiguous
    assert (img == 9).all()


def test_an_oversized_recording_json_is_refused(tmp_path):
    rec = write_recording(tmp_path / "rec")
    meta = json.loads((rec / "recording.json").read_text())
    meta["notes"] = "x" * 2_000_000
    (rec / "recording.json").write_text(json.dumps(meta))
    with pytest.raises(InputError) as e:
        Recording(rec)
    assert "larger than 1 MiB" in str(e.value)


# --- random frames.jsonl and recording.json: open, or one InputError — nothing else -------

_JSON = st.recursive(
    st.none()
    | st.booleans()
    | st.integers()
    | st.sampled_from([10**400, -(2**63) - 1, 2**63, 0, 1])
    | st.floats(allow_nan=False)
    | st.text(max_size=20)
    | st.sampled_from(["frames/000000.png", "../x.png", "/etc/passwd", "frames/", "a\0b"]),
    lambda inner: (
        st.lists(inner, max_size=5) | st.dictionaries(st.text(max_size=8), inner, max_size=4)
    ),
    max_leaves=30,
)
_FIELDS = ["seq", "t_ns", "image", "T_base_tcp", "T_cam_tool_true"]


@pytest.fixture(scope="module")
def base_recording(tmp_path_factory) -> Path:
    return write_recording(tmp_path_factory.mktemp("fuzz") / "rec", n=3)


def _open_or_input_error(rec: Path) -> None:
    try:
        r = Recording(rec)
        r.check_images()
    except InputError as e:
        assert "\n" not in str(e) and str(e).startswith(str(rec)), str(e)


@given(
    edits=st.dictionaries(st.sampled_from(_FIELDS), _JSON, max_size=3),
    line=st.integers(0, 2),
    raw=st.none() | st.binary(max_size=200),
)
@example(edits={}, line=1, raw=b"[" * 5000)  # RecursionError
@example(edits={"T_base_tcp": [[10**400] * 4] * 4}, line=0, raw=None)  # OverflowError
def test_random_frame_lines_open_or_are_an_input_error(base_recording, edits, line, raw):
    fp = base_recording / "frames.jsonl"
    good = fp.read_bytes()
    lines = good.split(b"\n")
    if raw is not None:
        lines[line] = raw.replace(b"\n", b" ")
    else:
        obj = json.loads(lines[line])
        obj.update(edits)
        lines[line] = json.dumps(obj).encode()
    try:
        fp.write_bytes(b"\n".join(lines))
        _open_or_input_error(base_recording)
    finally:
        fp.write_bytes(good)


@given(
    path=st.sampled_from(
        [
            ("camera", "image_width"),
            ("camera", "image_height"),
            ("camera", "camera_matrix"),
            ("camera", "distortion_coefficients"),
            ("marker",),
            ("T_base_cam",),
            ("T_tcp_tool",),
            ("format",),
            ("camera",),
        ]
    ),
    value=_JSON,
)
def test_random_metadata_opens_or_is_an_input_error(base_recording, path, value):
    meta_path = base_recording / "recording.json"
    good = meta_path.read_text()
    meta = json.loads(good)
    target = meta
    for key in path[:-1]:
        target = target[key]
    target[path[-1]] = value
    try:
        meta_path.write_text(json.dumps(meta))
        _open_or_input_error(base_recording)
    finally:
        meta_path.write_text(good)
