"""Helpers shared by the tests (importable: pytest puts tests/ on the path)."""

from __future__ import annotations

import itertools
import json
import random
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from tracker.bench.ports import free_port  # noqa: F401 (the tests' import of it)

REPO = Path(__file__).resolve().parents[1]
#: Controller versions of the two UR families the simulator speaks.
CB3, ESERIES = "3.15.7", "5.11.1"
# Each simulator binds its own loopback address (the library's ports are fixed).
_hosts = itertools.count(20)


def run_cli(*args: object, timeout: float = 60) -> subprocess.CompletedProcess[str]:
    """The `tracker` command in a subprocess (this interpreter), output captured."""
    return subprocess.run(
        [sys.executable, "-m", "tracker.app.cli", *map(str, args)],
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def wait_until(pred, timeout: float = 2.0, step: float = 0.01) -> bool:
    """Poll ``pred`` until it is true or ``timeout`` s pass; its last value."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(step)
    return bool(pred())


class URSim:
    """A simulator subprocess and a dashboard connection to it."""

    def __init__(self, host: str, version: str, log_path, args: tuple[str, ...] = ()) -> None:
        self.host, self.version = host, version
        self._log = open(log_path, "w")  # noqa: SIM115 (closed in stop())
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "tracker.app.cli", "sim-robot", "--host", host,
             "--version", version, *args],
            stdout=subprocess.DEVNULL, stderr=self._log,
        )  # fmt: skip
        self.log_path = log_path
        deadline = time.monotonic() + 10
        # Ours must be the one listening (a simulator left over on this address would
        # answer too): wait for its own "listening" line first.
        while '"listening"' not in log_path.read_text():
            if self.proc.poll() is not None or time.monotonic() > deadline:
                self.stop()
                raise RuntimeError(f"no simulator: {log_path.read_text()}")
            time.sleep(0.02)
        while True:
            try:
                self.dash = socket.create_connection((host, 29999), timeout=2)
                self._rfile = self.dash.makefile("r")
                assert "Dashboard" in self._rfile.readline()
                return
            except OSError:
                if self.proc.poll() is not None or time.monotonic() > deadline:
                    self.stop()
                    raise RuntimeError(f"no simulator: {log_path.read_text()}") from None
                time.sleep(0.05)

    def cmd(self, line: str) -> str:
        self.dash.sendall(line.encode() + b"\n")
        return self._rfile.readline().strip()

    def true_pose(self) -> np.ndarray:
        return np.array(json.loads(self.cmd("sim true_pose")))

    def stop(self) -> None:
        if hasattr(self, "dash"):
            self._rfile.close()
            self.dash.close()
        self.proc.terminate()
        try:
            self.proc.wait(5)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(5)
        self._log.close()

    def events(self) -> list[dict]:
        return [json.loads(line) for line in self.log_path.read_text().splitlines()]


def free_sim_host() -> str:
    """A 127.0.0.x (100–249) with the UR controller's ports free: each simulator needs an
    address of its own (the library's ports are fixed), one no other test run is using
    (:func:`start_ursim` counts up from .20)."""
    for x in random.sample(range(100, 250), 150):
        host = f"127.0.0.{x}"
        try:
            for port in (30001, 30004, 29999, 30003):
                with socket.socket() as s:
                    s.bind((host, port))
        except OSError:
            continue
        return host
    raise RuntimeError("no free 127.0.0.x")


def start_ursim(version: str, tmp_path, request, args: tuple[str, ...] = ()) -> URSim:
    """A simulator on its own 127.0.0.x (``args``: more sim-robot options), stopped when
    the test ends."""
    host = f"127.0.0.{next(_hosts)}"
    sim = URSim(host, version, tmp_path / f"sim-{host}.log", args)
    request.addfinalizer(sim.stop)
    return sim


class MJPEGServer:
    """A live camera on 127.0.0.1: an HTTP multipart MJPEG stream (as IP cameras serve)
    at ``fps``; each connection gets ``frames`` frames, then is cut — a camera dropping
    out. ``url`` is what OpenCV opens; ``stop()`` closes it."""

    def __init__(self, frames: int, fps: float = 50.0, size: tuple[int, int] = (640, 480)):
        import threading
        from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

        import cv2

        w, h = size
        jpg = cv2.imencode(".jpg", np.full((h, w, 3), 128, np.uint8))[1].tobytes()
        part = b"--f\r\nContent-Type: image/jpeg\r\nContent-Length: %d\r\n\r\n%s\r\n" % (
            len(jpg),
            jpg,
        )
        self.connections = 0
        server = self

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *args) -> None:
                pass

            def do_GET(self) -> None:
                server.connections += 1
                self.send_response(200)
                self.send_header("Content-Type", "multipart/x-mixed-replace; boundary=f")
                self.end_headers()
                try:
                    for _ in range(frames):
                        self.wfile.write(part)
                        time.sleep(1.0 / fps)
                except OSError:  # the reader went away first
                    pass

        self._httpd = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self._httpd.daemon_threads = True
        self._thread = threading.Thread(target=self._httpd.serve_forever, daemon=True)
        self._thread.start()
        self.url = f"http://127.0.0.1:{self._httpd.server_address[1]}/stream.mjpg"

    def stop(self) -> None:
        self._httpd.shutdown()
        self._httpd.server_close()
        self._thread.join(timeout=5)
