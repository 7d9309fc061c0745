"""`tracker demo`: the whole cell on loopback, no hardware.

Starts the UR controller simulator (`tracker sim-robot`, its own process), tells it to
report its TCP with 5 mm / 1° of kinematic error, moves the arm about through the real
ur-rtde control interface, and runs the daemon on ``config/sim-cell.toml``: a camera
rendering the mark at the simulator's *true* TCP, the *reported* TCP as the prior.
Poses go to Zenoh like any daemon's, and the live view is on (``[view]``: its listen
address from the config, 127.0.0.1:8090 by default); the command prints where to
subscribe and the page's address.
"""

from __future__ import annotations

import ipaddress
import math
import socket
import subprocess
import sys
import threading
import time
from dataclasses import replace
from pathlib import Path

from tracker._types import F64
from tracker.app import config as cfgmod
from tracker.app import logs
from tracker.app.service import Daemon, run_until_signal
from tracker.errors import InputError
from tracker.sim.ur_model import T_from_pose

DEFAULT_CONFIG = Path(__file__).resolve().parents[2] / "config" / "sim-cell.toml"
#: The kinematic error the simulated robot reports with: translation m, rotation rad.
ERROR_M, ERROR_RAD = 0.005, math.radians(1.0)


class Dashboard:
    """The simulator's dashboard (port 29999): one command, one reply line."""

    def __init__(self, host: str, timeout_s: float = 5.0) -> None:
        self.sock = socket.create_connection((host, 29999), timeout=timeout_s)
        self.rfile = self.sock.makefile("r")
        self.rfile.readline()  # the welcome line
        self._lock = threading.Lock()

    @classmethod
    def when_up(cls, host: str, timeout_s: float, proc: subprocess.Popen) -> Dashboard:
        """The dashboard of the simulator ``proc`` is starting on ``host``, once it
        answers; InputError if it does not within ``timeout_s`` or ``proc`` ends."""
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                return cls(host, 2.0)
            except OSError:
                if proc.poll() is not None or time.monotonic() > deadline:
                    raise InputError(f"demo: the simulator did not start on {host}") from None
                time.sleep(0.05)

    def ask(self, cmd: str) -> str:
        with self._lock:
            self.sock.sendall(cmd.encode() + b"\n")
            return self.rfile.readline().strip()

    def pose(self, what: str) -> F64:
        """``sim true_pose`` / ``sim reported_pose`` as a 4×4 TCP pose."""
        T = self._pose(self.ask(f"sim {what}"))
        if T is None:
            raise RuntimeError(f"the simulator: sim {what}: not a pose")
        return T

    def pose_at(self, t_ns: int) -> F64 | None:
        """The true TCP pose (4×4) at host time ``t_ns``, or None outside the simulator's
        last 2 s of cycles (or ahead of them)."""
        return self._pose(self.ask(f"sim true_pose_at {t_ns}"))

    @staticmethod
    def _pose(reply: str) -> F64 | None:
        if not reply.startswith("["):
            return None
        return T_from_pose([float(x) for x in reply.strip("[]").split(",")])

    def close(self) -> None:
        self.rfile.close()
        self.sock.close()


def wander(host: str, stop: threading.Event, speed: float = 0.05, turn_s: float = 0.4) -> None:
    """Move the simulated TCP around its start through ur-rtde's speedL: ±``speed`` m/s
    along x then y, turning every ``turn_s`` s, a slow twist about z, until ``stop``."""
    import rtde_control

    ctl = rtde_control.RTDEControlInterface(host)
    try:
        k = 0
        while not stop.is_set():
            dx, dy = [(speed, 0.0), (0.0, speed), (-speed, 0.0), (0.0, -speed)][k % 4]
            ctl.speedL([dx, dy, 0.0, 0.0, 0.0, 0.1 * (-1) ** k], 0.5)
            stop.wait(turn_s)
            k += 1
        ctl.speedStop(1.0)
        ctl.stopScript()
    finally:
        ctl.disconnect()


def start_simulator(host: str) -> subprocess.Popen:
    """`tracker sim-robot` on ``host`` in its own process, reporting its TCP with the
    demo's kinematic error (:data:`ERROR_M`, :data:`ERROR_RAD`) once it answers."""
    sim = subprocess.Popen([sys.executable, "-m", "tracker.app.cli", "sim-robot", "--host", host])
    try:
        dash = Dashboard.when_up(host, 10.0, sim)
        d, e = ERROR_M / math.sqrt(3), ERROR_RAD / math.sqrt(3)
        dash.ask(f"sim offset {d} {d} {d} {e} {e} {e}")
        dash.close()
    except BaseException:
        stop_simulator(sim)
        raise
    return sim


def stop_simulator(sim: subprocess.Popen) -> None:
    sim.terminate()
    try:
        sim.wait(5.0)
    except subprocess.TimeoutExpired:
        sim.kill()
        sim.wait(5.0)


def demo_config(config: str | None, host: str, port: int) -> cfgmod.Config:
    """The demo's config (``config/sim-cell.toml`` by default) pointed at ``host`` and
    Zenoh on ``127.0.0.1:port``, the live view on."""
    try:
        ipaddress.IPv4Address(host)
    except ValueError:
        raise InputError(f"demo: --host must be an IPv4 address, got {host!r}") from None
    if not 1 <= port <= 65535:
        raise InputError(f"demo: --port must be 1–65535, got {port}")
    cfg = cfgmod.load(config or DEFAULT_CONFIG)
    if cfg.camera.sim is None or cfg.robot is None:
        raise InputError(f'{cfg.path}: demo needs camera.driver = "sim" and a [robot]')
    return replace(
        cfg,
        camera=replace(cfg.camera, sim=replace(cfg.camera.sim, robot_host=host)),
        robot=replace(cfg.robot, host=host),
        zenoh=replace(cfg.zenoh, listen=(f"tcp/127.0.0.1:{port}",)),
        # The demo is for looking at: the live view is on, wherever the config has it.
        view=replace(cfg.view, enabled=True),
    )


def main(config: str | None, host: str, port: int, seconds: float | None) -> int:
    cfg = demo_config(config, host, port)
    logs.configure(cfg.log_level)
    sim = start_simulator(host)
    stop = threading.Event()
    mover = None
    try:
        mover = threading.Thread(target=wander, args=(host, stop), name="wander", daemon=True)
        mover.start()
        daemon = Daemon(cfg)
        print(
            f"demo: the cell is up; watch it with\n  tracker subscribe --connect "
            f"tcp/127.0.0.1:{port} --key 'tracker/{cfg.camera.name}/pose'\n"
            f"or open {daemon.view.url} in a browser",
            flush=True,
        )
        return run_until_signal(daemon, seconds)
    finally:
        stop.set()
        if mover is not None:
            mover.join(timeout=5.0)
        stop_simulator(sim)
