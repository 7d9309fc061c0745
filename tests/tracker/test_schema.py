"""The tracker.pose/1 message: built from a PoseResult, encoded, validated, parsed back."""

import json

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from tracker.pipeline import PoseResult
from tracker.schema import (
    STATUS_SCHEMA,
    Pose,
    Status,
    encode,
    keys,
    new_run_id,
    pose_message,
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
    res.all_candidates = [T_cam_tool, _pose([0.0, 0.1, 0.0], t)]
    msg = json.loads(encode(pose_message(res, "cam", 12, "0123456789abcdef")))
    assert validate(msg) == []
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
