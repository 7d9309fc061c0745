"""The tracker.pose/1 message: built from a PoseResult, encoded, validated, parsed back."""

import json
import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from tracker import schema
from tracker.pipeline import PoseResult
from tracker.schema import (
    ROBOT_POSE_SCHEMA,
    STATUS_SCHEMA,
    Pose,
    Status,
    encode,
    keys,
    new_run_id,
    pose_message,
    robot_pose_from_message,
    status_header,
    validate,
    validate_status,
)
from tracker.transforms import R_from_rotvec, make_T, quat_xyzw


def _pose(rotvec, t):
    return make_T(R_from_rotvec(np.array(rotvec)), np.array(t))


vec3 = st.lists(st.floats(-3.0, 3.0), min_size=3, max_size=3)


@given(rv=vec3, t=vec3, status=st.sampled_from(list(Status)), base=st.booleans())
def test_round_trip_keeps_every_field_and_says_the_frame(rv, t, status, base):
    T_cam_tool = _pose(rv, t)
    T_base_tool = _pose([0.1, 0.2, 0.3], [1.0, 0.0, 0.5]) @ T_cam_tool if base else None
    res = PoseResult(seq=7, t_capture_ns=10, status=status)
    if status.chosen:
        res.T_cam_tool, res.T_base_tool = T_cam_tool, T_base_tool
        res.vertices_px = np.array([[1.0, 2.0], [3.0, 4.0], [5.0, 6.0]])
        res.vertex_cov_px = np.tile(np.eye(2) * 0.01, (3, 1, 1))
    res.all_candidates = [T_cam_tool, _pose([0.0, 0.1, 0.0], t)]
    msg = json.loads(encode(pose_message(res, "cam", 12, "0123456789abcdef")))
    assert validate(msg) == []
    assert msg["vertex_cov_px"] == (None if res.vertex_cov_px is None
                                    else res.vertex_cov_px.tolist())  # fmt: skip
    p = Pose.from_message(msg)
    assert p.status is status and p.seq == 7 and p.t_publish_ns == 12
    assert p.run_id == "0123456789abcdef"
    if not status.chosen:
        assert p.frame is None and p.position is None and p.T_cam_tool is None
        assert len(p.candidates) == (2 if status == Status.AMBIGUOUS else 0)
        return
    assert p.candidates == []  # a chosen pose is published alone
    T_frame_tool = T_base_tool if base else T_cam_tool
    assert p.frame == ("base" if base else "camera")
    np.testing.assert_allclose(p.position, T_frame_tool[:3, 3], atol=1e-12)
    np.testing.assert_allclose(p.quaternion_xyzw, quat_xyzw(T_frame_tool[:3, :3]), atol=1e-12)
    np.testing.assert_allclose(p.T_cam_tool, T_cam_tool, atol=1e-12)


def test_parsing_refuses_what_does_not_validate():
    with pytest.raises(ValueError, match=r"not a valid tracker\.pose/1 message"):
        Pose.from_message({"schema": "tracker.pose/1", "status": "fine"})


def test_keys_are_the_documented_layout():
    k = keys("tracker", "demo")
    assert k == {
        "pose": "tracker/demo/pose",
        "status": "tracker/demo/status",
        "alive": "tracker/demo/alive",
        "robot": "tracker/demo/robot",
        "latest": "tracker/demo/pose/latest",
        "calibration": "tracker/demo/calibration",
    }


@pytest.mark.parametrize(
    "bad",
    [
        {"T_cam_tool": [[1, 2], [3]]},  # ragged
        {"T_cam_tool": [["a"] * 4] * 4},
        {"seq": True},
        {"status": "fine"},
        {"frame": "world"},
        {"run_id": None},
        {"run_id": "0123456789ABCDEF"},  # lowercase only: one spelling per id
        {"run_id": "0123456789abcde"},
        "not a dict",
    ],
)
def test_schema_validation_reports_and_never_raises(bad):
    base = {"schema": "tracker.pose/1", "camera": "c", "run_id": "00ff00ff00ff00ff", "seq": 1,
            "t_capture_ns": 1,
            "t_publish_ns": 2, "status": "lost", "T_cam_tool": None, "T_base_tool": None,
            "candidates": [], "quality": {}}  # fmt: skip
    assert validate(base) == []
    msg = bad if isinstance(bad, str) else {**base, **bad}
    assert validate(msg)


def test_run_ids_are_16_hex_digits_and_new_each_time():
    ids = {new_run_id() for _ in range(100)}
    assert len(ids) == 100
    res = PoseResult(seq=0, t_capture_ns=1, status=Status.LOST)
    assert all(validate(pose_message(res, "c", 2, i)) == [] for i in ids)


def test_a_message_built_without_a_run_id_has_the_process_one():
    res = PoseResult(seq=0, t_capture_ns=1, status=Status.LOST)
    a, b = pose_message(res, "c", 2), pose_message(res, "c", 3)
    assert validate(a) == [] and a["run_id"] == b["run_id"]


def test_the_status_header_validates_and_bad_headers_are_named():
    h = status_header("cam", new_run_id(), 123, 1_700_000_000_000_000_000)
    assert h["schema"] == STATUS_SCHEMA == "tracker.status/1"
    assert validate_status({**h, "fps": 60.0}) == []
    assert validate_status("x") == ["not a JSON object"]
    for key, bad in (("schema", "tracker.pose/1"), ("run_id", "x"), ("t_ns", 1.5),
                     ("time_unix_ns", None), ("camera", 3)):  # fmt: skip
        problems = validate_status({**h, key: bad})
        assert len(problems) == 1 and problems[0].startswith(key), problems


# ------------------------------------------------------------------ a publisher's garbage
# A client trusts no publisher: validate never raises, whatever arrives; what validates
# parses; what must not validate (non-finite, wrong shapes, non-rigid, contradictions,
# sizes) does not.

#: Any JSON value, and the NaN, infinities and huge integers Python's json reads too.
json_values = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(min_value=-(10**400), max_value=10**400)
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=10),
    lambda inner: (
        st.lists(inner, max_size=6) | st.dictionaries(st.text(max_size=12), inner, max_size=6)
    ),
    max_leaves=60,
)


@st.composite
def messages(draw):
    """A valid message of any status, as a received dict."""
    status = draw(st.sampled_from(list(Status)))
    T_cam_tool = _pose(draw(vec3), [*draw(vec3)[:2], draw(st.floats(0.2, 3.0))])
    res = PoseResult(seq=draw(st.integers(0, 2**63 - 1)), t_capture_ns=10, status=status)
    if status.chosen:
        res.T_cam_tool = T_cam_tool
        if draw(st.booleans()):
            res.T_base_tool = _pose([0.1, 0.2, 0.3], [1.0, 0.0, 0.5]) @ T_cam_tool
        res.quality = {"detector_score": 0.9, "selected_by": "prior", "saturated": False}
    if status != Status.LOST or draw(st.booleans()):
        res.vertices_px = np.array([[1.0, 2.0], [3.0, 4.0], [5.0, 6.0]])
    res.all_candidates = [T_cam_tool, _pose([0.0, 0.1, 0.0], [0.0, 0.0, 0.5])]
    if status == Status.AMBIGUOUS:
        res.quality = {"n_candidates": 2, "reason": "no_prior"}
    return json.loads(encode(pose_message(res, "cam", 12, "0123456789abcdef")))


NAN_ROW = [math.nan, 0.0, 0.0, 0.0]
#: For each field, values that must never validate (in any message).
BAD = {
    "schema": [None, "tracker.pose/2", 1],
    "camera": [None, "", 7, "x" * 300, ["cam"]],
    "run_id": [None, "0123456789ABCDEF", "0" * 15, "g" * 16, 16],
    "seq": [None, -1, 2**63, 10**400, 1.0, True, "1", math.nan],
    "t_capture_ns": [-5, 2**64, 1.5, math.inf, None],
    "t_publish_ns": [-5, "now", False],
    "status": [None, "fine", "OK", 0, ["ok"]],
    "T_cam_tool": [
        "eye",
        [[1, 0], [0, 1]],
        [NAN_ROW, *np.eye(4)[1:].tolist()],
        (2 * np.eye(4)).tolist(),
        np.diag([1.0, 1.0, -1.0, 1.0]).tolist(),
        [[1, 0, 0, 1e9], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]],
        [[[0]] * 4] * 4,
    ],
    "T_base_tool": [[[math.inf] * 4] * 4, [[1, 0, 0, 0]] * 4, 5],
    "position": [[math.nan, 0, 0], [0, 0], [0, 0, 0, 0], "here", [10**400, 0, 0]],
    "quaternion_xyzw": [[0, 0, 0, 2.0], [0, 0, 0, math.inf], [0, 0, 1], [0, 0, 0, "1"]],
    "frame": ["world", 1, ["base"]],
    "vertices_px": [[[1, 2]] * 2, [[1, 2, 3]] * 3, [[math.nan, 0]] * 3, "abc"],
    "vertex_cov_px": [[[1, 0], [0, 1]], [[[1, 0], [0, 1]]] * 2, [[[1, math.inf], [0, 1]]] * 3,
                      "cov"],
    "candidates": [None, "x", [[[1]]], [(3 * np.eye(4)).tolist()], [np.eye(4).tolist()] * 65],
    "quality": [None, [], "good", {"a": math.nan}, {"a": {"b": 1}}, {"a": [[1]]},
                {str(i): i for i in range(65)}, {"a": "x" * 2000}],
}  # fmt: skip


@given(json_values)
def test_validate_never_raises_and_what_validates_parses(v):
    problems = validate(v)
    assert isinstance(problems, list) and all(isinstance(p, str) for p in problems)
    assert problems  # garbage is never a pose message
    assert validate({"schema": "tracker.pose/1", "status": "ok", "quality": v, "x": v})


@given(messages(), st.data())
def test_one_bad_field_in_a_good_message_is_always_refused(msg, data):
    assert validate(msg) == []
    key = data.draw(st.sampled_from(sorted(BAD)))
    bad = data.draw(st.sampled_from(BAD[key]))
    msg = {**msg, key: bad}
    problems = validate(msg)
    assert problems, (key, bad)
    with pytest.raises(ValueError):
        Pose.from_message(msg)


@given(messages(), st.sampled_from(sorted(BAD)), json_values)
def test_any_value_anywhere_validates_or_not_but_a_valid_one_parses_finite(msg, key, v):
    msg = {**msg, key: v}
    if validate(msg) == []:
        p = Pose.from_message(msg)  # never raises once validated
        for a in (p.T_cam_tool, p.T_base_tool, p.position, p.quaternion_xyzw, *p.candidates):
            assert a is None or np.all(np.isfinite(a))


@given(st.binary(max_size=200) | json_values.map(lambda v: json.dumps(v).encode()))
def test_any_payload_is_a_pose_or_a_reason_never_an_exception(payload):
    pose, why = schema.pose_from_payload(payload)
    assert (pose is None) != (why is None)
    assert pose is None  # nothing random is a valid pose message


@pytest.mark.parametrize(
    "text",
    ["NaN", "[Infinity]", '{"a": -Infinity}', "1e999", "[" * 100_000, "1" * 5000, "\xff",
     '{"a": 1', ""],
)  # fmt: skip
def test_decoding_is_strict_json_and_refuses_with_value_error(text):
    with pytest.raises(ValueError):
        schema.decode(text.encode("latin-1"))


def test_a_payload_over_the_limit_is_refused_unparsed():
    with pytest.raises(ValueError, match="bytes"):
        schema.decode(b" " * (schema.MAX_MESSAGE_BYTES + 1))


def _chosen_message(**over):
    res = PoseResult(seq=1, t_capture_ns=10, status=Status.OK)
    res.T_cam_tool = _pose([0.1, 0.2, 0.3], [0.0, 0.0, 0.5])
    return {**json.loads(encode(pose_message(res, "cam", 12, "0123456789abcdef"))), **over}


@pytest.mark.parametrize(
    ("over", "why"),
    [
        # The finding: NaN and infinity marked ok (json.loads reads both).
        ({"T_cam_tool": [[math.nan] * 4] * 4}, "T_cam_tool"),
        ({"position": [math.inf, 0.0, 0.0]}, "position"),
        ({"position": None}, "status is ok"),
        ({"T_cam_tool": None, "position": None, "quaternion_xyzw": None, "frame": None},
         "status is ok"),
        ({"frame": "base"}, "T_base_tool"),
        ({"candidates": [np.eye(4).tolist()]}, "chosen pose"),
        ({"position": [0.1, 0.0, 0.5]}, "position: not the translation"),
        ({"quaternion_xyzw": [1.0, 0.0, 0.0, 0.0]}, "quaternion_xyzw: not the rotation"),
        ({"status": "ambiguous"}, "no pose chosen"),
        ({"status": "lost"}, "no pose chosen"),
    ],
)  # fmt: skip
def test_fields_that_contradict_the_status_are_named(over, why):
    assert validate(_chosen_message()) == []
    problems = validate(_chosen_message(**over))
    assert any(why in p for p in problems), problems


def test_ambiguous_needs_candidates_and_lost_has_none():
    lost = {**_chosen_message(), "status": "lost", "T_cam_tool": None, "position": None,
            "quaternion_xyzw": None, "frame": None}  # fmt: skip
    assert validate(lost) == []
    assert validate({**lost, "status": "ambiguous"})
    assert validate({**lost, "status": "ambiguous", "candidates": [np.eye(4).tolist()]}) == []
    assert validate({**lost, "candidates": [np.eye(4).tolist()]})


def test_a_robot_pose_message_never_raises_anything_but_value_error():
    eye = np.eye(4).tolist()
    for bad in (
        {"schema": ROBOT_POSE_SCHEMA, "t_s": 10**400, "T_base_tcp": eye},
        {"schema": ROBOT_POSE_SCHEMA, "t_s": 1e300, "T_base_tcp": eye},
        {"schema": ROBOT_POSE_SCHEMA, "t_s": 1.7e18, "T_base_tcp": eye},  # ns, not s
        {"schema": ROBOT_POSE_SCHEMA, "t_s": "1", "T_base_tcp": eye},
        {"schema": ROBOT_POSE_SCHEMA, "t_s": 1.0, "T_base_tcp": [[10**400] * 4] * 4},
        {"schema": ROBOT_POSE_SCHEMA, "t_s": 1.0, "T_base_tcp": [[math.nan] * 4] * 4},
        {"schema": ROBOT_POSE_SCHEMA, "t_s": 1.0},
        {"schema": [], "t_s": 1.0, "T_base_tcp": eye},
    ):
        with pytest.raises(ValueError):
            robot_pose_from_message(bad)
    assert robot_pose_from_message({"schema": ROBOT_POSE_SCHEMA, "t_s": 5, "T_base_tcp": eye})


def _with_covariance(base: bool):
    rng = np.random.default_rng(5)
    A = rng.normal(size=(6, 6))
    cov = A @ A.T * 1e-6 + np.eye(6) * 1e-8
    T_cam_tool = _pose([0.2, -0.1, 0.3], [0.01, 0.02, 0.5])
    res = PoseResult(seq=1, t_capture_ns=2, status=Status.OK, T_cam_tool=T_cam_tool)
    if base:
        res.T_base_tool = _pose([0.4, 0.5, -0.6], [0.3, 0.1, 0.2]) @ T_cam_tool
    res.covariance = cov
    return res, cov


@pytest.mark.parametrize("base", [False, True])
def test_the_covariance_is_published_in_the_frame_of_the_position(base):
    res, cov = _with_covariance(base)
    p = Pose.from_message(json.loads(encode(pose_message(res, "cam", 3))))
    if not base:
        np.testing.assert_allclose(p.covariance, cov, rtol=1e-12)
        return
    # In the base frame: a small motion δ of the camera-frame pose is B δ there.
    R_bc = res.T_base_tool[:3, :3] @ res.T_cam_tool[:3, :3].T
    rng = np.random.default_rng(0)
    d = rng.multivariate_normal(np.zeros(6), cov, size=20000)
    d_base = np.c_[d[:, :3] @ R_bc.T, d[:, 3:] @ R_bc.T]
    np.testing.assert_allclose(p.covariance, np.cov(d_base.T), atol=0.05 * np.abs(cov).max())


@pytest.mark.parametrize(
    "spoil, why",
    [
        (lambda c: c.__setitem__(7, -1e-6), "diagonal element 1"),
        (lambda c: c.__setitem__(1, c[1] + 1e-3), "not symmetric"),
        (lambda c: (c.__setitem__(1, 1.0), c.__setitem__(6, 1.0)), "beyond ±1"),
        (lambda c: c.pop(), "covariance"),
    ],
)
def test_a_covariance_that_cannot_be_one_is_refused(spoil, why):
    res, _ = _with_covariance(False)
    msg = json.loads(encode(pose_message(res, "cam", 3)))
    spoil(msg["covariance"])
    assert any(why in p for p in validate(msg)), validate(msg)


def test_an_infinite_covariance_is_not_published_and_no_pose_has_none():
    res, _ = _with_covariance(False)
    res.covariance = np.full((6, 6), np.inf)
    assert pose_message(res, "cam", 3)["covariance"] is None
    res.covariance = np.diag([1e-6, 1e-6, 1e-6, 1e-4, 1e-4, -1e-20])  # rounded past definite
    assert pose_message(res, "cam", 3)["covariance"] is None
    msg = json.loads(encode(pose_message(_with_covariance(False)[0], "cam", 3)))
    msg.update(status="lost", T_cam_tool=None, position=None, quaternion_xyzw=None, frame=None)
    assert any("covariance" in p for p in validate(msg))
