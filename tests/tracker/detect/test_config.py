"""DetectorConfig: every setting documented with its unit or range, bad ones refused."""

import ast
import inspect
from dataclasses import fields

import pytest

from tracker.detect import DetectorConfig, config


def test_every_field_is_documented_by_a_comment_above_it():
    tree = ast.parse(inspect.getsource(config))
    cls = next(n for n in tree.body if isinstance(n, ast.ClassDef) and n.name == "DetectorConfig")
    lines = inspect.getsource(config).splitlines()
    seen = set()
    for node in cls.body:
        if isinstance(node, ast.AnnAssign):
            name = node.target.id
            above = lines[node.lineno - 2].strip()
            assert above.startswith("#:"), f"{name}: no #: comment above it"
            seen.add(name)
    assert seen == {f.name for f in fields(DetectorConfig)}


@pytest.mark.parametrize(
    "field,value",
    [
        ("window_px", 0),
        ("window_px", 9),
        ("acquire_scale", 0),
        ("min_side_px", 1),
        ("min_blob_fill", 0.8),
        ("max_candidates", 0),
        ("max_passes", 0),
        ("level_offset_px", 0.0),
        ("outlier_rms", -1.0),
        ("score_rms_px", 0.0),
        ("max_extrapolation", -0.5),
        ("vertex_fit_scale", -1.0),
        ("vertex_floor_px", float("nan")),
        ("mode", "colour"),
        ("grey_polarity", "light"),
    ],
)
def test_bad_settings_are_refused_by_name(field, value):
    with pytest.raises(ValueError, match=field):
        DetectorConfig(**{field: value})


def test_the_defaults_are_valid_and_keywords_of_other_callers_stay():
    DetectorConfig()
    names = {f.name for f in fields(DetectorConfig)}
    used_elsewhere = {"color_bgr", "mode", "grey_polarity", "model_points", "front"}
    used_elsewhere |= {"min_side_px", "window_px", "acquire_scale"}
    assert used_elsewhere <= names
