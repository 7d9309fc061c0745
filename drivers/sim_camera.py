"""A rendered camera looking at the simulated UR arm's tool: the cell without hardware.

Each frame is captured (stamped) on this host's clock, then the UR controller simulator
(:mod:`drivers.ur_sim`) is asked over its dashboard where its TCP *truly* was at that
time (``sim true_pose_at``), and the mark is rendered there through the configured
camera — while the simulator's RTDE stream reports the TCP with whatever kinematic
error it was told to add. Rendering takes a few ms, so frames reach the reader later
than their capture time, as a real camera's do. Each frame carries its ground truth.
"""

from __future__ import annotations

import json
import math
import socket
import time

import numpy as np

from drivers.protocols import CameraDisconnected, CameraHealth, Frame
from tracker._types import F64
from tracker.camera import CameraModel
from tracker.sim import render as rd
from tracker.transforms import T_from_rotvec, inv

#: How far behind "now" a frame is stamped: the simulator must have stepped past it.
_CAPTURE_LAG_NS = 5_000_000


class SimCamera:
    """Camera protocol: frames at ``fps`` of the tool at the simulator's true TCP.

    T_base_cam: where the camera truly is in the robot base (4, 4). T_tcp_tool: where the
    mark truly is on the TCP (4, 4). noise: Gaussian σ in grey levels. mark: the mark's
    points and colours (the seed's triangle by default).
    """

    def __init__(
        self,
        robot_host: str,
        model: CameraModel,
        T_base_cam: F64,
        T_tcp_tool: F64,
        fps: float = 30.0,
        noise: float = 2.0,
        seed: int = 0,
        mark: rd.ToolMark | None = None,
    ) -> None:
        if not (math.isfinite(fps) and fps > 0):
            raise ValueError(f"sim camera: fps must be > 0, got {fps}")
        self.host = robot_host
        self.model = model
        self.T_cam_base = inv(np.asarray(T_base_cam, dtype=np.float64))
        self.T_tcp_tool = np.asarray(T_tcp_tool, dtype=np.float64)
        self.period_ns = int(1e9 / fps)
        self.noise = noise
        self.seed = seed
        self.mark = mark or rd.ToolMark()
        self._background = rd.clutter(model.width, model.height, seed)
        self._sock: socket.socket | None = None
        self._rfile = None
        self._health = CameraHealth()
        self._seq = 0
        self._next_ns: int | None = None

    def open(self) -> None:
        try:
            self._sock = socket.create_connection((self.host, 29999), timeout=2.0)
            self._rfile = self._sock.makefile("r")
            self._rfile.readline()  # the dashboard's welcome line
        except OSError as e:
            self.close()
            raise CameraDisconnected(f"sim camera: no simulator at {self.host}: {e}") from None
        if self._health.delivered:
            self._health.reconnects += 1
        self._health.connected = True

    def close(self) -> None:
        for f in (self._rfile, self._sock):
            if f is not None:
                f.close()
        self._sock = self._rfile = None
        self._health.connected = False

    def health(self) -> CameraHealth:
        return self._health

    def read_next(self, timeout: float) -> Frame | None:
        return self._read(timeout)

    def read_latest(self, timeout: float) -> Frame | None:
        return self._read(timeout)  # frames are made when asked for: none is ever stale

    def _read(self, timeout: float) -> Frame | None:
        if self._sock is None:
            raise CameraDisconnected("sim camera: not open")
        now = time.monotonic_ns()
        if self._next_ns is None or self._next_ns < now - self.period_ns:
            self._next_ns = now  # the first frame, or the reader fell behind: no backlog
        if self._next_ns - now > timeout * 1e9:
            time.sleep(timeout)
            return None
        time.sleep(max(0.0, (self._next_ns - now) / 1e9))
        t_capture = self._next_ns - _CAPTURE_LAG_NS
        self._next_ns += self.period_ns
        T_base_tcp = self._true_pose_at(t_capture)
        T_cam_tool = self.T_cam_base @ T_base_tcp @ self.T_tcp_tool
        scene = rd.Scene(
            self.model,
            T_cam_tool=T_cam_tool,
            tool=self.mark,
            T_cam_base=self.T_cam_base,
            background=self._background,
            effects=rd.Effects(noise_sigma=self.noise, seed=self.seed * 100003 + self._seq),
        )
        image = rd.render(scene)
        frame = Frame(seq=self._seq, t_ns=t_capture, image=image, T_cam_tool_true=T_cam_tool)
        self._seq += 1
        self._health.delivered += 1
        return frame

    def _true_pose_at(self, t_ns: int) -> F64:
        try:
            self._sock.sendall(f"sim true_pose_at {t_ns}\n".encode())
            line = self._rfile.readline()
        except OSError as e:
            self._health.last_error = str(e)
            raise CameraDisconnected(f"sim camera: simulator lost: {e}") from None
        try:
            v = json.loads(line)
            ok = isinstance(v, list) and len(v) == 6 and all(math.isfinite(x) for x in v)
        except (ValueError, TypeError):
            ok = False
        if not ok:
            self._health.last_error = line.strip() or "no answer"
            raise CameraDisconnected(f"sim camera: bad answer from the simulator: {line!r}")
        return T_from_rotvec(v[3:], v[:3])
