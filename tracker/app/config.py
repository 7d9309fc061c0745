"""The daemon's configuration: one TOML file, validated completely at start.

Every table is a frozen dataclass below. A field is a key: its annotation is the type, its
default is the key's default (written only there), and its metadata holds the range, the
unit, extra checks and a one-line doc. One generic reader (:class:`_Reader`) walks
:func:`dataclasses.fields` for every table, nested ones (``camera.replay``) included; the
rules that tie keys of different tables together are all in :func:`_check`.

Unknown keys and sections, wrong types (``true`` is not a number), numbers that are NaN,
infinite, beyond any float or out of range, values not among the choices, missing keys and
missing files are an :class:`InputError` with one line ``<file>: <section.key>: <what>``;
the command line turns it into exit code 2. Zenoh endpoints are checked here too (protocol,
host, port), and :func:`zenoh_open_problem` names the key when the session still does not
open (a port in use): Zenoh's own messages, with its build's source paths, never reach
the user. Relative paths are relative to the config file's folder, so a
config means the same files from any working directory.
"""

from __future__ import annotations

import ipaddress
import math
import os
import re
import tomllib
import types
from collections.abc import Callable
from dataclasses import MISSING, dataclass, field, fields, is_dataclass, replace
from enum import StrEnum
from functools import cache
from pathlib import Path
from typing import Any, get_args, get_origin, get_type_hints

import numpy as np

from tracker.detect import DetectorConfig
from tracker.detect.config import COMPRESSED_CHROMA_WEIGHT, RAW_CHROMA_WEIGHT
from tracker.errors import InputError
from tracker.marks import (
    MARK_BGR,
    TOOL_FRONT,
    TOOL_TRIANGLE,
    bgr_problem,
    front_orientation,
    points_problem,
)
from tracker.pipeline import SelectionConfig
from tracker.ros2 import (
    POSE_STAMPED,
    POSE_WITH_COVARIANCE_STAMPED,
    Qos,
    Reliability,
    Ros2Settings,
    distro_problem,
    frame_id_problem,
    name_problem,
    node_name_problem,
)
from tracker.schema import DEFAULT_ENDPOINT, DEFAULT_PREFIX
from tracker.servo.law import LawConfig
from tracker.servo.loop import Mode as ServoMode
from tracker.servo.safety import SafetyLimits
from tracker.transforms import rigid_problem

Problem = Callable[[Any], str | None]


class _Choice(StrEnum):
    """A string key with fixed choices; equal to (and formatted as) its plain string."""

    def __repr__(self) -> str:
        # Messages elsewhere format choices with !r: keep them reading 'replay', as before.
        return repr(self.value)


class CameraDriver(_Choice):
    REPLAY = "replay"
    OPENCV = "opencv"
    DEPTHAI = "depthai"
    SIM = "sim"  # rendered at the UR simulator's true TCP


class MarkerMode(_Choice):
    COLOR = "color"
    GREY = "grey"


class GreyPolarity(_Choice):
    DARK = "dark"
    BRIGHT = "bright"


class ExtrinsicsSource(_Choice):
    RECORDING = "recording"
    INLINE = "inline"
    NONE = "none"


class PriorSource(_Choice):
    RECORDING = "recording"
    ROBOT = "robot"
    ZENOH = "zenoh"  # tracker.robot_pose/1 messages on prior.key (any robot, a bridge, a PLC)
    NONE = "none"


class RobotDriver(_Choice):
    UR_RTDE = "ur_rtde"


class Unreachable(_Choice):
    """What the daemon does when the robot does not answer at start."""

    EXIT = "exit"  # one line naming it, exit code 2
    WAIT = "wait"  # start, report the robot lost, use it once it answers


class ZenohMode(_Choice):
    PEER = "peer"
    CLIENT = "client"
    ROUTER = "router"


class LogLevel(_Choice):
    DEBUG = "debug"
    INFO = "info"
    WARNING = "warning"
    ERROR = "error"


def _meta(
    doc: str,
    *,
    lo: float | None = None,
    hi: float | None = None,
    unit: str = "",
    check: Problem | None = None,
    problem: Problem | None = None,
) -> dict[str, Any]:
    """A key's field metadata. ``lo``–``hi``: the range of a number, in ``unit``. ``check``:
    why a value of the right type is still wrong (or None). ``problem``: for structured
    values, why the raw TOML value is wrong (or None), in place of the type check."""
    return {"doc": doc, "lo": lo, "hi": hi, "unit": unit, "check": check, "problem": problem}


def _short(v: Any, limit: int = 60) -> str:
    """``repr(v)``, cut to ``limit`` characters: a 400-digit number stays one short line."""
    r = repr(v)
    return r if len(r) <= limit else f"{r[: limit - 12]}… ({len(r)} chars)"


def _is_file(p: Path) -> str | None:
    if p.is_file():
        return None
    return f"{p}: not a file" if p.exists() else f"{p}: file not found"


def _host_problem(v: str) -> str | None:
    ok = bool(v) and not any(c.isspace() for c in v) and "/" not in v and ":" not in v
    return None if ok else f"a host name or IPv4 address, got {v!r}"


def _name_problem(v: str) -> str | None:
    ok = v.replace("_", "").replace("-", "").isalnum()
    return None if ok else f"letters, digits, - and _ only, got {v!r}"


#: OpenCV reads an index of 100 or more as a backend plus an index (200 + N is V4L2's N),
#: and a negative one crashes it.
MAX_CAMERA_INDEX = 99


def _device_problem(v: int | str) -> str | None:
    if isinstance(v, int):
        ok = 0 <= v <= MAX_CAMERA_INDEX
        return None if ok else f"a camera index 0–{MAX_CAMERA_INDEX} (N of /dev/videoN), got {v}"
    if not v.strip():
        return "empty (a camera index, a path or a pipeline)"
    if v.strip().isdigit():
        return f'a camera index is an integer: device = {int(v)}, not "{v}"'
    return None


def _device_path(device: int | str, base: Path) -> int | str:
    """A relative file or device path taken from ``base`` (the config's folder), like
    every other path; an index, a pipeline or a URL as it is."""
    if isinstance(device, int):
        return device
    from drivers.opencv_camera import is_stream  # what OpenCV reads as a path

    if is_stream(device) or Path(device).is_absolute():
        return device
    return os.path.normpath(base / device)


def _fourcc_problem(v: str) -> str | None:
    return None if len(v) in (0, 4) else f"4 characters or empty, got {v!r}"


#: The Zenoh link protocols this build opens from a config alone (tls and quic need
#: certificates, which the config has no keys for).
ZENOH_PROTOCOLS = ("tcp", "udp", "ws", "unixsock-stream")
_LABEL = re.compile(r"[A-Za-z0-9]([A-Za-z0-9-]{0,61}[A-Za-z0-9])?")


def _address_host_problem(host: str) -> str | None:
    """Why ``host`` (of an endpoint) is not an IP address or a host name, or None."""
    if host.startswith("[") and host.endswith("]"):
        try:
            ipaddress.IPv6Address(host[1:-1])
        except ValueError:
            return f"{host}: not an IPv6 address"
        return None
    if not host:
        return "no host before the port"
    if all(c.isdigit() or c == "." for c in host):
        try:
            ipaddress.IPv4Address(host)
        except ValueError:
            return f"{host}: not an IPv4 address"
        return None
    if len(host) > 253 or not all(_LABEL.fullmatch(p) for p in host.split(".")):
        return f"{host!r}: not a host name"
    return None


def endpoint_problem(e: str, *, listen: bool) -> str | None:
    """Why ``e`` is not a Zenoh endpoint ``proto/host:port[?metadata][#config]`` this build
    can use, or None; checked here so that Zenoh's own messages never reach the user.
    ``listen``: port 0 (any free port) is allowed."""
    proto, slash, rest = e.partition("/")
    if not slash or not proto:
        return f'expected endpoints like "{DEFAULT_ENDPOINT}", got {_short(e)}'
    if any(c.isspace() for c in e):
        return f"{_short(e)}: no spaces in an endpoint"
    if proto not in ZENOH_PROTOCOLS:
        return f"{_short(e)}: protocol {proto!r} unsupported (one of {', '.join(ZENOH_PROTOCOLS)})"
    address = re.split(r"[?#]", rest, maxsplit=1)[0]
    if proto == "unixsock-stream":
        return None if address else f"{_short(e)}: no socket path"
    host, colon, port = address.rpartition(":")
    if not colon or not (port.isascii() and port.isdigit()):
        return f"{_short(e)}: expected host:port after {proto}/"
    if (p := _address_host_problem(host)) is not None:
        return f"{_short(e)}: {p}"
    lo = 0 if listen else 1
    if not lo <= int(port) <= 65535:
        return f"{_short(e)}: port {int(port)} not in {lo}–65535"
    return None


def _endpoints(listen: bool) -> Problem:
    def problem(v: tuple[str, ...]) -> str | None:
        for e in v:
            if (p := endpoint_problem(e, listen=listen)) is not None:
                return p
        twice = sorted({e for e in v if v.count(e) > 1})
        return f"{twice[0]} given twice" if twice else None

    return problem


#: Zenoh's words for an endpoint it could not open, and what they mean here.
_ZENOH_REASONS = {
    "Address already in use": "in use (another daemon or program listens there)",
    "Cannot assign requested address": "not an address of this machine",
    "Name or service not known": "unknown host",
    "Connection refused": "nothing listens there",
    "Permission denied": "permission denied (a port below 1024?)",
    "Unable to connect to any of": "no router answers there",
}


def zenoh_open_problem(z: ZenohConfig, message: str) -> tuple[str, str]:
    """The key and a one-line reason for a Zenoh session that did not open, from Zenoh's
    message ``message`` (which carries the Rust source paths of its build: dropped)."""
    text = re.sub(r"\s+at /\S+?\.rs:\d+\.?", "", message)
    text = " ".join(text.split()).strip(" .")
    why = next((mine for theirs, mine in _ZENOH_REASONS.items() if theirs in text), None)
    if why is None:
        why = re.sub(r"\s*\(os error \d+\)", "", text) or "no reason given"
    for key, endpoints, verb in (
        ("zenoh.listen", z.listen, "cannot listen on"),
        ("zenoh.connect", z.connect, "cannot connect to"),
    ):
        for e in endpoints:
            if e in text or e.partition("/")[2] in text:
                return key, f"{verb} {e}: {why}"
    if z.connect and "connect" in text:
        return "zenoh.connect", f"no router answers at {', '.join(z.connect)}: {why}"
    return ("zenoh.listen" if z.listen else "zenoh.mode"), f"cannot open the session: {why}"


def _key_expr_problem(v: str) -> str | None:
    ok = bool(v) and "*" not in v and not v.endswith("/")
    return None if ok else f"a key without wildcards, got {v!r}"


def _listen_problem(v: str) -> str | None:
    host, sep, port = v.rpartition(":")
    bad = f'expected "host:port" like "127.0.0.1:8090" (port 0: any free port), got {v!r}'
    if not sep or _host_problem(host) is not None or not (port.isascii() and port.isdigit()):
        return bad
    return None if int(port) <= 65535 else bad


#: A camera or a mark farther than this from its frame's origin is not in metres.
MAX_TRANSLATION_M = 100.0


def _rigid_problem(v: Any) -> str | None:
    try:
        p = rigid_problem(v)
    except OverflowError:  # an integer too large for a float
        return "not a rigid transform: a number too large"
    if p is not None:
        return f"not a rigid transform: {p}"
    t = float(np.abs(np.asarray(v, dtype=np.float64)[:3, 3]).max())  # no overflow at 1e300
    if t > MAX_TRANSLATION_M:
        limit = f"beyond {MAX_TRANSLATION_M:g} m (the matrices are in metres)"
        return f"a translation of {t:.3g} m: {limit}"
    return None


#: The slowest replay: at 0.01 a 4 s recording takes 7 minutes; slower is a typo (or 0).
MIN_SPEED = 0.01


def _speed_problem(v: float) -> str | None:
    ok = v == 0 or v >= MIN_SPEED
    return None if ok else f"0 (as fast as read) or {MIN_SPEED:g}–1000, got {v!r}"


@dataclass(frozen=True, kw_only=True)
class ReplayConfig:
    path: Path = field(metadata=_meta("the recording's folder"))
    speed: float = field(
        default=1.0,
        metadata=_meta("1 = recorded pace, 0 = fast", lo=0, hi=1000, check=_speed_problem),
    )
    loop: bool = field(default=True, metadata=_meta("start again after the last frame"))
    align: bool = field(
        default=False,
        metadata=_meta("start on a multiple of the loop period of the monotonic clock: "
                       "daemons replaying recordings of one capture (a stereo pair) "
                       "deliver its frames at the same times, as synchronised cameras"),
    )  # fmt: skip
    # Decoding a 640×480 PNG takes several ms: too slow to do per frame at 200 fps.
    preload_mb: int = field(
        default=2048,
        metadata=_meta("decode all frames at start if they fit", lo=0, hi=1 << 20, unit="MB"),
    )


@dataclass(frozen=True, kw_only=True)
class OpenCVConfig:
    device: int | str = field(
        default=0,
        metadata=_meta("N of /dev/videoN, a path or a pipeline", check=_device_problem),
    )
    width: int = field(default=640, metadata=_meta("image width", lo=16, hi=8192, unit="px"))
    height: int = field(default=480, metadata=_meta("image height", lo=16, hi=8192, unit="px"))
    fps: float = field(default=60.0, metadata=_meta("frame rate", lo=1, hi=1000, unit="fps"))
    fourcc: str = field(
        default="", metadata=_meta("pixel format, e.g. MJPG", check=_fourcc_problem)
    )
    #: Manual exposure (V4L2); None leaves the camera's automatic exposure. Known, it
    #: also puts each frame's time at the middle of its exposure.
    exposure_us: float | None = field(
        default=None, metadata=_meta("manual exposure time", lo=1, hi=1_000_000, unit="µs")
    )
    gain: float | None = field(
        default=None, metadata=_meta("manual gain, in the device's units", lo=0, hi=100_000)
    )
    buffer_size: int = field(
        default=1, metadata=_meta("frames the V4L2 driver queues (1: the newest only)", lo=1, hi=32)
    )


#: FOURCCs of uncompressed frames (V4L2's and OpenCV's names).
_RAW_FOURCCS = {"YUYV", "YUY2", "UYVY", "GREY", "Y800", "Y8", "Y16", "NV12", "NV21", "RGB3",
                "BGR3", "BA81", "GBRG", "GRBG", "RGGB"}  # fmt: skip


def compressed_stream(camera: CameraConfig) -> bool:
    """Whether the camera's frames went through JPEG or a video codec: an OpenCV source
    unless it asks for a raw pixel format from a device (a file, a URL, an MJPG or unknown
    format are taken as compressed: the cheaper mistake); replay (PNG), sim and DepthAI
    (raw sensor frames) are not."""
    if camera.driver != CameraDriver.OPENCV or camera.opencv is None:
        return False
    o = camera.opencv
    device = isinstance(o.device, int) or str(o.device).startswith("/dev/")
    return not (device and o.fourcc.upper() in _RAW_FOURCCS)


#: DepthAI's board sockets (CAM_A: the colour sensor of an OAK-D, CAM_B/C: its mono pair).
DEPTHAI_SOCKETS = tuple(f"CAM_{c}" for c in "ABCDEFGHIJ")


def _socket_problem(v: str) -> str | None:
    return None if v in DEPTHAI_SOCKETS else f"one of CAM_A–CAM_J, got {_short(v)}"


def _oak_problem(v: str) -> str | None:
    ok = not any(c.isspace() for c in v)
    return None if ok else f"an OAK's id, name or IP address (empty: the first found), got {v!r}"


@dataclass(frozen=True, kw_only=True)
class DepthAIConfig:
    socket: str = field(
        default="CAM_A", metadata=_meta("the sensor's board socket", check=_socket_problem)
    )
    width: int = field(default=1280, metadata=_meta("image width", lo=16, hi=8192, unit="px"))
    height: int = field(default=800, metadata=_meta("image height", lo=16, hi=8192, unit="px"))
    fps: float = field(default=120.0, metadata=_meta("frame rate", lo=1, hi=1000, unit="fps"))
    mono: bool = field(default=False, metadata=_meta("grey (GRAY8) frames, else BGR"))
    exposure_us: int | None = field(
        default=None,
        metadata=_meta("manual exposure (default: auto)", lo=1, hi=1_000_000, unit="µs"),
    )
    iso: int | None = field(
        default=None, metadata=_meta("with exposure_us: the sensitivity (default 100)", lo=100,
                                     hi=1600),
    )  # fmt: skip
    device: str = field(
        default="", metadata=_meta("an OAK's id, name or IP (empty: the first)", check=_oak_problem)
    )


@dataclass(frozen=True, kw_only=True)
class SimCameraConfig:
    robot_host: str = field(
        default="127.0.0.1", metadata=_meta("the UR simulator's address", check=_host_problem)
    )
    fps: float = field(default=30.0, metadata=_meta("frame rate", lo=1, hi=200, unit="fps"))
    noise: float = field(
        default=2.0, metadata=_meta("image noise σ", lo=0, hi=50, unit="grey levels")
    )
    seed: int = field(default=0, metadata=_meta("background and noise seed", lo=0, hi=2**31))


@dataclass(frozen=True, kw_only=True)
class CameraConfig:
    name: str = field(metadata=_meta("the camera's name in the keys", check=_name_problem))
    driver: CameraDriver = field(metadata=_meta("replay, opencv, depthai or sim"))
    calibration: Path | None = field(
        default=None,
        metadata=_meta(
            "camera_info YAML (default for replay: the recording's; depthai: the device's)",
            check=_is_file,
        ),
    )
    replay: ReplayConfig | None = field(default=None, metadata=_meta("the replay settings"))
    opencv: OpenCVConfig | None = field(default=None, metadata=_meta("the opencv settings"))
    depthai: DepthAIConfig | None = field(default=None, metadata=_meta("the depthai settings"))
    sim: SimCameraConfig | None = field(default=None, metadata=_meta("the sim camera's settings"))


_DET = DetectorConfig()


def _tuning(name: str, doc: str, lo: float, hi: float, unit: str = "") -> Any:
    """A [marker.detector] key: DetectorConfig's own default (written only there)."""
    return field(default=getattr(_DET, name), metadata=_meta(doc, lo=lo, hi=hi, unit=unit))


@dataclass(frozen=True, kw_only=True)
class DetectorTuning:
    """Every limit that decides whether a frame gives a detection, and the edge
    projection's weights; tracker.detect.config.DetectorConfig documents each one."""

    mask_fraction: float = _tuning(
        "mask_fraction", "mark pixels' chroma, of the mark's", 0.05, 0.95
    )
    max_edge_width_px: float = _tuning(
        "max_edge_width_px", "widest 10–90 % edge ramp (blur)", 1, 20, "px"
    )
    max_residual_px: float = _tuning(
        "max_residual_px", "largest RMS of an edge's points to its line", 0.05, 5, "px"
    )
    max_vertex_sigma_px: float = _tuning(
        "max_vertex_sigma_px", "largest standard deviation of a vertex", 0.01, 5, "px"
    )
    min_coverage: float = _tuning("min_coverage", "scan lines giving an edge point", 0.1, 1)
    min_hit_fraction: float = _tuning(
        "min_hit_fraction", "scan lines crossing the level before a fit", 0.05, 1
    )
    outlier_rms: float = _tuning("outlier_rms", "outliers beyond this many RMS", 1, 10)
    min_outlier_px: float = _tuning("min_outlier_px", "... never closer than", 0.05, 5, "px")
    window_px: int = _tuning("window_px", "half-width of the scan window", 1, 8, "px")
    border_px: int = _tuning("border_px", "vertices this close to the border refused", 0, 50, "px")
    acquire_scale: int = _tuning("acquire_scale", "coarse mask downscaling", 1, 16)
    ambiguity_ratio: float = _tuning(
        "ambiguity_ratio", "a second triangle this good of the best: none", 0.1, 1
    )
    plate_consistency: float = _tuning(
        "plate_consistency", "darkest / brightest plate beside the edges", 0, 1
    )
    min_blob_fill: float = _tuning("min_blob_fill", "least fill of a blob's box", 0, 1)
    max_blob_fill: float = _tuning("max_blob_fill", "most fill of a blob's box", 0, 1)
    max_candidates: int = _tuning("max_candidates", "blobs scanned per acquisition", 1, 100)
    corner_margin: float = _tuning("corner_margin", "corner samples past the level", 0, 0.5)
    min_contrast_ratio: float = _tuning(
        "min_contrast_ratio", "weakest edge contrast, of the strongest", 0, 1
    )
    #: None: chosen by the camera (compressed_stream): low for JPEG/MJPG, 1 for raw frames.
    edge_chroma_weight: float | None = field(
        default=None,
        metadata=_meta("chroma against luma in the edge projection (default: by the camera)",
                       lo=0, hi=1),
    )  # fmt: skip
    edge_gain_invariance: float = _tuning(
        "edge_gain_invariance", "edge projection blind to the light's level (raw frames: 1)", 0, 1
    )


@dataclass(frozen=True, kw_only=True)
class MarkerConfig:
    points: tuple[tuple[float, float, float], ...] = field(
        default=tuple(map(tuple, TOOL_TRIANGLE.tolist())),
        metadata=_meta("P0, P1, P2 in the tool frame, m", problem=points_problem),
    )
    color_bgr: tuple[int, int, int] = field(
        default=MARK_BGR, metadata=_meta("the mark's colour", problem=bgr_problem)
    )
    mode: MarkerMode = field(default=MarkerMode.COLOR, metadata=_meta("color, or grey"))
    grey_polarity: GreyPolarity = field(
        default=GreyPolarity.DARK, metadata=_meta("grey mode: mark darker or brighter")
    )
    min_side_px: float = field(
        default=12.0, metadata=_meta("the smallest side detected", lo=4, hi=1000, unit="px")
    )
    front: tuple[float, float, float] = field(
        default=tuple(TOOL_FRONT.tolist()), metadata=_meta("the printed face's direction")
    )
    detector: DetectorTuning = field(
        default=DetectorTuning(), metadata=_meta("the detector's limits and weights")
    )

    def detector_config(self, compressed: bool = False) -> DetectorConfig:
        """The DetectorConfig for this mark, on a camera whose frames are JPEG-compressed
        or not (the edge projection's chroma weight, unless the config sets it)."""
        tuning = {f.name: getattr(self.detector, f.name) for f in fields(DetectorTuning)}
        if tuning["edge_chroma_weight"] is None:
            tuning["edge_chroma_weight"] = (
                COMPRESSED_CHROMA_WEIGHT if compressed else RAW_CHROMA_WEIGHT
            )
        return DetectorConfig(
            **tuning,
            color_bgr=self.color_bgr,
            mode=self.mode,
            grey_polarity=self.grey_polarity,
            model_points=self.points,
            front=self.front,
            min_side_px=self.min_side_px,
        )


@dataclass(frozen=True, kw_only=True)
class ExtrinsicsConfig:
    source: ExtrinsicsSource | None = field(
        default=None, metadata=_meta("default: recording for replay, else inline")
    )
    T_base_cam: np.ndarray | None = field(
        default=None, metadata=_meta("the camera in the base frame", problem=_rigid_problem)
    )
    T_tcp_tool: np.ndarray | None = field(
        default=None, metadata=_meta("the mark's frame on the TCP", problem=_rigid_problem)
    )


@dataclass(frozen=True, kw_only=True)
class PriorConfig:
    source: PriorSource | None = field(
        default=None, metadata=_meta("default: recording for replay, else none")
    )
    key: str | None = field(
        default=None,
        metadata=_meta("source zenoh: the key of the tracker.robot_pose/1 messages",
                       check=_key_expr_problem),
    )  # fmt: skip
    max_age_s: float = field(
        default=0.1,
        metadata=_meta("source zenoh: a pose older than this is never a prior", lo=0.005, hi=5,
                       unit="s"),
    )  # fmt: skip
    sigma_m: float = field(
        default=SelectionConfig.prior_sigma_m,
        metadata=_meta("the prior's σ on each position axis of the mark, in the camera "
                       "(arm accuracy + extrinsics + timing)", lo=1e-5, hi=0.1, unit="m"),
    )  # fmt: skip
    sigma_rad: float = field(
        default=SelectionConfig.prior_sigma_rad,
        metadata=_meta("the prior's σ about each rotation axis", lo=1e-5, hi=0.5, unit="rad"),
    )


@dataclass(frozen=True, kw_only=True)
class RobotConfig:
    driver: RobotDriver = field(default=RobotDriver.UR_RTDE, metadata=_meta("the interface"))
    host: str = field(
        default="127.0.0.1", metadata=_meta("the controller's address", check=_host_problem)
    )
    frequency_hz: float = field(
        default=500.0, metadata=_meta("TCP pose rate", lo=1, hi=1000, unit="Hz")
    )
    max_pose_age_s: float = field(
        default=0.1,
        metadata=_meta("a robot pose older than this is never a prior", lo=0.005, hi=5, unit="s"),
    )
    connect_timeout_s: float = field(
        default=5.0,
        metadata=_meta("how long to wait for the robot at start", lo=0.1, hi=120, unit="s"),
    )
    on_unreachable: Unreachable = field(
        default=Unreachable.EXIT, metadata=_meta("exit, or wait (start and report it lost)")
    )


@dataclass(frozen=True, kw_only=True)
class ZenohConfig:
    mode: ZenohMode = field(default=ZenohMode.PEER, metadata=_meta("peer, client or router"))
    listen: tuple[str, ...] = field(
        default=(DEFAULT_ENDPOINT,),
        metadata=_meta("endpoints to listen on", check=_endpoints(listen=True)),
    )
    connect: tuple[str, ...] = field(
        default=(), metadata=_meta("endpoints to connect to", check=_endpoints(listen=False))
    )
    multicast_scouting: bool = field(default=False, metadata=_meta("find peers by multicast"))
    key_prefix: str = field(
        default=DEFAULT_PREFIX, metadata=_meta("every key's first part", check=_key_expr_problem)
    )


@dataclass(frozen=True, kw_only=True)
class DaemonConfig:
    status_interval_s: float = field(
        default=2.0, metadata=_meta("time between status lines", lo=0.1, hi=3600, unit="s")
    )
    log_level: LogLevel = field(default=LogLevel.INFO, metadata=_meta("the lowest level logged"))
    stall_s: float = field(
        default=0.3,
        metadata=_meta("no pose for this long (or 4 frame intervals) withdraws the liveliness "
                       "token", lo=0.05, hi=60, unit="s"),
    )  # fmt: skip
    jit: bool = field(
        default=True,
        metadata=_meta("compile the hot paths with numba (false: the NumPy path; "
                       "TRACKER_JIT=0 also turns it off)"),
    )  # fmt: skip
    jit_cache_dir: Path | None = field(
        default=None,
        metadata=_meta("where the compiled kernels are kept (default: numba's own, or "
                       "NUMBA_CACHE_DIR)"),
    )  # fmt: skip


@dataclass(frozen=True, kw_only=True)
class ViewConfig:
    """The live view: a local web page with the overlaid camera image and the numbers."""

    enabled: bool = field(default=False, metadata=_meta("serve the live view page"))
    listen: str = field(
        default="127.0.0.1:8090",
        metadata=_meta("host:port of the page (0: any free port)", check=_listen_problem),
    )
    fps: float = field(
        default=15.0, metadata=_meta("overlaid frames sent per second", lo=1, hi=60, unit="fps")
    )
    jpeg_quality: int = field(
        default=80, metadata=_meta("JPEG quality of the sent frames", lo=10, hi=100)
    )

    @property
    def address(self) -> tuple[str, int]:
        """``listen`` as (host, port)."""
        host, _, port = self.listen.rpartition(":")
        return host, int(port)


class TriggerMode(_Choice):
    """What a trigger pulse is on its serial port (drivers.serial_trigger)."""

    BYTES = "bytes"  # each byte received
    CTS = "cts"  # a rising edge of CTS, polled
    DSR = "dsr"  # a rising edge of DSR, polled


def _port_problem(v: str) -> str | None:
    ok = v.startswith("/") and len(v) > 1 and not any(c.isspace() for c in v)
    return None if ok else f'a device path like "/dev/ttyUSB0", got {_short(v)}'


#: Bits on the line per frame of the serial sink: 96 bytes of start + 8 data + stop bits.
SERIAL_FRAME_BITS = 96 * 10


@dataclass(frozen=True, kw_only=True)
class SerialConfig:
    """``[serial]``: each pose as a binary frame on a serial port (docs/serial-protocol.md)."""

    enabled: bool = field(default=True, metadata=_meta("write the poses to the port"))
    port: str = field(metadata=_meta("the device, e.g. /dev/ttyUSB0", check=_port_problem))
    baud: int = field(default=115200, metadata=_meta("line speed", lo=300, hi=4_000_000,
                                                     unit="baud"))  # fmt: skip
    rate_hz: float = field(
        default=100.0,
        metadata=_meta("the most poses written per second (the newest wins)", lo=0.1, hi=2000,
                       unit="Hz"),
    )  # fmt: skip


@dataclass(frozen=True, kw_only=True)
class TriggerConfig:
    """``[trigger]``: external trigger pulses on a serial port, attached to the frames."""

    enabled: bool = field(default=True, metadata=_meta("read the trigger pulses"))
    port: str = field(metadata=_meta("the device, e.g. /dev/ttyUSB1", check=_port_problem))
    baud: int = field(default=115200, metadata=_meta("line speed", lo=300, hi=4_000_000,
                                                     unit="baud"))  # fmt: skip
    mode: TriggerMode = field(default=TriggerMode.BYTES, metadata=_meta("bytes, cts or dsr"))
    #: Shorter than a frame interval (checked against the camera's fps): 8 ms fits 120 fps.
    window_s: float = field(
        default=0.008,
        metadata=_meta("a frame's pulse is at most this long before its capture", lo=1e-4, hi=1,
                       unit="s"),
    )  # fmt: skip
    poll_hz: float = field(
        default=2000.0,
        metadata=_meta("cts/dsr: how often the line is read", lo=100, hi=10000, unit="Hz"),
    )


class Ros2Distro(_Choice):
    """The ROS 2 distro of the rmw_zenoh side (Humble is read, to be refused clearly)."""

    JAZZY = "jazzy"
    KILTED = "kilted"
    LYRICAL = "lyrical"
    ROLLING = "rolling"
    HUMBLE = "humble"


class Ros2Reliability(_Choice):
    RELIABLE = "reliable"
    BEST_EFFORT = "best_effort"


class Ros2PoseType(_Choice):
    POSE_WITH_COVARIANCE = "pose_with_covariance"  # geometry_msgs/msg/PoseWithCovarianceStamped
    POSE = "pose"  # geometry_msgs/msg/PoseStamped


#: ``{camera}`` in a ``[ros2]`` name or frame stands for the camera's name.
CAMERA_PLACEHOLDER = "{camera}"


@dataclass(frozen=True, kw_only=True)
class Ros2Config:
    """``[ros2]``: the pose and tf as ROS 2 topics over rmw_zenoh, no ROS needed here
    (docs/ros2.md). ``{camera}`` in a name or frame is the camera's name (- as _)."""

    enabled: bool = field(default=True, metadata=_meta("publish to ROS 2"))
    distro: Ros2Distro = field(
        default=Ros2Distro.JAZZY,
        metadata=_meta("the ROS side: jazzy (rmw_zenoh 0.2.5 or later), kilted, lyrical or "
                       "rolling (humble is refused: its keys carry no type hash)"),
    )  # fmt: skip
    domain_id: int = field(default=0, metadata=_meta("the ROS side's ROS_DOMAIN_ID", lo=0,
                                                     hi=232))  # fmt: skip
    mode: ZenohMode = field(
        default=ZenohMode.CLIENT,
        metadata=_meta("client (to the ROS host's rmw_zenohd) or peer"),
    )
    connect: tuple[str, ...] = field(
        default=("tcp/127.0.0.1:7447",),
        metadata=_meta("the ROS host's router, rmw_zenohd (it listens on port 7447)",
                       check=_endpoints(listen=False)),
    )  # fmt: skip
    listen: tuple[str, ...] = field(
        default=(), metadata=_meta("endpoints to listen on (peer mode)",
                                   check=_endpoints(listen=True))
    )  # fmt: skip
    namespace: str = field(default="/", metadata=_meta("the node's namespace (/: none)"))
    node_name: str = field(default="tracker_{camera}", metadata=_meta("the node's name"))
    pose_topic: str = field(
        default="tracker/{camera}/pose",
        metadata=_meta("the pose's topic, relative to the namespace or absolute"),
    )
    pose_type: Ros2PoseType = field(
        default=Ros2PoseType.POSE_WITH_COVARIANCE,
        metadata=_meta("pose_with_covariance (PoseWithCovarianceStamped) or pose (PoseStamped)"),
    )
    reliability: Ros2Reliability = field(
        default=Ros2Reliability.RELIABLE,
        metadata=_meta("the pose topic's: reliable or best_effort"),
    )
    depth: int = field(default=10, metadata=_meta("the pose topic's history depth", lo=1,
                                                  hi=10000))  # fmt: skip
    base_frame: str = field(default="base", metadata=_meta("the robot base's tf frame"))
    camera_frame: str = field(
        default="{camera}_optical_frame", metadata=_meta("the camera's tf frame (optical axes)")
    )
    tool_frame: str = field(default="tracker_tool", metadata=_meta("the mark's tool tf frame"))
    tf: bool = field(default=True, metadata=_meta("base (or camera) → tool on /tf, per pose"))
    tf_static: bool = field(
        default=True, metadata=_meta("base → camera on /tf_static (when T_base_cam is known)")
    )

    def resolved(self, camera: str) -> Ros2Config:
        """With ``{camera}`` replaced by ``camera`` (its - as _ in ROS names)."""
        ros_name = camera.replace("-", "_")
        sub = {k: getattr(self, k).replace(CAMERA_PLACEHOLDER, ros_name)
               for k in ("namespace", "node_name", "pose_topic")}  # fmt: skip
        sub |= {k: getattr(self, k).replace(CAMERA_PLACEHOLDER, camera)
                for k in ("base_frame", "camera_frame", "tool_frame")}  # fmt: skip
        return replace(self, **sub)

    def settings(self) -> Ros2Settings:
        """What the sink publishes (of a :meth:`resolved` config)."""
        pose_type = (POSE_STAMPED if self.pose_type == Ros2PoseType.POSE
                     else POSE_WITH_COVARIANCE_STAMPED)  # fmt: skip
        rel = (Reliability.BEST_EFFORT if self.reliability == Ros2Reliability.BEST_EFFORT
               else Reliability.RELIABLE)  # fmt: skip
        return Ros2Settings(
            distro=str(self.distro), domain_id=self.domain_id, namespace=self.namespace,
            node_name=self.node_name, pose_topic=self.pose_topic, pose_type=pose_type,
            pose_qos=Qos(rel, depth=self.depth), base_frame=self.base_frame,
            camera_frame=self.camera_frame, tool_frame=self.tool_frame, tf=self.tf,
            tf_static=self.tf_static,
        )  # fmt: skip


@dataclass(frozen=True)
class ServoConfig:
    """``[servo]``: streaming corrections to the arm (`tracker servo`). ``law`` and
    ``limits`` are the core's own records (:class:`tracker.servo.law.LawConfig`,
    :class:`tracker.servo.safety.SafetyLimits`), read key by key; ``[servo.target]`` is
    read by :mod:`tracker.app.servo_config`."""

    mode: ServoMode = field(
        default=ServoMode.SPEED, metadata=_meta("speed (speedL, a twist) or servo (servoL)")
    )
    frequency_hz: float | None = field(
        default=None,
        metadata=_meta("the command rate (default the controller's)", lo=10, hi=1000, unit="Hz"),
    )
    watchdog_hz: float = field(
        default=10.0,
        metadata=_meta(
            "the RTDE watchdog (the arm stops by itself 1/this after the servo dies)",
            lo=1,
            hi=500,
            unit="Hz",
        ),
    )
    lookahead_s: float = field(
        default=0.1, metadata=_meta("servoL's lookahead", lo=0.03, hi=0.2, unit="s")
    )
    gain: float = field(default=300.0, metadata=_meta("servoL's gain", lo=100, hi=2000))
    nice: int = field(
        default=-10,
        metadata=_meta("the streaming process's niceness (below 0 needs root)", lo=-20, hi=19),
    )
    law: LawConfig = field(default=LawConfig(), metadata=_meta("the servo law's gains and limits"))
    limits: SafetyLimits = field(
        default=SafetyLimits(), metadata=_meta("the safety gate's limits and workspace box")
    )


@dataclass(frozen=True, kw_only=True)
class ConfigFile:
    """The file's tables as read, before the defaults that depend on the driver."""

    camera: CameraConfig = field(metadata=_meta("the camera"))
    marker: MarkerConfig = field(metadata=_meta("the mark"))
    extrinsics: ExtrinsicsConfig = field(
        default=ExtrinsicsConfig(), metadata=_meta("the camera and the mark in the robot's frames")
    )
    prior: PriorConfig = field(default=PriorConfig(), metadata=_meta("the robot pose's source"))
    robot: RobotConfig | None = field(default=None, metadata=_meta("the arm"))
    zenoh: ZenohConfig = field(default=ZenohConfig(), metadata=_meta("the Zenoh session"))
    daemon: DaemonConfig = field(default=DaemonConfig(), metadata=_meta("the daemon"))
    view: ViewConfig = field(default=ViewConfig(), metadata=_meta("the live view page"))
    servo: ServoConfig | None = field(default=None, metadata=_meta("streaming to the arm"))
    serial: SerialConfig | None = field(default=None, metadata=_meta("poses on a serial port"))
    trigger: TriggerConfig | None = field(
        default=None, metadata=_meta("trigger pulses from a serial port")
    )
    ros2: Ros2Config | None = field(default=None, metadata=_meta("ROS 2 topics over rmw_zenoh"))


@dataclass(frozen=True, kw_only=True)
class Config:
    """A validated config, as the daemon uses it."""

    path: Path
    camera: CameraConfig
    marker: MarkerConfig
    extrinsics_source: ExtrinsicsSource
    T_base_cam: np.ndarray | None
    T_tcp_tool: np.ndarray | None
    prior: PriorSource
    #: prior.source = zenoh: the key, and the oldest pose (s) still used.
    prior_key: str | None
    prior_max_age_s: float
    #: How the pose is chosen and fused: the prior's σ from ``[prior]``.
    selection: SelectionConfig = field(default_factory=SelectionConfig)
    zenoh: ZenohConfig
    status_interval_s: float
    log_level: LogLevel
    robot: RobotConfig | None
    view: ViewConfig = ViewConfig()
    stall_s: float = 0.3
    #: ``[daemon] jit``, ``jit_cache_dir``: numba for the hot paths (tracker.jit).
    jit: bool = True
    jit_cache_dir: Path | None = None
    servo: ServoConfig | None = None
    #: ``[servo.target]`` as read (tracker.app.servo_config), or None.
    servo_target: Any = None
    #: ``[serial]`` and ``[trigger]`` when given and enabled, else None.
    serial: SerialConfig | None = None
    trigger: TriggerConfig | None = None
    #: ``[ros2]`` when given and enabled, ``{camera}`` resolved, else None.
    ros2: Ros2Config | None = None


#: Keys that were renamed: the unknown-key error names the new one.
_RENAMED = {"robot.frequency": "frequency_hz"}
_NAMES = {
    bool: "true or false",
    int: "an integer",
    float: "a number",
    str: "a string",
    Path: "a path",
}
_PLURALS = {int: "integers", float: "numbers", str: "strings"}


def _name(tp: Any) -> str:
    """What a value of type ``tp`` looks like in TOML, for messages."""
    if get_origin(tp) is tuple:
        args = get_args(tp)
        count = "" if args[-1] is Ellipsis else f"{len(args)} "
        return f"a list of {count}{_PLURALS[args[0]]}"
    if isinstance(tp, type) and issubclass(tp, StrEnum):
        return f"one of {', '.join(tp)}"
    return _NAMES[tp]


@cache
def _hints(cls: type) -> dict[str, Any]:
    return get_type_hints(cls)


class _Expected(Exception):
    """A TOML value of the wrong type: what was expected, and the value."""


class _Reader:
    """Reads tables into the dataclasses above, naming ``src`` and the key in every error."""

    def __init__(self, src: str, base: Path) -> None:
        self.src, self.base = src, base

    def err(self, key: str, what: str) -> InputError:
        return InputError(f"{self.src}: {key}: {what}")

    def table(self, cls: type, table: Any, where: str) -> Any:
        """An instance of the dataclass ``cls`` from the TOML table at ``where``."""
        if not isinstance(table, dict):
            raise self.err(where, "expected a table")
        known = {f.name: f for f in fields(cls)}
        for key in table:
            if key not in known:
                # A quoted TOML key can hold anything, a newline too: quote it back.
                bare = re.fullmatch(r"[A-Za-z0-9_-]{1,64}", key)
                shown = key if bare else _short(key)
                path = f"{where}.{shown}" if where else shown
                new = _RENAMED.get(path)
                what = "unknown section" if not where else "unknown key"
                raise self.err(path, what + (f" (now {new})" if new else ""))
        kw = {}
        for f in known.values():
            path = f"{where}.{f.name}" if where else f.name
            # The core's records (the servo law's, the gate's) carry a doc and a range
            # only: their own checks are the rest.
            meta = {**_meta(f.name), **f.metadata}
            if f.name in table:
                kw[f.name] = self.key(_hints(cls)[f.name], meta, table[f.name], path)
            elif f.default is MISSING and f.default_factory is MISSING:
                raise self.err(path, "missing section" if not where else f"missing ({meta['doc']})")
        try:
            return cls(**kw)
        except ValueError as e:  # a record's own rule between its values (min < max)
            raise self.err(where or "config", str(e)) from None

    def key(self, tp: Any, meta: Any, raw: Any, path: str) -> Any:
        """The value of one key: its type, then its range and checks from ``meta``."""
        if meta["problem"] is not None and (p := meta["problem"](raw)) is not None:
            raise self.err(path, p)
        try:
            value = self.value(tp, raw, path)
        except _Expected as e:
            raise self.err(path, f"expected {e.args[0]}, got {_short(e.args[1])}") from None
        lo, hi, unit = meta["lo"], meta["hi"], meta["unit"]
        if lo is not None and not lo <= value <= hi:
            raise self.err(
                path, f"expected {lo}–{hi}{' ' + unit if unit else ''}, got {_short(raw)}"
            )
        if meta["check"] is not None and (p := meta["check"](value)) is not None:
            raise self.err(path, p)
        return value

    def value(self, tp: Any, v: Any, path: str) -> Any:
        """``v`` as a ``tp``: the type follows the annotation, nested tables included."""
        if is_dataclass(tp):
            return self.table(tp, v, path)
        origin, args = get_origin(tp), get_args(tp)
        if origin is types.UnionType:
            kinds = [a for a in args if a is not type(None)]  # TOML has no null
            for kind in kinds:
                try:
                    return self.value(kind, v, path)
                except _Expected:
                    pass
            raise _Expected(" or ".join(map(_name, kinds)), v)
        if origin is tuple:
            if not isinstance(v, list):
                raise _Expected(_name(tp), v)
            kinds = args[:1] * len(v) if args[-1] is Ellipsis else args
            if len(kinds) != len(v):
                raise _Expected(_name(tp), v)
            return tuple(self.value(k, x, path) for k, x in zip(kinds, v, strict=True))
        return _scalar(tp, v, self.base)


def _scalar(tp: Any, v: Any, base: Path) -> Any:
    """``v`` as one value of type ``tp``; a relative path is taken from ``base``."""
    if tp is np.ndarray:  # a field whose ``problem`` has checked it
        return np.array(v, dtype=np.float64)
    if tp is float:
        if not isinstance(v, int | float) or isinstance(v, bool):
            raise _Expected(_name(tp), v)
        try:
            x = float(v)
        except OverflowError:  # an integer beyond any float
            raise _Expected("a finite number", v) from None
        if not math.isfinite(x):
            raise _Expected("a finite number", v)
        return x
    if tp is bool or tp is int:
        ok = isinstance(v, tp) and (tp is bool or not isinstance(v, bool))
    else:  # str, Path or a choice
        ok = isinstance(v, str) and (tp in (str, Path) or v in list(tp))
    if not ok:
        raise _Expected(_name(tp), v)
    return (base / v).resolve() if tp is Path else tp(v)


def _bad(cfg: Config, key: str, what: str) -> InputError:
    return InputError(f"{cfg.path}: {key}: {what}")


def _check(cfg: Config) -> None:
    """The rules between keys (each key alone is checked as it is read)."""
    _check_camera_and_marker(cfg)
    _check_extrinsics_and_prior(cfg)
    _check_sim_camera(cfg)
    try:
        cfg.marker.detector_config()  # the rules between the detector's keys (min < max)
    except ValueError as e:
        raise _bad(cfg, "marker.detector", str(e).removeprefix("detector ")) from None
    _check_servo(cfg)
    if cfg.zenoh.mode == ZenohMode.CLIENT and not cfg.zenoh.connect:
        raise _bad(cfg, "zenoh.connect", "missing (client mode needs a router to connect to)")
    _check_serial(cfg)
    _check_ros2(cfg)


def _check_ros2(cfg: Config) -> None:
    """The ROS side is one this sink can speak to; names ROS accepts; a session of its
    own (rmw_zenohd's port 7447 is also zenoh.listen's default)."""
    r = cfg.ros2
    if r is None:
        return
    if (p := distro_problem(str(r.distro))) is not None:
        raise _bad(cfg, "ros2.distro", p)
    if r.mode == ZenohMode.ROUTER:
        raise _bad(cfg, "ros2.mode", "client (to the ROS host's rmw_zenohd) or peer, not router")
    if r.mode == ZenohMode.CLIENT and not r.connect:
        raise _bad(cfg, "ros2.connect", "missing (client mode needs the ROS host's router)")
    if not r.namespace.startswith("/"):
        raise _bad(cfg, "ros2.namespace", f"{r.namespace!r}: absolute (starts with /)")
    if (p := name_problem(r.namespace, "namespace")) is not None:
        raise _bad(cfg, "ros2.namespace", p)
    checks = (("node_name", node_name_problem(r.node_name)),
              ("pose_topic", name_problem(r.pose_topic, "topic")),
              *((k, frame_id_problem(getattr(r, k)))
                for k in ("base_frame", "camera_frame", "tool_frame")))  # fmt: skip
    for key, p in checks:
        if p is not None:
            raise _bad(cfg, f"ros2.{key}", p)
    for e in r.connect + r.listen:
        if e in cfg.zenoh.listen:
            key = "ros2.connect" if e in r.connect else "ros2.listen"
            raise _bad(cfg, key, f"{e} is zenoh.listen too (the tracker's own session): move "
                       "zenoh.listen (e.g. to tcp/127.0.0.1:7448) when rmw_zenohd runs on this "
                       "host")  # fmt: skip


def _check_serial(cfg: Config) -> None:
    """The serial line carries the configured rate; the trigger has a port of its own."""
    se, tr = cfg.serial, cfg.trigger
    if se is not None and (need := se.rate_hz * SERIAL_FRAME_BITS) > se.baud:
        raise _bad(cfg, "serial.rate_hz", f"{se.rate_hz:g} poses/s of 96 bytes need "
                   f"{need:.0f} baud, serial.baud is {se.baud}")  # fmt: skip
    if se is not None and tr is not None and os.path.realpath(se.port) == os.path.realpath(tr.port):
        raise _bad(cfg, "trigger.port", f"{tr.port} is serial.port too: give the trigger a "
                   "port of its own")  # fmt: skip
    # A window as long as a frame interval can hand a frame the pulse of the one before
    # it (that one dropped in the mailbox, its own pulse lost on the line).
    cam = cfg.camera
    rate = {"opencv": cam.opencv, "depthai": cam.depthai}.get(str(cam.driver))
    if tr is not None and rate is not None and tr.window_s >= 1.0 / rate.fps:
        raise _bad(cfg, "trigger.window_s", f"{tr.window_s:g} s is not shorter than a frame "
                   f"at camera.{cam.driver}.fps = {rate.fps:g} ({1e3 / rate.fps:.1f} ms): a "
                   "frame could take the previous frame's pulse")  # fmt: skip


def _check_camera_and_marker(cfg: Config) -> None:
    cam, m = cfg.camera, cfg.marker
    if cam.driver == CameraDriver.REPLAY:
        if cam.replay is None:
            raise _bad(cfg, "camera.replay", "missing (driver is replay)")
        if not (cam.replay.path / "recording.json").is_file():
            raise _bad(cfg, "camera.replay.path", f"{cam.replay.path}: no recording there")
    elif cam.calibration is None and cam.driver != CameraDriver.DEPTHAI:  # the device has one
        raise _bad(
            cfg, "camera.calibration", f"missing (a camera_info YAML is needed for {cam.driver})"
        )
    if cam.driver == CameraDriver.DEPTHAI:
        _check_depthai(cfg)
    try:
        front_orientation(m.points, m.front)
    except ValueError as e:
        raise _bad(
            cfg, "marker.front", f"the printed face's direction in the tool frame: {e}"
        ) from None
    if m.mode == MarkerMode.COLOR and (p := bgr_problem(m.color_bgr, chromatic=True)):
        raise _bad(cfg, "marker.color_bgr", f'{p}: use mode = "grey"')


def _check_depthai(cfg: Config) -> None:
    d = cfg.camera.depthai
    if d.iso is not None and d.exposure_us is None:
        raise _bad(cfg, "camera.depthai.iso", "given without exposure_us (auto exposure sets both)")
    frame_us = 1e6 / d.fps
    if d.exposure_us is not None and d.exposure_us > frame_us:
        raise _bad(cfg, "camera.depthai.exposure_us", f"{d.exposure_us} µs is longer than a "
                   f"frame at {d.fps:g} fps ({frame_us:.0f} µs)")  # fmt: skip
    if d.mono and cfg.marker.mode == MarkerMode.COLOR:
        raise _bad(cfg, "camera.depthai.mono", 'grey frames, but marker.mode is "color" '
                   '(set marker.mode = "grey")')  # fmt: skip


def _check_servo(cfg: Config) -> None:
    if cfg.servo is None:
        return
    if cfg.robot is None:
        raise _bad(cfg, "robot", "missing section ([servo] streams to the arm it names)")
    if cfg.camera.driver == CameraDriver.REPLAY:
        raise _bad(cfg, "servo", "needs a live camera: a replay cannot see the arm move")
    if cfg.extrinsics_source != ExtrinsicsSource.INLINE or cfg.T_tcp_tool is None:
        raise _bad(
            cfg, "servo", 'needs extrinsics.source = "inline" with T_base_cam and T_tcp_tool '
            "(vision in the base frame, and the mark on the TCP)"
        )  # fmt: skip
    _check_servo_limits(cfg)


def _check_servo_limits(cfg: Config) -> None:
    """The law works inside the gate's limits (else the gate would stop every motion)."""
    law, lim = cfg.servo.law, cfg.servo.limits
    for key, unit in (("v_max", "m/s"), ("w_max", "rad/s"), ("a_max", "m/s²"),
                      ("alpha_max", "rad/s²")):  # fmt: skip
        if getattr(law, key) > getattr(lim, key):
            raise _bad(cfg, f"servo.law.{key}", f"{getattr(law, key):g} {unit} is over "
                       f"servo.limits.{key} {getattr(lim, key):g} {unit}")  # fmt: skip
    acc, bound = max(law.a_max, law.alpha_max), min(lim.a_max, lim.alpha_max)
    if acc > bound:
        raise _bad(cfg, "servo.law", f"speedL's one acceleration (the larger of a_max and "
                   f"alpha_max, {acc:g}) is over the gate's (the smaller of servo.limits' "
                   f"a_max and alpha_max, {bound:g})")  # fmt: skip
    if lim.stop_deceleration > lim.alpha_max:
        raise _bad(cfg, "servo.limits.stop_deceleration", f"{lim.stop_deceleration:g} is over "
                   f"alpha_max {lim.alpha_max:g}: a stop's one deceleration brakes the "
                   "rotation too")  # fmt: skip
    if lim.horizon_s < 1.0 / cfg.servo.watchdog_hz:
        raise _bad(cfg, "servo.limits.horizon_s", f"{lim.horizon_s:g} s is shorter than the "
                   f"RTDE watchdog's 1/{cfg.servo.watchdog_hz:g} Hz: the box check would "
                   "not cover the time the arm goes on alone")  # fmt: skip


def _check_sim_camera(cfg: Config) -> None:
    if cfg.camera.driver != CameraDriver.SIM:
        return
    if cfg.extrinsics_source != ExtrinsicsSource.INLINE or cfg.T_tcp_tool is None:
        raise _bad(
            cfg, "camera.driver", 'sim renders the mark at the simulated TCP: it needs '
            'extrinsics.source = "inline" with T_base_cam and T_tcp_tool'
        )  # fmt: skip


def _check_extrinsics_and_prior(cfg: Config) -> None:
    ext, prior = cfg.extrinsics_source, cfg.prior
    replay = cfg.camera.driver == CameraDriver.REPLAY
    if ext == ExtrinsicsSource.RECORDING and not replay:
        raise _bad(cfg, "extrinsics.source", 'recording only with camera.driver = "replay"')
    if ext == ExtrinsicsSource.INLINE and cfg.T_base_cam is None:
        raise _bad(cfg, "extrinsics.T_base_cam", "missing (source is inline)")
    for key in ("T_base_cam", "T_tcp_tool"):
        if ext != ExtrinsicsSource.INLINE and getattr(cfg, key) is not None:
            raise _bad(
                cfg, f"extrinsics.{key}", f'given, but source is "{ext}" (set source = "inline")'
            )
    if prior == PriorSource.RECORDING and not replay:
        raise _bad(cfg, "prior.source", 'recording only with camera.driver = "replay"')
    if prior != PriorSource.NONE and ext == ExtrinsicsSource.NONE:
        raise _bad(
            cfg, "prior.source", f'"{prior}" needs the extrinsics (extrinsics.source is "none")'
        )
    if prior != PriorSource.NONE and ext == ExtrinsicsSource.INLINE and cfg.T_tcp_tool is None:
        raise _bad(
            cfg, "prior.source", f'"{prior}" needs extrinsics.T_tcp_tool (the mark on the TCP)'
        )
    if prior == PriorSource.ROBOT and cfg.robot is None:
        raise _bad(cfg, "robot", "missing section (prior.source is robot)")
    if prior == PriorSource.ZENOH and not cfg.prior_key:
        raise _bad(cfg, "prior.key", "missing (prior.source is zenoh)")
    if prior != PriorSource.ZENOH and cfg.prior_key:
        raise _bad(cfg, "prior.key", f'given, but source is "{prior}" (set source = "zenoh")')


#: A config is a page of text; anything this large is some other file (or /dev/zero).
MAX_CONFIG_BYTES = 1 << 20


def load(path: str | Path) -> Config:
    """Read and validate a config file."""
    path = Path(path)
    try:
        with path.open("rb") as fh:
            data = fh.read(MAX_CONFIG_BYTES + 1)
        if len(data) > MAX_CONFIG_BYTES:
            raise InputError(f"{path}: larger than {MAX_CONFIG_BYTES >> 20} MiB: not a config")
        doc = tomllib.loads(data.decode("utf-8"))
    except FileNotFoundError:
        raise InputError(f"{path}: file not found") from None
    except UnicodeDecodeError as e:
        raise InputError(f"{path}: not UTF-8 text (byte {e.start})") from None
    except OSError as e:
        raise InputError(f"{path}: cannot read ({e.__class__.__name__})") from None
    except tomllib.TOMLDecodeError as e:
        raise InputError(f"{path}: not valid TOML ({e})") from None
    except RecursionError:  # tomllib recurses into nested arrays and tables
        raise InputError(f"{path}: not valid TOML (nested too deep)") from None
    # [servo.target] has its own reader (its shape depends on where the target comes from).
    servo_doc = doc.get("servo")
    target_doc = servo_doc.pop("target", None) if isinstance(servo_doc, dict) else None
    f: ConfigFile = _Reader(str(path), path.resolve().parent).table(ConfigFile, doc, "")
    servo_target = None
    if target_doc is not None:
        from tracker.app.servo_config import parse_servo_target

        servo_target = parse_servo_target(target_doc, str(path), path.resolve().parent)
    cam = f.camera
    replay = cam.driver == CameraDriver.REPLAY
    # A camera driver without its table runs on that table's defaults.
    if cam.driver == CameraDriver.OPENCV and cam.opencv is None:
        cam = replace(cam, opencv=OpenCVConfig())
    if cam.opencv is not None:
        device = _device_path(cam.opencv.device, path.resolve().parent)
        cam = replace(cam, opencv=replace(cam.opencv, device=device))
    if cam.driver == CameraDriver.DEPTHAI and cam.depthai is None:
        cam = replace(cam, depthai=DepthAIConfig())
    if cam.driver == CameraDriver.SIM and cam.sim is None:
        cam = replace(cam, sim=SimCameraConfig())
    cfg = Config(
        path=path,
        camera=cam,
        marker=f.marker,
        extrinsics_source=f.extrinsics.source
        or (ExtrinsicsSource.RECORDING if replay else ExtrinsicsSource.INLINE),
        T_base_cam=f.extrinsics.T_base_cam,
        T_tcp_tool=f.extrinsics.T_tcp_tool,
        prior=f.prior.source or (PriorSource.RECORDING if replay else PriorSource.NONE),
        prior_key=f.prior.key,
        prior_max_age_s=f.prior.max_age_s,
        selection=SelectionConfig(prior_sigma_m=f.prior.sigma_m, prior_sigma_rad=f.prior.sigma_rad),
        zenoh=f.zenoh,
        status_interval_s=f.daemon.status_interval_s,
        log_level=f.daemon.log_level,
        stall_s=f.daemon.stall_s,
        jit=f.daemon.jit,
        jit_cache_dir=f.daemon.jit_cache_dir,
        robot=f.robot,
        view=f.view,
        servo=f.servo,
        servo_target=servo_target,
        serial=f.serial if f.serial is not None and f.serial.enabled else None,
        trigger=f.trigger if f.trigger is not None and f.trigger.enabled else None,
        ros2=f.ros2.resolved(cam.name) if f.ros2 is not None and f.ros2.enabled else None,
    )
    _check(cfg)
    return cfg
