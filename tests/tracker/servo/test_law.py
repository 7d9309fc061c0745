import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tracker.servo.law import (
    LawConfig,
    PBVSLaw,
    Ramp,
    lever_arm,
    pose_error,
    scheduled_gain,
    tool_to_tcp,
)
from tracker.sim.ur_model import T_from_pose, URModel
from tracker.transforms import R_from_rotvec, T_from_rotvec, inv

DT = 0.002
CFG = LawConfig()
#: The mark on the TCP: 12 cm out along the flange, a little off axis and tilted.
T_TCP_TOOL = T_from_rotvec([0.1, 0.2, 0.0], [0.02, -0.01, 0.12])
START_TCP = T_from_pose([0.3, -0.2, 0.4, 0.0, 3.14, 0.0])
# Relative tolerance on the limits: they hold exactly up to float rounding.
TOL = 1e-9


def _moved(T, dp, rv):
    """T (4, 4) translated by dp and rotated by rv about base axes (about its origin)."""
    out = T.copy()
    out[:3, :3] = R_from_rotvec(rv) @ T[:3, :3]
    out[:3, 3] = T[:3, 3] + dp
    return out


def _limits_hold(twists, cfg=CFG, dt=DT):
    """Measured speed, acceleration and jerk (finite differences of the outputs, from
    rest) within the limits at every step; the largest ratios to the limits."""
    u = np.vstack([np.zeros(6), np.asarray(twists)])
    a = np.diff(u, axis=0) / dt
    j = np.diff(np.vstack([np.zeros(6), a]), axis=0) / dt
    ratio = {
        "v": np.linalg.norm(u[:, :3], axis=1).max() / cfg.v_max,
        "w": np.linalg.norm(u[:, 3:], axis=1).max() / cfg.w_max,
        "a": np.linalg.norm(a[:, :3], axis=1).max() / cfg.a_max,
        "alpha": np.linalg.norm(a[:, 3:], axis=1).max() / cfg.alpha_max,
        "j": np.linalg.norm(j[:, :3], axis=1).max() / cfg.j_max,
        "jerk_ang": np.linalg.norm(j[:, 3:], axis=1).max() / cfg.jerk_ang_max,
    }
    assert all(r <= 1.0 + TOL for r in ratio.values()), ratio
    return ratio


# ------------------------------------------------------------------ conventions


def test_pose_error_signs_and_frames():
    T = START_TCP @ T_TCP_TOOL
    e_t, e_r = pose_error(T, _moved(T, [0.01, 0.0, 0.0], [0.0, 0.0, 0.0]))
    assert np.allclose(e_t, [0.01, 0, 0]) and np.allclose(e_r, 0)
    # A rotation of the target about base +z by 0.1 rad: θu = +0.1 z, base axes.
    e_t, e_r = pose_error(T, _moved(T, [0.0, 0.0, 0.0], [0.0, 0.0, 0.1]))
    assert np.allclose(e_t, 0) and np.allclose(e_r, [0, 0, 0.1])


@given(st.lists(st.floats(-0.3, 0.3), min_size=6, max_size=6))
@settings(max_examples=40, deadline=None)
def test_applying_the_correction_reaches_the_target(d):
    T = START_TCP @ T_TCP_TOOL
    target = _moved(T, d[:3], d[3:])
    e_t, e_r = pose_error(T, target)
    assert np.allclose(_moved(T, e_t, e_r), target, atol=1e-12)


def test_config_is_validated():
    for bad in (
        {"gain_far": -1.0},
        {"v_max": math.nan},
        {"j_max": math.inf},
        {"deadband_m": 0.0},
        {"a_max": True},
        {"gain_far": 0.5, "gain_near": 1.0},
    ):
        with pytest.raises(ValueError, match="LawConfig"):
            LawConfig(**bad)
    with pytest.raises(ValueError, match="period_s"):
        PBVSLaw(CFG, 0.0)


# ------------------------------------------------------------------ the schedule


def test_gain_schedule_is_monotone_between_its_limits():
    e = np.linspace(0.0, 0.2, 400)
    g = np.array([scheduled_gain(x, CFG.gain_near, CFG.gain_far, CFG.gain_scale_m) for x in e])
    assert g[0] == CFG.gain_near
    assert np.all(np.diff(g) > 0)
    assert g[-1] == pytest.approx(CFG.gain_far, rel=1e-6)
    half = scheduled_gain(CFG.gain_scale_m * math.log(2), 1.0, 3.0, CFG.gain_scale_m)
    assert half == pytest.approx(2.0)


def test_desired_twist_is_scheduled_capped_and_saturated():
    law = PBVSLaw(CFG, DT)
    T = START_TCP @ T_TCP_TOOL
    # Near: proportional at about the near gain (1 mm: λ = 1 + 2(1 − e^−0.1) = 1.19).
    w = law.desired_tool_twist(T, _moved(T, [0.001, 0, 0], [0, 0, 0]))
    assert w[0] == pytest.approx(0.001 * scheduled_gain(0.001, 1.0, 3.0, 0.01))
    assert np.allclose(w[1:], 0)
    # Far: saturated to v_max / w_max along the error.
    w = law.desired_tool_twist(T, _moved(T, [0.0, 0.3, 0.4], [0.0, -0.5, 0.0]))
    assert np.allclose(w[:3], [0, 0.06, 0.08]) and np.allclose(w[3:], [0, -0.3, 0])
    # The braking cap: √(2 a |e|) where it is below λ|e| (a high gain at 2 cm).
    fast = PBVSLaw(LawConfig(gain_far=100.0, gain_near=50.0, v_max=10.0), DT)
    w = fast.desired_tool_twist(T, _moved(T, [0.02, 0, 0], [0, 0, 0]))
    assert w[0] == pytest.approx(math.sqrt(2 * CFG.a_max * 0.02))


def test_deadband_with_hysteresis():
    law = PBVSLaw(CFG, DT)
    T = START_TCP @ T_TCP_TOOL
    db = CFG.deadband_m

    def desired(x):
        return law.desired_tool_twist(T, _moved(T, [x, 0, 0], [0, 0, 0]))

    assert np.any(desired(1.5 * db)) and not law.in_deadband  # not entered from outside
    assert not np.any(desired(0.5 * db)) and law.in_deadband
    assert not np.any(desired(1.5 * db)) and law.in_deadband  # held: below 2×
    assert np.any(desired(2.5 * db)) and not law.in_deadband  # left past 2×
    # Both parts must be inside: a rotation error outside keeps it out.
    law.desired_tool_twist(T, _moved(T, [0.5 * db, 0, 0], [0, 0, 3 * CFG.deadband_rad]))
    assert not law.in_deadband


# ------------------------------------------------------------------ the ramp


@given(
    st.lists(
        st.tuples(
            st.lists(st.floats(-3.0, 3.0), min_size=6, max_size=6),
            st.integers(1, 60),
        ),
        min_size=1,
        max_size=8,
    )
)
@settings(max_examples=60, deadline=None)
def test_ramp_limits_hold_at_every_step_whatever_the_desired_twists(segments):
    """Desired twists far over the limits, jumping between segments."""
    ramp = Ramp(CFG, DT)
    out = []
    for desired, n in segments:
        for _ in range(n):
            out.append(ramp.step(np.array(desired)))
    _limits_hold(out)


@given(
    st.lists(st.floats(-0.08, 0.08), min_size=3, max_size=3),
    st.lists(st.floats(-0.4, 0.4), min_size=3, max_size=3),
    st.lists(st.floats(-1e-3, 1e-3), min_size=6, max_size=6),
)
@settings(max_examples=25, deadline=None)
def test_law_limits_hold_at_every_step_over_random_errors(dp, rv, jump):
    """The law against a moving tool (a perfect arm) with a target that jumps once."""
    law = PBVSLaw(CFG, DT)
    T_tcp = START_TCP.copy()
    target = _moved(START_TCP @ T_TCP_TOOL, dp, rv)
    out = []
    for k in range(150):
        if k == 75:
            target = _moved(target, jump[:3], jump[3:])
        tw = law.step(T_tcp @ T_TCP_TOOL, target, T_TCP_TOOL, T_tcp)
        assert np.all(np.isfinite(tw))
        assert 0 < law.acceleration <= max(CFG.a_max, CFG.alpha_max)
        out.append(tw)
        T_tcp = _moved(T_tcp, tw[:3] * DT, tw[3:] * DT)
    _limits_hold(out)


def test_jerk_limited_start_and_stop():
    """From rest toward a far target: the speed builds up at bounded jerk to v_max; then
    the target is where the tool is (inside the deadband): it comes to rest, at bounded
    jerk, without reversing, in the time the limits allow."""
    law = PBVSLaw(CFG, DT)
    T = START_TCP @ T_TCP_TOOL
    far = _moved(T, [0.5, 0, 0], [0, 0, 0])
    out = [law.step(T, far, T_TCP_TOOL, START_TCP) for _ in range(400)]
    ratio = _limits_hold(out)
    assert ratio["v"] == pytest.approx(1.0)  # reached v_max
    assert ratio["a"] == pytest.approx(1.0)  # at the acceleration limit in between
    assert ratio["j"] == pytest.approx(1.0, rel=1e-6)  # jerk-limited, not a step
    # The first steps: acceleration grows by j_max·dt per step (no step in acceleration).
    assert out[0][0] == pytest.approx(CFG.j_max * DT * DT)
    stop = []
    for _ in range(400):
        stop.append(law.step(T, T, T_TCP_TOOL, START_TCP))
    _limits_hold(out + stop)
    v = np.array([s[0] for s in stop])
    assert np.all(v >= 0)  # never reverses
    at_rest = int(np.argmax(v == 0.0))
    assert v[at_rest:].max() == 0.0  # exactly at rest, and stays
    # Braking from v at a, j: v/a + a/j seconds (here 0.2 + 0.1 s), a few steps of slack.
    t_min = CFG.v_max / CFG.a_max + CFG.a_max / CFG.j_max
    assert t_min - DT <= (at_rest + 1) * DT <= t_min + 0.02


def test_reset_restarts_the_ramp_from_a_twist_within_limits():
    ramp = Ramp(CFG, DT)
    ramp.reset([1.0, 0, 0, 0, 0, 0])  # over v_max: scaled down
    assert np.linalg.norm(ramp.twist[:3]) == pytest.approx(CFG.v_max)
    out = [ramp.step(np.zeros(6)) for _ in range(200)]
    assert out[-1][0] == 0.0
    ramp.reset()
    assert not np.any(ramp.twist)
    with pytest.raises(ValueError, match="twist"):
        ramp.reset([math.nan] * 6)


def test_non_finite_inputs_raise_and_leave_the_ramp_alone():
    law = PBVSLaw(CFG, DT)
    twin = PBVSLaw(CFG, DT)
    T = START_TCP @ T_TCP_TOOL
    target = _moved(T, [0.01, 0, 0], [0, 0, 0.02])
    for _ in range(5):
        law.step(T, target, T_TCP_TOOL, START_TCP)
        twin.step(T, target, T_TCP_TOOL, START_TCP)
    bad = T.copy()
    bad[0, 3] = math.nan
    for args in (
        (bad, target, T_TCP_TOOL, START_TCP),
        (T, bad, T_TCP_TOOL, START_TCP),
        (T, target, bad, START_TCP),
        (T, target, T_TCP_TOOL, bad),
        (T, target, T_TCP_TOOL, np.eye(3)),
    ):
        with pytest.raises(ValueError):
            law.step(*args)
    assert np.array_equal(
        law.step(T, target, T_TCP_TOOL, START_TCP), twin.step(T, target, T_TCP_TOOL, START_TCP)
    )


# ------------------------------------------------------------------ tool → TCP


@given(
    st.lists(st.floats(-1.0, 1.0), min_size=6, max_size=6),
    st.lists(st.floats(-3.0, 3.0), min_size=3, max_size=3),
)
@settings(max_examples=30, deadline=None)
def test_tool_to_tcp_twist_by_finite_differences(tw, rv):
    """Move the TCP by the converted twist (about the TCP, base axes): the tool origin
    moves at v_tool and turns at ω (central differences)."""
    T_tcp = T_from_rotvec(rv, [0.3, -0.2, 0.4])
    twist_tool = np.array(tw)
    lever = lever_arm(T_tcp @ T_TCP_TOOL, T_TCP_TOOL)
    assert np.allclose(lever, (T_tcp @ T_TCP_TOOL)[:3, 3] - T_tcp[:3, 3])
    twist_tcp = tool_to_tcp(twist_tool, lever)
    h = 1e-6
    p = [(_moved(T_tcp, twist_tcp[:3] * s, twist_tcp[3:] * s) @ T_TCP_TOOL)[:3, 3] for s in (-h, h)]
    assert np.allclose((p[1] - p[0]) / (2 * h), twist_tool[:3], atol=1e-7)


def test_the_lever_arm_comes_from_vision_not_the_reported_pose():
    """A 5 mm / 1° kinematic error in the reported TCP does not change the command."""
    a, b = PBVSLaw(CFG, DT), PBVSLaw(CFG, DT)
    T = START_TCP @ T_TCP_TOOL
    target = _moved(T, [0.01, 0, 0], [0, 0.05, 0])
    reported = _moved(START_TCP, [0.003, 0.004, 0.0], [math.radians(1), 0, 0])
    assert np.array_equal(
        a.step(T, target, T_TCP_TOOL, START_TCP), b.step(T, target, T_TCP_TOOL, reported)
    )


def test_servo_pose_integrates_the_twist_for_one_period():
    law = PBVSLaw(CFG, DT)
    tw = np.array([0.1, 0.0, -0.05, 0.0, 0.3, 0.0])
    nxt = law.servo_pose(tw, START_TCP)
    assert np.allclose(nxt[:3, 3] - START_TCP[:3, 3], tw[:3] * DT)
    assert np.allclose(nxt[:3, :3] @ START_TCP[:3, :3].T, R_from_rotvec(tw[3:] * DT))


# ------------------------------------------------------------------ closed loop

OFFSET = [0.003, 0.004, 0.0, math.radians(1.0), 0.0, 0.0]  # 5 mm, 1°


def _arm():
    arm = URModel(T_base_tcp=START_TCP.copy())
    arm.set_offset(OFFSET)
    arm.start_program()
    return arm


def _target():
    """5 cm and 10° from the start (translation and rotation about skew axes)."""
    axis = np.array([1.0, 2.0, -1.0]) / math.sqrt(6.0)
    return _moved(START_TCP @ T_TCP_TOOL, [0.03, 0.04, 0.0], axis * math.radians(10.0))


def _run(arm, law, target, command, seconds=8.0):
    """Closed loop at 500 Hz, vision = the true tool pose. Per step: the correction
    (translation, rotation) and the commanded twist."""
    e0, r0 = pose_error(arm.T_base_tcp @ T_TCP_TOOL, target)
    rows = []
    for _ in range(int(seconds / DT)):
        tool = arm.T_base_tcp @ T_TCP_TOOL
        e, r = pose_error(tool, target)
        tw = law.step(tool, target, T_TCP_TOOL, arm.reported_T_base_tcp())
        command(arm, law, tw)
        arm.step(DT)
        # Overshoot: how far past the target along the initial error (m, rad).
        rows.append((*e, *r, -(e @ e0) / np.linalg.norm(e0), -(r @ r0) / np.linalg.norm(r0)))
    return np.array(rows)


def _report(name, rows, final):
    et = np.linalg.norm(rows[:, :3], axis=1)
    er = np.degrees(np.linalg.norm(rows[:, 3:6], axis=1))
    done = np.flatnonzero((et >= 0.1e-3) | (er >= 0.02))
    t_conv = (done[-1] + 1) * DT if done.size else 0.0
    over_m, over_deg = max(0.0, rows[:, 6].max()), max(0.0, math.degrees(rows[:, 7].max()))
    print(
        f"{name}: 5 cm / 10° → {et[-1] * 1e3:.3f} mm / {er[-1]:.4f}° in {t_conv:.2f} s"
        f" (< 0.1 mm and 0.02° from then on); overshoot {over_m * 1e3:.4f} mm, {over_deg:.4f}°;"
        f" final {final}"
    )
    return t_conv, over_m, over_deg


def test_closed_loop_speed_l_converges_despite_the_kinematic_error():
    arm, law, target = _arm(), PBVSLaw(CFG, DT), _target()
    rows = _run(arm, law, target, lambda a, lw, tw: a.speed_l(tw, lw.acceleration))
    # Where the robot's *reported* target would have left the tool: the arm's reported
    # TCP pose now differs from the true one by the kinematic error, ≈ 5 mm.
    miss = np.linalg.norm(arm.reported_T_base_tcp()[:3, 3] - (target @ inv(T_TCP_TOOL))[:3, 3])
    t_conv, over_m, over_deg = _report("speedL", rows, f"reported-frame miss {miss * 1e3:.2f} mm")
    et = np.linalg.norm(rows[-1, :3])
    er = np.linalg.norm(rows[-1, 3:6])
    assert et < 0.1e-3 and er < math.radians(0.02)
    assert t_conv < 6.0
    assert over_m < 0.01e-3 and over_deg < 0.005  # the stated bound: 10 µm, 0.005°
    assert miss == pytest.approx(5e-3, abs=0.3e-3)
    assert not np.any(arm.twist)  # at rest in the deadband


def test_closed_loop_servo_l_converges_too():
    """servoL: the next pose integrated from the last one sent (the reported pose at the
    start); the controller's own lag (τ = 0.1 s) is inside the loop."""
    arm, law, target = _arm(), PBVSLaw(CFG, DT), _target()
    sent = [arm.reported_T_base_tcp()]

    def servo(a, lw, tw):
        sent[0] = lw.servo_pose(tw, sent[0])
        a.servo_l(np.concatenate([sent[0][:3, 3], _rotvec(sent[0])]))

    rows = _run(arm, law, target, servo, seconds=10.0)
    _, over_m, over_deg = _report("servoL", rows, "")
    assert np.linalg.norm(rows[-1, :3]) < 0.1e-3
    assert np.linalg.norm(rows[-1, 3:6]) < math.radians(0.02)
    assert over_m < 0.05e-3 and over_deg < 0.01


def _rotvec(T):
    from tracker.transforms import rotvec_from_R

    return rotvec_from_R(T[:3, :3])


@given(st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3), st.floats(0.0, math.pi))
@settings(max_examples=60, deadline=None)
def test_the_error_rotation_matches_the_library_near_zero_and_near_pi(axis, angle):
    from tracker.servo.law import _rotvec
    from tracker.transforms import rotvec_from_R

    a = np.array(axis)
    if np.linalg.norm(a) < 1e-3:
        a = np.array([0.0, 0.0, 1.0])
    R = R_from_rotvec(a / np.linalg.norm(a) * angle)
    got, want = _rotvec(R), rotvec_from_R(R)
    if angle > math.pi - 1e-6:  # θu and −θu are the same rotation at π
        assert np.allclose(np.abs(got), np.abs(want), atol=1e-6)
    else:
        assert np.allclose(got, want, atol=1e-12)


def test_the_speed_limit_holds_when_the_ramp_must_fall_back_to_braking(monkeypatch):
    """Accelerating along +x, then a desired twist back and sideways at full speed: the
    plain step would carry the speed past v_max (its braking end is outside the ball),
    so the ramp pulls back toward full braking; limits hold all along."""
    from tracker.servo import law as law_module

    calls = []
    original = law_module._Part._fallback
    monkeypatch.setattr(
        law_module._Part, "_fallback", lambda self, a: calls.append(1) or original(self, a)
    )
    ramp = Ramp(CFG, DT)
    out = [ramp.step(np.array([0.3, 0, 0, 0, 0, 0])) for _ in range(100)]
    out += [ramp.step(np.array([-0.3, 0.3, 0, 0, 0, 0])) for _ in range(400)]
    assert calls
    _limits_hold(out)
    assert np.allclose(out[-1][:3], [-CFG.v_max / math.sqrt(2), CFG.v_max / math.sqrt(2), 0])
