"""The daemon's configuration: one TOML file, validated completely at start.

Unknown keys, wrong types, impossible values and missing files are an
:class:`InputError` with one line ``<file>: <section.key>: <what>``; the command line
turns it into exit code 2. Relative paths are relative to the config file's directory's
parent when they start with ``var/`` or ``config/`` (the repository layout), else to the
working directory — so the shipped configs work from anywhere in a checkout.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from tracker.errors import InputError
from tracker.marks import TOOL_FRONT, TOOL_TRIANGLE, front_orientation
from tracker.transforms import rigid_problem

DRIVERS = ("replay", "opencv", "depthai")


@dataclass(frozen=True)
class ReplayConfig:
    path: Path
    speed: float = 1.0
    loop: bool = True
    #: Decode every frame at start when the decoded recording fits in this many MB
    #: (decoding a 640×480 PNG takes several ms: too slow to do per frame at 200 fps).
    preload_mb: int = 2048


@dataclass(frozen=True)
class OpenCVConfig:
    device: int | str = 0
    width: int = 640
    height: int = 480
    fps: float = 60.0
    fourcc: str = ""


@dataclass(frozen=True)
class DepthAIConfig:
    socket: str = "CAM_A"
    width: int = 1280
    height: int = 800
    fps: float = 120.0
    mono: bool = False


@dataclass(frozen=True)
class CameraConfig:
    name: str
    driver: str
    calibration: Path | None
    replay: ReplayConfig | None = None
    opencv: OpenCVConfig | None = None
    depthai: DepthAIConfig | None = None


@dataclass(frozen=True)
class MarkerConfig:
    points: tuple[tuple[float, float, float], ...]
    color_bgr: tuple[int, int, int]
    mode: str = "color"
    grey_polarity: str = "dark"
    min_side_px: float = 12.0
    front: tuple[float, float, float] = (0.0, 0.0, 1.0)

    def detector_config(self):
        """The DetectorConfig for this mark."""
        from tracker.detect import DetectorConfig

        return DetectorConfig(
            color_bgr=self.color_bgr, mode=self.mode, grey_polarity=self.grey_polarity,
            model_points=self.points, front=self.front, min_side_px=self.min_side_px,
        )  # fmt: skip


@dataclass(frozen=True)
class ZenohConfig:
    mode: str = "peer"
    listen: tuple[str, ...] = ("tcp/127.0.0.1:7447",)
    connect: tuple[str, ...] = ()
    multicast_scouting: bool = False
    key_prefix: str = "tracker"


@dataclass(frozen=True)
class Config:
    path: Path
    camera: CameraConfig
    marker: MarkerConfig
    extrinsics_source: str  # recording | inline | none
    T_base_cam: np.ndarray | None
    T_tcp_tool: np.ndarray | None
    prior: str  # recording | robot | none
    zenoh: ZenohConfig
    status_interval_s: float = 2.0
    log_level: str = "info"
    robot: dict = field(default_factory=dict)


class _Section:
    """Reads typed keys from one TOML table and remembers which it used."""

    def __init__(self, src: str, name: str, table: Any) -> None:
        self.src, self.name = src, name
        if not isinstance(table, dict):
            raise InputError(f"{src}: {name}: expected a table")
        self.t = table
        self.used: set[str] = set()

    def err(self, key: str, what: str) -> InputError:
        return InputError(f"{self.src}: {self.name}.{key}: {what}")

    def get(
        self, key: str, kind: type | tuple, default: Any = ..., check=None, what: str = ""
    ) -> Any:
        self.used.add(key)
        if key not in self.t:
            if default is ...:
                raise self.err(key, "missing")
            return default
        v = self.t[key]
        ok = isinstance(v, kind) and not (
            isinstance(v, bool) and bool not in (kind if isinstance(kind, tuple) else (kind,))
        )
        if not ok:
            names = " or ".join(k.__name__ for k in (kind if isinstance(kind, tuple) else (kind,)))
            raise self.err(key, f"expected {names}, got {v!r}")
        if check is not None and not check(v):
            raise self.err(key, f"{what}, got {v!r}")
        return v

    def sub(self, key: str) -> _Section | None:
        self.used.add(key)
        if key not in self.t:
            return None
        return _Section(self.src, f"{self.name}.{key}", self.t[key])

    def done(self) -> None:
        extra = sorted(set(self.t) - self.used)
        if extra:
            if not self.name:
                raise InputError(f"{self.src}: {extra[0]}: unknown section")
            raise self.err(extra[0], "unknown key")


def _matrix(sec: _Section, key: str) -> np.ndarray | None:
    sec.used.add(key)
    if key not in sec.t:
        return None
    problem = rigid_problem(sec.t[key])
    if problem is not None:
        raise sec.err(key, f"not a rigid transform: {problem}")
    return np.array(sec.t[key], dtype=np.float64)


def _between(lo: float, hi: float):
    """(check, message) for a number in [lo, hi]."""
    return (lambda v: lo <= v <= hi), f"expected {lo}–{hi}"


def _one_of(*choices: str):
    return (lambda v: v in choices), f"one of {', '.join(choices)}"


def _resolve(base: Path, p: str) -> Path:
    path = Path(p)
    if path.is_absolute():
        return path
    if path.parts and path.parts[0] in ("var", "config"):
        return (base.parent / path).resolve()
    return path.resolve()


def load(path: str | Path) -> Config:
    """Read and validate a config file."""
    path = Path(path)
    src = str(path)
    try:
        doc = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError(f"{src}: file not found") from None
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(f"{src}: cannot read ({e.__class__.__name__})") from None
    except tomllib.TOMLDecodeError as e:
        raise InputError(f"{src}: not valid TOML ({e})") from None
    root = _Section(src, "config", doc)
    root.name = ""
    base = path.resolve().parent

    def section(name: str, required: bool = True) -> _Section | None:
        root.used.add(name)
        if name not in doc:
            if required:
                raise InputError(f"{src}: {name}: missing section")
            return None
        return _Section(src, name, doc[name])

    # [camera]
    cs = section("camera")
    name = cs.get(
        "name", str, ..., lambda v: v.replace("_", "").replace("-", "").isalnum(),
        "letters, digits, - and _ only",
    )  # fmt: skip
    driver = cs.get(
        "driver", str, check=lambda v: v in DRIVERS, what=f"one of {', '.join(DRIVERS)}"
    )
    calib = cs.get("calibration", str, default=None)
    calibration = None
    if calib is not None:
        calibration = _resolve(base, calib)
        if not calibration.is_file():
            raise cs.err("calibration", f"{calibration}: file not found")
    replay = opencv = depthai = None
    rs = cs.sub("replay")
    if rs is not None:
        rpath = _resolve(base, rs.get("path", str))
        replay = ReplayConfig(
            path=rpath,
            speed=float(rs.get("speed", (int, float), 1.0, *_between(0, 1000))),
            loop=rs.get("loop", bool, True),
            preload_mb=rs.get("preload_mb", int, 2048, *_between(0, 1 << 20)),
        )  # fmt: skip
        rs.done()
    os_ = cs.sub("opencv")
    if os_ is not None:
        opencv = OpenCVConfig(
            device=os_.get("device", (int, str), 0),
            width=os_.get("width", int, 640, *_between(16, 8192)),
            height=os_.get("height", int, 480, *_between(16, 8192)),
            fps=float(os_.get("fps", (int, float), 60.0, *_between(1, 1000))),
            fourcc=os_.get("fourcc", str, "", lambda v: len(v) in (0, 4), "4 characters or empty"),
        )  # fmt: skip
        os_.done()
    ds = cs.sub("depthai")
    if ds is not None:
        depthai = DepthAIConfig(
            socket=ds.get("socket", str, "CAM_A"),
            width=ds.get("width", int, 1280, *_between(16, 8192)),
            height=ds.get("height", int, 800, *_between(16, 8192)),
            fps=float(ds.get("fps", (int, float), 120.0, *_between(1, 1000))),
            mono=ds.get("mono", bool, False),
        )  # fmt: skip
        ds.done()
    cs.done()
    if driver == "replay":
        if replay is None:
            raise InputError(f"{src}: camera.replay: missing (driver is replay)")
        if not (replay.path / "recording.json").is_file():
            raise InputError(f"{src}: camera.replay.path: {replay.path}: no recording there")
    elif calibration is None:
        raise InputError(
            f"{src}: camera.calibration: missing (a camera_info YAML is needed for {driver})"
        )
    if driver == "opencv" and opencv is None:
        opencv = OpenCVConfig()
    if driver == "depthai" and depthai is None:
        depthai = DepthAIConfig()
    camera = CameraConfig(name, driver, calibration, replay, opencv, depthai)

    # [marker]
    ms = section("marker")
    pts = ms.get("points", list, TOOL_TRIANGLE.tolist())
    try:
        P = np.array(pts, dtype=np.float64)
    except (TypeError, ValueError):
        raise ms.err("points", "expected 3 points [x, y, z] in metres") from None
    if P.shape != (3, 3) or not np.all(np.isfinite(P)):
        raise ms.err("points", f"expected 3 points [x, y, z] in metres, got shape {P.shape}")
    if np.linalg.norm(np.cross(P[1] - P[0], P[2] - P[0])) < 1e-8:
        raise ms.err("points", "the three points are collinear")
    fr = ms.get("front", list, TOOL_FRONT.tolist())
    try:
        front_orientation(P, np.array(fr, dtype=np.float64))
    except (TypeError, ValueError) as e:
        raise ms.err("front", f"the printed face's direction in the tool frame: {e}") from None
    col = ms.get(
        "color_bgr", list, [20, 110, 240],
        lambda v: len(v) == 3 and all(isinstance(c, int) and 0 <= c <= 255 for c in v),
        "expected [b, g, r] integers 0–255",
    )  # fmt: skip
    marker = MarkerConfig(
        points=tuple(tuple(float(x) for x in p) for p in P),
        color_bgr=(col[0], col[1], col[2]),
        mode=ms.get("mode", str, "color", *_one_of("color", "grey")),
        grey_polarity=ms.get("grey_polarity", str, "dark", *_one_of("dark", "bright")),
        min_side_px=float(ms.get("min_side_px", (int, float), 12.0, *_between(4, 1000))),
        front=tuple(float(x) for x in fr),
    )  # fmt: skip
    if marker.mode == "color":
        c = np.array(marker.color_bgr, dtype=float)
        if np.linalg.norm(c - c.mean()) < 20:
            raise ms.err("color_bgr", f'{list(marker.color_bgr)} is too grey for mode = "color"')
    ms.done()

    # [extrinsics]
    es = section("extrinsics", required=False) or _Section(src, "extrinsics", {})
    ext_default = "recording" if driver == "replay" else "inline"
    ext = es.get("source", str, ext_default, *_one_of("recording", "inline", "none"))
    T_base_cam, T_tcp_tool = _matrix(es, "T_base_cam"), _matrix(es, "T_tcp_tool")
    if ext == "recording" and driver != "replay":
        raise es.err("source", 'recording only with camera.driver = "replay"')
    if ext == "inline" and T_base_cam is None:
        raise es.err("T_base_cam", "missing (source is inline)")
    if ext != "inline" and (T_base_cam is not None or T_tcp_tool is not None):
        key = "T_base_cam" if T_base_cam is not None else "T_tcp_tool"
        raise es.err(key, f'given, but source is "{ext}" (set source = "inline" to use it)')
    es.done()

    # [prior]
    ps = section("prior", required=False) or _Section(src, "prior", {})
    prior_default = "recording" if driver == "replay" else "none"
    prior = ps.get("source", str, prior_default, *_one_of("recording", "robot", "none"))
    if prior == "recording" and driver != "replay":
        raise ps.err("source", 'recording only with camera.driver = "replay"')
    if prior != "none" and ext == "none":
        raise ps.err("source", f'"{prior}" needs the extrinsics (extrinsics.source is "none")')
    if prior != "none" and ext == "inline" and T_tcp_tool is None:
        raise ps.err("source", f'"{prior}" needs extrinsics.T_tcp_tool (the mark on the TCP)')
    ps.done()

    # [robot] (the UR arm; used when prior.source = "robot")
    rb = section("robot", required=False)
    robot: dict = {}
    if rb is not None:
        robot = {
            "driver": rb.get("driver", str, "ur_rtde", lambda v: v in ("ur_rtde",), "ur_rtde"),
            "host": rb.get("host", str, "127.0.0.1"),
            "frequency": float(
                rb.get("frequency", (int, float), 500.0, lambda v: 1 <= v <= 1000, "1–1000")
            ),
        }
        rb.done()
    if prior == "robot" and not robot:
        raise InputError(f"{src}: robot: missing section (prior.source is robot)")

    # [zenoh]
    zs = section("zenoh", required=False) or _Section(src, "zenoh", {})

    def endpoints(key: str, default: list) -> tuple[str, ...]:
        v = zs.get(key, list, default)
        for e in v:
            if not isinstance(e, str) or "/" not in e:
                raise zs.err(key, f'expected endpoints like "tcp/127.0.0.1:7447", got {e!r}')
        return tuple(v)

    zenoh = ZenohConfig(
        mode=zs.get("mode", str, "peer", *_one_of("peer", "client", "router")),
        listen=endpoints("listen", ["tcp/127.0.0.1:7447"]),
        connect=endpoints("connect", []),
        multicast_scouting=zs.get("multicast_scouting", bool, False),
        key_prefix=zs.get(
            "key_prefix", str, "tracker",
            lambda v: bool(v) and "*" not in v and not v.endswith("/"), "a key without wildcards",
        ),
    )  # fmt: skip
    if zenoh.mode == "client" and not zenoh.connect:
        raise zs.err("connect", "missing (client mode needs a router to connect to)")
    zs.done()

    # [daemon]
    dm = section("daemon", required=False) or _Section(src, "daemon", {})
    status_interval = float(
        dm.get("status_interval_s", (int, float), 2.0, lambda v: 0.1 <= v <= 3600, "0.1–3600 s")
    )
    level = dm.get(
        "log_level",
        str,
        "info",
        lambda v: v in ("debug", "info", "warning", "error"),
        "debug, info, warning or error",
    )
    dm.done()
    root.done()
    return Config(
        path,
        camera,
        marker,
        ext,
        T_base_cam,
        T_tcp_tool,
        prior,
        zenoh,
        status_interval,
        level,
        robot,
    )
