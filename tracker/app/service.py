"""The daemon: config → drivers (camera, robot) → pipeline → pose sinks.

Two threads: the capture thread reads the newest frame from the camera into a one-frame
mailbox (:class:`tracker.app.slot.LatestSlot`: a frame still there when a newer one
arrives is dropped and counted — stale frames are never queued); the main thread takes
it, runs the pipeline and hands the pose to every sink. A bad frame is logged and
skipped; a camera that does not open at start is one line and exit 2
(:func:`open_camera`), one lost later is reopened with exponential backoff; SIGINT/SIGTERM stop
everything within a second. Logs go through :mod:`logging` (JSON lines on stderr once
:func:`tracker.app.logs.configure` ran, as the `tracker` command does); a status line
(and a ``status`` message to the sinks) every ``daemon.status_interval_s``.

Drivers are built from tables (:data:`CAMERA_DRIVERS`, :data:`ROBOT_DRIVERS`): a new
driver is a class that follows its protocol in :mod:`drivers.protocols` plus one entry.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from tracker import camera_info
from tracker._types import F64
from tracker.app.config import (
    CameraDriver,
    Config,
    ExtrinsicsSource,
    PriorSource,
    RobotDriver,
    Unreachable,
    compressed_stream,
    zenoh_open_problem,
)
from tracker.app.logs import event
from tracker.app.slot import LatestSlot
from tracker.camera import CameraModel, image_size_problem
from tracker.errors import InputError
from tracker.pipeline import Pipeline, PoseResult
from tracker.schema import Status, encode, listed, new_run_id, pose_message, status_header

log = logging.getLogger("tracker.daemon")

#: Reconnect backoff: first wait and cap (s); doubles after each failure.
BACKOFF_S = (0.1, 2.0)
#: How long one camera read may wait (s): bounds how late the capture thread sees a stop.
READ_TIMEOUT_S = 0.2
#: How long the processing loop waits for a frame before it checks the clock (s).
IDLE_WAIT_S = 0.1
#: Latencies kept for the status line (frames): at 1 kHz, the last 5 s.
LATENCY_WINDOW = 5000


@dataclass(frozen=True)
class CameraSetup:
    """A camera driver and what is known about its images."""

    camera: object  # a drivers.protocols.Camera (typed loosely: drivers load lazily)
    model: CameraModel
    T_base_cam: F64 | None
    T_tcp_tool: F64 | None


def _replay_camera(cfg: Config) -> CameraSetup:
    from drivers.recording import Recording
    from drivers.replay_camera import ReplayCamera, preload_fits

    c = cfg.camera
    rec = Recording(c.replay.path)
    model = rec.camera
    if c.calibration:  # the recording's own camera_info, unless the config names one
        model = load_calibration(cfg)
        if (model.width, model.height) != (rec.camera.width, rec.camera.height):
            raise InputError(
                f"{cfg.path}: camera.calibration: {model.width}×{model.height}, but the frames "
                f"of {c.replay.path} are {rec.camera.width}×{rec.camera.height}"
            )
    # Decoded frames are kept: preload only what fits in the budget and the machine.
    preload = preload_fits(rec, c.replay.preload_mb * 2**20)
    cam = ReplayCamera(rec, speed=c.replay.speed, loop=c.replay.loop, preload=preload)
    T_base_cam, T_tcp_tool = cfg.T_base_cam, cfg.T_tcp_tool
    if cfg.extrinsics_source == ExtrinsicsSource.RECORDING:
        T_base_cam, T_tcp_tool = rec.T_base_cam, rec.T_tcp_tool
        if cfg.prior == PriorSource.RECORDING and (T_base_cam is None or T_tcp_tool is None):
            raise InputError(
                f"{cfg.path}: prior.source: the recording {c.replay.path} has no "
                "T_base_cam/T_tcp_tool, so its robot poses cannot be a prior"
            )
    return CameraSetup(cam, model, T_base_cam, T_tcp_tool)


def load_calibration(cfg: Config) -> CameraModel:
    """``camera.calibration``, read; what is wrong with it is an InputError naming the key."""
    try:
        model = camera_info.load(cfg.camera.calibration)
    except InputError as e:
        raise InputError(f"{cfg.path}: camera.calibration: {e}") from None
    if (p := image_size_problem(model.width, model.height)) is not None:
        raise InputError(f"{cfg.path}: camera.calibration: {cfg.camera.calibration}: {p}")
    return model


def _opencv_camera(cfg: Config) -> CameraSetup:
    from drivers.opencv_camera import OpenCVCamera

    o = cfg.camera.opencv
    cam = OpenCVCamera(o.device, o.width, o.height, o.fps, o.fourcc)
    return CameraSetup(cam, load_calibration(cfg), cfg.T_base_cam, cfg.T_tcp_tool)


def _sim_camera(cfg: Config) -> CameraSetup:
    from drivers.sim_camera import SimCamera
    from tracker.sim.render import ToolMark

    o, m = cfg.camera.sim, cfg.marker
    model = load_calibration(cfg)
    mark = ToolMark(points=np.array(m.points), color=tuple(m.color_bgr))
    cam = SimCamera(
        o.robot_host, model, cfg.T_base_cam, cfg.T_tcp_tool,
        fps=o.fps, noise=o.noise, seed=o.seed, mark=mark,
    )  # fmt: skip
    return CameraSetup(cam, model, cfg.T_base_cam, cfg.T_tcp_tool)


#: camera.driver → factory. DepthAI lands here with its driver.
CAMERA_DRIVERS: dict[CameraDriver, Callable[[Config], CameraSetup]] = {
    CameraDriver.REPLAY: _replay_camera,
    CameraDriver.OPENCV: _opencv_camera,
    CameraDriver.SIM: _sim_camera,
}


def _ur_rtde_robot(cfg: Config) -> object:
    import importlib.util

    from drivers.ur_robot import URRobot

    if importlib.util.find_spec("rtde_receive") is None:
        raise InputError(
            f"{cfg.path}: robot.driver: ur_rtde needs ur-rtde (pip install 'marker-tracker[robot]')"
        )
    r = cfg.robot
    return URRobot(r.host, r.frequency_hz, max_age_s=r.max_pose_age_s)


#: robot.driver → factory of a drivers.protocols.RobotLink.
ROBOT_DRIVERS: dict[RobotDriver, Callable[[Config], object]] = {
    RobotDriver.UR_RTDE: _ur_rtde_robot,
}


def connect_robot(cfg: Config):
    """The configured robot link, connected; when it does not answer within
    ``robot.connect_timeout_s``: exit 2 naming it, or (``on_unreachable = "wait"``) go on
    and let the status say it is lost."""
    robot = ROBOT_DRIVERS[cfg.robot.driver](cfg)
    robot.connect()
    deadline = time.monotonic() + cfg.robot.connect_timeout_s
    while not robot.health().connected and time.monotonic() < deadline:
        time.sleep(0.02)
    h = robot.health()
    if not h.connected:
        if cfg.robot.on_unreachable == Unreachable.EXIT:
            robot.close()
            why = (h.last_error or "no reply").strip().splitlines()[0]
            raise InputError(
                f"{cfg.path}: robot.host: no robot answers at {cfg.robot.host} within "
                f"{cfg.robot.connect_timeout_s:g} s ({why})"
            )
        event(log, "warning", "robot lost: starting without it", host=cfg.robot.host,
              error=h.last_error)  # fmt: skip
    return robot


def build_camera(cfg: Config) -> CameraSetup:
    """The configured camera driver, its intrinsics, and the extrinsics when known."""
    factory = CAMERA_DRIVERS.get(cfg.camera.driver)
    if factory is None:
        raise InputError(
            f"{cfg.path}: camera.driver: {str(cfg.camera.driver)!r} has no driver in this build yet"
        )
    return factory(cfg)


#: camera.driver → the key that names its source, for the start-up error.
CAMERA_SOURCE_KEYS: dict[CameraDriver, str] = {
    CameraDriver.REPLAY: "camera.replay.path",
    CameraDriver.OPENCV: "camera.opencv.device",
    CameraDriver.SIM: "camera.sim.robot_host",
}


def open_camera(cfg: Config, camera) -> None:
    """Open ``camera`` at start. A source that cannot be opened, or opens but gives no
    frame, is an InputError naming the key, the driver and the source (exit 2): at start
    nothing was ever seen, so retrying would only hide it. A camera lost later is the
    capture loop's: it reconnects with backoff."""
    from drivers.protocols import CameraError

    try:
        camera.open()
    except CameraError as e:
        key = CAMERA_SOURCE_KEYS.get(cfg.camera.driver, "camera.driver")
        why = (str(e).strip() or e.__class__.__name__).splitlines()[0]
        raise InputError(f"{cfg.path}: {key}: {why}") from None


#: How long the daemon waits at start for a live camera's first frame, to check its size (s).
FIRST_FRAME_S = 2.0


def check_first_frame(cfg: Config, model: CameraModel, camera) -> object | None:
    """A live camera's first frame (``drivers.protocols.Frame``), checked against the
    calibration: frames of another size can never be detected, so that is an InputError
    naming ``camera.calibration`` (exit 2). None when no frame came within
    :data:`FIRST_FRAME_S` (the capture loop takes over, and the first frame is checked
    as it comes). A replay's size is its recording's (checked when built); the sim camera
    renders at the calibration."""
    from drivers.protocols import CameraError

    if cfg.camera.driver in (CameraDriver.REPLAY, CameraDriver.SIM):
        return None
    try:
        frame = camera.read_latest(FIRST_FRAME_S)
    except CameraError:
        return None
    if frame is not None:
        h, w = frame.image.shape[:2]
        if (w, h) != (model.width, model.height):
            key = CAMERA_SOURCE_KEYS.get(cfg.camera.driver, "camera.driver")
            raise InputError(
                f"{cfg.path}: camera.calibration: {model.width}×{model.height}, but {key} "
                f"gives {w}×{h} frames"
            )
    return frame


def build_sinks(cfg: Config, calibration: dict) -> list:
    """The pose sinks (``drivers.protocols.PoseSink``): Zenoh, always."""
    from drivers.zenoh_io import TrackerPublisher, session_config

    z = cfg.zenoh
    try:
        zenoh_sink = TrackerPublisher(
            session_config(z.mode, z.listen, z.connect, z.multicast_scouting),
            camera=cfg.camera.name,
            calibration=calibration,
            key_prefix=z.key_prefix,
        )
    except Exception as e:  # zenoh.ZError: endpoint in use, not an address here, ...
        key, what = zenoh_open_problem(z, str(e) or e.__class__.__name__)
        raise InputError(f"{cfg.path}: {key}: {what}") from None
    return [zenoh_sink]


@dataclass
class Stats:
    """What the daemon has done since it started."""

    frames: int = 0
    detected: int = 0
    by_status: dict[Status, int] = field(default_factory=lambda: dict.fromkeys(Status, 0))
    drops: int = 0  # frames the processor was too slow for (replaced in the mailbox)
    bad_frames: int = 0  # frames whose processing raised
    #: Frames without a robot prior, by why (stale, gap, disconnected, …).
    prior_missing: dict[str, int] = field(default_factory=dict)
    latency_ns: deque[int] = field(default_factory=lambda: deque(maxlen=LATENCY_WINDOW))


@dataclass(frozen=True)
class FrameReport:
    """One processed frame, for observers (benchmarks, watchdogs): its result and when
    each step ended (monotonic ns)."""

    frame: object  # drivers.protocols.Frame
    result: PoseResult
    t_encode_ns: int  # pipeline done, encoding starts
    t_publish_ns: int  # encoded, handing to the sinks
    t_done_ns: int  # every sink has it


class Daemon:
    """One camera stream: capture thread → pipeline → sinks, until stopped or the end."""

    def __init__(self, cfg: Config) -> None:
        self.cfg = cfg
        #: This run's id, in every pose and status message: a restart shows as a new one.
        self.run_id = new_run_id()
        setup = build_camera(cfg)
        self.camera, self.model = setup.camera, setup.model
        m = cfg.marker
        self.pipeline = Pipeline(
            self.model,
            np.array(m.points),
            m.detector_config(compressed_stream(cfg.camera)),
            T_base_cam=setup.T_base_cam,
            T_tcp_tool=setup.T_tcp_tool,
        )
        calibration = {
            "camera_info": camera_info.to_dict(self.model),
            "T_base_cam": listed(setup.T_base_cam),
            "T_tcp_tool": listed(setup.T_tcp_tool),
            "marker": {"points": [list(p) for p in m.points], "color_bgr": list(m.color_bgr)},
        }
        self.sinks = build_sinks(cfg, calibration)
        #: The robot link whose TCP pose is the prior (prior.source = "robot").
        self.robot = None
        if cfg.prior == PriorSource.ROBOT:
            try:
                self.robot = connect_robot(cfg)
            except BaseException:
                for sink in self.sinks:
                    sink.close()
                raise
        elif cfg.prior == PriorSource.ZENOH:
            from drivers.zenoh_io import ZenohRobotLink

            zenoh_sink = self.sink("zenoh")
            self.robot = ZenohRobotLink(zenoh_sink.session, cfg.prior_key, cfg.prior_max_age_s)
            self.robot.connect()
        self.stats = Stats()
        #: Called with a FrameReport after each frame reached the sinks.
        self.observers: list[Callable[[FrameReport], None]] = []
        self._slot: LatestSlot = LatestSlot()
        self._stop = threading.Event()
        self._warned_shape: tuple | None = None
        #: The live view page (view.enabled): fed by an observer, served by its own threads.
        self.view = None
        if cfg.view.enabled:
            from tracker.app.view import LiveView

            try:
                self.view = LiveView(cfg.view, self.model, camera_name=cfg.camera.name,
                                     marker_points=np.array(m.points), stats=self.stats,
                                     where=str(cfg.path))  # fmt: skip
            except BaseException:
                if self.robot is not None:
                    self.robot.close()
                for sink in self.sinks:
                    sink.close()
                raise
            self.observers.append(self.view.observe)

    def sink(self, name: str):
        """The sink called ``name`` (e.g. ``"zenoh"``)."""
        return next(s for s in self.sinks if s.name == name)

    # ------------------------------------------------------------------ capture

    def _capture(self) -> None:
        from drivers.protocols import CameraError, EndOfStream

        backoff, opened = BACKOFF_S[0], True  # run() opened it
        while not self._stop.is_set():
            try:
                if not opened:
                    self.camera.open()
                    opened, backoff = True, BACKOFF_S[0]
                    event(log, "info", "camera open", camera=self.cfg.camera.name,
                          driver=str(self.cfg.camera.driver))  # fmt: skip
                frame = self.camera.read_latest(READ_TIMEOUT_S)
                if frame is not None and self._slot.put(frame):
                    self.stats.drops += 1  # the processor is behind: drop, never queue
            except EndOfStream:
                event(log, "info", "end of stream")
                self._slot.close()
                return
            except CameraError as e:
                if opened:
                    event(log, "warning", "camera lost, reconnecting", error=str(e),
                          backoff_s=backoff)  # fmt: skip
                    self.camera.close()
                    opened = False
                self._stop.wait(backoff)
                backoff = min(2.0 * backoff, BACKOFF_S[1])
            except Exception as e:  # the capture loop must survive anything
                event(log, "error", "capture error", error=repr(e))
                self._stop.wait(backoff)
                backoff = min(2.0 * backoff, BACKOFF_S[1])

    # ------------------------------------------------------------------ processing

    def stop(self) -> None:
        """Ask the daemon to stop. Safe from a signal handler: it only sets an Event (the
        handler interrupts the main thread, which may hold any other lock); the loops
        see it within ``IDLE_WAIT_S`` / ``READ_TIMEOUT_S``."""
        self._stop.set()

    def _open_camera(self) -> None:
        try:
            open_camera(self.cfg, self.camera)
            first = check_first_frame(self.cfg, self.model, self.camera)
        except BaseException:
            self.camera.close()
            if self.robot is not None:
                self.robot.close()
            for s in self.sinks:
                s.close()
            raise
        event(log, "info", "camera open", camera=self.cfg.camera.name,
              driver=str(self.cfg.camera.driver))  # fmt: skip
        if first is not None:
            self._slot.put(first)  # processed like any other

    def run(self) -> int:
        """Process frames until stopped or the camera's stream ends; returns 0. A camera
        that does not open raises InputError before anything started."""
        self._open_camera()
        keys = getattr(self.sinks[0], "keys", None)
        event(log, "info", "tracker started", camera=self.cfg.camera.name, keys=keys,
              run_id=self.run_id)  # fmt: skip
        if self.view is not None:
            self.view.start()
            event(log, "info", "live view", url=self.view.url)
        t_cap = threading.Thread(target=self._capture, name="capture", daemon=True)
        t_cap.start()
        next_status = time.monotonic() + self.cfg.status_interval_s
        last = {"frames": 0, "t": time.monotonic(), "detected": 0}
        use_recorded_prior = self.cfg.prior == PriorSource.RECORDING
        try:
            while not self._stop.is_set():
                frame = self._slot.take(IDLE_WAIT_S)
                if frame is None and self._slot.closed:
                    # The capture thread puts its last frame before it closes the slot.
                    frame = self._slot.take(0.0)
                    if frame is None:
                        break
                if frame is not None:
                    self._process(frame, use_recorded_prior)
                if time.monotonic() >= next_status:
                    self._status(last)
                    next_status += self.cfg.status_interval_s
        finally:
            self._stop.set()
            if self.view is not None:
                self.view.close()
            t_cap.join(timeout=2 * READ_TIMEOUT_S + 0.1)
            self.camera.close()
            self._status(last, final=True)
            if self.robot is not None:
                self.robot.close()
            for s in self.sinks:
                try:
                    s.close()
                except Exception as e:  # close the others anyway
                    event(log, "error", "sink close failed", sink=s.name, error=repr(e))
            event(log, "info", "tracker stopped")
        return 0

    def _process(self, frame, use_recorded_prior: bool) -> None:
        s = self.stats
        shape = frame.image.shape[:2]
        if shape != (self.model.height, self.model.width) and shape != self._warned_shape:
            self._warned_shape = shape
            event(log, "error", "frame size differs from the calibration: no detection possible",
                  frame=f"{shape[1]}×{shape[0]}",
                  calibration=f"{self.model.width}×{self.model.height}")  # fmt: skip
        try:
            prior = frame.T_base_tcp if use_recorded_prior else self._robot_prior(frame.t_ns)
            res = self.pipeline.process(frame.image, frame.t_ns, frame.seq, prior)
            t_enc = time.monotonic_ns()
            msg = pose_message(res, self.cfg.camera.name, t_enc, self.run_id)
            payload = encode(msg)
        except Exception as e:  # a bad frame must not stop the daemon
            s.bad_frames += 1
            event(log, "warning", "bad frame skipped", seq=getattr(frame, "seq", None),
                  error=repr(e))  # fmt: skip
            return
        t_pub = time.monotonic_ns()
        for sink in self.sinks:
            sink.publish_pose(msg, payload)
        t_done = time.monotonic_ns()
        s.frames += 1
        s.by_status[res.status] += 1
        s.detected += res.status != Status.LOST
        s.latency_ns.append(t_done - frame.t_ns)
        if self.observers:
            report = FrameReport(frame, res, t_enc, t_pub, t_done)
            for observe in self.observers:
                try:
                    observe(report)
                except Exception as e:  # an observer must not stop the frame path
                    event(log, "error", "observer failed", observer=repr(observe),
                          error=repr(e))  # fmt: skip

    def _robot_prior(self, t_ns: int):
        """The robot's T_base_tcp at the frame's capture time, or None (counted by why:
        a stale, missing or disconnected robot pose is never a prior)."""
        if self.robot is None:
            return None
        at = self.robot.pose_at(t_ns)
        if at.T is None:
            self.stats.prior_missing[at.reason] = self.stats.prior_missing.get(at.reason, 0) + 1
        return at.T

    def _robot_status(self) -> dict:
        h = self.robot.health()
        state = self.robot.latest()
        return {
            "camera": self.cfg.camera.name,
            "source": self.cfg.robot.host if self.cfg.robot else self.cfg.prior_key,
            "connected": h.connected,
            "state_age_ms": None if h.state_age_s is None else round(h.state_age_s * 1e3, 1),
            "robot_mode": None if state is None else state.robot_mode.name,
            "safety_mode": None if state is None else state.safety_mode.name,
            "program_running": None if state is None else state.program_running,
            "states": h.states,
            "reconnects": h.reconnects,
            "refused": h.refused,
            "last_error": h.last_error,
            "prior_missing": dict(self.stats.prior_missing),
        }

    def _status(self, last: dict, final: bool = False) -> None:
        s = self.stats
        now = time.monotonic()
        dt = max(1e-9, now - last["t"])
        frames = s.frames - last["frames"]
        recent = list(s.latency_ns)[-frames:] if frames else []
        lat = np.array(recent, dtype=np.float64) / 1e6
        cam_h = self.camera.health()
        status = {
            "camera": self.cfg.camera.name,
            "fps": round(frames / dt, 1),
            "detection_rate": round((s.detected - last["detected"]) / frames, 3)
            if frames
            else None,
            "latency_ms_p50": round(float(np.median(lat)), 3) if lat.size else None,
            "latency_ms_max": round(float(np.max(lat)), 3) if lat.size else None,
            "frames": s.frames,
            "by_status": {str(k): v for k, v in s.by_status.items()},
            "drops": s.drops,
            "camera_dropped": cam_h.dropped,
            "camera_skipped": cam_h.skipped,
            "reconnects": cam_h.reconnects,
            "bad_frames": s.bad_frames,
            "bad_priors": self.pipeline.bad_priors,
            "publish_errors": sum(sink.health().errors for sink in self.sinks),
        }
        robot = self._robot_status() if self.robot is not None else None
        if robot is not None:
            status["robot"] = robot
        last.update(frames=s.frames, t=now, detected=s.detected)
        event(log, "info", "final status" if final else "status", **status)
        if not final:
            header = status_header(self.cfg.camera.name, self.run_id, time.monotonic_ns(),
                                   time.time_ns())  # fmt: skip
            for sink in self.sinks:
                try:
                    sink.publish_status({**header, **status})
                    if robot is not None:
                        sink.publish_robot(robot)
                except Exception as e:  # a status is not worth a crash, but say so
                    event(log, "warning", "status not sent", sink=sink.name, error=repr(e))


def run_until_signal(daemon: Daemon, seconds: float | None = None) -> int:
    """Run ``daemon`` in this (the main) thread until SIGINT/SIGTERM, the end of its
    stream, or ``seconds``; returns its exit code."""
    import signal

    got: list[str] = []

    def stop(signum, _frame) -> None:
        # Only set the flag here: the handler interrupts the main thread, which may hold
        # any lock at that moment.
        got.append(signal.Signals(signum).name)
        daemon.stop()

    signal.signal(signal.SIGINT, stop)
    signal.signal(signal.SIGTERM, stop)
    timer = None
    if seconds is not None:
        timer = threading.Timer(seconds, daemon.stop)
        timer.daemon = True
        timer.start()
    rc = daemon.run()
    if timer is not None:
        timer.cancel()
    if got:
        event(log, "info", "stopped by signal", signal=got[0])
    return rc
