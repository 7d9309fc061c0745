"""Targets: the tracker.target/1 message read strictly, targets placed in the base frame
from their frame, and the SE(3) mean a taught target is."""

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tracker.schema import decode
from tracker.servo.targets import (
    TARGET_SCHEMA,
    MarkPose,
    Target,
    pose_mean,
    resolve,
    target_from_message,
    target_message,
)
from tracker.transforms import R_from_rotvec, T_from_rotvec, make_T, pose_error, quat_xyzw

T_A = T_from_rotvec([0.1, -0.2, 0.3], [0.4, 0.05, 0.3])
T_B = T_from_rotvec([0.0, 0.0, math.pi / 2], [0.0, 0.1, 0.02])


def _wire(msg):
    """The message as a receiver gets it: JSON text, decoded strictly."""
    return decode(json.dumps(msg))


def test_a_message_round_trips_in_each_form():
    full = target_message(T_A, "base", seq=7, t_ns=123)
    for drop in ((), ("matrix",), ("position", "quaternion_xyzw")):
        msg = {k: v for k, v in full.items() if k not in drop}
        t = target_from_message(_wire(msg))
        assert (t.frame, t.source, t.seq, t.t_ns) == ("base", "stream", 7, 123)
        dt, dr = pose_error(t.T_frame_tool, T_A)
        assert dt < 1e-12 and dr < 1e-9


def test_seq_and_stamp_default_to_zero_and_frames_are_kept():
    for frame in ("rect", "tool:cam-2"):
        msg = {"schema": TARGET_SCHEMA, "frame": frame, "matrix": T_B.tolist()}
        t = target_from_message(msg)
        assert (t.frame, t.seq, t.t_ns) == (frame, 0, 0)


def _bad(**change):
    msg = target_message(T_A, "base", seq=1, t_ns=2)
    for k, v in change.items():
        if v is _DROP:
            msg.pop(k)
        else:
            msg[k] = v
    return msg


_DROP = object()
_SKEW = make_T(np.diag([1.0, 1.0, 1.0]) + 1e-3 * np.eye(3)[[1, 2, 0]], [0, 0, 0])
_ROT = quat_xyzw(T_A[:3, :3])


@pytest.mark.parametrize(
    ("msg", "match"),
    [
        ([1, 2], "expected a JSON object"),
        (_bad(schema="tracker.pose/1"), "schema: expected 'tracker.target/1'"),
        (_bad(schema="tracker.target/2"), "another version"),
        (_bad(extra=1), "unknown field 'extra'"),
        (_bad(frame="camera"), "frame: expected base, rect or tool:<camera>"),
        (_bad(frame="tool:"), "frame: 'tool:': the camera after tool:"),
        (_bad(frame="tool:a/b"), "frame: .*the camera after tool:"),
        (_bad(seq=-1), "seq: expected an integer"),
        (_bad(seq=True), "seq: expected an integer"),
        (_bad(t_ns=1.5), "t_ns: expected an integer"),
        (_bad(seq=2**63), "seq: expected an integer"),
        (_bad(matrix=_DROP, position=_DROP, quaternion_xyzw=_DROP), "no pose"),
        (_bad(matrix=_DROP, quaternion_xyzw=_DROP), "both or neither"),
        (_bad(matrix=_SKEW.tolist()), "matrix: rotation part is not a rotation"),
        (_bad(matrix=[[1, 0, 0, 0]] * 4), "matrix: "),
        (_bad(matrix=[[1.0, 0.0], [0.0, 1.0]]), "matrix: expected 4×4"),
        (_bad(matrix=_DROP, quaternion_xyzw=[0.0, 0.0, 0.0, 2.0]), "norm 2, not 1"),
        (_bad(matrix=_DROP, quaternion_xyzw=[0.0, 0.0, 0.0, 0.0]), "norm 0, not 1"),
        (_bad(matrix=_DROP, quaternion_xyzw=[0, 0, 1]), "quaternion_xyzw: expected 4"),
        (_bad(matrix=_DROP, position=[0.0, "x", 0.0]), "position: expected numbers only"),
        (_bad(matrix=_DROP, position=[0.0, 0.0, float("nan")]), "position: contains NaN"),
        (_bad(matrix=_DROP, position=[0.0, 0.0, 1e4]), "position: translation .* beyond"),
        (_bad(matrix=_DROP, position=[0.0, 0.0, 10**400]), "position: a number too large"),
        (_bad(position=[0.0, 0.0, 0.0]), "matrix: not the pose of position"),
        (_bad(quaternion_xyzw=[0.0, 0.0, 0.0, 1.0]), "matrix: not the pose of position"),
    ],
)
def test_bad_messages_are_refused_with_the_field_named(msg, match):
    with pytest.raises(ValueError, match=match):
        target_from_message(msg)


_anything = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=8),
    lambda kids: (
        st.lists(kids, max_size=5) | st.dictionaries(st.text(max_size=8), kids, max_size=5)
    ),
    max_leaves=30,
)
_near_messages = st.fixed_dictionaries(
    {"schema": st.sampled_from([TARGET_SCHEMA, "tracker.target/2", 3])},
    optional={
        "frame": st.sampled_from(["base", "rect", "tool:x", "tool:", None, 1]),
        "seq": _anything,
        "t_ns": _anything,
        "position": st.lists(st.floats(), min_size=3, max_size=3) | _anything,
        "quaternion_xyzw": st.lists(st.floats(-1, 1), min_size=4, max_size=4) | _anything,
        "matrix": st.just(T_A.tolist()) | _anything,
    },
)


@settings(max_examples=150, deadline=None)
@given(st.one_of(_anything, _near_messages))
def test_anything_is_a_target_or_a_value_error(msg):
    try:
        t = target_from_message(msg)
    except ValueError as e:
        assert "\n" not in str(e) and str(e)
        return
    # What passes is a usable target: finite, rigid, in a known frame.
    R = t.T_frame_tool[:3, :3]
    assert np.all(np.isfinite(t.T_frame_tool))
    assert np.allclose(R.T @ R, np.eye(3), atol=1e-5) and np.linalg.det(R) > 0
    assert t.frame in ("base", "rect") or t.frame.startswith("tool:")


def test_targets_are_placed_in_the_base_frame_by_their_frame():
    T_base_rect = T_from_rotvec([0.0, 0.0, 0.2], [0.3, -0.1, 0.0])
    other = MarkPose(T_from_rotvec([0.3, 0.0, 0.0], [0.5, 0.2, 0.1]), t_capture_ns=1_000)
    marks = {"cam2": other}
    base, _ = resolve(Target(T_A, "base"), T_base_rect, marks, 0)
    np.testing.assert_allclose(base, T_A)
    rect, _ = resolve(Target(T_B, "rect"), T_base_rect, marks, 0)
    np.testing.assert_allclose(rect, T_base_rect @ T_B)
    rel, why = resolve(Target(T_B, "tool:cam2"), T_base_rect, marks, 1_000 + 50_000_000)
    assert why is None
    np.testing.assert_allclose(rel, other.T_base_tool @ T_B)
    # The other mark's pose is used only while fresh, and only if there is one.
    assert resolve(Target(T_B, "tool:cam2"), T_base_rect, marks, 1_000 + 150_000_000) == (
        None, "mark_stale")  # fmt: skip
    assert resolve(Target(T_B, "tool:cam3"), T_base_rect, marks, 0) == (None, "no_mark_pose")


def _noisy(T, rng, n, sigma_m, sigma_rad):
    out = []
    for _ in range(n):
        dR = R_from_rotvec(rng.normal(scale=sigma_rad, size=3))
        out.append(make_T(T[:3, :3] @ dR, T[:3, 3] + rng.normal(scale=sigma_m, size=3)))
    return np.array(out)


def test_the_mean_of_noisy_poses_is_near_the_truth_and_reports_the_spread():
    rng = np.random.default_rng(3)
    poses = _noisy(T_A, rng, 400, 1e-4, math.radians(0.05))
    m = pose_mean(poses)
    dt, dr = pose_error(m.T, T_A)
    # 400 samples: the mean is √400 = 20× better than one pose (σ 0.17 mm, 0.087° in 3D).
    assert dt < 3 * 1.7e-4 / 20 and dr < 3 * math.radians(0.087) / 20
    assert m.n == 400
    # RMS of a 3D Gaussian's radius is σ√3.
    assert m.rms_mm == pytest.approx(0.1 * math.sqrt(3), rel=0.1)
    assert m.rms_deg == pytest.approx(0.05 * math.sqrt(3), rel=0.1)
    assert m.max_mm > m.rms_mm and m.max_deg > m.rms_deg
    R = m.T[:3, :3]
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)


def test_the_mean_of_two_poses_is_halfway_and_their_spread_half_the_gap():
    T0 = T_from_rotvec([0.0, 0.0, 0.0], [0.0, 0.0, 0.0])
    T1 = T_from_rotvec([0.0, 0.0, math.radians(2.0)], [0.002, 0.0, 0.0])
    m = pose_mean([T0, T1])
    np.testing.assert_allclose(m.T[:3, 3], [0.001, 0.0, 0.0])
    assert m.max_mm == pytest.approx(1.0) and m.rms_mm == pytest.approx(1.0)
    # The chordal mean of two rotations is their geodesic midpoint.
    assert m.max_deg == pytest.approx(1.0, abs=1e-9)


def test_one_pose_is_its_own_mean_and_no_pose_has_none():
    m = pose_mean([T_A])
    np.testing.assert_allclose(m.T, T_A, atol=1e-12)
    assert m.max_mm == pytest.approx(0.0, abs=1e-9) and m.max_deg == pytest.approx(0.0, abs=1e-5)
    with pytest.raises(ValueError, match="N ≥ 1"):
        pose_mean(np.zeros((0, 4, 4)))
    with pytest.raises(ValueError, match="NaN"):
        pose_mean([np.full((4, 4), np.nan)])
    half_turn = T_from_rotvec([0.0, 0.0, math.pi], [0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="too far apart"):
        pose_mean([np.eye(4), half_turn])


def test_the_documented_target_message_is_a_valid_target():
    from helpers import REPO

    doc = (REPO / "docs" / "servo.md").read_text()
    block = doc.split("## `tracker.target/1`")[1].split("```json")[1].split("```")[0]
    t = target_from_message(_wire(json.loads(block)))
    assert (t.frame, t.seq) == ("base", 12)
    # Six decimals of a unit quaternion: the same rotation as the config example's pose.
    dt, dr = pose_error(t.T_frame_tool, T_from_rotvec([0.1, -0.4, 2.0], [0.35, -0.12, 0.21]))
    assert dt < 1e-12 and dr < 1e-5
