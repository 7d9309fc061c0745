"""The tracker.servo/1 status message: built from the loop's report, every key there,
validated; a report that lacks a key or holds a NaN is refused, never half-sent."""

import json
import math

import numpy as np
import pytest

from tracker.schema import decode, encode
from tracker.servo.command import IDLE, Command, CommandKind
from tracker.servo.messages import (
    REPORT_KEYS,
    SERVO_SCHEMA,
    servo_keys,
    servo_message,
    validate_servo,
)
from tracker.servo.targets import Target
from tracker.transforms import T_from_rotvec

T_TARGET = T_from_rotvec([0.0, 0.1, 0.0], [0.4, 0.0, 0.3])


def report(**change) -> dict:
    r = {
        "camera": "demo",
        "run_id": "0123456789abcdef",
        "t_ns": 5_000_000_000,
        "time_unix_ns": 1_767_225_600_000_000_000,
        "state": "armed",
        "fault": None,
        "reason": None,
        "target": Target(T_TARGET, "base", "stream", seq=4),
        "T_base_target": T_TARGET,
        "error_m": 0.0123,
        "error_rad": math.radians(1.5),
        "command": Command(
            CommandKind.SPEED, twist=np.array([0.01, 0, 0, 0, 0, 0.02]), acceleration=0.5
        ),
        "cycles": 1000,
        "late_cycles": 3,
        "stops": 1,
        "commands": {CommandKind.SPEED: 990, "stop": 10},
        "latency_ms": {"n": 101, "p50": 1.5, "p99": 1.99, "max": 2.0},
    }
    r.update(change)
    return r


def test_the_keys_are_the_cells():
    assert servo_keys("tracker", "demo") == {
        "target": "tracker/demo/target",
        "servo": "tracker/demo/servo",
    }


def test_a_report_becomes_the_documented_message_in_mm_deg_and_ms():
    msg = servo_message(report())
    # What goes on the wire is strict JSON and still valid when read back.
    back = decode(encode(msg))
    assert validate_servo(back) == []
    assert back["schema"] == SERVO_SCHEMA and back["camera"] == "demo"
    assert back["state"] == "armed" and back["fault"] is None
    assert back["error"]["translation_mm"] == pytest.approx(12.3)
    assert back["error"]["rotation_deg"] == pytest.approx(1.5)
    assert back["command"]["kind"] == "speed" and back["command"]["twist"][5] == 0.02
    assert back["counters"] == {
        "cycles": 1000, "late_cycles": 3, "stops": 1,
        "commands": {"idle": 0, "speed": 990, "servo": 0, "stop": 10},
    }  # fmt: skip
    lat = back["latency_ms"]
    assert (
        lat["n"] == 101 and lat["p50"] == pytest.approx(1.5) and lat["p99"] == pytest.approx(1.99)
    )
    t = back["target"]
    assert (t["frame"], t["source"], t["seq"]) == ("base", "stream", 4)
    np.testing.assert_allclose(t["base"]["T_base_tool"], T_TARGET)
    np.testing.assert_allclose(t["base"]["position"], T_TARGET[:3, 3])


def test_a_stopped_loop_without_target_or_latencies_is_a_valid_message():
    msg = servo_message(report(state="stopped", fault="protective_stop", reason=None,
                               target=None, T_base_target=None, error_m=None, error_rad=None,
                               command=Command(CommandKind.STOP, acceleration=1.0,
                                               reason="protective_stop"),
                               latency_ms={"n": 0}))  # fmt: skip
    assert validate_servo(json.loads(json.dumps(msg))) == []
    assert msg["target"] is None and msg["error"] is None
    assert msg["latency_ms"] == {"p50": None, "p99": None, "n": 0}
    assert msg["command"]["reason"] == "protective_stop"
    # A target not placed this cycle (the other mark not seen) is there without a pose.
    held = servo_message(
        report(state="holding", reason="no_mark_pose", command=IDLE,
               target=Target(T_TARGET, "tool:cam2"), T_base_target=None)
    )  # fmt: skip
    assert held["target"]["base"] is None and held["target"]["frame"] == "tool:cam2"


@pytest.mark.parametrize("key", REPORT_KEYS)
def test_a_report_without_a_key_is_refused(key):
    r = report()
    del r[key]
    with pytest.raises(ValueError, match=f"missing {key}"):
        servo_message(r)


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"state": "running"}, "state: expected one of armed, holding, stopped"),
        ({"state": "stopped"}, "fault: given exactly when stopped"),
        ({"fault": "estop"}, "fault: given exactly when stopped"),
        ({"reason": "stale_pose"}, "reason: null when armed"),
        ({"run_id": "xyz"}, "run_id"),
        ({"camera": "a/b"}, "camera"),
        ({"t_ns": -1}, "t_ns"),
        ({"cycles": 1.5}, "counters.cycles"),
        ({"commands": {"jump": 1}}, "commands: expected a dict by"),
        ({"commands": {"speed": -1}}, "counters.commands.speed"),
        ({"error_m": float("nan")}, "error_m: not finite"),
        ({"error_rad": None}, "error_rad: expected a number"),
        ({"latency_ms": {"n": 3, "p50": 1.0, "p99": float("inf")}}, "latency_ms.p99"),
        ({"latency_ms": {"n": 3, "p50": -1.0, "p99": 1.0}}, "latency_ms.p50"),
        ({"latency_ms": [1.0]}, "latency_ms: expected a dict"),
        ({"T_base_target": np.full((4, 4), np.nan)}, "T_base_target: contains NaN"),
        ({"command": "speed"}, "command: expected a Command"),
        ({"command": Command(CommandKind.SPEED, twist=np.full(6, np.nan))}, "command.twist"),
        ({"command": Command(CommandKind.STOP, acceleration=math.inf)}, "command.acceleration"),
    ],
)
def test_a_bad_report_is_refused_naming_the_key(change, match):
    with pytest.raises(ValueError, match=match):
        servo_message(report(**change))


def test_validation_of_received_messages_never_raises_and_names_the_field():
    good = servo_message(report())
    assert validate_servo([]) == ["not a JSON object"]
    for key in good:
        broken = {k: v for k, v in good.items() if k != key}
        problems = validate_servo(broken)
        # Every field but the nullable ones is required; the nullable ones default null.
        if key in ("fault", "reason", "target", "error"):
            assert problems == [], key
        else:
            assert problems and any(key in p for p in problems), (key, problems)
    odd = dict(good, target={"frame": "camera", "source": "x", "seq": -1, "base": 3})
    assert len(validate_servo(odd)) == 4
