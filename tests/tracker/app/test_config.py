"""load() in process: each key's type, range and choices, the rules between tables, relative
paths, the shipped configs, and the one-line ``<file>: <section.key>: <what>`` errors."""

import json
import math
import shutil
from dataclasses import MISSING, fields, is_dataclass
from enum import StrEnum
from pathlib import Path
from typing import get_args, get_type_hints

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from tracker.app import config
from tracker.app.config import (
    CameraDriver,
    Config,
    DaemonConfig,
    DepthAIConfig,
    MarkerConfig,
    OpenCVConfig,
    ReplayConfig,
    RobotConfig,
    ViewConfig,
    ZenohConfig,
    load,
)
from tracker.detect import DetectorConfig
from tracker.errors import InputError

ROOT = Path(__file__).resolve().parents[3]
EYE = "[[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]"
T_BASE_CAM = (
    "[[1.0, 0.0, 0.0, 0.4], [0.0, -0.766044443118978, 0.642787609686539, -0.25], "
    "[0.0, -0.642787609686539, -0.766044443118978, 0.6], [0.0, 0.0, 0.0, 1.0]]"
)
# A camera that needs a calibration file: "cal.yaml" beside the config (only its presence
# is checked when loading).
OPENCV = {
    "camera": 'name = "c"\ndriver = "opencv"\ncalibration = "cal.yaml"',
    "camera.replay": None,
}


def fake_recording(folder: Path) -> Path:
    """A folder the loader takes for a recording: it only looks for recording.json."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "recording.json").write_text("{}")
    return folder


@pytest.fixture
def rec(tmp_path) -> Path:
    return fake_recording(tmp_path / "rec")


def write(folder: Path, rec: Path, sections: dict | None = None, extra: str = "") -> Path:
    """tests/tracker/app/test_service.py's config: ``sections`` replace tables (None drops
    one), ``extra`` is appended; "REC" in a table stands for the recording's path."""
    tables = {
        "camera": 'name = "testcam"\ndriver = "replay"',
        "camera.replay": 'path = "REC"\nspeed = 1.0\nloop = true',
        "marker": "points = [[0.0, 0.0, 0.0], [-0.025, 0.04, 0.0], [0.025, 0.04, 0.0]]\n"
        "color_bgr = [20, 110, 240]",
        "zenoh": 'mode = "peer"\nlisten = ["tcp/127.0.0.1:7447"]',
        "daemon": "status_interval_s = 0.5",
    }
    tables.update(sections or {})
    text = "\n".join(f"[{k}]\n{v}\n" for k, v in tables.items() if v is not None)
    (folder / "cal.yaml").write_text("")
    p = folder / "tracker.toml"
    p.write_text(text.replace("REC", str(rec)) + extra)
    return p


def error(path: Path) -> str:
    with pytest.raises(InputError) as e:
        load(path)
    msg = str(e.value)
    assert len(msg.splitlines()) == 1, msg
    return msg


# The subprocess table of test_service.py, here in process: (overrides, key, part of <what>).
BAD = {
    "unknown key": (
        {"sections": {"marker": 'color_bgr = [20, 110, 240]\ncolour = "red"'}},
        "marker.colour",
        "unknown key",
    ),
    "wrong type": (
        {"sections": {"daemon": 'status_interval_s = "often"'}},
        "daemon.status_interval_s",
        "expected a number, got 'often'",
    ),
    "missing file": (
        {"sections": {"camera.replay": 'path = "/nonexistent/rec"'}},
        "camera.replay.path",
        "/nonexistent/rec: no recording there",
    ),
    "impossible value": (
        {"sections": {"camera.replay": 'path = "REC"\nspeed = -2.0'}},
        "camera.replay.speed",
        "expected 0–1000, got -2.0",
    ),
    "negative preload budget": (
        {"sections": {"camera.replay": 'path = "REC"\npreload_mb = -1'}},
        "camera.replay.preload_mb",
        "expected 0–1048576 MB, got -1",
    ),
    "bad driver": (
        {"sections": {"camera": 'name = "x"\ndriver = "firewire"'}},
        "camera.driver",
        "expected one of replay, opencv, depthai, sim, got 'firewire'",
    ),
    "bad endpoint": (
        {"sections": {"zenoh": 'listen = ["localhost"]'}},
        "zenoh.listen",
        "expected endpoints like \"tcp/127.0.0.1:7447\", got 'localhost'",
    ),
    "bad matrix": (
        {"extra": '[extrinsics]\nsource = "inline"\nT_base_cam = [[1, 0], [0, 1]]\n'},
        "extrinsics.T_base_cam",
        "not a rigid transform: expected 4×4, got 2×2",
    ),
    "unknown section": ({"extra": "[camra]\nname = 'x'\n"}, "camra", "unknown section"),
    "grey colour in colour mode": (
        {"sections": {"marker": "color_bgr = [100, 100, 100]"}},
        "marker.color_bgr",
        "[100, 100, 100] is too grey for colour mode",
    ),
    "inline matrix that would be ignored": (
        {"extra": f'[extrinsics]\nsource = "recording"\nT_tcp_tool = {EYE}\n'},
        "extrinsics.T_tcp_tool",
        'given, but source is "recording"',
    ),
    "prior without extrinsics": (
        {"extra": '[extrinsics]\nsource = "none"\n[prior]\nsource = "recording"\n'},
        "prior.source",
        "needs the extrinsics",
    ),
    "NaN in a matrix": (
        {
            "extra": '[extrinsics]\nsource = "inline"\n'
            "T_base_cam = [[1, 0, 0, nan], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]\n"
        },
        "extrinsics.T_base_cam",
        "contains NaN or infinity",
    ),
    "front in the mark's plane": (
        {"sections": {"marker": "front = [1.0, 0.0, 0.0]"}},
        "marker.front",
        "not normal to the mark's plane",
    ),
}

MORE_BAD = {
    "NaN in a number": (
        {"daemon": "status_interval_s = nan"},
        "daemon.status_interval_s",
        "finite",
    ),
    "inf speed": ({"camera.replay": 'path = "REC"\nspeed = inf'}, "camera.replay.speed", "finite"),
    "-inf in the front": ({"marker": "front = [0.0, 0.0, -inf]"}, "marker.front", "finite"),
    "NaN in the points": (
        {"marker": "points = [[0, 0, 0], [-0.025, 0.04, nan], [0.025, 0.04, 0]]"},
        "marker.points",
        "NaN",
    ),
    "NaN in the robot's rate": ({"robot": "frequency_hz = nan"}, "robot.frequency_hz", "finite"),
    "a bool is not an integer": (
        {"camera.replay": 'path = "REC"\npreload_mb = true'},
        "camera.replay.preload_mb",
        "expected an integer, got True",
    ),
    "a bool is not a number": (
        {"camera.replay": 'path = "REC"\nspeed = true'},
        "camera.replay.speed",
        "expected a number, got True",
    ),
    "a number is not a bool": (
        {"camera.replay": 'path = "REC"\nloop = 1'},
        "camera.replay.loop",
        "expected true or false, got 1",
    ),
    "a float is not an integer": (
        {"camera.replay": 'path = "REC"\npreload_mb = 10.5'},
        "camera.replay.preload_mb",
        "expected an integer",
    ),
    "a number is not a string": (
        {"camera": "name = 5\ndriver = 'replay'"},
        "camera.name",
        "expected a string",
    ),
    "a string is not a list": (
        {"zenoh": 'listen = "tcp/127.0.0.1:7447"'},
        "zenoh.listen",
        "expected a list of strings",
    ),
    "a table is not a key": (
        {"camera.replay": "speed = 1.0", "camera.replay.path": "x = 1"},
        "camera.replay.path",
        "expected a path",
    ),
    "zenoh mode": ({"zenoh": 'mode = "server"'}, "zenoh.mode", "one of peer, client, router"),
    "log level": (
        {"daemon": 'log_level = "verbose"'},
        "daemon.log_level",
        "one of debug, info, warning, error",
    ),
    "extrinsics source": (
        {"extrinsics": 'source = "file"'},
        "extrinsics.source",
        "one of recording, inline, none",
    ),
    "prior source": (
        {"prior": 'source = "gps"'},
        "prior.source",
        "one of recording, robot, zenoh, none",
    ),
    "marker mode": ({"marker": 'mode = "colour"'}, "marker.mode", "one of color, grey"),
    "grey polarity": (
        {"marker": 'grey_polarity = "light"'},
        "marker.grey_polarity",
        "dark, bright",
    ),
    "robot driver": ({"robot": 'driver = "kuka"'}, "robot.driver", "one of ur_rtde"),
    "missing key": ({"camera": 'driver = "replay"'}, "camera.name", "missing"),
    "missing required table key": (
        {"camera.replay": "speed = 1.0"},
        "camera.replay.path",
        "missing",
    ),
    "missing section": ({"camera": None, "camera.replay": None}, "camera", "missing section"),
    "unknown key in a nested table": (
        {"camera.replay": 'path = "REC"\nspeedup = 2'},
        "camera.replay.speedup",
        "unknown key",
    ),
    "unknown nested table": ({"camera.replay2": "x = 1"}, "camera.replay2", "unknown key"),
    "the renamed robot rate": ({"robot": "frequency = 500"}, "robot.frequency", "now frequency_hz"),
    "robot rate out of range": ({"robot": "frequency_hz = 0"}, "robot.frequency_hz", "1–1000 Hz"),
    "robot host with a space": ({"robot": 'host = "ur 5"'}, "robot.host", "a host name"),
    "robot host as a URL": ({"robot": 'host = "tcp://10.0.0.2"'}, "robot.host", "a host name"),
    "robot pose age zero": ({"robot": "max_pose_age_s = 0"}, "robot.max_pose_age_s", "0.005–5 s"),
    "robot policy": ({"robot": 'on_unreachable = "later"'}, "robot.on_unreachable", "exit, wait"),
    "zenoh prior key with a wildcard": (
        {"prior": 'source = "zenoh"\nkey = "cell/*/pose"'},
        "prior.key",
        "wildcard",
    ),
    "status interval below its range": (
        {"daemon": "status_interval_s = 0.01"},
        "daemon.status_interval_s",
        "expected 0.1–3600 s, got 0.01",
    ),
    "image width out of range": (
        {"camera.opencv": "width = 8"},
        "camera.opencv.width",
        "16–8192 px",
    ),
    "device is an integer or a string": (
        {"camera.opencv": "device = true"},
        "camera.opencv.device",
        "expected an integer or a string, got True",
    ),
    "negative camera index": (
        {"camera.opencv": "device = -1"},
        "camera.opencv.device",
        "a camera index 0–99 (N of /dev/videoN), got -1",
    ),
    # OpenCV would read 200 as V4L2's camera 0.
    "camera index beyond 99": ({"camera.opencv": "device = 200"}, "camera.opencv.device", "0–99"),
    "camera index as a string": (
        {"camera.opencv": 'device = "2"'},
        "camera.opencv.device",
        'device = 2, not "2"',
    ),
    "empty device": ({"camera.opencv": 'device = " "'}, "camera.opencv.device", "empty"),
    "fourcc": ({"camera.opencv": 'fourcc = "MJP"'}, "camera.opencv.fourcc", "4 characters"),
    "camera name": ({"camera": 'name = "my cam"\ndriver = "replay"'}, "camera.name", "letters"),
    "key prefix with a wildcard": ({"zenoh": 'key_prefix = "a/*"'}, "zenoh.key_prefix", "wildcard"),
    "collinear points": (
        {"marker": "points = [[0, 0, 0], [0.01, 0, 0], [0.02, 0, 0]]"},
        "marker.points",
        "collinear",
    ),
    "points in millimetres": (
        {"marker": "points = [[0, 0, 0], [-25, 40, 0], [25, 40, 0]]"},
        "marker.points",
        "metres",
    ),
    "two points": ({"marker": "points = [[0, 0, 0], [1, 0, 0]]"}, "marker.points", "shape (2, 3)"),
    "colour out of range": ({"marker": "color_bgr = [300, 0, 0]"}, "marker.color_bgr", "0–255"),
    "colour as floats": (
        {"marker": "color_bgr = [20.0, 110, 240]"},
        "marker.color_bgr",
        "integers",
    ),
    "replay without its table": ({"camera.replay": None}, "camera.replay", "driver is replay"),
    "a camera without calibration": (
        {"camera": 'name = "c"\ndriver = "opencv"'},
        "camera.calibration",
        "needed for opencv",
    ),
    "calibration file missing": (
        {"camera": 'name = "c"\ndriver = "replay"\ncalibration = "nope.yaml"'},
        "camera.calibration",
        "nope.yaml: file not found",
    ),
    "recorded extrinsics without a recording": (
        {**OPENCV, "extrinsics": 'source = "recording"'},
        "extrinsics.source",
        'only with camera.driver = "replay"',
    ),
    "inline extrinsics without T_base_cam": (
        {**OPENCV, "extrinsics": 'source = "inline"'},
        "extrinsics.T_base_cam",
        "missing (source is inline)",
    ),
    "recorded prior without a recording": (
        {**OPENCV, "extrinsics": f"T_base_cam = {T_BASE_CAM}", "prior": 'source = "recording"'},
        "prior.source",
        'only with camera.driver = "replay"',
    ),
    "a prior without the mark on the TCP": (
        {**OPENCV, "extrinsics": f"T_base_cam = {T_BASE_CAM}", "prior": 'source = "robot"'},
        "prior.source",
        "needs extrinsics.T_tcp_tool",
    ),
    "robot prior without [robot]": (
        {
            **OPENCV,
            "extrinsics": f"T_base_cam = {T_BASE_CAM}\nT_tcp_tool = {EYE}",
            "prior": 'source = "robot"',
        },
        "robot",
        "missing section (prior.source is robot)",
    ),
    "client without a router": ({"zenoh": 'mode = "client"'}, "zenoh.connect", "client mode"),
}


@pytest.mark.parametrize("case", list(BAD))
def test_the_service_tables_bad_configs_name_the_key(tmp_path, rec, case):
    over, key, what = BAD[case]
    cfg = write(tmp_path, rec, over.get("sections"), over.get("extra", ""))
    msg = error(cfg)
    assert msg.startswith(f"{cfg}: {key}: ") and what in msg, msg


# An OAK: no calibration file (the device has one), no extrinsics needed to load.
DEPTHAI = {
    "camera": 'name = "c"\ndriver = "depthai"',
    "camera.replay": None,
    "extrinsics": 'source = "none"',
}
DEPTHAI_BAD = {
    "an unknown socket": ('socket = "CAM_Z"', "socket", "one of CAM_A–CAM_J, got 'CAM_Z'"),
    "iso out of range": ("exposure_us = 1000\niso = 50", "iso", "expected 100–1600, got 50"),
    "iso without an exposure": ("iso = 400", "iso", "given without exposure_us"),
    "an exposure longer than a frame": (
        "fps = 120\nexposure_us = 10000",
        "exposure_us",
        "10000 µs is longer than a frame at 120 fps (8333 µs)",
    ),
    "mono frames for a colour mark": ("mono = true", "mono", 'marker.mode is "color"'),
    "a device id with a space": ('device = "14442C10 D1"', "device", "an OAK's id"),
}


@pytest.mark.parametrize("case", list(DEPTHAI_BAD))
def test_bad_depthai_keys_are_named(tmp_path, rec, case):
    table, key, what = DEPTHAI_BAD[case]
    cfg = write(tmp_path, rec, {**DEPTHAI, "camera.depthai": table})
    msg = error(cfg)
    assert msg.startswith(f"{cfg}: camera.depthai.{key}: ") and what in msg, msg


def test_a_depthai_camera_needs_no_calibration_file(tmp_path, rec):
    table = 'socket = "CAM_B"\nmono = true\nfps = 60\nexposure_us = 4000\niso = 800'
    grey = 'points = [[0.0, 0.0, 0.0], [-0.025, 0.04, 0.0], [0.025, 0.04, 0.0]]\nmode = "grey"'
    c = load(write(tmp_path, rec, {**DEPTHAI, "camera.depthai": table, "marker": grey}))
    assert c.camera.calibration is None
    assert c.camera.depthai == DepthAIConfig(
        socket="CAM_B", mono=True, fps=60.0, exposure_us=4000, iso=800
    )


@pytest.mark.parametrize("case", list(MORE_BAD))
def test_bad_values_name_the_key(tmp_path, rec, case):
    sections, key, what = MORE_BAD[case]
    cfg = write(tmp_path, rec, sections)
    msg = error(cfg)
    assert msg.startswith(f"{cfg}: {key}: ") and what in msg, msg


def test_unreadable_files_are_one_line(tmp_path):
    assert error(tmp_path / "none.toml") == f"{tmp_path / 'none.toml'}: file not found"
    assert error(tmp_path).startswith(f"{tmp_path}: cannot read")
    (tmp_path / "bad.toml").write_text("[camera\n")
    assert "not valid TOML" in error(tmp_path / "bad.toml")
    (tmp_path / "scalar.toml").write_text("camera = 5\n")
    assert error(tmp_path / "scalar.toml").endswith(": camera: expected a table")


def test_relative_paths_are_taken_from_the_config_files_folder(tmp_path, monkeypatch):
    fake_recording(tmp_path / "var" / "rec")
    folder = tmp_path / "configs"
    folder.mkdir()
    (folder / "cam.yaml").write_text("")
    cfg = folder / "c.toml"
    cfg.write_text(
        '[camera]\nname = "c"\ndriver = "replay"\ncalibration = "cam.yaml"\n'
        '[camera.replay]\npath = "../var/rec"\n[marker]\n'
    )
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    for given_as in (cfg, Path("../configs/c.toml")):
        c = load(given_as)
        assert c.camera.replay.path == (tmp_path / "var" / "rec").resolve()
        assert c.camera.calibration == (folder / "cam.yaml").resolve()
    # Absolute paths stay as they are.
    cfg.write_text(cfg.read_text().replace("../var/rec", str(tmp_path / "var" / "rec")))
    assert load(cfg).camera.replay.path == tmp_path / "var" / "rec"


def test_a_relative_device_path_is_taken_from_the_config_files_folder(tmp_path, monkeypatch):
    folder = tmp_path / "configs"
    folder.mkdir()
    monkeypatch.chdir(tmp_path)
    pipeline = "v4l2src device=/dev/video0 ! videoconvert ! appsink"
    given_as = {
        "clip.mp4": str(folder / "clip.mp4"),
        "../videos/clip.mp4": str(tmp_path / "videos" / "clip.mp4"),
        "/dev/video2": "/dev/video2",
        "/dev/v4l/by-id/usb-cam-video-index0": "/dev/v4l/by-id/usb-cam-video-index0",
        "rtsp://10.0.0.5/stream": "rtsp://10.0.0.5/stream",
        pipeline: pipeline,
        2: 2,
    }
    for device, expected in given_as.items():
        tables = {**OPENCV, "camera.opencv": f"device = {json.dumps(device)}"}
        cfg = write(folder, tmp_path, {**tables, "extrinsics": f"T_base_cam = {EYE}"})
        got = load(Path("configs") / cfg.name).camera.opencv.device
        assert got == expected and type(got) is type(expected), (device, got)


def test_every_shipped_config_loads(tmp_path):
    for f in sorted((ROOT / "config").glob("*.toml")):
        if f.name != "default.toml":  # the others need no recording
            c = load(f)
            # An OAK has its calibration on the device; the others name the demo's.
            cal = None if c.camera.driver == "depthai" else ROOT / "config" / "camera-demo.yaml"
            assert c.camera.calibration == cal, f
    # default.toml replays ../var/demo: load a copy beside a stand-in for the recording.
    shutil.copytree(ROOT / "config", tmp_path / "config")
    fake_recording(tmp_path / "var" / "demo")
    shipped = sorted((tmp_path / "config").glob("*.toml"))
    assert [f.name for f in shipped] == [f.name for f in sorted((ROOT / "config").glob("*.toml"))]
    loaded = {f.name: load(f) for f in shipped}
    assert loaded["default.toml"].camera.replay.path == tmp_path / "var" / "demo"
    ur = loaded["example-ur.toml"]
    assert ur.robot == RobotConfig(
        host="192.168.1.20", frequency_hz=500.0, max_pose_age_s=0.1, connect_timeout_s=5.0
    )
    assert ur.prior == "robot" and ur.T_tcp_tool is not None
    assert loaded["example-depthai.toml"].camera.depthai == DepthAIConfig(socket="CAM_B", mono=True)


def _default(cls: type, name: str):
    return next(f.default for f in fields(cls) if f.name == name)


def test_absent_keys_take_the_dataclass_defaults(tmp_path, rec):
    cfg = tmp_path / "min.toml"
    cfg.write_text(
        f'[camera]\nname = "m"\ndriver = "replay"\n[camera.replay]\npath = "{rec}"\n[marker]\n'
    )
    c = load(cfg)
    assert c.camera.replay == ReplayConfig(path=rec)
    assert c.camera.opencv is None and c.camera.depthai is None and c.camera.calibration is None
    assert c.marker == MarkerConfig() and c.zenoh == ZenohConfig() and c.robot is None
    assert c.status_interval_s == _default(DaemonConfig, "status_interval_s")
    assert c.log_level == _default(DaemonConfig, "log_level")
    # What depends on the driver: replay takes both from the recording...
    assert (c.extrinsics_source, c.prior) == ("recording", "recording")
    assert c.T_base_cam is None and c.T_tcp_tool is None
    # ...a live camera has inline extrinsics, no prior, and its table's defaults.
    cfg.write_text(
        f'[camera]\nname = "m"\ndriver = "opencv"\ncalibration = "{rec / "recording.json"}"\n'
        f"[marker]\n[extrinsics]\nT_base_cam = {EYE}\n"
    )
    c = load(cfg)
    assert c.camera.opencv == OpenCVConfig()
    assert (c.extrinsics_source, c.prior) == ("inline", "none")
    assert np.array_equal(c.T_base_cam, np.eye(4)) and c.T_base_cam.dtype == np.float64
    cfg.write_text(cfg.read_text().replace('"opencv"', '"depthai"'))
    assert load(cfg).camera.depthai == DepthAIConfig()


def test_robot_section(tmp_path, rec):
    c = load(write(tmp_path, rec, {"robot": 'host = "10.0.0.2"\nfrequency_hz = 125'}))
    assert c.robot == RobotConfig(host="10.0.0.2", frequency_hz=125.0)
    assert c.robot.driver == "ur_rtde" and isinstance(c.robot.frequency_hz, float)
    with pytest.raises(AttributeError):  # frozen
        c.robot.host = "x"  # type: ignore[misc]


def test_choices_are_strings(tmp_path, rec):
    c = load(write(tmp_path, rec, {"daemon": 'log_level = "debug"'}))
    assert c.camera.driver == "replay" and c.camera.driver is CameraDriver.REPLAY
    assert c.zenoh.mode == "peer" and c.log_level == "debug" and c.marker.mode == "color"
    assert isinstance(c.camera.driver, str) and f"{c.camera.driver}" == "replay"
    # Messages and logs that format a choice read as they did with plain strings.
    assert repr(c.camera.driver) == "'replay'"
    assert json.dumps({"d": c.camera.driver}) == '{"d": "replay"}'
    assert {"debug": 10}[c.log_level] == 10
    assert c.marker.detector_config().mode == "color"


def test_config_is_built_by_keyword(tmp_path, rec):
    c = load(write(tmp_path, rec))
    with pytest.raises(TypeError):
        Config(c.path, c.camera)  # type: ignore[misc]


def _leaves(cls: type, where: str = ""):
    """(key, field, type) for every key of ``cls`` and its nested tables."""
    hints = get_type_hints(cls)
    for f in fields(cls):
        key = f"{where}.{f.name}" if where else f.name
        tp = hints[f.name]
        tables = [a for a in (tp, *get_args(tp)) if is_dataclass(a)]
        if tables:
            yield from _leaves(tables[0], key)
        else:
            yield key, f, tp


def test_every_key_has_a_doc_and_every_number_a_range():
    leaves = list(_leaves(config.ConfigFile))
    assert len(leaves) > 30
    for key, f, tp in leaves:
        assert f.metadata["doc"], key
        if tp in (int, float):
            assert f.metadata["lo"] is not None and f.metadata["hi"] is not None, key
            if f.default is not MISSING:
                assert f.metadata["lo"] <= f.default <= f.metadata["hi"], key


# --- properties: random valid tables load as written; one bad key is named -------------

TABLES = {
    "camera.replay": ReplayConfig,
    "camera.opencv": OpenCVConfig,
    "camera.depthai": DepthAIConfig,
    "marker": MarkerConfig,
    "robot": RobotConfig,
    "zenoh": ZenohConfig,
    "daemon": DaemonConfig,
    "view": ViewConfig,
}
# (table, key, type, metadata) for the scalar keys that no rule ties to another key.
SCALARS = [
    (table, f.name, tp, f.metadata)
    for table, cls in TABLES.items()
    for f in fields(cls)
    if (tp := get_type_hints(cls)[f.name]) in (bool, int, float)
    or (isinstance(tp, type) and issubclass(tp, StrEnum))
    if (table, f.name) not in {("zenoh", "mode")}  # client mode needs connect
]
SCALAR_TYPES = {(table, key): tp for table, key, tp, _ in SCALARS}


def _table(c: Config, table: str):
    """The loaded object that holds the keys of ``table``."""
    if table.startswith("camera."):
        return getattr(c.camera, table.removeprefix("camera."))
    return c if table == "daemon" else getattr(c, table)


def toml(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)
    return repr(v)  # ints, and floats (inf and nan are TOML's spellings too)


def good(tp, meta) -> st.SearchStrategy:
    if tp is bool:
        return st.booleans()
    if tp in (int, float):
        lo, hi = math.ceil(meta["lo"]), math.floor(meta["hi"])
        ints = st.integers(lo, hi)
        nums = ints if tp is int else ints | st.floats(meta["lo"], meta["hi"], allow_nan=False)
        check = meta["check"]  # e.g. camera.replay.speed: 0, or from 0.01
        return nums if check is None else nums.filter(lambda v: check(v) is None)
    return st.sampled_from(list(tp))


def bad(tp, meta) -> st.SearchStrategy:
    if tp is bool:
        return st.sampled_from([0, 1, "true", 1.0])
    if tp in (int, float):
        wrong = [meta["lo"] - 1, meta["hi"] + 1, "1", True, False]
        return st.sampled_from(wrong + ([math.nan, math.inf, -math.inf] if tp is float else [0.5]))
    return st.sampled_from(["", "nonsense", 1, True, str(next(iter(tp))).upper()])


def table_text(values: dict) -> str:
    tables: dict[str, list[str]] = {"camera": ['name = "p"', 'driver = "replay"'], "marker": []}
    tables["camera.replay"] = ['path = "REC"']
    for (table, key), v in values.items():
        tables.setdefault(table, []).append(f"{key} = {toml(v)}")
    return "".join(
        f"[{t}]\n" + "".join(line + "\n" for line in lines) for t, lines in tables.items()
    )


def write_tables(tmp_path_factory, values: dict) -> Path:
    # A new folder per example: a function-scoped tmp_path would be shared by all of them.
    folder = tmp_path_factory.mktemp("tables")
    rec = fake_recording(folder / "rec")
    cfg = folder / "c.toml"
    cfg.write_text(table_text(values).replace("REC", str(rec)))
    return cfg


@st.composite
def valid_tables(draw):
    keys = draw(st.lists(st.sampled_from(SCALARS), unique_by=lambda s: s[:2], max_size=12))
    return {(t, k): draw(good(tp, meta)) for t, k, tp, meta in keys}


@given(values=valid_tables())
def test_random_valid_tables_load_as_written(tmp_path_factory, values):
    cfg = write_tables(tmp_path_factory, values)
    c = load(cfg)
    for (table, key), v in values.items():
        got = getattr(_table(c, table), key)
        assert got == v and type(got) is (float if SCALAR_TYPES[table, key] is float else type(v))


@given(values=valid_tables(), target=st.sampled_from(SCALARS), data=st.data())
def test_one_bad_key_is_the_one_named(tmp_path_factory, values, target, data):
    table, key, tp, meta = target
    values[table, key] = data.draw(bad(tp, meta))
    cfg = write_tables(tmp_path_factory, values)
    with pytest.raises(InputError) as e:
        load(cfg)
    assert str(e.value).startswith(f"{cfg}: {table}.{key}: ") and "\n" not in str(e.value)


@given(
    values=valid_tables(),
    target=st.sampled_from(sorted(TABLES)),
    name=st.from_regex(r"[a-z]{1,8}_x", fullmatch=True),
)
def test_an_unknown_key_is_named(tmp_path_factory, values, target, name):
    values[target, name] = 1
    cfg = write_tables(tmp_path_factory, values)
    with pytest.raises(InputError) as e:
        load(cfg)
    assert str(e.value) == f"{cfg}: {target}.{name}: unknown key"


def test_the_detector_limits_are_config_keys(tmp_path, rec):
    p = write(tmp_path, rec, extra="[marker.detector]\nmax_residual_px = 0.8\n")
    det = load(p).marker.detector_config()
    assert det.max_residual_px == 0.8
    assert det.max_edge_width_px == DetectorConfig().max_edge_width_px  # the rest: defaults
    for bad, what in (
        ("max_residual_px = nan", "marker.detector.max_residual_px"),
        ("max_residual_px = 50.0", "marker.detector.max_residual_px"),
        ("min_blob_fill = 0.8\nmax_blob_fill = 0.5", "marker.detector: min_blob_fill"),
        ("max_residul_px = 0.5", "marker.detector.max_residul_px: unknown key"),
    ):
        assert what in error(write(tmp_path, rec, extra="[marker.detector]\n" + bad + "\n"))


# --- [view] ------------------------------------------------------------------------------


def test_the_view_is_off_by_default_on_loopback(tmp_path, rec):
    c = load(write(tmp_path, rec))
    assert c.view == ViewConfig() and not c.view.enabled
    assert c.view.address == ("127.0.0.1", 8090)
    c = load(write(tmp_path, rec, {"view": 'enabled = true\nlisten = "0.0.0.0:0"\nfps = 5'}))
    assert c.view.enabled and c.view.address == ("0.0.0.0", 0) and c.view.fps == 5.0


VIEW_BAD = {
    "no port": ('listen = "127.0.0.1"', "view.listen", "host:port"),
    "port out of range": ('listen = "127.0.0.1:70000"', "view.listen", "got '127.0.0.1:70000'"),
    "port not a number": ('listen = "127.0.0.1:http"', "view.listen", "host:port"),
    "no host": ('listen = ":8090"', "view.listen", "host:port"),
    "fps too high": ("fps = 500", "view.fps", "expected 1–60 fps, got 500"),
    "quality too low": ("jpeg_quality = 0", "view.jpeg_quality", "expected 10–100, got 0"),
    "enabled as a string": ('enabled = "yes"', "view.enabled", "expected true or false"),
    "unknown key": ("port = 8090", "view.port", "unknown key"),
}


@pytest.mark.parametrize("case", list(VIEW_BAD))
def test_bad_view_keys_are_named(tmp_path, rec, case):
    body, key, what = VIEW_BAD[case]
    cfg = write(tmp_path, rec, {"view": body})
    msg = error(cfg)
    assert msg.startswith(f"{cfg}: {key}: ") and what in msg, msg


NO_EXTRINSICS = {"extrinsics": 'source = "none"'}


def test_the_chroma_weight_follows_the_camera_s_compression(tmp_path, rec):
    from tracker.app.config import compressed_stream
    from tracker.detect.config import COMPRESSED_CHROMA_WEIGHT, RAW_CHROMA_WEIGHT

    def weight(sections, extra=""):
        c = load(write(tmp_path, rec, sections, extra))
        return c.marker.detector_config(compressed_stream(c.camera)).edge_chroma_weight

    assert weight({}) == RAW_CHROMA_WEIGHT  # a replayed recording: PNG frames
    (tmp_path / "clip.avi").write_bytes(b"")
    for opencv, w in (
        ('device = "clip.avi"', COMPRESSED_CHROMA_WEIGHT),  # a video file
        ('device = 0\nfourcc = "MJPG"', COMPRESSED_CHROMA_WEIGHT),
        ("device = 0", COMPRESSED_CHROMA_WEIGHT),  # unknown format: the cheaper mistake
        ('device = 0\nfourcc = "YUYV"', RAW_CHROMA_WEIGHT),
    ):
        assert weight({**OPENCV, **NO_EXTRINSICS, "camera.opencv": opencv}) == w, opencv
    extra = "[marker.detector]\nedge_chroma_weight = 0.5\n"
    sections = {**OPENCV, **NO_EXTRINSICS, "camera.opencv": "device = 0"}
    assert weight(sections, extra) == 0.5  # the config's own
