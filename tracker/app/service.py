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
from tracker.app import logs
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
from tracker.app.logs import Summarised, event
from tracker.app.signals import StopSignals
from tracker.app.slot import LatestSlot
from tracker.app.watchdog import FLOWING, Watchdog
from tracker.camera import CameraModel, image_size_problem
from tracker.errors import InputError
from tracker.pipeline import Pipeline, PoseResult
from tracker.schema import Status, encode, listed, new_run_id, pose_message, status_header
from tracker.trigger import quality_fields

log = logging.getLogger("tracker.daemon")

#: Reconnect backoff: first wait and cap (s); doubles after each failure.
BACKOFF_S = (0.1, 2.0)
#: How long one camera read may wait (s): bounds how late the capture thread sees a stop.
READ_TIMEOUT_S = 0.2
#: How long the processing loop waits for a frame before it checks the clock (s).
IDLE_WAIT_S = 0.1
#: Latencies kept for the status line (frames): at 1 kHz, the last 5 s.
LATENCY_WINDOW = 5000
#: A warning that can repeat at frame rate (bad frames, lost frames, failed reopens) is
#: logged the first time, then summarised at most this often (s).
SUMMARY_EVERY_S = 10.0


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
    cam = ReplayCamera(rec, speed=c.replay.speed, loop=c.replay.loop, preload=preload,
                       align=c.replay.align)  # fmt: skip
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
    cam = OpenCVCamera(
        o.device, o.width, o.height, o.fps, o.fourcc,
        exposure_us=o.exposure_us, gain=o.gain, buffer_size=o.buffer_size,
    )  # fmt: skip
    return CameraSetup(cam, load_calibration(cfg), cfg.T_base_cam, cfg.T_tcp_tool)


def _depthai_camera(cfg: Config) -> CameraSetup:
    from drivers.depthai_camera import DepthAICamera, OakSettings
    from drivers.protocols import CameraError

    d = cfg.camera.depthai
    settings = OakSettings(socket=d.socket, width=d.width, height=d.height, fps=d.fps,
                           mono=d.mono, exposure_us=d.exposure_us, iso=d.iso,
                           device=d.device)  # fmt: skip
    cam = DepthAICamera(settings)
    if cfg.camera.calibration:
        model = load_calibration(cfg)
        if (model.width, model.height) != (d.width, d.height):
            raise InputError(
                f"{cfg.path}: camera.calibration: {model.width}×{model.height}, but "
                f"camera.depthai asks for {d.width}×{d.height} frames"
            )
    else:  # the device's own, at the requested size (the device stays open for the stream)
        try:
            model = cam.camera_model(name=cfg.camera.name)
        except CameraError as e:
            cam.close()
            raise InputError(f"{cfg.path}: camera.depthai.device: {_first_line(e)}") from None
    return CameraSetup(cam, model, cfg.T_base_cam, cfg.T_tcp_tool)


def _first_line(e: BaseException) -> str:
    return (str(e).strip() or e.__class__.__name__).splitlines()[0]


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


#: camera.driver → factory.
CAMERA_DRIVERS: dict[CameraDriver, Callable[[Config], CameraSetup]] = {
    CameraDriver.REPLAY: _replay_camera,
    CameraDriver.OPENCV: _opencv_camera,
    CameraDriver.DEPTHAI: _depthai_camera,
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


def connect_robot(cfg: Config, should_stop: Callable[[], object] = lambda: None):
    """The configured robot link, connected; when it does not answer within
    ``robot.connect_timeout_s``: exit 2 naming it, or (``on_unreachable = "wait"``) go on
    and let the status say it is lost. The wait ends early once ``should_stop()``."""
    robot = ROBOT_DRIVERS[cfg.robot.driver](cfg)
    robot.connect()
    deadline = time.monotonic() + cfg.robot.connect_timeout_s
    while not robot.health().connected and time.monotonic() < deadline:
        if should_stop():
            return robot  # the daemon stops before it starts: nothing to report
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
    CameraDriver.DEPTHAI: "camera.depthai.device",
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
    """The pose sinks (``drivers.protocols.PoseSink``): Zenoh, always; the serial port
    when ``[serial]`` is on (it opens the port in its own thread: never an error here)."""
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
    sinks = [zenoh_sink]
    try:
        if cfg.serial is not None:
            from drivers.serial_sink import SerialSink

            sinks.append(SerialSink(cfg.serial.port, cfg.serial.baud, cfg.serial.rate_hz))
        if cfg.ros2 is not None:
            sinks.append(build_ros2_sink(cfg, calibration))
    except BaseException:
        for s in sinks:
            s.close()
        raise
    return sinks


def build_ros2_sink(cfg: Config, calibration: dict):
    """The ROS 2 sink (``drivers.ros2_sink.Ros2Sink``) on a Zenoh session of its own;
    InputError naming the ``[ros2]`` key when it cannot start (no rosbags, a bad endpoint)."""
    try:
        from drivers.ros2_sink import Ros2Sink
    except ImportError as e:  # the ros2 extra is not installed
        raise InputError(f"{cfg.path}: ros2: needs the ros2 extra (pip install "
                         f"'marker-tracker[ros2]'): {e}") from None  # fmt: skip
    from drivers.zenoh_io import session_config

    r = cfg.ros2
    T_base_cam = calibration.get("T_base_cam")
    try:
        return Ros2Sink(
            session_config(r.mode, r.listen, r.connect),
            r.settings(),
            None if T_base_cam is None else np.array(T_base_cam, dtype=np.float64),
        )
    except Exception as e:  # zenoh.ZError: a listen endpoint in use, ...
        key, what = zenoh_open_problem(r, str(e) or e.__class__.__name__)
        raise InputError(f"{cfg.path}: {key.replace('zenoh.', 'ros2.')}: {what}") from None


def build_trigger(cfg: Config):
    """The trigger input (``drivers.serial_trigger.SerialTrigger``) when ``[trigger]`` is
    on, else None; it opens its port in its own thread."""
    if cfg.trigger is None:
        return None
    from drivers.serial_trigger import SerialTrigger

    t = cfg.trigger
    return SerialTrigger(t.port, t.baud, str(t.mode), t.window_s, t.poll_hz)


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


def warm_kernels(cfg: Config) -> tuple[str, dict]:
    """Compile or load the numba kernels before the camera opens (no frame waits for a
    compile): the log line that says which path runs and the time it took, as (message,
    fields), for after the camera opened (a refused camera stays a one-line error)."""
    from tracker import jit

    jit.configure(cache_dir=cfg.jit_cache_dir, enable=False if not cfg.jit else None)
    if not jit.enabled():
        return "kernels: the NumPy path", {"why": jit.why_not()}
    t0 = time.perf_counter()
    took = jit.warm_up()
    return "kernels ready", {
        "seconds": round(time.perf_counter() - t0, 3),
        "modules": {k.rsplit(".", 1)[-1]: round(v, 3) for k, v in took.items()},
        "cache_dir": str(jit.kernel_cache_dir()),
    }


class Daemon:
    """One camera stream: capture thread → pipeline → sinks, until stopped or the end.

    ``should_stop``: polled by the start-up waits and the processing loop (about every
    ``IDLE_WAIT_S``); true (a reason: the signal's name) stops the daemon. `tracker run`
    passes its :meth:`tracker.app.signals.StopSignals.requested`, so a signal stops it
    cleanly at any time, start-up included.
    """

    def __init__(self, cfg: Config, should_stop: Callable[[], object] | None = None) -> None:
        self.cfg = cfg
        self._stop = threading.Event()
        self._should_stop = should_stop or (lambda: None)
        #: This run's id, in every pose and status message: a restart shows as a new one.
        self.run_id = new_run_id()
        setup = build_camera(cfg)
        self.camera, self.model = setup.camera, setup.model
        m = cfg.marker
        self.pipeline = Pipeline(
            self.model,
            np.array(m.points),
            m.detector_config(compressed_stream(cfg.camera)),
            selection=cfg.selection,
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
                self.robot = connect_robot(cfg, self._should_stop)
            except BaseException:
                self._close_sinks()
                raise
        elif cfg.prior == PriorSource.ZENOH:
            from drivers.zenoh_io import ZenohRobotLink

            zenoh_sink = self.sink("zenoh")
            self.robot = ZenohRobotLink(zenoh_sink.session, cfg.prior_key, cfg.prior_max_age_s)
            self.robot.connect()
        #: External trigger pulses ([trigger]), attached to each frame's quality.
        self.trigger = build_trigger(cfg)
        self.stats = Stats()
        #: Called with a FrameReport after each frame reached the sinks.
        self.observers: list[Callable[[FrameReport], None]] = []
        self._slot: LatestSlot = LatestSlot()
        self._warned_shape: tuple | None = None
        self._last = {"frames": 0, "t": time.monotonic(), "detected": 0}
        #: Poses flowing or not: holds the liveliness token (see :meth:`_alive_changed`).
        self.watchdog = Watchdog(cfg.stall_s, self._alive_changed)
        every = SUMMARY_EVERY_S
        self._bad_frames = Summarised(log, "warning", "bad frame skipped", every)
        self._camera_drops = Summarised(log, "warning", "camera lost frames", every)
        self._reopen_fails = Summarised(log, "warning", "camera reopen failed", every)
        self._summaries = (self._bad_frames, self._camera_drops, self._reopen_fails)
        #: The live view page (view.enabled): fed by an observer, served by its own threads.
        self.view = None
        if cfg.view.enabled:
            from tracker.app.view import LiveView

            try:
                self.view = LiveView(cfg.view, self.model, camera_name=cfg.camera.name,
                                     marker_points=np.array(m.points), stats=self.stats,
                                     where=str(cfg.path))  # fmt: skip
            except BaseException:
                self._close_links()
                raise
            self.observers.append(self.view.observe)

    def sink(self, name: str):
        """The sink called ``name`` (e.g. ``"zenoh"``)."""
        return next(s for s in self.sinks if s.name == name)

    # ------------------------------------------------------------------ capture

    def _capture(self) -> None:
        from drivers.protocols import CameraError, EndOfStream

        backoff, opened, lost_at = BACKOFF_S[0], True, 0.0  # run() opened it
        # An unpaced source (a replay at speed 0) has a frame whenever asked: take one
        # only when the processor took the last, instead of replacing it (a "drop").
        paced = getattr(self.camera, "paced", True)
        seen_dropped = self.camera.health().dropped
        while not self._stop.is_set():
            try:
                if not opened:
                    self.camera.open()
                    opened, backoff = True, BACKOFF_S[0]
                    event(log, "info", "camera open", camera=self.cfg.camera.name,
                          driver=str(self.cfg.camera.driver),
                          after_s=round(time.monotonic() - lost_at, 3))  # fmt: skip
                if not paced and not self._slot.wait_empty(READ_TIMEOUT_S):
                    continue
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
                    opened, lost_at = False, time.monotonic()
                else:
                    self._reopen_fails.add(error=str(e), backoff_s=backoff,
                                           down_s=round(time.monotonic() - lost_at, 3))  # fmt: skip
                self._stop.wait(backoff)
                backoff = min(2.0 * backoff, BACKOFF_S[1])
            except Exception as e:  # the capture loop must survive anything
                event(log, "error", "capture error", error=repr(e))
                self._stop.wait(backoff)
                backoff = min(2.0 * backoff, BACKOFF_S[1])
            seen_dropped = self._count_camera_drops(seen_dropped)

    def _count_camera_drops(self, seen: int) -> int:
        """Say when the camera lost frames (an undecodable recorded frame, a gap in a
        live stream): the first at once, then a summary every ``SUMMARY_EVERY_S``."""
        try:
            h = self.camera.health()
        except Exception:  # a health that raises is the capture loop's to report
            return seen
        if h.dropped > seen:
            self._camera_drops.add(h.dropped - seen, dropped=h.dropped, error=h.last_error)
        return h.dropped

    # ------------------------------------------------------------------ processing

    def stop(self) -> None:
        """Ask the daemon to stop (from any thread, not from a signal handler: that is
        ``should_stop``'s job); the loops see it within ``IDLE_WAIT_S`` /
        ``READ_TIMEOUT_S``."""
        self._stop.set()

    def _stopping(self) -> bool:
        if not self._stop.is_set():
            why = self._should_stop()
            if why:
                event(log, "info", "stop requested", reason=str(why))
                self._stop.set()
        return self._stop.is_set()

    def _open_camera(self) -> None:
        try:
            open_camera(self.cfg, self.camera)
            first = check_first_frame(self.cfg, self.model, self.camera)
        except BaseException:
            self._step("camera close", self.camera.close)  # opened, then refused (its size)
            self._close_links()
            raise
        event(log, "info", "camera open", camera=self.cfg.camera.name,
              driver=str(self.cfg.camera.driver))  # fmt: skip
        if first is not None:
            self._slot.put(first)  # processed like any other

    def run(self) -> int:
        """Process frames until stopped or the camera's stream ends; returns 0. A camera
        that does not open raises InputError before anything started. Asked to stop
        before it started, it opens nothing more, logs its final status and returns 0."""
        if self._stopping():
            event(log, "info", "stopped during start-up", run_id=self.run_id)
            self._shutdown(None)
            return 0
        kernels = warm_kernels(self.cfg)
        self._open_camera()
        event(log, "info", kernels[0], **kernels[1])
        keys = getattr(self.sinks[0], "keys", None)
        event(log, "info", "tracker started", camera=self.cfg.camera.name, keys=keys,
              run_id=self.run_id, stall_s=self.cfg.stall_s)  # fmt: skip
        t_cap = None
        try:
            if self.view is not None:
                self.view.start()
                event(log, "info", "live view", url=self.view.url)
            t_cap = threading.Thread(target=self._capture, name="capture", daemon=True)
            t_cap.start()
            self.watchdog.start()
            self._loop()
        finally:
            self._shutdown(t_cap)
        return 0

    def _loop(self) -> None:
        next_status = time.monotonic() + self.cfg.status_interval_s
        self._last = {"frames": 0, "t": time.monotonic(), "detected": 0}
        use_recorded_prior = self.cfg.prior == PriorSource.RECORDING
        while not self._stopping():
            frame = self._slot.take(IDLE_WAIT_S)
            if frame is None and self._slot.closed:
                # The capture thread puts its last frame before it closes the slot.
                frame = self._slot.take(0.0)
                if frame is None:
                    break
            if frame is not None:
                self._process(frame, use_recorded_prior)
            if time.monotonic() >= next_status:
                next_status += self.cfg.status_interval_s
                self._step("status", lambda: self._status(self._last))
                for r in self._summaries:
                    r.tick()  # a summary is due even if no new one came
        if self.stats.frames == 0 and self._slot.closed:
            h = self.camera.health()
            event(log, "warning", "the stream ended without a pose",
                  camera_dropped=h.dropped, bad_frames=self.stats.bad_frames,
                  error=h.last_error)  # fmt: skip

    def _step(self, what: str, fn: Callable[[], object]) -> None:
        """Run one step that must not stop the daemon (or its shutdown): log its error."""
        try:
            fn()
        except Exception as e:
            event(log, "error", f"{what} failed", error=repr(e))

    def _shutdown(self, t_cap: threading.Thread | None) -> None:
        """Every step runs whatever the others raise: the Zenoh session is always
        closed (its token goes with it), and the last lines are always logged."""
        self._stop.set()
        self._step("watchdog stop", self.watchdog.stop)
        if self.view is not None:
            self._step("live view close", self.view.close)
        if t_cap is not None:
            t_cap.join(timeout=2 * READ_TIMEOUT_S + 0.1)
        self._step("camera close", self.camera.close)
        for r in self._summaries:
            self._step("summary", lambda r=r: r.tick(force=True))  # what is pending
        self._step("final status", lambda: self._status(self._last, final=True))
        self._close_links()
        event(log, "info", "tracker stopped", run_id=self.run_id)

    def _close_links(self) -> None:
        if self.robot is not None:
            self._step("robot close", self.robot.close)
        if self.trigger is not None:
            self._step("trigger close", self.trigger.close)
        self._close_sinks()

    def _close_sinks(self) -> None:
        for s in self.sinks:
            try:
                s.close()
            except Exception as e:  # close the others anyway
                event(log, "error", "sink close failed", sink=s.name, error=repr(e))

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
            if self.trigger is not None:
                # A fresh dict: the result's own quality stays as the pipeline made it.
                msg["quality"] = {
                    **msg["quality"],
                    **quality_fields(self.trigger.match(frame.t_ns)),
                }
            payload = encode(msg)
        except Exception as e:  # a bad frame must not stop the daemon
            s.bad_frames += 1
            self._bad_frames.add(seq=getattr(frame, "seq", None), error=repr(e))
            return
        t_pub = time.monotonic_ns()
        for sink in self.sinks:
            sink.publish_pose(msg, payload)
        t_done = time.monotonic_ns()
        self.watchdog.beat()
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

    # ------------------------------------------------------------------ liveliness

    def _alive_changed(self, state: str, seconds: float) -> None:
        """The watchdog's thread: hold the token exactly while poses flow, say so in the
        log, and send a status at once (the periodic one may be stuck too)."""
        flowing = state == FLOWING
        bound = self.watchdog.bound_s()
        for sink in self.sinks:
            if hasattr(sink, "set_alive"):
                sink.stale_after_s = bound
                sink.set_alive(flowing)
        if flowing:
            event(log, "info", "poses flowing", after_s=round(seconds, 3),
                  stalls=self.watchdog.stalls)  # fmt: skip
        else:
            event(log, "warning", "stalled: no pose, liveliness token withdrawn",
                  no_pose_s=round(seconds, 3), bound_s=round(bound, 3),
                  stalls=self.watchdog.stalls)  # fmt: skip
        # Out of cycle, from this thread: the periodic window is left where it is.
        self._publish_status(self._status_fields(time.monotonic(), dict(self._last)),
                             with_robot=False)  # fmt: skip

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

    def _status_fields(self, now: float, last: dict) -> dict:
        """The status since ``last`` (the counts at the previous status)."""
        s = self.stats
        dt = max(1e-9, now - last["t"])
        frames = s.frames - last["frames"]
        recent = list(s.latency_ns)[-frames:] if frames else []
        lat = np.array(recent, dtype=np.float64) / 1e6
        cam_h = self.camera.health()
        age = self.watchdog.age_s()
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
            "camera_interval_ms": _rounded(cam_h.interval_ms, 3),
            "camera_jitter_ms": _rounded(cam_h.interval_jitter_ms, 3),
            "reconnects": cam_h.reconnects,
            "bad_frames": s.bad_frames,
            "bad_priors": self.pipeline.bad_priors,
            "publish_errors": sum(sink.health().errors for sink in self.sinks),
            "alive": self.watchdog.state == FLOWING,
            "stalls": self.watchdog.stalls,
            "stall_bound_s": round(self.watchdog.bound_s(), 3),
            "pose_age_ms": None if age is None else round(age * 1e3, 1),
            "log_lost": logs.lost(),
        }
        if self.robot is not None:
            status["robot"] = self._robot_status()
        for part in (*self.sinks, self.trigger):  # the serial sink's and trigger's counters
            if part is not None and hasattr(part, "status"):
                status[part.name] = part.status()
        return status

    def _status(self, last: dict, final: bool = False) -> None:
        """Log the status since ``last`` (the previous one's counts: moved on here) and
        send it to the sinks; ``final``: the last one, logged only."""
        now = time.monotonic()
        status = self._status_fields(now, last)
        s = self.stats
        last.update(frames=s.frames, t=now, detected=s.detected)
        event(log, "info", "final status" if final else "status", **status)
        if not final:
            self._publish_status(status, with_robot=True)

    def _publish_status(self, status: dict, with_robot: bool) -> None:
        for sink in self.sinks:
            if hasattr(sink, "set_alive"):
                sink.stale_after_s = self.watchdog.bound_s()
        header = status_header(self.cfg.camera.name, self.run_id, time.monotonic_ns(),
                               time.time_ns())  # fmt: skip
        robot = status.get("robot") if with_robot else None
        for sink in self.sinks:
            try:
                sink.publish_status({**header, **status})
                if robot is not None:
                    sink.publish_robot(robot)
            except Exception as e:  # a status is not worth a crash, but say so
                event(log, "warning", "status not sent", sink=sink.name, error=repr(e))


def run_until_signal(
    daemon: Daemon, seconds: float | None = None, signals: StopSignals | None = None
) -> int:
    """Run ``daemon`` in this (the main) thread until SIGINT/SIGTERM/SIGHUP, the end of
    its stream, or ``seconds``; returns its exit code. ``signals``: handlers installed
    earlier (`tracker run` installs them first thing) and given to the daemon as its
    ``should_stop``; None installs them now."""
    if signals is None:
        signals = StopSignals().install()
        daemon._should_stop = signals.first_name
    timer = None
    if seconds is not None:
        timer = threading.Timer(seconds, daemon.stop)
        timer.daemon = True
        timer.start()
    rc = daemon.run()
    if timer is not None:
        timer.cancel()
    if signals.received:
        event(log, "info", "stopped by signal", signal=signals.received[0],
              signals=len(signals.received))  # fmt: skip
    return rc


def _rounded(x: float | None, digits: int) -> float | None:
    return None if x is None else round(x, digits)
