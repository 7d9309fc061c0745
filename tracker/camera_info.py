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
from tracker.errors import InputError

_REQUIRED = ("image_width", "image_height", "camera_matrix", "distortion_coefficients")


def _matrix(doc: dict[str, Any], key: str, shape: tuple[int, int], source: str) -> np.ndarray:
    m = doc.get(key)
    if not isinstance(m, dict):
        raise InputError(f"{source}: {key}: expected a mapping with rows, cols, data")
    rows, cols, data = m.get("rows"), m.get("cols"), m.get("data")
    if not isinstance(data, list):
        raise InputError(f"{source}: {key}.data: expected a list of numbers")
    try:
        arr = np.array(data, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{source}: {key}.data: not all numbers") from None
    if arr.ndim != 1:
        raise InputError(f"{source}: {key}.data: expected a flat list of numbers")
    if (rows, cols) != shape and not (key == "distortion_coefficients" and rows == 1):
        raise InputError(
            f"{source}: {key}: rows×cols is {rows}×{cols}, expected {shape[0]}×{shape[1]}"
        )
    if not isinstance(rows, int) or not isinstance(cols, int) or arr.size != rows * cols:
        raise InputError(f"{source}: {key}.data: has {arr.size} values, rows×cols is {rows}×{cols}")
    if not np.all(np.isfinite(arr)):
        raise InputError(f"{source}: {key}.data: contains a non-finite value")
    return arr.reshape(rows, cols)


def from_dict(doc: Any, source: str = "camera_info") -> CameraModel:
    """Validate a parsed camera_info mapping and build the model."""
    if not isinstance(doc, dict):
        raise InputError(f"{source}: expected a YAML mapping of camera_info fields")
    for key in _REQUIRED:
        if key not in doc:
            raise InputError(f"{source}: {key}: missing")
    w, h = doc["image_width"], doc["image_height"]
    for key, v in (("image_width", w), ("image_height", h)):
        if not isinstance(v, int) or isinstance(v, bool) or v <= 0:
            raise InputError(f"{source}: {key}: expected a positive integer, got {v!r}")
    model = doc.get("distortion_model", "plumb_bob")
    if model != "plumb_bob":
        raise InputError(f"{source}: distortion_model: {model!r} unsupported (only plumb_bob)")
    K = _matrix(doc, "camera_matrix", (3, 3), source)
    D = _matrix(doc, "distortion_coefficients", (1, 5), source).ravel()
    if D.size not in (4, 5):
        raise InputError(
            f"{source}: distortion_coefficients: plumb_bob takes 5 values, got {D.size}"
        )
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise InputError(
            f"{source}: camera_matrix: focal lengths must be > 0, got {K[0, 0]}, {K[1, 1]}"
        )
    if not np.allclose(K[2], [0.0, 0.0, 1.0]) or K[1, 0] != 0.0:
        raise InputError(f"{source}: camera_matrix: not of the form [[fx,0,cx],[0,fy,cy],[0,0,1]]")
    if K[0, 1] != 0.0:
        raise InputError(
            f"{source}: camera_matrix: skew {K[0, 1]} unsupported (OpenCV's model has none)"
        )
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
