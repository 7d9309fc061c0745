"""One hundred bad configs, and random ones: each is refused with exit code 2 and ONE line
``<file>: <section.key>: <what>`` (no traceback, no Zenoh build paths), or loads.

Most are checked in process (``tracker.app.config.load``: fast); the ones that only fail
at start (the Zenoh session, the calibration against the camera's frames) and a sample
of the others go through the real command, ``tracker run --config``, on a real recording.
"""

from __future__ import annotations

import json
import math
import socket
import string
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import pytest
from helpers import REPO, free_port, run_cli
from hypothesis import example, given
from hypothesis import strategies as st

from tracker.app.config import load
from tracker.errors import InputError

POINTS = "[[0.0, 0.0, 0.0], [-0.025, 0.04, 0.0], [0.025, 0.04, 0.0]]"
EYE = "[[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]"
# A valid replay config: "REC" is the recording, "PORT" a free port.
BASE: dict[str, dict[str, str]] = {
    "camera": {"name": '"bad"', "driver": '"replay"'},
    "camera.replay": {"path": '"REC"', "speed": "1.0", "loop": "true"},
    "marker": {"points": POINTS, "color_bgr": "[20, 110, 240]"},
    "zenoh": {"mode": '"peer"', "listen": '["tcp/127.0.0.1:PORT"]'},
    "daemon": {"status_interval_s": "0.5"},
}
INLINE = {"extrinsics.source": '"inline"', "prior.source": '"none"'}
OPENCV = {
    "camera.driver": '"opencv"',
    "camera.calibration": '"cal.yaml"',
    "[camera.replay]": None,
    "extrinsics.T_base_cam": EYE,
}
DEMO_CAL = (REPO / "config" / "camera-demo.yaml").read_text()  # 640×480


def _video(path: Path) -> None:
    """A 320×240 MJPG clip of 10 frames (the calibration beside it says 640×480)."""
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (320, 240))
    for i in range(10):
        w.write(np.full((240, 320, 3), 10 * i, np.uint8))
    w.release()


def _rotz(deg: float, scale: float = 1.0, t: str = "0.1") -> str:
    c, s = math.cos(math.radians(deg)) * scale, math.sin(math.radians(deg)) * scale
    return f"[[{c}, {-s}, 0, {t}], [{s}, {c}, 0, 0], [0, 0, {scale}, 0.5], [0, 0, 0, 1]]"


@dataclass(frozen=True)
class Case:
    """A bad config: edits of :data:`BASE` (``"table.key": TOML`` or None to drop it,
    ``"[table]": None`` to drop a table), or the whole file as ``raw`` bytes; ``files``
    beside it; ``key``: what the line must name (None: the file as a whole);
    ``start``: load() takes it, the daemon refuses it at start."""

    key: str | None
    edits: dict[str, str | None] = field(default_factory=dict)
    raw: bytes | None = None
    files: dict[str, str | bytes | Callable[[Path], None]] = field(default_factory=dict)
    start: bool = False
    say: str = ""  # a part of <what>


def C(key, edits=None, say="", **kw) -> Case:
    return Case(key, edits or {}, say=say, **kw)


CASES: dict[str, Case] = {
    # --- unknown keys and sections
    "unknown section": C("camra", {"camra.name": '"x"'}, "unknown section"),
    "unknown camera key": C("camera.nmae", {"camera.nmae": '"x"'}, "unknown key"),
    "unknown replay key": C("camera.replay.sped", {"camera.replay.sped": "2"}, "unknown key"),
    "unknown marker key": C("marker.colour", {"marker.colour": '"red"'}, "unknown key"),
    "unknown zenoh key": C("zenoh.listen_on", {"zenoh.listen_on": "[]"}, "unknown key"),
    "renamed robot key": C("robot.frequency", {"robot.frequency": "500"}, "now frequency_hz"),
    "unknown detector key": C(
        "marker.detector.max_residul_px", {"marker.detector.max_residul_px": "0.5"}, "unknown"
    ),
    "unknown extrinsics key": C("extrinsics.T_cam_base", {"extrinsics.T_cam_base": EYE}),
    # --- wrong types
    "name as a number": C("camera.name", {"camera.name": "5"}, "expected a string"),
    "driver as a number": C("camera.driver", {"camera.driver": "1"}, "one of replay"),
    "speed as a word": C("camera.replay.speed", {"camera.replay.speed": '"fast"'}, "a number"),
    "loop as a word": C("camera.replay.loop", {"camera.replay.loop": '"yes"'}, "true or false"),
    "preload as a fraction": C(
        "camera.replay.preload_mb", {"camera.replay.preload_mb": "1.5"}, "an integer"
    ),
    "path as a number": C("camera.replay.path", {"camera.replay.path": "3"}, "a path"),
    "points as a word": C("marker.points", {"marker.points": '"triangle"'}, "3 points"),
    "colour as a word": C("marker.color_bgr", {"marker.color_bgr": '"orange"'}, "integers"),
    "colour as booleans": C(
        "marker.color_bgr", {"marker.color_bgr": "[true, true, false]"}, "integers"
    ),
    "one colour channel a boolean": C(
        "marker.color_bgr", {"marker.color_bgr": "[true, 110, 240]"}, "integers"
    ),
    "front with a word": C("marker.front", {"marker.front": '[0, 0, "z"]'}, "a number"),
    "listen as a string": C(
        "zenoh.listen", {"zenoh.listen": '"tcp/127.0.0.1:7447"'}, "a list of strings"
    ),
    "interval as a list": C("daemon.status_interval_s", {"daemon.status_interval_s": "[1]"}),
    "camera as a number": C("camera", raw=b"camera = 5\n[marker]\n", say="expected a table"),
    "detector as a number": C("marker.detector", {"marker.detector": "1"}, "expected a table"),
    "matrix as a word": C("extrinsics.T_base_cam", {**INLINE, "extrinsics.T_base_cam": '"eye"'}),
    "robot host as a number": C("robot.host", {"robot.host": "10"}, "a string"),
    "speed as a date": C("camera.replay.speed", {"camera.replay.speed": "2024-01-01"}),
    "log level as a boolean": C("daemon.log_level", {"daemon.log_level": "true"}, "one of"),
    # --- NaN and infinity
    "NaN speed": C("camera.replay.speed", {"camera.replay.speed": "nan"}, "finite"),
    "infinite speed": C("camera.replay.speed", {"camera.replay.speed": "inf"}, "finite"),
    "-inf interval": C("daemon.status_interval_s", {"daemon.status_interval_s": "-inf"}),
    "NaN in the points": C(
        "marker.points", {"marker.points": "[[0, 0, 0], [-0.025, 0.04, nan], [0.025, 0.04, 0]]"}
    ),
    "inf in the front": C("marker.front", {"marker.front": "[0.0, 0.0, inf]"}, "finite"),
    "inf in a matrix": C(
        "extrinsics.T_base_cam", {**INLINE, "extrinsics.T_base_cam": _rotz(0, t="inf")}, "NaN"
    ),
    "NaN detector limit": C(
        "marker.detector.max_residual_px", {"marker.detector.max_residual_px": "nan"}, "finite"
    ),
    # --- negative, tiny and huge numbers
    "negative speed": C("camera.replay.speed", {"camera.replay.speed": "-1.0"}),
    "denormal speed": C("camera.replay.speed", {"camera.replay.speed": "1e-310"}, "or 0.01"),
    "huge speed": C("camera.replay.speed", {"camera.replay.speed": "1e300"}),
    "400-digit speed": C("camera.replay.speed", {"camera.replay.speed": "9" * 400}),
    "negative preload": C("camera.replay.preload_mb", {"camera.replay.preload_mb": "-1"}),
    "int64 preload": C(
        "camera.replay.preload_mb", {"camera.replay.preload_mb": "9223372036854775807"}
    ),
    "zero interval": C("daemon.status_interval_s", {"daemon.status_interval_s": "0"}),
    "negative width": C("camera.opencv.width", {"camera.opencv.width": "-640"}, "px"),
    "huge height": C("camera.opencv.height", {"camera.opencv.height": "100000"}, "px"),
    "zero fps": C("camera.opencv.fps", {"camera.opencv.fps": "0"}, "fps"),
    "zero exposure": C("camera.opencv.exposure_us", {"camera.opencv.exposure_us": "0"}, "µs"),
    "exposure nan": C("camera.opencv.exposure_us", {"camera.opencv.exposure_us": "nan"}, "got nan"),
    "buffer 0": C("camera.opencv.buffer_size", {"camera.opencv.buffer_size": "0"}, "1–32"),
    "gain text": C("camera.opencv.gain", {"camera.opencv.gain": '"high"'}, "gain"),
    "negative device": C("camera.opencv.device", {"camera.opencv.device": "-1"}, "0–99"),
    "device 200": C("camera.opencv.device", {"camera.opencv.device": "200"}, "0–99"),
    "robot rate 1 MHz": C("robot.frequency_hz", {"robot.frequency_hz": "1e6"}, "Hz"),
    "negative robot timeout": C("robot.connect_timeout_s", {"robot.connect_timeout_s": "-5"}),
    "negative noise": C("camera.sim.noise", {"camera.sim.noise": "-1"}),
    "zero side": C("marker.min_side_px", {"marker.min_side_px": "0"}),
    "huge coordinates": C(
        "marker.points", {"marker.points": "[[0, 0, 0], [-1e300, 0.04, 0], [0.025, 0.04, 0]]"}
    ),
    "400-digit coordinate": C(
        "marker.points", {"marker.points": f"[[0, 0, 0], [-{'9' * 400}, 0.04, 0], [0.025, 0, 0]]"}
    ),
    "400-digit matrix entry": C(
        "extrinsics.T_base_cam", {**INLINE, "extrinsics.T_base_cam": _rotz(0, t="9" * 400)}
    ),
    "camera 1e300 m away": C(
        "extrinsics.T_base_cam", {**INLINE, "extrinsics.T_base_cam": _rotz(0, t="1e300")}, "m"
    ),
    # --- missing keys, tables and files
    "no camera table": C("camera", {"[camera]": None, "[camera.replay]": None}, "missing"),
    "no marker table": C("marker", {"[marker]": None}, "missing section"),
    "no camera name": C("camera.name", {"camera.name": None}, "missing"),
    "no driver": C("camera.driver", {"camera.driver": None}, "missing"),
    "no recording path": C("camera.replay.path", {"camera.replay.path": None}, "missing"),
    "recording not there": C(
        "camera.replay.path", {"camera.replay.path": '"/nonexistent/rec"'}, "no recording"
    ),
    "recording folder without recording.json": C(
        "camera.replay.path",
        {"camera.replay.path": '"empty"'},
        "no recording",
        files={"empty/x": ""},
    ),
    "calibration not there": C("camera.calibration", {"camera.calibration": '"nope.yaml"'}),
    "calibration is a folder": C(
        "camera.calibration", {"camera.calibration": '"caldir"'}, files={"caldir/x": ""}
    ),
    "opencv without calibration": C(
        "camera.calibration", {**OPENCV, "camera.calibration": None}, "needed for opencv"
    ),
    "robot prior without [robot]": C(
        "robot", {"prior.source": '"robot"'}, "missing section", files={}
    ),
    "client mode without a router": C("zenoh.connect", {"zenoh.mode": '"client"'}, "client mode"),
    "zenoh prior without a key": C("prior.key", {"prior.source": '"zenoh"'}, "missing"),
    # --- endpoints
    "endpoint without protocol": C("zenoh.listen", {"zenoh.listen": '["localhost"]'}),
    "port 99999": C("zenoh.listen", {"zenoh.listen": '["tcp/127.0.0.1:99999"]'}, "port"),
    "endpoint without port": C("zenoh.listen", {"zenoh.listen": '["tcp/127.0.0.1"]'}, "port"),
    "unknown protocol": C("zenoh.listen", {"zenoh.listen": '["foo/127.0.0.1:7447"]'}, "foo"),
    "endpoint without host": C("zenoh.listen", {"zenoh.listen": '["tcp/:7447"]'}, "host"),
    "IPv4 out of range": C("zenoh.listen", {"zenoh.listen": '["tcp/300.1.1.1:7447"]'}),
    "connect port not a number": C(
        "zenoh.connect", {"zenoh.connect": '["tcp/127.0.0.1:abc"]'}, "port"
    ),
    "connect to port 0": C("zenoh.connect", {"zenoh.connect": '["tcp/127.0.0.1:0"]'}, "port"),
    "endpoint with a space": C("zenoh.listen", {"zenoh.listen": '["tcp/127.0.0.1:7447 "]'}),
    "endpoint list with a number": C(
        "zenoh.listen", {"zenoh.listen": '["tcp/127.0.0.1:7447", 5]'}, "a string"
    ),
    "prefix with a wildcard": C("zenoh.key_prefix", {"zenoh.key_prefix": '"a/*"'}, "wildcard"),
    # Only the session can tell: not an address of this machine, and a port in use.
    "listen on an address not here": C(
        "zenoh.listen", {"zenoh.listen": '["tcp/192.0.2.1:7447"]'}, "192.0.2.1", start=True
    ),
    "listen on a port in use": C("zenoh.listen", say="in use", start=True),
    # --- degenerate marks
    "collinear points": C(
        "marker.points", {"marker.points": "[[0, 0, 0], [0.01, 0, 0], [0.02, 0, 0]]"}, "collinear"
    ),
    "nearly collinear points": C(
        "marker.points",
        {"marker.points": "[[0, 0, 0], [0.05, 0, 0], [0.025, 0.0004, 0]]"},
        "collinear",
    ),
    "two points the same": C(
        "marker.points", {"marker.points": "[[0, 0, 0], [0, 0, 0], [0.025, 0.04, 0]]"}
    ),
    "a 1 mm mark": C(
        "marker.points", {"marker.points": "[[0, 0, 0], [-0.0005, 0.001, 0], [0.0005, 0.001, 0]]"}
    ),
    "points in millimetres": C(
        "marker.points", {"marker.points": "[[0, 0, 0], [-25, 40, 0], [25, 40, 0]]"}, "metres"
    ),
    "front in the mark's plane": C("marker.front", {"marker.front": "[1.0, 0.0, 0.0]"}),
    "grey colour in colour mode": C(
        "marker.color_bgr", {"marker.color_bgr": "[100, 100, 100]"}, "too grey"
    ),
    # --- matrices that are not rigid transforms
    "scaled rotation": C(
        "extrinsics.T_base_cam", {**INLINE, "extrinsics.T_base_cam": _rotz(30, 2)}
    ),
    "sheared": C(
        "extrinsics.T_base_cam",
        {
            **INLINE,
            "extrinsics.T_base_cam": "[[1, 0.2, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]",
        },
    ),
    "projective last row": C(
        "extrinsics.T_tcp_tool",
        {
            **INLINE,
            "extrinsics.T_base_cam": EYE,
            "extrinsics.T_tcp_tool": "[[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 1, 1]]",
        },
        "last row",
    ),
    "a mirror": C(
        "extrinsics.T_base_cam",
        {
            **INLINE,
            "extrinsics.T_base_cam": "[[-1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]",
        },
    ),
    "3×3": C(
        "extrinsics.T_base_cam",
        {**INLINE, "extrinsics.T_base_cam": "[[1, 0, 0], [0, 1, 0], [0, 0, 1]]"},
        "4×4",
    ),
    # --- the calibration against the camera's images (only the daemon sees both)
    "calibration of another size (replay)": C(
        "camera.calibration",
        {"camera.calibration": '"cal.yaml"'},
        "640×480",
        files={"cal.yaml": DEMO_CAL},
        start=True,
    ),
    "calibration of another size (video file)": C(
        "camera.calibration",
        {**OPENCV, "camera.opencv.device": '"clip.avi"'},
        "320×240",
        files={"cal.yaml": DEMO_CAL, "clip.avi": _video},
        start=True,
    ),
    "calibration 10⁹ px wide": C(
        "camera.calibration",
        {"camera.calibration": '"cal.yaml"'},
        "image_width",
        files={"cal.yaml": DEMO_CAL.replace("image_width: 640", "image_width: 1000000000")},
        start=True,
    ),
    "calibration not camera_info": C(
        "camera.calibration",
        {"camera.calibration": '"cal.yaml"'},
        files={"cal.yaml": "just: [a, list"},
        start=True,
    ),
    # --- files that are not configs
    "an empty file": C("camera", raw=b"", say="missing section"),
    "a binary file": C(None, raw=bytes(range(256)) * 4),
    "not TOML": C(None, raw=b"[camera\nname = 1\n", say="not valid TOML"),
    "100 000 nested lists": C(None, raw=b"x = " + b"[" * 100_000 + b"]" * 100_000 + b"\n"),
}


def render(case: Case, rec: Path, port: int) -> bytes:
    if case.raw is not None:
        return case.raw
    tables = {t: dict(keys) for t, keys in BASE.items()}
    for path, value in case.edits.items():
        if path.startswith("["):
            assert value is None
            tables.pop(path.strip("[]"), None)
            continue
        table, _, key = path.rpartition(".")
        if value is None:
            tables.get(table, {}).pop(key, None)
        else:
            tables.setdefault(table, {})[key] = value
    text = "".join(
        f"[{t}]\n" + "".join(f"{k} = {v}\n" for k, v in keys.items()) for t, keys in tables.items()
    )
    return text.replace("REC", str(rec)).replace("PORT", str(port)).encode()


def write_case(folder: Path, case: Case, rec: Path, port: int) -> Path:
    for name, content in case.files.items():
        p = folder / name
        p.parent.mkdir(parents=True, exist_ok=True)
        if callable(content):
            content(p)
        elif isinstance(content, bytes):
            p.write_bytes(content)
        else:
            p.write_text(content)
    cfg = folder / "bad.toml"
    cfg.write_bytes(render(case, rec, port))
    return cfg


def fake_recording(folder: Path) -> Path:
    """What load() takes for a recording: a folder with a recording.json."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "recording.json").write_text("{}")
    return folder


def meets_contract(line: str, cfg: Path, case: Case) -> None:
    """ONE line naming the file and the key, no traceback, no Rust build path."""
    assert "\n" not in line.strip() and "Traceback" not in line, line
    assert ".rs:" not in line and "/.cargo/" not in line, line
    prefix = f"{cfg}: " if case.key is None else f"{cfg}: {case.key}: "
    assert line.startswith(prefix), line
    assert case.say in line, line


def test_there_are_at_least_one_hundred():
    assert len(CASES) >= 100
    assert sum(c.start for c in CASES.values()) == 6


@pytest.mark.parametrize("name", [n for n, c in CASES.items() if not c.start])
def test_load_refuses_a_bad_config_in_one_line_naming_the_key(tmp_path, name):
    case = CASES[name]
    cfg = write_case(tmp_path, case, fake_recording(tmp_path / "rec"), 7447)
    with pytest.raises(InputError) as e:
        load(cfg)
    meets_contract(str(e.value), cfg, case)


@pytest.mark.parametrize("name", [n for n, c in CASES.items() if c.start])
def test_what_only_the_daemon_can_see_loads(tmp_path, name):
    cfg = write_case(tmp_path, CASES[name], fake_recording(tmp_path / "rec"), 7447)
    load(cfg)  # refused at start: see the command's test below


# Every start-only case, and a sample of the rest (one or two of each kind).
THROUGH_THE_COMMAND = [n for n, c in CASES.items() if c.start] + [
    "unknown replay key",
    "colour as booleans",
    "denormal speed",
    "400-digit speed",
    "NaN in the points",
    "port 99999",
    "unknown protocol",
    "nearly collinear points",
    "400-digit matrix entry",
    "scaled rotation",
    "a binary file",
    "100 000 nested lists",
]


@pytest.mark.parametrize("name", THROUGH_THE_COMMAND)
def test_the_daemon_refuses_a_bad_config_with_exit_2_and_one_line(tmp_path, small_recording, name):
    case = CASES[name]
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1] if name == "listen on a port in use" else free_port()
        cfg = write_case(tmp_path, case, small_recording, port)
        p = run_cli("run", "--config", cfg, timeout=60)
    assert p.returncode == 2, p.stderr
    assert p.stdout == "", p.stdout
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1, p.stderr
    assert lines[0].startswith("tracker: "), p.stderr
    meets_contract(lines[0].removeprefix("tracker: "), cfg, case)


def test_a_client_with_no_router_to_connect_to_names_zenoh_connect(tmp_path, small_recording):
    port = free_port()  # nobody listens there
    edits = {"zenoh.mode": '"client"', "zenoh.listen": "[]",
             "zenoh.connect": f'["tcp/127.0.0.1:{port}"]'}  # fmt: skip
    cfg = write_case(tmp_path, C("zenoh.connect", edits), small_recording, port)
    p = run_cli("run", "--config", cfg, timeout=60)
    assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1, p.stderr
    assert p.stderr.strip() == (
        f"tracker: {cfg}: zenoh.connect: cannot connect to tcp/127.0.0.1:{port}: "
        "no router answers there"
    )


# --- random configs: load() takes them or raises InputError, never anything else ---------


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return (
            "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf") if math.isinf(v) else repr(v)
        )
    if isinstance(v, int):
        return str(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(map(_toml_value, v)) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{json.dumps(k)} = {_toml_value(x)}" for k, x in v.items()) + "}"
    return v.isoformat()  # dates and times


_text = st.text(alphabet=string.printable + "é×/*:[]", max_size=24)
SCALAR = st.one_of(
    st.booleans(),
    st.integers(-(2**70), 2**70),
    st.integers(-5, 70000),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0.0, 1e-310, -0.0, 1e308, 0.5, 2.0, 640.0, 10**400, -(10**400)]),
    _text,
    st.sampled_from(["tcp/127.0.0.1:0", "udp/[::1]:7447", "replay", "opencv", "color", "grey",
                     "recording", "inline", "none", "robot", "zenoh", "peer", "client", "REC",
                     "cal.yaml", "127.0.0.1:0", "ur_rtde", "wait", "info", "", "0", "a/b"]),
    st.dates(),
)  # fmt: skip
VALUE = st.recursive(
    SCALAR,
    lambda inner: st.lists(inner, max_size=5) | st.dictionaries(_text, inner, max_size=3),
    max_leaves=20,
)


def _keys() -> list[str]:
    """Every key of the config ("table.key"), nested tables included."""
    from dataclasses import fields, is_dataclass
    from typing import get_args, get_type_hints

    from tracker.app.config import ConfigFile

    def walk(cls, where):
        hints = get_type_hints(cls)
        for f in fields(cls):
            key = f"{where}.{f.name}" if where else f.name
            tables = [a for a in (hints[f.name], *get_args(hints[f.name])) if is_dataclass(a)]
            yield key
            if tables:
                yield from walk(tables[0], key)

    return list(walk(ConfigFile, ""))


KEYS = [k for k in _keys() if "." in k]


@pytest.fixture(scope="module")
def fuzz_folder(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("fuzz")
    fake_recording(folder / "REC")
    (folder / "cal.yaml").write_text(DEMO_CAL)
    return folder


def _load_or_input_error(cfg: Path) -> None:
    try:
        load(cfg)
    except InputError as e:
        msg = str(e)
        assert msg.startswith(f"{cfg}: ") and "\n" not in msg, msg


@given(
    edits=st.dictionaries(
        st.sampled_from(KEYS) | st.from_regex(r"[a-z]{1,6}(\.[a-z_]{1,8}){1,2}", fullmatch=True),
        VALUE,
        max_size=6,
    )
)
@example(edits={"camera.replay.speed": 10**400})  # OverflowError in the seed's reader
@example(edits={"marker.detector": {"a\nb": 1}})  # a quoted key with a newline
def test_random_values_in_a_valid_config_load_or_are_an_input_error(fuzz_folder, edits):
    case = C("x", {k: _toml_value(v) for k, v in edits.items()})
    cfg = fuzz_folder / "fuzz.toml"
    cfg.write_bytes(render(case, Path("REC"), 7447))  # REC: relative to the config
    _load_or_input_error(cfg)


@given(data=st.binary(max_size=300) | st.text(max_size=300).map(str.encode))
@example(data=b"x = " + b"[" * 5000)  # RecursionError in tomllib
def test_random_bytes_are_an_input_error(fuzz_folder, data):
    cfg = fuzz_folder / "bytes.toml"
    cfg.write_bytes(data)
    _load_or_input_error(cfg)
