"""The live view against a real daemon on the small recording, through real HTTP on
127.0.0.1: the page, state.json, the MJPEG stream, a stuck client, start and stop."""

from __future__ import annotations

import contextlib
import http.client
import json
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
from helpers import free_port, run_cli, wait_until

from tracker.app import config
from tracker.app.service import Daemon
from tracker.app.view import BOUNDARY, SEND_TIMEOUT_S


def view_config(tmp_path: Path, recording: Path, view: str | None, fps: float = 15) -> Path:
    """A replay config of ``recording`` (Zenoh on a free port); ``view``: the [view]
    listen address, or None for no [view] table."""
    text = (
        f'[camera]\nname = "testcam"\ndriver = "replay"\n'
        f'[camera.replay]\npath = "{recording}"\nspeed = 1.0\nloop = true\n'
        "[marker]\npoints = [[0.0, 0.0, 0.0], [-0.025, 0.04, 0.0], [0.025, 0.04, 0.0]]\n"
        "color_bgr = [20, 110, 240]\n"
        f'[zenoh]\nmode = "peer"\nlisten = ["tcp/127.0.0.1:{free_port()}"]\n'
        "[daemon]\nstatus_interval_s = 0.5\n"
    )
    if view is not None:
        text += f'[view]\nenabled = true\nlisten = "{view}"\nfps = {fps}\n'
    p = tmp_path / "view.toml"
    p.write_text(text)
    return p


class Running:
    """A Daemon in a thread of this process; ``seen``: monotonic time of each report."""

    def __init__(self, cfg_path: Path) -> None:
        self.daemon = Daemon(config.load(cfg_path))
        self.seen: list[int] = []
        self.daemon.observers.append(lambda r: self.seen.append(time.monotonic_ns()))
        self.thread = threading.Thread(target=self.daemon.run, daemon=True)
        self.thread.start()
        assert wait_until(lambda: len(self.seen) > 5, timeout=20)
        self.host, self.port = self.daemon.view._server.server_address[:2]

    def get(self, path: str) -> tuple[int, dict, bytes]:
        c = http.client.HTTPConnection(self.host, self.port, timeout=5)
        try:
            c.request("GET", path)
            r = c.getresponse()
            return r.status, dict(r.getheaders()), r.read()
        finally:
            c.close()

    def state(self) -> dict:
        status, headers, body = self.get("/state.json")
        assert status == 200 and headers["Content-Type"] == "application/json"
        return json.loads(body)

    def stop(self) -> None:
        self.daemon.stop()
        self.thread.join(timeout=5)
        assert not self.thread.is_alive()


@pytest.fixture
def running(tmp_path, small_recording):
    r = Running(view_config(tmp_path, small_recording, "127.0.0.1:0"))
    yield r
    r.stop()


def read_part(f) -> tuple[dict, bytes]:
    """One part of a multipart/x-mixed-replace body: its headers and its content."""
    line = f.readline()
    while line in (b"\r\n", b"\n"):
        line = f.readline()
    assert line.strip() == f"--{BOUNDARY}".encode(), line
    headers = {}
    while (line := f.readline().strip()) != b"":
        k, v = line.decode().split(":", 1)
        headers[k.strip().lower()] = v.strip()
    body = f.read(int(headers["content-length"]))
    return headers, body


@contextlib.contextmanager
def open_stream(r: Running):
    """A stream's response, its headers checked; closed (the socket too) at the end."""
    c = http.client.HTTPConnection(r.host, r.port, timeout=5)
    c.request("GET", "/stream.mjpg")
    resp = c.getresponse()
    try:
        assert resp.status == 200
        assert resp.getheader("Content-Type") == f"multipart/x-mixed-replace; boundary={BOUNDARY}"
        yield resp
    finally:
        resp.close()  # the response holds the socket open past the connection's close()
        c.close()


def test_the_page_and_its_numbers(running):
    status, headers, body = running.get("/")
    assert status == 200 and headers["Content-Type"].startswith("text/html")
    page = body.decode()
    assert 'src="stream.mjpg"' in page and "state.json" in page
    assert running.get("/nope")[0] == 404
    assert wait_until(lambda: running.state()["fps"] is not None, timeout=5)
    s1 = running.state()
    assert s1["camera"] == "testcam" and s1["status"] in ("ok", "degraded")
    assert s1["frame"] == "base" and len(s1["position_mm"]) == 3
    assert len(s1["quaternion_xyzw"]) == 4 and s1["selected_by"] == "prior"
    assert 20 < s1["fps"] < 120  # the recording plays at 60 fps
    assert s1["detect_ms"]["p50"] > 0 and s1["latency_ms"]["max"] >= s1["latency_ms"]["p50"]
    assert 0 <= sum(s1["by_status"].values()) - s1["frames"] <= 2  # read a moment apart
    assert wait_until(lambda: running.state()["seq"] > s1["seq"], timeout=3)
    # Nobody watched the stream: not one JPEG was made.
    assert running.state()["view"] == {"watchers": 0, "sent_fps": 0.0, "images": 0,
                                       "encode_ms": 0.0}  # fmt: skip


def test_the_stream_sends_jpeg_frames_no_faster_than_the_view_fps(running):
    with open_stream(running) as resp:
        t0 = time.monotonic()
        parts = [read_part(resp) for _ in range(12)]
        elapsed = time.monotonic() - t0
        state = running.state()
    seqs = [int(h["x-frame-seq"]) for h, _ in parts]
    assert seqs == sorted(set(seqs)), seqs  # each a newer frame, none twice
    for h, body in parts:
        assert h["content-type"] == "image/jpeg"
        img = cv2.imdecode(np.frombuffer(body, np.uint8), cv2.IMREAD_COLOR)
        assert img is not None and img.shape == (240, 320, 3)
    # 60 frames/s come in, 15 go out: 11 intervals take at least 11/15 s.
    assert elapsed > 11 / 15 - 0.1, elapsed
    # (state.json is written just after the JPEG it counts: it may lag by one)
    assert state["view"]["watchers"] == 1 and state["view"]["images"] >= 11
    # The client went: the view stops encoding.
    assert wait_until(lambda: running.state()["view"]["watchers"] == 0, timeout=3)
    n = running.state()["view"]["images"]
    time.sleep(0.5)
    assert running.state()["view"]["images"] == n


def test_the_image_is_the_frame_with_the_overlay(running):
    with open_stream(running) as resp:
        _, body = read_part(resp)
    img = cv2.imdecode(np.frombuffer(body, np.uint8), cv2.IMREAD_COLOR).astype(int)
    # The status panel darkens the top left; the rendered scene is a lighter grey there.
    assert img[:20, :60].mean() < 100 < img[120:, 200:].mean()


@pytest.mark.timeout(60)
def test_a_stuck_client_stalls_neither_the_poses_nor_other_watchers(running, json_log):
    stuck = socket.socket()
    stuck.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)  # fills at once
    stuck.connect((running.host, running.port))
    stuck.sendall(b"GET /stream.mjpg HTTP/1.1\r\nHost: x\r\n\r\n")  # and never reads
    got: list[int] = []
    done = threading.Event()

    def watch() -> None:
        with open_stream(running) as resp:
            while not done.is_set():
                h, _ = read_part(resp)
                got.append(int(h["x-frame-seq"]))

    watcher = threading.Thread(target=watch, daemon=True)
    watcher.start()
    try:
        assert wait_until(lambda: running.state()["view"]["watchers"] == 2, timeout=5)
        t0 = time.monotonic_ns()
        # Long enough for the stuck client's buffers to fill and a send to time out.
        dropped = wait_until(
            lambda: running.state()["view"]["watchers"] == 1, timeout=6 * SEND_TIMEOUT_S + 10
        )
        t1 = time.monotonic_ns()
        n_good = len(got)
        time.sleep(1.0)
        assert len(got) > n_good, "the good watcher stopped getting frames"
    finally:
        done.set()
        stuck.close()
        watcher.join(timeout=5)
    assert dropped, "the stuck client was never dropped"
    assert "view client dropped" in json_log.getvalue()
    # The frame path never waited: poses kept coming at the recording's pace throughout.
    during = [t for t in running.seen if t0 <= t <= t1]
    gaps = np.diff(during) / 1e9
    assert len(during) > 0.5 * 60 * (t1 - t0) / 1e9, len(during)
    assert gaps.max() < SEND_TIMEOUT_S / 2, gaps.max()  # a send blocking the path: ≥ 2 s


def test_the_view_is_not_there_unless_enabled(tmp_path, small_recording):
    d = Daemon(config.load(view_config(tmp_path, small_recording, None)))
    try:
        assert d.view is None and d.observers == []
    finally:
        for s in d.sinks:
            s.close()


def test_a_port_in_use_is_one_line_and_exit_2(tmp_path, small_recording):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        cfg = view_config(tmp_path, small_recording, f"127.0.0.1:{port}")
        p = run_cli("run", "--config", cfg, timeout=60)
    assert p.returncode == 2, p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and "view.listen" in lines[0] and str(port) in lines[0], p.stderr


@pytest.mark.timeout(60)
def test_sigterm_with_watchers_stops_within_a_second(tmp_path, small_recording):
    port = free_port()
    cfg = view_config(tmp_path, small_recording, f"127.0.0.1:{port}")
    proc = subprocess.Popen(
        [sys.executable, "-m", "tracker.app.cli", "run", "--config", str(cfg)],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    stuck = socket.socket()
    try:
        for line in proc.stderr:
            if '"live view"' in line:
                assert json.loads(line)["url"] == f"http://127.0.0.1:{port}/"
                break
        else:
            pytest.fail("no live view line")
        stuck.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        stuck.connect(("127.0.0.1", port))
        stuck.sendall(b"GET /stream.mjpg HTTP/1.1\r\n\r\n")
        c = http.client.HTTPConnection("127.0.0.1", port, timeout=5)
        c.request("GET", "/stream.mjpg")
        resp = c.getresponse()
        read_part(resp)  # a watcher that reads
        time.sleep(0.5)
        t0 = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=5) == 0
        assert time.monotonic() - t0 < 1.0
        resp.close()
        c.close()
    finally:
        stuck.close()
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)
        proc.stderr.close()
