"""The [servo.target] table: each way of giving a target read into the same TargetSpec,
every bad key one line naming the file and the key."""

import math
from pathlib import Path

import numpy as np
import pytest

from tracker.app.servo_config import parse_servo_target
from tracker.errors import InputError
from tracker.transforms import T_from_rotvec, pose_error, rotvec_from_R

RV, XYZ = [0.1, -0.4, 2.0], [0.35, -0.12, 0.21]
T = T_from_rotvec(RV, XYZ)
POSE = [*XYZ, *RV]
WHERE = "cell.toml"


def _parse(table, base=None):
    return parse_servo_target(table, WHERE, base or Path("."))


def _same(a, b):
    dt, dr = pose_error(a, b)
    assert dt < 1e-12 and dr < 1e-9


def test_a_pose_a_matrix_or_both_are_the_same_fixed_target():
    for table in ({"pose": POSE}, {"matrix": T.tolist()}, {"pose": POSE, "matrix": T.tolist()}):
        spec = _parse(table)
        assert spec.source == "fixed" and spec.file is None
        assert (spec.target.frame, spec.target.source) == ("base", "config")
        _same(spec.target.T_frame_tool, T)
        np.testing.assert_array_equal(spec.T_base_rect, np.eye(4))


def test_relative_targets_keep_their_frame_and_settings():
    R = T_from_rotvec([0, 0, 0.5], [0.2, 0.0, 0.0])
    spec = _parse({"frame": "rect", "pose": POSE, "T_base_rect": R.tolist()})
    assert spec.target.frame == "rect"
    np.testing.assert_allclose(spec.T_base_rect, R)
    spec = _parse({"frame": "tool:other-cam", "matrix": T.tolist(), "max_age_s": 0.05})
    assert spec.target.frame == "tool:other-cam" and spec.max_age_s == 0.05


def test_a_stream_has_a_key_or_the_default():
    spec = _parse({"source": "stream"})
    assert (spec.source, spec.target, spec.key, spec.max_age_s) == ("stream", None, None, 0.1)
    assert _parse({"source": "stream", "key": "cell/a/target"}).key == "cell/a/target"


def test_a_file_is_read_relative_to_the_config_and_its_errors_name_it(tmp_path):
    (tmp_path / "t.toml").write_text(
        f'[servo.target]\nframe = "rect"\npose = {POSE}\n[servo.target.taught]\ncount = 3\n'
    )
    spec = _parse({"file": "t.toml", "T_base_rect": np.eye(4).tolist()}, tmp_path)
    assert spec.file == (tmp_path / "t.toml").resolve()
    assert (spec.target.frame, spec.target.source) == ("rect", "file")
    _same(spec.target.T_frame_tool, T)
    with pytest.raises(InputError, match=r"^cell.toml: servo.target.frame: 'base', but .* 'rect'"):
        _parse({"file": "t.toml", "frame": "base"}, tmp_path)
    (tmp_path / "bad.toml").write_text('[servo.target]\nframe = "base"\npose = [1, 2, 3]\n')
    path = (tmp_path / "bad.toml").resolve()
    with pytest.raises(InputError, match=rf"^{path}: servo.target.pose: expected 6"):
        _parse({"file": "bad.toml"}, tmp_path)
    for text, match in (
        ("x = [", "not valid TOML"),
        ("[other]\n", "servo.target: missing"),
        ('[servo.target]\nsource = "stream"\n', "servo.target.source: a target file"),
        ('[servo.target]\nfile = "t.toml"\n', "servo.target.file: unknown key"),
        ('[servo.target]\npose = [0, 0, 0, 0, 0, 0]\n[servo.target.taught]\ncount = "3"\n',
         "servo.target.taught.count: expected an integer"),
    ):  # fmt: skip
        (tmp_path / "bad.toml").write_text(text)
        with pytest.raises(InputError, match=rf"^{path}: {match}"):
            _parse({"file": "bad.toml"}, tmp_path)
    (tmp_path / "bin.toml").write_bytes(b"\xff\xfe")
    with pytest.raises(InputError, match="not UTF-8"):
        _parse({"file": "bin.toml"}, tmp_path)
    with pytest.raises(InputError, match=r"^cell.toml: servo.target.file: .*nope.toml: no such"):
        _parse({"file": "nope.toml"}, tmp_path)
    with pytest.raises(InputError, match=r"servo.target.file: .*: a folder"):
        _parse({"file": "."}, tmp_path)


_TURN = T_from_rotvec([0, 0, math.radians(0.01)], XYZ)


@pytest.mark.parametrize(
    ("table", "match"),
    [
        ([], "servo.target: expected a table"),
        ({}, "servo.target.pose: missing"),
        ({"pose": POSE, "speed": 1}, "servo.target.speed: unknown key"),
        ({"source": "moving", "pose": POSE}, "servo.target.source: expected one of fixed, stream"),
        ({"frame": "camera", "pose": POSE}, "servo.target.frame: expected base, rect or tool"),
        ({"frame": "tool:a b", "pose": POSE}, "servo.target.frame: .*the camera after tool:"),
        ({"pose": POSE[:5]}, "servo.target.pose: expected 6"),
        ({"pose": [*XYZ[:2], "z", *RV]}, "servo.target.pose: expected numbers only"),
        ({"pose": [*XYZ[:2], 2000.0, *RV]}, "servo.target.pose: translation"),
        ({"matrix": (2 * T).tolist()}, "servo.target.matrix: "),
        ({"matrix": T.tolist()[:3]}, "servo.target.matrix: expected 4×4"),
        ({"pose": POSE, "matrix": _TURN.tolist()}, "servo.target.matrix: not the pose given"),
        ({"pose": POSE, "file": "t.toml"}, "servo.target.pose: given with file"),
        ({"file": 3}, "servo.target.file: expected a path"),
        ({"pose": POSE, "max_age_s": 0.05}, "servo.target.max_age_s: only for a target relative"),
        ({"frame": "tool:b", "pose": POSE, "max_age_s": 0}, "servo.target.max_age_s: expected"),
        ({"frame": "tool:b", "pose": POSE, "max_age_s": True}, "servo.target.max_age_s: expected"),
        ({"pose": POSE, "T_base_rect": np.eye(4).tolist()}, "servo.target.T_base_rect: only for"),
        ({"frame": "rect", "pose": POSE, "T_base_rect": [[1]]}, "servo.target.T_base_rect: "),
        ({"pose": POSE, "key": "a/b"}, "servo.target.key: only with source = stream"),
        ({"source": "stream", "pose": POSE}, "servo.target.pose: not with source = stream"),
        ({"source": "stream", "frame": "base"}, "servo.target.frame: not with source = stream"),
        ({"source": "stream", "key": "a/*/target"}, "servo.target.key: expected a Zenoh key"),
        ({"source": "stream", "key": ""}, "servo.target.key: expected a Zenoh key"),
        ({"pose": POSE, "taught": {"count": 1.5}}, "servo.target.taught.count: expected an"),
        ({"pose": POSE, "taught": {"who": "me"}}, "servo.target.taught.who: unknown key"),
        (
            {"pose": POSE, "taught": {"spread_max_mm": float("inf")}},
            "servo.target.taught.spread_max_mm: expected a finite",
        ),
    ],
)
def test_every_bad_key_is_one_line_naming_the_file_and_key(table, match):
    with pytest.raises(InputError, match=rf"^{WHERE}: {match}") as e:
        _parse(table)
    assert "\n" not in str(e.value)


def test_the_rotation_vector_is_urs():
    # UR's rotation vector: axis × angle; 180° about x is [π, 0, 0].
    spec = _parse({"pose": [0, 0, 0, math.pi, 0, 0]})
    np.testing.assert_allclose(spec.target.T_frame_tool[:3, :3], np.diag([1.0, -1.0, -1.0]),
                               atol=1e-12)  # fmt: skip
    np.testing.assert_allclose(abs(rotvec_from_R(spec.target.T_frame_tool[:3, :3])[0]), math.pi)
