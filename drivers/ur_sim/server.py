"""The simulated UR controller's network side: RTDE on 30004, the dashboard on 29999,
the script port on 30003, all in one fixed-rate loop on one thread (a selector between
cycles), so the model, the script and the streams never race.

Run it in its own process (``python -m drivers.ur_sim`` or ``tracker sim-robot``): the
ur-rtde constructors hold the GIL while they connect, so a simulator in the client's
process would deadlock.
"""

from __future__ import annotations

import bisect
import json
import logging
import math
import selectors
import signal
import socket
import struct
import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from drivers.ur_sim import rtde_wire as w
from drivers.ur_sim.controller import Controller, encode_pose, flatten
from tracker.sim.ur_model import SAFETY_PROTECTIVE_STOP, URModel
from tracker.transforms import T_from_rotvec, interpolate, rotvec_from_R

log = logging.getLogger("drivers.ur_sim")

RTDE_PORT, DASHBOARD_PORT, SCRIPT_PORT = 30004, 29999, 30003
MAX_OUTBUF = 1 << 20  # a client this far behind is gone: drop it rather than buffer
SERIAL = "20235500001"


def _event(msg: str, **fields: object) -> None:
    log.info(msg, extra={"fields": {"event": msg, **fields}})


@dataclass
class _Conn:
    sock: socket.socket
    kind: str  # "rtde", "dashboard", "script"
    peer: str
    inbuf: bytearray = field(default_factory=bytearray)
    outbuf: bytearray = field(default_factory=bytearray)
    # RTDE only
    out_recipe: w.Recipe | None = None
    in_recipes: dict[int, w.Recipe] = field(default_factory=dict)
    every: int = 1  # send a U every this many cycles (the client's frequency)
    started: bool = False


@dataclass
class SimConfig:
    """host: address to bind (the ports are fixed). version: (major, minor, bugfix,
    build). rate_hz: the controller cycle (default 125 Hz for 3.x, 500 Hz otherwise)."""

    host: str = "127.0.0.1"
    version: tuple[int, int, int, int] = (5, 11, 1, 0)
    rate_hz: float | None = None

    @property
    def rate(self) -> float:
        """The cycle rate in Hz."""
        if self.rate_hz is not None:
            return self.rate_hz
        return 125.0 if self.version[0] <= 3 else 500.0


class URSimServer:
    """The controller: call :meth:`serve_forever` (returns after :meth:`stop`)."""

    def __init__(self, cfg: SimConfig, model: URModel | None = None) -> None:
        if not (math.isfinite(cfg.rate) and cfg.rate > 0):
            raise ValueError(f"rate must be finite and > 0, got {cfg.rate}")
        self.cfg = cfg
        self.ctl = Controller(model or URModel(), cfg.version)
        # SelectSelector: select() takes a µs timeout; epoll/poll round to whole ms,
        # which at 500 Hz would be half a period of jitter.
        self.sel = selectors.SelectSelector()
        self.conns: dict[socket.socket, _Conn] = {}
        self.listeners: dict[socket.socket, str] = {}
        self._stop = False
        self._frozen_until = 0.0
        self.cycles = 0
        #: (host monotonic ns, true pose vector) of the last 2 s of cycles.
        self._truth: deque = deque(maxlen=int(2 * cfg.rate) + 1)
        for port, kind in ((RTDE_PORT, "rtde"), (DASHBOARD_PORT, "dashboard"),
                           (SCRIPT_PORT, "script")):  # fmt: skip
            s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            s.bind((cfg.host, port))
            s.listen(8)
            s.setblocking(False)
            self.sel.register(s, selectors.EVENT_READ)
            self.listeners[s] = kind

    # ------------------------------------------------------------------ loop

    def stop(self) -> None:
        """Ask the loop to end (signal-safe: only sets a flag)."""
        self._stop = True

    def serve_forever(self) -> None:
        """Run the fixed-rate loop until :meth:`stop`; closes every socket at the end."""
        period = 1.0 / self.cfg.rate
        v = ".".join(map(str, self.cfg.version))
        _event("listening", host=self.cfg.host, version=v, rate_hz=self.cfg.rate)
        next_t = last = time.monotonic()
        try:
            while not self._stop:
                now = time.monotonic()
                if now >= next_t:
                    # The model (and so the RTDE timestamp) follows this host's clock, as a
                    # real controller's does, even when a loaded host runs a cycle late.
                    self._cycle(min(max(now - last, 1e-6), 10 * period))
                    last = now
                    next_t += period
                    if now - next_t > 10 * period:  # overran (suspended): resynchronise
                        next_t = now + period
                # Inputs every cycle, as a controller reads its registers, even when it runs
                # behind: catching up cycle after cycle without reading once starved the
                # inputs for 300+ ms on a loaded host, and the watchdog stopped a client
                # that was writing at 500 Hz.
                for key, ev in self.sel.select(max(0.0, next_t - time.monotonic())):
                    self._on_event(key.fileobj, ev)  # type: ignore[arg-type]
        finally:
            self.close()

    def close(self) -> None:
        """Close every connection and listener."""
        for c in list(self.conns.values()):
            self._drop(c, "server stopping")
        for s in list(self.listeners):
            self.sel.unregister(s)
            s.close()
        self.listeners.clear()
        self.sel.close()
        _event("stopped", cycles=self.cycles)

    def _cycle(self, dt_s: float) -> None:
        self.ctl.cycle()
        self.ctl.model.step(dt_s)
        self.cycles += 1
        self._truth.append((time.monotonic_ns(), self.ctl.model.true_pose()))
        if time.monotonic() < self._frozen_until:
            return
        snap = None
        for c in list(self.conns.values()):
            if c.kind == "rtde" and c.started and c.out_recipe and self.cycles % c.every == 0:
                if snap is None:
                    snap = self.ctl.snapshot()
                r = c.out_recipe
                data = bytes([r.recipe_id]) + r.fmt.pack(*flatten(r, snap))
                self._send(c, w.package(w.DATA_PACKAGE, data))

    # ------------------------------------------------------------------ I/O

    def _on_event(self, sock: socket.socket, ev: int) -> None:
        if sock in self.listeners:
            self._accept(sock, self.listeners[sock])
            return
        c = self.conns.get(sock)
        if c is None:
            return
        if ev & selectors.EVENT_WRITE:
            self._flush(c)
        if ev & selectors.EVENT_READ and sock in self.conns:
            try:
                data = sock.recv(65536)
            except (BlockingIOError, InterruptedError):
                return
            except OSError as e:
                self._drop(c, f"recv: {e}")
                return
            if not data:
                self._drop(c, "closed by client")
                return
            c.inbuf += data
            try:
                {"rtde": self._on_rtde, "dashboard": self._on_dashboard,
                 "script": self._on_script}[c.kind](c)  # fmt: skip
            except (ValueError, struct.error, UnicodeDecodeError) as e:
                self._drop(c, f"bad data: {e}")

    def _accept(self, lsock: socket.socket, kind: str) -> None:
        try:
            s, addr = lsock.accept()
        except (BlockingIOError, InterruptedError):
            return
        s.setblocking(False)
        s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        c = _Conn(s, kind, f"{addr[0]}:{addr[1]}")
        self.conns[s] = c
        self.sel.register(s, selectors.EVENT_READ)
        _event("client connected", port=kind, peer=c.peer)
        if kind == "dashboard":
            self._send(c, b"Connected: Universal Robots Dashboard Server\n")

    def _send(self, c: _Conn, data: bytes) -> None:
        if c.outbuf:
            c.outbuf += data
        else:
            try:
                n = c.sock.send(data)
            except (BlockingIOError, InterruptedError):
                n = 0
            except OSError as e:
                self._drop(c, f"send: {e}")
                return
            if n < len(data):
                c.outbuf += data[n:]
                self.sel.modify(c.sock, selectors.EVENT_READ | selectors.EVENT_WRITE)
        if len(c.outbuf) > MAX_OUTBUF:
            self._drop(c, "client not reading")

    def _flush(self, c: _Conn) -> None:
        try:
            n = c.sock.send(c.outbuf)
        except (BlockingIOError, InterruptedError):
            return
        except OSError as e:
            self._drop(c, f"send: {e}")
            return
        del c.outbuf[:n]
        if not c.outbuf:
            self.sel.modify(c.sock, selectors.EVENT_READ)

    def _drop(self, c: _Conn, reason: str) -> None:
        if self.conns.pop(c.sock, None) is None:
            return
        self.sel.unregister(c.sock)
        c.sock.close()
        _event("client disconnected", port=c.kind, peer=c.peer, reason=reason)

    # ------------------------------------------------------------------ RTDE

    def _on_rtde(self, c: _Conn) -> None:
        for kind, payload in w.split_packages(c.inbuf):
            if c.sock not in self.conns:
                return
            self._rtde_package(c, kind, payload)

    def _rtde_package(self, c: _Conn, kind: int, payload: bytes) -> None:
        if kind == w.V_REQUEST_PROTOCOL_VERSION:
            self._send(c, w.package(kind, b"\x01"))
        elif kind == w.V_GET_URCONTROL_VERSION:
            self._send(c, w.package(kind, struct.pack(">4I", *self.ctl.version)))
        elif kind == w.SETUP_OUTPUTS:
            freq, names = w.parse_output_setup(payload)
            r = w.Recipe(1, tuple(names), tuple(w.output_type(n) for n in names))
            if r.ok:
                c.out_recipe = r
                ok_freq = math.isfinite(freq) and freq > 0
                c.every = max(1, round(self.cfg.rate / freq)) if ok_freq else 1
            self._send(c, w.package(kind, r.setup_answer()))
            _event("rtde outputs", peer=c.peer, fields=len(names), frequency=freq, ok=r.ok)
        elif kind == w.SETUP_INPUTS:
            names = w.parse_input_setup(payload)
            rid = len(c.in_recipes) + 1
            r = w.Recipe(rid, tuple(names), tuple(w.input_type(n) for n in names))
            if r.ok:
                c.in_recipes[rid] = r
            self._send(c, w.package(kind, r.setup_answer()))
        elif kind == w.START:
            c.started = c.out_recipe is not None
            self._send(c, w.package(kind, b"\x01" if c.started else b"\x00"))
        elif kind == w.PAUSE:
            c.started = False
            self._send(c, w.package(kind, b"\x01"))
        elif kind == w.DATA_PACKAGE:
            if not payload:
                raise ValueError("empty data package")
            r = c.in_recipes.get(payload[0])
            if r is None:
                raise ValueError(f"data package for unknown input recipe {payload[0]}")
            self.ctl.write_inputs(w.decode_inputs(r, payload[1:]))
        # Text messages ('M') and anything else: ignored, as the controller does.

    # ------------------------------------------------------------ script port

    def _on_script(self, c: _Conn) -> None:
        # The client writes the whole program and never reads; a program is complete when
        # what arrived ends with its closing ``end``.
        text = c.inbuf.decode("utf-8", "replace")
        if text.lstrip().startswith("def ") and text.rstrip().endswith("end"):
            name = text.lstrip()[4:].split("(", 1)[0]
            c.inbuf.clear()
            self.ctl.start_program(source=f"script {name} ({len(text)} bytes)")
        elif len(c.inbuf) > 4 << 20:
            raise ValueError("script larger than 4 MB without its end")

    # -------------------------------------------------------------- dashboard

    def _on_dashboard(self, c: _Conn) -> None:
        while b"\n" in c.inbuf and c.sock in self.conns:
            line, _, rest = bytes(c.inbuf).partition(b"\n")
            c.inbuf[:] = rest
            reply = self._dashboard(line.decode("utf-8", "replace").strip(), c)
            if reply is not None and c.sock in self.conns:
                self._send(c, reply.encode() + b"\n")
            if reply == "Disconnected":
                self._drop(c, "quit")

    def _dashboard(self, cmd: str, c: _Conn) -> str | None:  # noqa: C901 (a command table)
        m = self.ctl.model
        low = cmd.lower()
        ver = ".".join(map(str, self.ctl.version))
        if low == "polyscopeversion":
            return f"URSoftware {ver} (simulated)"
        if low == "get serial number":
            return SERIAL
        if low == "is in remote control":
            return "true"
        if low == "stop":
            self.ctl.stop_program("dashboard stop")
            return "Stopped"
        if low == "programstate":
            return ("PLAYING" if m.program_running else "STOPPED") + " rtde_control"
        if low == "running":
            return f"Program running: {'true' if m.program_running else 'false'}"
        if low == "robotmode":
            return f"Robotmode: {_ROBOT_MODES.get(m.robot_mode, str(m.robot_mode))}"
        if low in ("safetystatus", "safetymode"):
            name = _SAFETY_MODES.get(m.safety_mode, str(m.safety_mode))
            return f"{'Safetystatus' if low == 'safetystatus' else 'Safetymode'}: {name}"
        if low == "unlock protective stop":
            if m.safety_mode != SAFETY_PROTECTIVE_STOP:
                return "Cannot unlock protective stop until 5s after occurrence. Always inspect"
            m.unlock()
            return "Protective stop releasing"
        if low == "close safety popup":
            return "closing safety popup"
        if low == "power on":
            m.power_on()
            return "Powering on"
        if low == "brake release":
            m.brake_release()
            return "Brake releasing"
        if low == "quit":
            return "Disconnected"
        if low.startswith("sim "):
            return self._sim_command(cmd[4:].strip())
        return f"could not understand: '{cmd}'"

    def _true_pose_at(self, t_ns: int) -> str:
        """The true TCP pose vector at host time ``t_ns`` (monotonic ns), interpolated
        between the last 2 s of cycles: the ground truth for time-alignment tests."""
        pts = list(self._truth)
        times = [t for t, _ in pts]
        i = bisect.bisect_left(times, t_ns)
        if not pts or i == 0 or i == len(pts):
            return "error: time outside the last 2 s of cycles"
        (t0, p0), (t1, p1) = pts[i - 1], pts[i]
        T = interpolate(
            T_from_rotvec(p0[3:], p0[:3]), T_from_rotvec(p1[3:], p1[:3]), (t_ns - t0) / (t1 - t0)
        )
        return encode_pose(np.concatenate([T[:3, 3], rotvec_from_R(T[:3, :3])]))

    def _sim_command(self, cmd: str) -> str:  # noqa: C901 (a command table)
        m = self.ctl.model
        parts = cmd.split()
        op, args = (parts[0].lower(), parts[1:]) if parts else ("", [])
        try:
            nums = [float(a) for a in args]
        except ValueError:
            return f"error: numbers expected: {args}"
        if not all(math.isfinite(x) for x in nums):
            return f"error: non-finite number: {args}"
        if op == "protective_stop":
            self._fault_stop(m.protective_stop, "protective stop")
        elif op == "estop":
            self._fault_stop(m.emergency_stop, "emergency stop")
        elif op == "estop_release":
            m.unlock()
        elif op == "drop_connection":
            n = 0
            for other in list(self.conns.values()):
                if other.kind in ("rtde", "script"):
                    self._drop(other, "sim drop_connection")
                    n += 1
            return f"ok dropped {n}"
        elif op == "freeze" and len(nums) == 1 and nums[0] >= 0:
            self._frozen_until = time.monotonic() + nums[0]
            _event("stream frozen", seconds=nums[0])
        elif op == "offset" and len(nums) in (6, 12):
            m.set_offset(nums[:6], nums[6:] or None)
        elif op == "teleport" and len(nums) == 6:
            return self._teleport(nums)
        elif op == "true_pose":
            return encode_pose(m.true_pose())
        elif op == "true_pose_at" and len(nums) == 1:
            return self._true_pose_at(int(nums[0]))
        elif op == "reported_pose":
            return encode_pose(m.reported_pose())
        elif op == "state":
            return json.dumps({
                "robot_mode": m.robot_mode, "safety_mode": m.safety_mode,
                "program_running": m.program_running, "motion": m.motion.name,
                "twist": m.twist.tolist(), "t_s": m.t_s,
                "programs_started": self.ctl.programs_started,
            })  # fmt: skip
        else:
            return f"error: unknown sim command: '{cmd}'"
        return "ok"

    def _teleport(self, pose: list[float]) -> str:
        # Put the TCP somewhere at once (a test's or the closed-loop demo's start pose):
        # only at rest, so no motion law ever sees the jump.
        m = self.ctl.model
        if not m.at_rest:
            return "error: teleport only at rest"
        m.T_base_tcp = T_from_rotvec(pose[3:], pose[:3])
        _event("teleported", pose=pose)
        return "ok"

    def _fault_stop(self, action, what: str) -> None:
        was = self.ctl.program_running
        action()
        _event(what)
        if was:
            _event("program stopped", reason=what, t_s=round(self.ctl.model.t_s, 4))


_ROBOT_MODES = {-1: "NO_CONTROLLER", 0: "DISCONNECTED", 1: "CONFIRM_SAFETY", 2: "BOOTING",
                3: "POWER_OFF", 4: "POWER_ON", 5: "IDLE", 6: "BACKDRIVE", 7: "RUNNING"}  # fmt: skip
_SAFETY_MODES = {1: "NORMAL", 2: "REDUCED", 3: "PROTECTIVE_STOP", 4: "RECOVERY",
                 5: "SAFEGUARD_STOP", 6: "SYSTEM_EMERGENCY_STOP",
                 7: "ROBOT_EMERGENCY_STOP", 8: "VIOLATION", 9: "FAULT"}  # fmt: skip


def parse_version(text: str) -> tuple[int, int, int, int]:
    """``"5.11.1"`` or ``"5.11.1.108318"`` → (major, minor, bugfix, build). ValueError
    on anything else."""
    parts = text.strip().split(".")
    if not 3 <= len(parts) <= 4 or not all(p.isdigit() for p in parts):
        raise ValueError(f"version must be like 5.11.1 or 3.15.7.0, got {text!r}")
    nums = [int(p) for p in parts] + [0] * (4 - len(parts))
    if nums[0] not in (3, 5):
        raise ValueError(f"only the 3.x (CB3) and 5.x (e-Series) families, got {text!r}")
    return nums[0], nums[1], nums[2], nums[3]


def run(cfg: SimConfig, model: URModel | None = None) -> int:
    """Serve until SIGINT/SIGTERM; returns 0. OSError when a port cannot be bound."""
    server = URSimServer(cfg, model)
    got: list[str] = []

    def on_signal(signum, _frame) -> None:
        # Only set flags: the handler may interrupt the loop inside the log's lock.
        got.append(signal.Signals(signum).name)
        server.stop()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    server.serve_forever()
    if got:
        _event("stopped by signal", signal=got[0])
    return 0
