"""ROS camera_info YAML ↔ CameraModel.

The file is the one ROS's camera_calibration writes: ``image_width``, ``image_height``,
``camera_name``, ``camera_matrix``, ``distortion_model``, ``distortion_coefficients``,
``rectification_matrix``, ``projection_matrix``; each matrix as ``{rows, cols, data}``.
Only ``plumb_bob`` distortion is accepted. Errors are :class:`InputError` with one line
``<source>: <field>: <what>``.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from tracker.camera import CameraModel
from tracker.checks import camera_problem, numbers_problem
from tracker.errors import InputError

_REQUIRED = ("image_width", "image_height", "camera_matrix", "distortion_coefficients")


def _matrix(doc: dict[str, Any], key: str, shape: tuple[int, int], source: str) -> np.ndarray:
    m = doc.get(key)
    if not isinstance(m, dict):
        raise InputError(f"{source}: {key}: expected a mapping with rows, cols, data")
    rows, cols, data = m.get("rows"), m.get("cols"), m.get("data")
    if not isinstance(data, list):
        raise InputError(f"{source}: {key}.data: expected a list of numbers")
    problem = numbers_problem(data, (len(data),))
    if problem == "contains NaN or infinity":
        raise InputError(f"{source}: {key}.data: contains a non-finite value")
    if problem is not None:
        raise InputError(f"{source}: {key}.data: expected a flat list of numbers ({problem})")
    arr = np.array(data, dtype=np.float64)
    if (rows, cols) != shape and not (key == "distortion_coefficients" and rows == 1):
        raise InputError(
            f"{source}: {key}: rows×cols is {rows}×{cols}, expected {shape[0]}×{shape[1]}"
        )
    if not isinstance(rows, int) or not isinstance(cols, int) or arr.size != rows * cols:
        raise InputError(f"{source}: {key}.data: has {arr.size} values, rows×cols is {rows}×{cols}")
    return arr.reshape(rows, cols)


def from_dict(doc: Any, source: str = "camera_info") -> CameraModel:
    """Validate a parsed camera_info mapping and build the model."""
    if not isinstance(doc, dict):
        raise InputError(f"{source}: expected a YAML mapping of camera_info fields")
    for key in _REQUIRED:
        if key not in doc:
            raise InputError(f"{source}: {key}: missing")
    w, h = doc["image_width"], doc["image_height"]
    model = doc.get("distortion_model", "plumb_bob")
    if model != "plumb_bob":
        raise InputError(f"{source}: distortion_model: {model!r} unsupported (only plumb_bob)")
    K = _matrix(doc, "camera_matrix", (3, 3), source)
    D = _matrix(doc, "distortion_coefficients", (1, 5), source).ravel()
    if D.size not in (4, 5):
        raise InputError(
            f"{source}: distortion_coefficients: plumb_bob takes 5 values, got {D.size}"
        )
    # The same limits as CameraModel's (tracker.checks): finite, focal lengths, the
    # principal point in the image, no skew, a bounded image; said with the field.
    problem = camera_problem(K, D, w, h)
    if problem is not None:
        raise InputError(f"{source}: {problem}")
    if "rectification_matrix" in doc:
        _matrix(doc, "rectification_matrix", (3, 3), source)
    if "projection_matrix" in doc:
        _matrix(doc, "projection_matrix", (3, 4), source)
    name = doc.get("camera_name", "camera")
    if not isinstance(name, str) or not name:
        raise InputError(f"{source}: camera_name: expected a non-empty string, got {name!r}")
    return CameraModel(K=K, D=D, width=w, height=h, name=name)


def to_dict(cam: CameraModel) -> dict[str, Any]:
    """camera_info mapping of a model (monocular: R = I, P = [K | 0])."""

    def mat(a: np.ndarray) -> dict[str, Any]:
        a = np.atleast_2d(a)
        return {"rows": a.shape[0], "cols": a.shape[1], "data": [float(v) for v in a.ravel()]}

    P = np.hstack([cam.K, np.zeros((3, 1))])
    return {
        "image_width": int(cam.width),
        "image_height": int(cam.height),
        "camera_name": cam.name,
        "camera_matrix": mat(cam.K),
        "distortion_model": "plumb_bob",
        "distortion_coefficients": mat(cam.D.reshape(1, 5)),
        "rectification_matrix": mat(np.eye(3)),
        "projection_matrix": mat(P),
    }


def loads(text: str, source: str = "camera_info") -> CameraModel:
    """Parse camera_info YAML text."""
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None else ""
        raise InputError(f"{source}: not valid YAML{where}") from None
    return from_dict(doc, source)


def dumps(cam: CameraModel) -> str:
    """camera_info YAML text of a model (floats written with full precision)."""
    return yaml.safe_dump(to_dict(cam), sort_keys=False, default_flow_style=None)


def load(path: str | os.PathLike[str]) -> CameraModel:
    """Read a camera_info YAML file."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputError(f"{p}: file not found") from None
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(f"{p}: cannot read ({e.__class__.__name__})") from None
    return loads(text, source=str(p))


def save(path: str | os.PathLike[str], cam: CameraModel) -> None:
    """Write a camera_info YAML file atomically (never a half-written file)."""
    p = Path(path)
    fd, tmp = tempfile.mkstemp(dir=p.parent, prefix=f".{p.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(dumps(cam))
        os.replace(tmp, p)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
