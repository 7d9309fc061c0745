"""`tracker fuse --config PATH`: one pose for a rig of several cameras, each run by its
own `tracker run` daemon (on this host or others), joined over Zenoh (issue 18).

The node subscribes to every camera's ``<p>/<cam>/pose`` (and ``/status``), pairs the
frames captured together (:class:`tracker.fusion.CaptureMatcher`), fuses them
(:func:`tracker.fusion.fuse`: the vertices triangulated and the pose refined in every
view; one camera alone: its own result) and publishes ``<p>/<rig>/pose`` as a
``tracker.pose/1`` message with ``camera`` = the rig, in the rig's reference frame
(camera 0's: ``T_cam_tool`` is the tool in camera 0, ``T_base_tool`` when camera 0's
daemon knows its extrinsics or ``fuse.T_base_ref`` is given), with its own status,
liveliness token and ``pose/latest`` / ``calibration`` queryables, like a daemon's.

Clocks (``fuse.clock``), said plainly:

- ``monotonic`` (default): every daemon runs on the fusion node's host, so their
  ``t_capture_ns`` are all ``time.monotonic_ns()`` of one kernel clock and are compared
  as they are. The fused message's ``t_capture_ns`` is the mean of the members', on that
  same clock.
- ``unix``: the daemons run on hosts whose wall clocks are kept together by chrony or
  PTP (assumed, not checked: the pairing is as good as their agreement, which must stay
  well inside ``tolerance_ms``). Each daemon's ``tracker.status/1`` carries ``t_ns``
  (its monotonic clock) and ``time_unix_ns`` read together; the node maps each run's
  ``t_capture_ns`` onto wall time by that offset (the newest status of the run) and
  pairs there. Frames of a run whose status has not yet come cannot be placed and are
  counted as ``unaligned`` (the first status interval). The fused ``t_capture_ns`` is
  on the node's own monotonic clock (the wall time mapped back by the node's offset).

Zenoh timestamps are not used: in peer mode they are send times, not capture times.
"""

from __future__ import annotations

import contextlib
import functools
import logging
import queue
import threading
import time
import tomllib
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from tracker import camera_info
from tracker.app.config import (
    MAX_CONFIG_BYTES,
    ZenohConfig,
    _is_file,
    _meta,
    _name_problem,
    _Reader,
    _rigid_problem,
    zenoh_open_problem,
)
from tracker.camera import CameraModel
from tracker.errors import InputError
from tracker.fusion import (
    CameraFrame,
    CaptureMatcher,
    FusionSettings,
    WallClockAlignment,
    frame_from_result,
    fuse,
)
from tracker.pipeline import PoseResult, SelectionConfig
from tracker.schema import (
    Pose,
    Status,
    decode,
    encode,
    keys,
    listed,
    new_run_id,
    pose_from_payload,
    pose_message,
    status_header,
    validate_status,
)
from tracker.triangulation import View

log = logging.getLogger("tracker.fuse")
_SEL = SelectionConfig()


#: ``fuse.clock``: how the daemons' capture times are compared (module docstring).
CLOCKS = ("monotonic", "unix")


def _clock_problem(v: str) -> str | None:
    return None if v in CLOCKS else f"one of {', '.join(CLOCKS)}, got {v!r}"


@dataclass(frozen=True, kw_only=True)
class FuseCamera:
    name: str = field(metadata=_meta("the daemon's camera.name", check=_name_problem))
    T_ref_cam: np.ndarray | None = field(
        default=None,
        metadata=_meta("the camera in the rig's reference frame (default: identity, or "
                       "fuse.stereo's T_cam0_cam1 for the second camera)",
                       problem=_rigid_problem),
    )  # fmt: skip
    calibration: Path | None = field(
        default=None,
        metadata=_meta("camera_info YAML (default: the daemon's calibration queryable)",
                       check=_is_file),
    )  # fmt: skip
    daemon: Path | None = field(
        default=None,
        metadata=_meta("a `tracker run` config this node runs itself, in its own process "
                       "(one process driving the cameras: their results reach the fusion "
                       "without Zenoh; the daemon still publishes its own poses)",
                       check=_is_file),
    )  # fmt: skip


@dataclass(frozen=True, kw_only=True)
class FuseSection:
    rig: str = field(metadata=_meta("the rig's name: poses on <p>/<rig>/pose",
                                    check=_name_problem))  # fmt: skip
    cameras: tuple[FuseCamera, ...] = field(
        metadata=_meta("[[fuse.cameras]]: two or more; the first is the reference")
    )
    stereo: Path | None = field(
        default=None,
        metadata=_meta("the [stereo] file of `tracker calibrate stereo`: T_cam0_cam1 places "
                       "the second camera", check=_is_file),
    )  # fmt: skip
    T_base_ref: np.ndarray | None = field(
        default=None,
        metadata=_meta("the reference frame in the robot base (default: camera 0's "
                       "daemon's T_base_cam, if any)", problem=_rigid_problem),
    )  # fmt: skip
    clock: str = field(default="monotonic", metadata=_meta("monotonic (one host) or unix "
                       "(hosts kept together by chrony/PTP)", check=_clock_problem))  # fmt: skip
    tolerance_ms: float = field(
        default=2.0,
        metadata=_meta("frames this close in capture time are one capture", lo=0.01, hi=1000,
                       unit="ms"),
    )  # fmt: skip
    wait_ms: float = field(
        default=50.0,
        metadata=_meta("publish with the cameras that came after this long", lo=1, hi=5000,
                       unit="ms"),
    )  # fmt: skip
    connect_timeout_s: float = field(
        default=10.0,
        metadata=_meta("how long to wait for each daemon's calibration at start", lo=0.1,
                       hi=600, unit="s"),
    )  # fmt: skip
    status_interval_s: float = field(
        default=2.0, metadata=_meta("time between status messages", lo=0.1, hi=3600, unit="s")
    )
    max_sigma_position_m: float = field(
        default=_SEL.max_sigma_position_m,
        metadata=_meta("degraded above this σ of position", lo=1e-6, hi=1, unit="m"),
    )
    max_sigma_rotation_rad: float = field(
        default=_SEL.max_sigma_rotation_rad,
        metadata=_meta("degraded above this σ of rotation", lo=1e-6, hi=1, unit="rad"),
    )
    sigma_px: float = field(
        default=0.5,
        metadata=_meta("vertex σ of a camera whose poses carry no vertex_cov_px", lo=0.01,
                       hi=50, unit="px"),
    )  # fmt: skip


@dataclass(frozen=True, kw_only=True)
class FuseFile:
    fuse: FuseSection = field(metadata=_meta("the rig"))
    zenoh: ZenohConfig = field(
        default=ZenohConfig(listen=()), metadata=_meta("the node's Zenoh session")
    )


@dataclass(frozen=True)
class FuseConfig:
    """A validated fuse config: the section, the Zenoh session, each camera's
    T_ref_cam (4, 4) resolved, the source path."""

    path: Path
    fuse: FuseSection
    zenoh: ZenohConfig
    T_ref_cams: tuple[np.ndarray, ...]


def load_fuse_config(path: str | Path) -> FuseConfig:
    """Read and validate a fuse config (InputError naming ``<file>: <key>: <what>``)."""
    path = Path(path)
    try:
        data = path.read_bytes()[: MAX_CONFIG_BYTES + 1]
        doc = tomllib.loads(data.decode("utf-8"))
    except FileNotFoundError:
        raise InputError(f"{path}: file not found") from None
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as e:
        raise InputError(f"{path}: not a readable TOML file ({e.__class__.__name__})") from None
    cams = doc.get("fuse", {}).get("cameras") if isinstance(doc.get("fuse"), dict) else None
    if cams is not None and not (isinstance(cams, list) and all(isinstance(c, dict) for c in cams)):
        raise InputError(f"{path}: fuse.cameras: expected [[fuse.cameras]] tables")
    f: FuseFile = _Reader(str(path), path.resolve().parent).table(FuseFile, doc, "")
    s = f.fuse
    if len(s.cameras) < 2:
        raise InputError(f"{path}: fuse.cameras: {len(s.cameras)} given, need at least 2")
    names = [c.name for c in s.cameras]
    if len(set(names)) != len(names) or s.rig in names:
        raise InputError(f"{path}: fuse.cameras: names must differ from each other and the rig")
    Ts = [np.eye(4) if c.T_ref_cam is None else c.T_ref_cam for c in s.cameras]
    for i, c in enumerate(s.cameras):
        if c.daemon is not None and c.calibration is not None:
            raise InputError(
                f"{path}: fuse.cameras[{i}]: daemon and calibration given (the daemon's "
                "config holds its calibration)"
            )
    if s.stereo is not None:
        if s.cameras[1].T_ref_cam is not None:
            raise InputError(f"{path}: fuse.stereo: given with cameras[1].T_ref_cam (one or other)")
        Ts[1] = _stereo_pose(s.stereo)
    return FuseConfig(path, s, f.zenoh, tuple(Ts))


def _stereo_pose(p: Path) -> np.ndarray:
    """T_cam0_cam1 of a `tracker calibrate stereo` file."""
    try:
        doc = tomllib.loads(p.read_text("utf-8"))
        T = doc["stereo"]["T_cam0_cam1"]
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError, KeyError, TypeError):
        raise InputError(f"{p}: stereo.T_cam0_cam1: missing or unreadable") from None
    if (problem := _rigid_problem(T)) is not None:
        raise InputError(f"{p}: stereo.T_cam0_cam1: {problem}")
    return np.array(T, dtype=np.float64)


# ---------------------------------------------------------------------------- the node


def camera_frame(pose: Pose, model: CameraModel, T_ref_cam: np.ndarray) -> CameraFrame:
    """A received pose message as one camera's frame for :func:`tracker.fusion.fuse`:
    the vertices (and their covariance, when sent) as a view, the camera-frame pose and
    covariance (a covariance published in the base frame turned back into the camera)."""
    raw = pose.raw
    view = None
    if raw.get("vertices_px") is not None:
        cov = raw.get("vertex_cov_px")
        view = View(model, T_ref_cam, np.array(raw["vertices_px"], dtype=np.float64),
                    None if cov is None else np.array(cov, dtype=np.float64))  # fmt: skip
    cov = pose.covariance
    if cov is not None and pose.frame == "base":
        R = pose.T_base_tool[:3, :3] @ pose.T_cam_tool[:3, :3].T  # R_base_cam
        B = np.zeros((6, 6))
        B[:3, :3] = B[3:, 3:] = R
        cov = B.T @ cov @ B
    return CameraFrame(pose.camera, pose.status, view, pose.T_cam_tool, cov,
                       list(pose.candidates), dict(pose.quality))  # fmt: skip


@dataclass
class FuseStats:
    received: Counter = field(default_factory=Counter)
    invalid: int = 0
    unaligned: int = 0
    published: int = 0
    by_status: Counter = field(default_factory=Counter)
    by_views: Counter = field(default_factory=Counter)
    #: fused t_publish − t_capture (ns, the node's clock), and the fusion's own time.
    latency_ns: list = field(default_factory=list)
    compute_ns: list = field(default_factory=list)


class FusionNode:
    """The node of the module docstring; :meth:`run` until ``should_stop`` says so."""

    def __init__(self, cfg: FuseConfig, should_stop: Callable[[], object] | None = None) -> None:
        from drivers.zenoh_io import TrackerPublisher, session_config

        self.cfg, s = cfg, cfg.fuse
        self._should_stop = should_stop or (lambda: None)
        self._stop = threading.Event()
        self.run_id = new_run_id()
        self.names = [c.name for c in s.cameras]
        self.prefix = cfg.zenoh.key_prefix
        self.settings = FusionSettings(s.max_sigma_position_m, s.max_sigma_rotation_rad,
                                       sigma_px=s.sigma_px)  # fmt: skip
        self.matcher = CaptureMatcher(self.names, int(s.tolerance_ms * 1e6), int(s.wait_ms * 1e6))
        self.stats = FuseStats()
        self._queue: queue.Queue = queue.Queue(maxsize=1000)
        self._wall = WallClockAlignment()  # fuse.clock = "unix"
        z = cfg.zenoh
        zc = session_config(z.mode, z.listen, z.connect, z.multicast_scouting)
        # The rig's calibration as its daemon-like queryable serves it.
        calibration = {"rig": s.rig, "cameras": self.names,
                       "T_ref_cam": [listed(T) for T in cfg.T_ref_cams]}  # fmt: skip
        try:
            self.publisher = TrackerPublisher(zc, s.rig, calibration, key_prefix=self.prefix,
                                              alive=False)  # fmt: skip
        except Exception as e:
            key, what = zenoh_open_problem(z, str(e) or e.__class__.__name__)
            raise InputError(f"{cfg.path}: {key}: {what}") from None
        self._subs: list = []
        #: The cameras whose daemon runs in this process (fuse.cameras[].daemon).
        self.daemons: dict = {}
        self._idle_daemons: dict = {}  # of those, the ones not started (nor closed) yet
        self._threads: list[threading.Thread] = []
        self._daemon_error: BaseException | None = None
        try:
            self._start_daemons()
            self.models, self.X, T_base_cam0 = self._calibrations()
        except BaseException:
            self.close()
            raise
        self.T_base_ref = s.T_base_ref if s.T_base_ref is not None else T_base_cam0
        self._warm()

    def _warm(self) -> None:
        """One fusion of the mark projected 0.5 m ahead of camera 0: the compiled kernels
        load now (hundreds of ms), not on the first frames."""
        T = np.eye(4)
        T[2, 3] = 0.5
        frames = []
        for name, model, T_ref_cam in zip(self.names, self.models, self.cfg.T_ref_cams,
                                          strict=True):  # fmt: skip
            T_cam_tool = np.linalg.inv(T_ref_cam) @ T
            px = model.project(self.X @ T_cam_tool[:3, :3].T + T_cam_tool[:3, 3])
            frames.append(CameraFrame(name, Status.AMBIGUOUS, View(model, T_ref_cam, px)))
        with contextlib.suppress(Exception):  # a rig that cannot see that point: no warm-up
            fuse(self.X, frames, 0, 0, self.settings)

    def _start_daemons(self) -> None:
        """Build the daemons this node runs itself (their configs validated, each
        camera's name checked against its entry); they start with :meth:`run`."""
        from tracker.app import config as daemon_config
        from tracker.app.service import Daemon

        for i, c in enumerate(self.cfg.fuse.cameras):
            if c.daemon is None:
                continue
            d_cfg = daemon_config.load(c.daemon)
            if d_cfg.camera.name != c.name:
                raise InputError(
                    f"{self.cfg.path}: fuse.cameras[{i}].daemon: {c.daemon} runs camera "
                    f"{d_cfg.camera.name!r}, not {c.name!r}"
                )
            d = Daemon(d_cfg, self._stopping)
            d.observers.append(functools.partial(self._on_result, c.name))
            self.daemons[c.name] = self._idle_daemons[c.name] = d

    def _calibrations(self) -> tuple[list[CameraModel], np.ndarray, np.ndarray | None]:
        """Each camera's intrinsics (its file, else its daemon's: in this process, or
        its queryable), the marker points (camera 0's daemon's), camera 0's T_base_cam;
        InputError if a daemon does not answer within ``connect_timeout_s``."""
        s = self.cfg.fuse
        models, X, T_base_cam0 = [], None, None
        for i, c in enumerate(s.cameras):
            if c.name in self.daemons:
                d = self.daemons[c.name]
                doc = {"camera_info": None, "marker": {"points": d.pipeline.X.tolist()},
                       "T_base_cam": listed(d.pipeline.T_base_cam)}  # fmt: skip
                models.append(d.model)
            else:
                doc = self._ask(keys(self.prefix, c.name)["calibration"], s.connect_timeout_s)
            if doc is None and (c.calibration is None or i == 0):
                raise InputError(
                    f"{self.cfg.path}: fuse.cameras[{i}]: no daemon for camera {c.name!r} "
                    f"answered on {keys(self.prefix, c.name)['calibration']} within "
                    f"{s.connect_timeout_s:g} s (is `tracker run` running, zenoh.connect right?)"
                )
            if c.name in self.daemons:
                pass  # its model is the daemon's own
            elif c.calibration is not None:
                models.append(camera_info.load(c.calibration))
            else:
                models.append(camera_info.from_dict(doc.get("camera_info"), f"{c.name} daemon"))
            if doc is None:
                continue
            try:
                points = np.array(doc["marker"]["points"], dtype=np.float64).reshape(3, 3)
            except (KeyError, TypeError, ValueError):
                raise InputError(f"{c.name} daemon: calibration: no marker.points") from None
            if i == 0:
                X = points
                if doc.get("T_base_cam") is not None and _rigid_problem(doc["T_base_cam"]) is None:
                    T_base_cam0 = np.array(doc["T_base_cam"], dtype=np.float64)
            elif not np.allclose(points, X, atol=1e-9):
                # One mark for the whole rig: triangulating another would be nonsense.
                raise InputError(
                    f"{c.name} daemon: marker.points differ from {s.cameras[0].name}'s"
                )
        return models, X, T_base_cam0

    def _ask(self, key: str, timeout: float) -> dict | None:
        deadline = time.monotonic() + timeout
        while not self._stopping():
            left = deadline - time.monotonic()
            for reply in self.publisher.session.get(key, timeout=max(min(left, 1.0), 0.01)):
                if reply.ok is not None:
                    try:
                        doc = decode(reply.ok.payload.to_bytes())
                    except ValueError:
                        continue
                    if isinstance(doc, dict):
                        return doc
            if time.monotonic() >= deadline:
                return None
            time.sleep(0.05)
        return None

    def _stopping(self) -> bool:
        return self._stop.is_set() or bool(self._should_stop())

    def stop(self) -> None:
        self._stop.set()

    # -- Zenoh's threads: hand over, nothing else

    def _on_pose(self, sample) -> None:
        try:
            self._queue.put_nowait(("pose", sample.payload.to_bytes(), time.monotonic_ns()))
        except queue.Full:
            self.stats.received["dropped"] += 1

    def _on_status(self, sample) -> None:
        try:
            msg = decode(sample.payload.to_bytes())
        except ValueError:
            return
        if not validate_status(msg):
            self._wall.note_status(msg["camera"], msg["run_id"], msg["t_ns"], msg["time_unix_ns"])

    def _on_result(self, name: str, report) -> None:
        """An in-process daemon's frame (its processing thread): hand over."""
        try:
            self._queue.put_nowait(("result", (name, report.result), time.monotonic_ns()))
        except queue.Full:
            self.stats.received["dropped"] += 1

    def _run_daemon(self, name: str, daemon) -> None:
        try:
            daemon.run()
        except BaseException as e:  # a camera that does not open: the node stops, says why
            self._daemon_error = e
            self._stop.set()
        else:
            if not self._stopping():  # its stream ended (a replay): the rig is one short
                log.warning("camera %s stopped: fusing without it", name)

    # -- the node's own thread

    def run(self) -> int:
        s = self.cfg.fuse
        session = self.publisher.session
        while self._idle_daemons:
            name, d = self._idle_daemons.popitem()
            t = threading.Thread(target=self._run_daemon, args=(name, d), name=f"daemon {name}",
                                 daemon=True)  # fmt: skip
            t.start()
            self._threads.append(t)
        for name in self.names:
            if name in self.daemons:
                continue
            k = keys(self.prefix, name)
            self._subs.append(session.declare_subscriber(k["pose"], self._on_pose))
            self._subs.append(session.declare_subscriber(k["status"], self._on_status))
        self.publisher.set_alive(True)
        log.info("fusing %s into %s/%s/pose", ", ".join(self.names), self.prefix, s.rig)
        next_status = time.monotonic() + s.status_interval_s
        try:
            while not self._stopping():
                try:
                    kind, payload, _ = self._queue.get(timeout=min(0.01, s.wait_ms / 2e3))
                except queue.Empty:
                    kind = None
                now = time.monotonic_ns()
                groups = []
                if kind == "pose":
                    groups = self._received(payload, now)
                elif kind == "result":
                    groups = self._result(*payload, now)
                groups += self.matcher.due(now)
                for t, members in groups:
                    self._publish(t, members)
                if time.monotonic() >= next_status:
                    self._publish_status()
                    next_status += s.status_interval_s
        finally:
            self.close()
        if self._daemon_error is not None:
            raise self._daemon_error
        return 0

    def _result(self, name: str, res: PoseResult, now: int) -> list:
        """An in-process daemon's result into the matcher (its capture time is this
        host's monotonic clock; on wall time by this host's offset for ``unix``)."""
        self.stats.received[name] += 1
        t = res.t_capture_ns
        if self.cfg.fuse.clock == "unix":
            t += time.time_ns() - time.monotonic_ns()
        return self.matcher.add(name, t, res, now)

    def _received(self, payload: bytes, now: int) -> list:
        pose, _ = pose_from_payload(payload)
        if pose is None or pose.camera not in self.names:
            self.stats.invalid += 1
            return []
        self.stats.received[pose.camera] += 1
        t = pose.t_capture_ns
        if self.cfg.fuse.clock == "unix":
            t = self._wall.to_wall(pose.camera, pose.run_id, t)
            if t is None:
                self.stats.unaligned += 1
                return []
        return self.matcher.add(pose.camera, t, pose, now)

    def _publish(self, t_aligned: int, members: dict[str, Pose]) -> None:
        t0 = time.monotonic_ns()
        frames = []
        for i, name in enumerate(self.names):
            m = members.get(name)
            if isinstance(m, PoseResult):  # an in-process daemon's own result
                frames.append(frame_from_result(name, m, self.models[i], self.cfg.T_ref_cams[i]))
            elif m is not None:
                frames.append(camera_frame(m, self.models[i], self.cfg.T_ref_cams[i]))
        t_caps = [p.t_capture_ns for p in members.values()]
        if self.cfg.fuse.clock == "unix":
            t_cap = int(t_aligned - (time.time_ns() - time.monotonic_ns()))
        else:
            t_cap = int(sum(t_caps) / len(t_caps))
        seq = self.stats.published
        res = fuse(self.X, frames, seq, t_cap, self.settings, self.T_base_ref)
        res.quality["capture_spread_ms"] = (max(t_caps) - min(t_caps)) / 1e6
        # Which frame of each camera (in fuse.cameras order; null: none came in time).
        res.quality["camera_seqs"] = [members[n].seq if n in members else None for n in self.names]
        t1 = time.monotonic_ns()
        msg = pose_message(res, self.cfg.fuse.rig, t1, self.run_id)
        try:
            payload = encode(msg)
        except ValueError as e:  # a number that is not JSON: never published
            log.warning("fused pose not published: %s", e)
            return
        self.publisher.publish_pose(msg, payload)
        st = self.stats
        st.published += 1
        st.by_status[str(res.status)] += 1
        st.by_views[res.quality.get("views", 0)] += 1
        st.compute_ns.append(t1 - t0)
        st.latency_ns.append(time.monotonic_ns() - t_cap)
        del st.compute_ns[:-10000], st.latency_ns[:-10000]

    def _publish_status(self) -> None:
        st = self.stats

        def q(v: list, p: float) -> float | None:
            return None if not v else float(np.percentile(v, p)) / 1e6

        msg = status_header(self.cfg.fuse.rig, self.run_id, time.monotonic_ns(), time.time_ns())
        msg.update({
            "received": dict(st.received), "invalid": st.invalid, "unaligned": st.unaligned,
            "late": dict(self.matcher.late), "published": st.published,
            "by_status": dict(st.by_status), "by_views": {str(k): v for k, v in
                                                          st.by_views.items()},
            "latency_ms_p50": q(st.latency_ns, 50), "latency_ms_p95": q(st.latency_ns, 95),
            "fuse_ms_p50": q(st.compute_ns, 50), "fuse_ms_p95": q(st.compute_ns, 95),
        })  # fmt: skip
        self.publisher.publish_status(msg)

    def close(self) -> None:
        self._stop.set()  # the in-process daemons poll it (their should_stop)
        while self._idle_daemons:  # never started: asked to stop, run() only closes
            with contextlib.suppress(Exception):
                self._idle_daemons.popitem()[1].run()
        for t in self._threads:
            t.join(10.0)
            if t.is_alive():
                log.warning("%s did not stop within 10 s", t.name)
        self._threads = []
        for sub in self._subs:
            with contextlib.suppress(Exception):  # closing anyway
                sub.undeclare()
        self._subs = []
        self.publisher.close()


def run_fuse(config: str, should_stop: Callable[[], object] | None = None) -> int:
    """`tracker fuse`: load, connect, run until a stop signal."""
    cfg = load_fuse_config(config)
    node = FusionNode(cfg, should_stop)
    return node.run()
