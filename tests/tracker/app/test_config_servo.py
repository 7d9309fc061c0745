"""The ``[servo]`` tables: read key by key into the law's and the gate's own records, and
refused — one line naming the file and the key — when a value is out of its range, a
record's own rule is broken, or the law would work outside the gate's limits."""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import pytest
from helpers import REPO

from tracker.app.config import load
from tracker.errors import InputError
from tracker.servo.law import LawConfig
from tracker.servo.loop import Mode
from tracker.servo.safety import SafetyLimits

SIM_CELL = (REPO / "config" / "sim-cell.toml").read_text()


def _config(tmp_path, servo: str, drop_servo: bool = True) -> str:
    shutil.copy(REPO / "config" / "camera-demo.yaml", tmp_path / "camera-demo.yaml")
    text = SIM_CELL
    if drop_servo:  # the shipped [servo] tables out, the test's in
        start, end = text.index("[servo]"), text.index("[zenoh]")
        text = text[:start] + text[end:]
    p = tmp_path / "cell.toml"
    p.write_text(text + "\n" + servo)
    return str(p)


def test_the_shipped_sim_cell_servo_reads_into_the_core_records(tmp_path):
    cfg = load(_config(tmp_path, "", drop_servo=False))
    s = cfg.servo
    assert s is not None and s.mode == Mode.SPEED and s.watchdog_hz == 4
    assert isinstance(s.law, LawConfig) and s.law == LawConfig()
    assert isinstance(s.limits, SafetyLimits)
    assert s.limits.box_min == (0.15, -0.35, 0.3) and s.limits.pose_max_age_s == 0.25
    assert cfg.servo_target is None


def test_keys_left_out_are_the_records_defaults_and_a_target_is_read(tmp_path):
    servo = "[servo]\nwatchdog_hz = 10\n[servo.law]\ngain_far = 2.0\n"
    servo += "[servo.target]\npose = [0.3, -0.2, 0.4, 0, 3.14, 0]\n"
    cfg = load(_config(tmp_path, servo))
    assert cfg.servo.law == LawConfig(gain_far=2.0)
    assert cfg.servo.limits == SafetyLimits()
    t = cfg.servo_target
    assert t.source == "fixed" and t.target.frame == "base"
    assert t.target.T_frame_tool[0, 3] == pytest.approx(0.3)


@pytest.mark.parametrize(
    ("servo", "where", "what"),
    [
        ("[servo]\nmode = \"fast\"", "servo.mode", "one of speed, servo"),
        ("[servo]\nwatchdog_hz = 0.5", "servo.watchdog_hz", "expected 1–500 Hz"),
        ("[servo]\n[servo.law]\nv_max = 100.0", "servo.law.v_max", "expected 0.001–3 m/s"),
        ("[servo]\n[servo.law]\ngain_far = nan", "servo.law.gain_far", "finite"),
        ("[servo]\n[servo.law]\nspeed = 1.0", "servo.law.speed", "unknown key"),
        ("[servo]\n[servo.law]\ngain_far = 0.5\ngain_near = 1.0", "servo.law", "gain_far"),
        ("[servo]\n[servo.limits]\nbox_min = [0, 0]", "servo.limits.box_min", "a list of 3"),
        ("[servo]\n[servo.limits]\nbox_min = [0.5, 0, 0]\nbox_max = [0.4, 1, 1]",
         "servo.limits", "box"),
        ("[servo]\n[servo.limits]\nv_max = 0.05", "servo.law.v_max", "over servo.limits.v_max"),
        ("[servo]\n[servo.law]\nalpha_max = 1.5", "servo.law",
         "the smaller of servo.limits' a_max and alpha_max"),
        ("[servo]\nwatchdog_hz = 4", "servo.limits.horizon_s", "shorter than the RTDE watchdog"),
        ("[servo.target]\npose = [0, 0, 0, 0, 0, 0]\n[servo]", None, None),
    ],
)  # fmt: skip
def test_a_bad_servo_table_is_one_line_naming_the_key(tmp_path, servo, where, what):
    path = _config(tmp_path, servo)
    if where is None:  # a target table with the servo table: fine in either order
        assert load(path).servo_target is not None
        return
    with pytest.raises(InputError) as e:
        load(path)
    line = str(e.value)
    assert "\n" not in line and line.startswith(f"{path}: {where}: "), line
    assert what in line, line


def test_servo_needs_the_robot_and_a_target_table_alone_is_a_servo_on_defaults(tmp_path):
    text = _config(tmp_path, "[servo]\n")
    body = Path(text).read_text()
    no_robot = body.replace('[prior]\nsource = "robot"', '[prior]\nsource = "none"')
    start, end = no_robot.index("[robot]"), no_robot.index("[zenoh]")
    (tmp_path / "a.toml").write_text(no_robot[:start] + no_robot[end:])
    with pytest.raises(InputError, match=r"a\.toml: robot: missing section \(\[servo\]"):
        load(tmp_path / "a.toml")
    # [servo.target] alone makes a [servo] table in TOML: the servo on its defaults.
    target = "[servo.target]\npose = [0.3, -0.2, 0.4, 0, 3.14, 0]\n"
    (tmp_path / "b.toml").write_text(body.replace("[servo]\n", "") + target)
    assert load(tmp_path / "b.toml").servo.limits == SafetyLimits()


def test_every_servo_number_has_a_range_that_holds_its_default():
    from dataclasses import fields

    for cls in (LawConfig, SafetyLimits):
        for f in fields(cls):
            meta = f.metadata
            assert meta["doc"], f.name
            if isinstance(f.default, float):
                assert meta["lo"] <= f.default <= meta["hi"], f.name
                assert math.isfinite(meta["hi"]), f.name
