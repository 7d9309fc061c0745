"""The daemon: config → camera driver → pipeline → Zenoh.

Two threads: the capture thread reads the newest frame from the camera into a one-frame
mailbox (a frame still there when a newer one arrives is dropped and counted — stale
frames are never queued); the main thread takes it, runs the pipeline and publishes.
A bad frame is logged and skipped; a lost camera is reopened with exponential backoff;
SIGINT/SIGTERM stop everything within a second. Logs are JSON lines on stderr; a status
line (and a ``status`` message on Zenoh) every ``daemon.status_interval_s``.
"""

from __future__ import annotations

import json
import sys
import threading
import time
from dataclasses import dataclass, field
from datetime import UTC, datetime

import numpy as np

from tracker import camera_info
from tracker.app.config import Config
from tracker.errors import InputError
from tracker.pipeline import Pipeline
from tracker.schema import encode, pose_message

_LEVELS = {"debug": 10, "info": 20, "warning": 30, "error": 40}


class Log:
    """Structured logs: one JSON object per line on stderr."""

    def __init__(self, level: str = "info", stream=None) -> None:
        self.level = _LEVELS[level]
        self.stream = stream or sys.stderr
        # Re-entrant: a signal handler that logs may interrupt a write in this thread.
        self._lock = threading.RLock()

    def __call__(self, level: str, msg: str, **fields) -> None:
        if _LEVELS[level] < self.level:
            return
        rec = {
            "t": datetime.now(UTC).isoformat(timespec="milliseconds"),
            "level": level,
            "msg": msg,
        }
        rec.update(fields)
        with self._lock:
            self.stream.write(json.dumps(rec, default=str) + "\n")
            self.stream.flush()


@dataclass
class Stats:
    frames: int = 0
    detected: int = 0
    by_status: dict = field(
        default_factory=lambda: {"ok": 0, "degraded": 0, "ambiguous": 0, "lost": 0}
    )
    drops: int = 0
    bad_frames: int = 0
    latency_ns: list = field(default_factory=list)
    #: Per-frame stage times (ns): detect, p3p, select, encode, publish; for benchmarks.
    stages: list = field(default_factory=list)
    keep_stages: bool = False


def build_camera(cfg: Config):
    """The camera driver and its intrinsics, plus extrinsics when the source has them."""
    c = cfg.camera
    T_base_cam, T_tcp_tool = cfg.T_base_cam, cfg.T_tcp_tool
    if c.driver == "replay":
        from drivers.recording import Recording
        from drivers.replay_camera import ReplayCamera

        rec = Recording(c.replay.path)
        # Decoded frames are kept: preload only what fits in the configured budget.
        size = len(rec) * rec.camera.width * rec.camera.height * 3
        preload = size <= c.replay.preload_mb * 2**20
        cam = ReplayCamera(rec, speed=c.replay.speed, loop=c.replay.loop, preload=preload)
        model = camera_info.load(c.calibration) if c.calibration else rec.camera
        if cfg.extrinsics_source == "recording":
            T_base_cam, T_tcp_tool = rec.T_base_cam, rec.T_tcp_tool
            if cfg.prior == "recording" and (T_base_cam is None or T_tcp_tool is None):
                raise InputError(
                    f"{cfg.path}: prior.source: the recording {c.replay.path} has no "
                    "T_base_cam/T_tcp_tool, so its robot poses cannot be a prior"
                )
        return cam, model, T_base_cam, T_tcp_tool
    model = camera_info.load(c.calibration)
    if c.driver == "opencv":
        from drivers.opencv_camera import OpenCVCamera

        o = c.opencv
        return (
            OpenCVCamera(o.device, o.width, o.height, o.fps, o.fourcc),
            model,
            T_base_cam,
            T_tcp_tool,
        )
    raise InputError(f"{cfg.path}: camera.driver: {c.driver!r} has no driver in this build yet")


class Daemon:
    def __init__(self, cfg: Config, log: Log | None = None) -> None:
        from drivers.zenoh_io import TrackerPublisher, session_config

        self.cfg = cfg
        self.log = log or Log(cfg.log_level)
        if cfg.prior == "robot":
            # Never run without the prior the config asked for.
            raise InputError(
                f"{cfg.path}: prior.source: 'robot' needs the ur-rtde driver, not in this build yet"
            )
        self.camera, self.model, T_base_cam, T_tcp_tool = build_camera(cfg)
        m = cfg.marker
        self.pipeline = Pipeline(
            self.model, np.array(m.points), m.detector_config(),
            T_base_cam=T_base_cam, T_tcp_tool=T_tcp_tool,
        )  # fmt: skip
        calibration = {
            "camera_info": camera_info.to_dict(self.model),
            "T_base_cam": None if T_base_cam is None else np.asarray(T_base_cam).tolist(),
            "T_tcp_tool": None if T_tcp_tool is None else np.asarray(T_tcp_tool).tolist(),
            "marker": {"points": [list(p) for p in m.points], "color_bgr": list(m.color_bgr)},
        }
        z = cfg.zenoh
        try:
            self.pub = TrackerPublisher(
                session_config(z.mode, z.listen, z.connect, z.multicast_scouting),
                cfg.camera.name, calibration, z.key_prefix,
            )  # fmt: skip
        except Exception as e:  # zenoh.ZError: endpoint in use, unknown host, ...
            msg = str(e).strip().splitlines()[0] if str(e).strip() else e.__class__.__name__
            raise InputError(f"{cfg.path}: zenoh: cannot open the session ({msg})") from None
        self.stats = Stats()
        self._cond = threading.Condition()
        self._slot = None
        self._eos = False
        self._stop = threading.Event()
        self._warned_shape: tuple | None = None

    # ------------------------------------------------------------------ capture

    def _capture(self) -> None:
        from drivers.protocols import CameraError, EndOfStream

        backoff, opened = 0.1, False
        while not self._stop.is_set():
            try:
                if not opened:
                    self.camera.open()
                    opened, backoff = True, 0.1
                    self.log(
                        "info",
                        "camera open",
                        camera=self.cfg.camera.name,
                        driver=self.cfg.camera.driver,
                    )
                frame = self.camera.read_latest(0.2)
                if frame is None:
                    continue
                with self._cond:
                    if self._slot is not None:
                        self.stats.drops += 1  # the processor is behind: drop, never queue
                    self._slot = frame
                    self._cond.notify()
            except EndOfStream:
                self.log("info", "end of stream")
                with self._cond:
                    self._eos = True
                    self._cond.notify()
                return
            except CameraError as e:
                if opened:
                    self.log(
                        "warning", "camera lost, reconnecting", error=str(e), backoff_s=backoff
                    )
                    self.camera.close()
                    opened = False
                self._stop.wait(backoff)
                backoff = min(2.0 * backoff, 2.0)
            except Exception as e:  # the capture loop must survive anything
                self.log("error", "capture error", error=repr(e))
                self._stop.wait(backoff)
                backoff = min(2.0 * backoff, 2.0)

    # ------------------------------------------------------------------ processing

    def stop(self) -> None:
        self._stop.set()
        with self._cond:
            self._cond.notify_all()

    def run(self) -> int:
        self.log("info", "tracker started", camera=self.cfg.camera.name, keys=self.pub.keys)
        t_cap = threading.Thread(target=self._capture, name="capture", daemon=True)
        t_cap.start()
        next_status = time.monotonic() + self.cfg.status_interval_s
        last = {"frames": 0, "t": time.monotonic(), "detected": 0}
        use_recorded_prior = self.cfg.prior == "recording"
        try:
            while not self._stop.is_set():
                with self._cond:
                    if self._slot is None and not self._eos:
                        self._cond.wait(0.1)
                    frame, self._slot = self._slot, None
                    eos = self._eos
                if frame is None:
                    if eos:
                        break
                else:
                    self._process(frame, use_recorded_prior)
                if time.monotonic() >= next_status:
                    self._status(last)
                    next_status += self.cfg.status_interval_s
        finally:
            self._stop.set()
            t_cap.join(timeout=0.5)
            self.camera.close()
            self._status(last, final=True)
            self.pub.close()
            self.log("info", "tracker stopped")
        return 0

    def _process(self, frame, use_recorded_prior: bool) -> None:
        s = self.stats
        shape = frame.image.shape[:2]
        if shape != (self.model.height, self.model.width) and shape != self._warned_shape:
            self._warned_shape = shape
            self.log(
                "error", "frame size differs from the calibration: no detection possible",
                frame=f"{shape[1]}×{shape[0]}",
                calibration=f"{self.model.width}×{self.model.height}",
            )  # fmt: skip
        try:
            prior = frame.T_base_tcp if use_recorded_prior else None
            res = self.pipeline.process(frame.image, frame.t_ns, frame.seq, prior)
            t_enc = time.monotonic_ns()
            payload = encode(pose_message(res, self.cfg.camera.name, t_enc))
        except Exception as e:  # a bad frame must not stop the daemon
            s.bad_frames += 1
            self.log("warning", "bad frame skipped", seq=getattr(frame, "seq", None), error=repr(e))
            return
        t_pub = time.monotonic_ns()
        self.pub.publish_pose(payload)
        if s.keep_stages:
            done = time.monotonic_ns()
            work = sum(res.stage_ns.values())
            s.stages.append(
                {**res.stage_ns, "encode": t_pub - t_enc, "publish": done - t_pub,
                 "wait": t_enc - frame.t_ns - work}
            )  # fmt: skip
        s.frames += 1
        s.by_status[res.status] += 1
        s.detected += res.status != "lost"
        s.latency_ns.append(time.monotonic_ns() - frame.t_ns)
        if len(s.latency_ns) > 5000:
            del s.latency_ns[:2500]

    def _status(self, last: dict, final: bool = False) -> None:
        s = self.stats
        now = time.monotonic()
        dt = max(1e-9, now - last["t"])
        frames = s.frames - last["frames"]
        lat = (
            np.array(s.latency_ns[-max(frames, 1) :]) / 1e6 if s.latency_ns else np.array([np.nan])
        )
        cam_h = self.camera.health()
        status = {
            "camera": self.cfg.camera.name,
            "fps": round(frames / dt, 1),
            "detection_rate": round((s.detected - last["detected"]) / frames, 3)
            if frames
            else None,
            "latency_ms_p50": round(float(np.nanmedian(lat)), 3) if frames else None,
            "latency_ms_max": round(float(np.nanmax(lat)), 3) if frames else None,
            "frames": s.frames,
            "by_status": dict(s.by_status),
            "drops": s.drops,
            "camera_dropped": cam_h.dropped,
            "camera_skipped": cam_h.skipped,
            "reconnects": cam_h.reconnects,
            "bad_frames": s.bad_frames,
            "publish_errors": self.pub.errors,
        }
        last.update(frames=s.frames, t=now, detected=s.detected)
        self.log("info", "final status" if final else "status", **status)
        if not final:
            self.pub.publish_status(status)
