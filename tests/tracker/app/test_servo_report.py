"""The servo command's own pieces, without an arm: the streaming process's report turned
into the ``tracker.servo/1`` status (the driver's stop wins over the loop's state), the
trace samples, and the PNG plot."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from helpers import REPO

from tracker.app.config import load
from tracker.app.servo import Trace, status_report, write_trace
from tracker.app.servo_plot import plot_png
from tracker.servo.command import Command, CommandKind
from tracker.servo.messages import servo_message, validate_servo


@pytest.fixture
def cfg(tmp_path):
    return load(REPO / "config" / "sim-cell.toml")


def _report(**over) -> dict:
    twist = np.array([0.01, 0.0, -0.02, 0.0, 0.0, 0.1])
    r = {
        "cycles": 1000, "late_cycles": 4, "stops_sent": 1, "latched": None, "alive": True,
        "commands": {"speed": 990, "idle": 10},
        "capture_latency_ms": {"n": 30, "p50": 30.1, "p99": 41.0, "max": 44.0},
        "controller": {
            "state": "armed", "fault": None, "reason": None, "error_m": 0.0123,
            "error_rad": 0.01, "T_base_target": np.eye(4).tolist(),
            "command": Command(CommandKind.SPEED, twist=twist, acceleration=0.5),
            "converged": False,
        },
    }  # fmt: skip
    r.update(over)
    return r


def test_the_report_becomes_a_valid_status_and_the_drivers_stop_rules(cfg):
    msg = servo_message(status_report(cfg, "0123456789abcdef", None, _report(), 5))
    assert validate_servo(msg) == []
    assert msg["state"] == "armed" and msg["error"]["translation_mm"] == pytest.approx(12.3)
    assert msg["latency_ms"] == {"p50": 30.1, "p99": 41.0, "n": 30}
    # The loop says armed, but the driver latched (a protective stop it saw itself).
    latched = status_report(cfg, "0123456789abcdef", None,
                            _report(latched="protective stop: rearm needed"), 6)  # fmt: skip
    msg = servo_message(latched)
    assert msg["state"] == "stopped" and msg["fault"] == "protective stop: rearm needed"
    assert msg["reason"] is None
    dead = servo_message(status_report(cfg, "0123456789abcdef", None, _report(alive=False), 7))
    assert dead["state"] == "stopped" and "not running" in dead["fault"]
    # Before the first report from the child: stopped, not a half-filled message.
    empty = servo_message(status_report(cfg, "0123456789abcdef", None, {}, 8))
    assert empty["state"] == "stopped" and validate_servo(empty) == []


def test_trace_samples_and_the_plot(tmp_path):
    tr = Trace(t0_ns=0)
    states = ["stopped"] * 3 + ["armed"] * 20 + ["holding"] * 4 + ["armed"] * 13
    for k, st in enumerate(states):
        err = 50.0 * 0.8**k
        ctl = dict(_report()["controller"], state=st, error_m=err / 1e3, error_rad=err / 500)
        s = tr.add(ctl, k * 100_000_000)
        s["true_error_mm"] = err * 1.01
    s = tr.samples[5]
    assert s["t_s"] == pytest.approx(0.5) and s["state"] == "armed" and s["command"] == "speed"
    assert s["v_mm_s"] == pytest.approx(np.hypot(10.0, 20.0), rel=1e-3)
    png = plot_png(tr.samples, "test", bounds=(0.5, 0.2))
    img = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
    assert img is not None and img.shape[0] > 500 and img.shape[1] > 600
    # Yellow (holding) and red (stopped) shading are in it.
    b, g, r = (img[..., i].astype(int) for i in range(3))
    assert np.any((r > 240) & (g > 230) & (b < 215) & (b > 190))  # #fff2cc
    assert np.any((r > 240) & (g > 200) & (g < 225) & (b > 205) & (b < 225))  # #f8d7d7
    out, pic = tmp_path / "t.jsonl", tmp_path / "t.png"
    assert write_trace(tr.samples, out, pic, "test") is None
    assert len(out.read_text().splitlines()) == len(states)
    assert pic.read_bytes()[:4] == b"\x89PNG"
