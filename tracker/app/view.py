"""The live view: a small local web page served by the daemon (``[view]`` in the config).

``GET /`` is the page, ``GET /stream.mjpg`` the overlaid camera image as an MJPEG stream
(``multipart/x-mixed-replace``, one JPEG a part), ``GET /state.json`` the numbers: the
newest pose, the frame rate, sampled latencies and the counts by status.

Nothing here may slow the frame path, so there are three sides, each with its own pace:

* the daemon's observer (:meth:`LiveView.observe`) only drops the newest report into a
  one-item mailbox (:class:`tracker.app.slot.LatestSlot`, newest wins) — one lock;
* one ``view`` thread wakes ``view.fps`` times a second, takes the newest report, renders
  the state JSON and — only while a stream has a watcher — the overlay and its JPEG;
* one thread per HTTP client (``ThreadingHTTPServer``) sends the newest JPEG whenever
  there is a new one. A client that reads slowly just skips frames; one that stops
  reading is dropped when a frame's send makes no progress for :data:`SEND_TIMEOUT_S`
  (its kernel send buffer is capped at :data:`SEND_BUFFER_BYTES`), and no other thread
  ever waits for it.
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import socket
import sys
import threading
import time
from collections import deque
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any

import cv2
import numpy as np

from tracker.app import overlay
from tracker.app.config import ViewConfig
from tracker.app.logs import event
from tracker.app.slot import LatestSlot
from tracker.app.view_page import PAGE
from tracker.camera import CameraModel
from tracker.errors import InputError
from tracker.transforms import quat_xyzw

log = logging.getLogger("tracker.view")

#: Longest a client's send of one frame (or its request) may take before it is dropped (s).
SEND_TIMEOUT_S = 2.0
#: Kernel send buffer per stream client (bytes): bounds what a stalled client holds.
SEND_BUFFER_BYTES = 256 * 1024
#: The latency figures in state.json cover the view's samples of this long (s).
WINDOW_S = 2.0
#: How often a waiting stream client checks for a stop (s).
_WAKE_S = 0.25
BOUNDARY = "frame"


class _Server(ThreadingHTTPServer):
    daemon_threads = True  # a stuck client's thread never holds the process up
    view: LiveView

    def handle_error(self, request, client_address) -> None:
        # A client that went away mid-request is routine: a debug line, not a traceback
        # on stderr; anything else is a bug worth an error line.
        e = sys.exc_info()[1]
        level = "debug" if isinstance(e, OSError) else "error"
        event(log, level, "view request failed", client=str(client_address), error=repr(e))


class _Handler(BaseHTTPRequestHandler):
    server: _Server
    timeout = SEND_TIMEOUT_S  # socket timeout: bounds reading the request and each send

    def do_GET(self) -> None:
        view = self.server.view
        path = self.path.split("?", 1)[0]
        if path in ("/", "/index.html"):
            self._send(200, "text/html; charset=utf-8", PAGE.encode())
        elif path == "/state.json":
            self._send(200, "application/json", view.state_bytes())
        elif path == "/stream.mjpg":
            view.stream(self)
        else:
            self._send(404, "text/plain; charset=utf-8", b"not found\n")

    def _send(self, code: int, kind: str, body: bytes) -> None:
        self.send_response(code)
        self.send_header("Content-Type", kind)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "no-store")
        self.end_headers()
        self.wfile.write(body)

    def log_message(self, format: str, *args: Any) -> None:
        pass  # one line per request would flood the daemon's log


def _summary(values: list[float]) -> dict | None:
    if not values:
        return None
    a = np.asarray(values, dtype=np.float64)
    return {"p50": round(float(np.median(a)), 3), "max": round(float(a.max()), 3)}


class LiveView:
    """The page, its stream and its numbers for one daemon.

    Binds ``cfg.listen`` at construction (a port in use is an :class:`InputError` naming
    ``view.listen`` in ``where``); :meth:`start` starts serving, :meth:`close` stops it
    within a few tenths of a second. camera: the frames' model (the overlay's
    distortion); marker_points: (3, 3) tool frame, m (the axes' length); stats: the
    daemon's :class:`tracker.app.service.Stats`, read only.
    """

    def __init__(
        self,
        cfg: ViewConfig,
        camera: CameraModel,
        *,
        camera_name: str,
        marker_points: np.ndarray,
        stats: Any,
        where: str = "config",
    ) -> None:
        self.cfg, self.camera, self.camera_name, self.stats = cfg, camera, camera_name, stats
        self.axis_length_m = overlay.axis_length_for(marker_points)
        host, port = cfg.address
        try:
            self._server = _Server((host, port), _Handler, bind_and_activate=True)
        except OSError as e:
            why = e.strerror or e.__class__.__name__
            raise InputError(
                f"{where}: view.listen: cannot listen on {cfg.listen} ({why})"
            ) from None
        self._server.view = self
        self._slot: LatestSlot = LatestSlot()
        self._stop = threading.Event()
        self._cond = threading.Condition()
        self._jpeg: bytes | None = None
        self._jpeg_n = 0  # JPEGs made so far; a stream client sends each new one once
        self._jpeg_seq = -1
        self._watchers = 0
        self._clients: set[socket.socket] = set()
        self._latest: Any = None  # the newest FrameReport the view took
        self._encoded_from: Any = None
        self._samples: deque = deque()  # (t_s, detect_ms, pipeline_ms, latency_ms)
        self._frames: deque = deque()  # (t_s, stats.frames)
        self._sent: deque = deque()  # (t_s,) of each JPEG made
        self._encode_ms = 0.0
        self._state = self._state_json(time.monotonic())
        self._threads: list[threading.Thread] = []

    @property
    def url(self) -> str:
        host, port = self._server.server_address[:2]
        return f"http://{host}:{port}/"

    # ------------------------------------------------------------------ frame path

    def observe(self, report: Any) -> None:
        """The daemon's observer: keep the newest report (a FrameReport); nothing else."""
        self._slot.put(report)

    # ------------------------------------------------------------------ lifecycle

    def start(self) -> None:
        """Serve the page and start the view thread."""
        http = threading.Thread(
            target=self._server.serve_forever, kwargs={"poll_interval": 0.05},
            name="view-http", daemon=True,
        )  # fmt: skip
        loop = threading.Thread(target=self._loop, name="view", daemon=True)
        self._threads = [http, loop]
        for t in self._threads:
            t.start()

    def close(self) -> None:
        """Stop serving: clients are cut off, the threads end."""
        self._stop.set()
        with self._cond:
            self._cond.notify_all()
        if self._threads:
            self._server.shutdown()  # returns once serve_forever saw it (≤ poll_interval)
        self._server.server_close()
        with self._cond:
            clients = list(self._clients)
        for s in clients:  # a client thread blocked in a send wakes with an error
            with contextlib.suppress(OSError):
                s.shutdown(socket.SHUT_RDWR)
        for t in self._threads:
            t.join(timeout=1.0)

    # ------------------------------------------------------------------ the view thread

    def _loop(self) -> None:
        period = 1.0 / self.cfg.fps
        next_t = time.monotonic()
        while not self._stop.wait(max(0.0, next_t - time.monotonic())):
            now = time.monotonic()
            next_t = max(next_t + period, now)  # behind (a slow encode): skip, never burst
            try:
                self._tick(now)
            except Exception as e:  # the view must not die of one bad frame
                event(log, "error", "view frame failed", error=repr(e))

    def _tick(self, now: float) -> None:
        report = self._slot.take(0.0)
        if report is not None:
            self._latest = report
            r = report.result
            st = r.stage_ns or {}
            self._samples.append((now, st.get("detect", 0) / 1e6, sum(st.values()) / 1e6,
                                  (report.t_done_ns - r.t_capture_ns) / 1e6))  # fmt: skip
        self._frames.append((now, self.stats.frames))
        for q in (self._samples, self._frames, self._sent):
            while q and now - q[0][0] > WINDOW_S:
                q.popleft()
        if self._watchers and self._latest is not None and self._latest is not self._encoded_from:
            self._encode(self._latest)
            self._sent.append((now,))
        self._state = self._state_json(now)

    def _encode(self, report: Any) -> None:
        t0 = time.perf_counter()
        r = report.result
        img = overlay.draw(report.frame.image, self.camera, r, axis_length_m=self.axis_length_m,
                           latency_ns=report.t_done_ns - r.t_capture_ns)  # fmt: skip
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, self.cfg.jpeg_quality])
        if not ok:
            raise RuntimeError("JPEG encoding failed")
        self._encode_ms = (time.perf_counter() - t0) * 1e3
        self._encoded_from = report
        with self._cond:
            self._jpeg, self._jpeg_seq = buf.tobytes(), int(r.seq)
            self._jpeg_n += 1
            self._cond.notify_all()

    def _state_json(self, now: float) -> bytes:
        s = self.stats
        report = self._latest
        r = None if report is None else report.result
        pose = None if r is None else (r.T_base_tool if r.T_base_tool is not None else r.T_cam_tool)
        frames = list(self._frames)
        fps = None
        if len(frames) >= 2 and frames[-1][0] > frames[0][0]:
            fps = round((frames[-1][1] - frames[0][1]) / (frames[-1][0] - frames[0][0]), 1)
        samples = list(self._samples)
        state = {
            "camera": self.camera_name,
            "seq": None if r is None else int(r.seq),
            "status": None if r is None else str(r.status),
            "reason": None if r is None else r.quality.get("reason"),
            "selected_by": None if r is None else r.selected_by,
            "frame": None if pose is None else ("base" if r.T_base_tool is not None else "camera"),
            "position_mm": None if pose is None else (1e3 * np.asarray(pose)[:3, 3]).tolist(),
            "quaternion_xyzw": None if pose is None else _quat(np.asarray(pose)),
            "n_candidates": None if r is None else len(r.all_candidates),
            "age_ms": None
            if report is None
            else round((time.monotonic_ns() - r.t_capture_ns) / 1e6, 1),
            "fps": fps,
            "detect_ms": _summary([x[1] for x in samples]),
            "pipeline_ms": _summary([x[2] for x in samples]),
            "latency_ms": _summary([x[3] for x in samples]),
            "frames": s.frames,
            "by_status": {str(k): v for k, v in dict(s.by_status).items()},
            "drops": s.drops,
            "bad_frames": s.bad_frames,
            "view": {
                "watchers": self._watchers,
                "sent_fps": round(len(self._sent) / WINDOW_S, 1),
                "images": self._jpeg_n,
                "encode_ms": round(self._encode_ms, 2),
            },
        }
        return json.dumps(state, default=_plain).encode()

    def state_bytes(self) -> bytes:
        """The newest state.json body."""
        return self._state

    # ------------------------------------------------------------------ stream clients

    def stream(self, h: _Handler) -> None:
        """Send the newest JPEG to the client of ``h`` whenever there is a new one, until
        it goes away, stops reading (dropped), or the view closes."""
        sock = h.connection
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, SEND_BUFFER_BYTES)
        h.send_response(200)
        h.send_header("Content-Type", f"multipart/x-mixed-replace; boundary={BOUNDARY}")
        h.send_header("Cache-Control", "no-store")
        h.end_headers()
        with self._cond:
            self._watchers += 1
            self._clients.add(sock)
        last = 0
        try:
            while not self._stop.is_set():
                with self._cond:
                    if self._jpeg_n == last:
                        self._cond.wait(_WAKE_S)
                    n, jpeg, seq = self._jpeg_n, self._jpeg, self._jpeg_seq
                if n == last or jpeg is None or self._stop.is_set():
                    continue
                last = n
                head = (
                    f"--{BOUNDARY}\r\nContent-Type: image/jpeg\r\n"
                    f"Content-Length: {len(jpeg)}\r\nX-Frame-Seq: {seq}\r\n\r\n"
                ).encode()
                h.wfile.write(head + jpeg + b"\r\n")
        except OSError as e:  # gone, or stuck past SEND_TIMEOUT_S (socket.timeout is one)
            event(log, "info", "view client dropped", client=h.client_address[0],
                  error=e.__class__.__name__)  # fmt: skip
        finally:
            with self._cond:
                self._watchers -= 1
                self._clients.discard(sock)
            h.close_connection = True


def _quat(T: np.ndarray) -> list[float]:
    return [float(v) for v in quat_xyzw(T[:3, :3])]


def _plain(v: Any) -> Any:
    """JSON for what json does not know (NumPy scalars); NaN is kept out by the callers."""
    if isinstance(v, np.generic):
        x = v.item()
        return None if isinstance(x, float) and not math.isfinite(x) else x
    return str(v)
