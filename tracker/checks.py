"""Checks for numbers that come from outside, shared by every boundary.

A robot pose, an extrinsic transform, a calibration or a received message is checked
here before anything uses it; each check returns *why* a value is unusable (one short
phrase) or None, and never raises, whatever it is given (any Python value: nested lists,
arrays, strings, huge integers). Callers add the file, field or key and refuse the value:
an :class:`tracker.errors.InputError` for a file, a counted and logged refusal for a
stream (:class:`Refusals`).

Limits (``docs/operations.md ("Numbers from outside")`` says where each is applied):

* numbers: ``int`` or ``float`` (NumPy's too), not ``bool``; finite (no NaN, no
  infinity); an integer that does not fit a float (over ~1.8e308) is refused.
* a rotation ``R`` (3×3): ``max |RᵀR − I| ≤`` :data:`ROTATION_TOL` and ``det R > 0`` (so
  ``det R = +1`` to the same tolerance). A rotation from UR's rotation vector, a P3P
  solution or a product of such is orthonormal to ~1e-14, one in float32 to ~1e-7, one
  typed with 6 decimals to 3e-6: they pass; one typed with 4 decimals may not. A
  rotation 1e-5 off orthonormal moves a point by 1e-5 of its distance (0.01 mm at 1 m).
* a rigid transform ``T`` (4×4): numbers, its rotation as above, last row ``0 0 0 1``
  (to :data:`LAST_ROW_TOL`), each translation component within ±:data:`MAX_TRANSLATION_M`.
* a camera (:func:`camera_problem`): the image at most :data:`MAX_IMAGE_SIDE_PX` a side,
  focal lengths in [:data:`MIN_FOCAL_PX`, :data:`MAX_FOCAL_PX`], the principal point in
  the image, no skew, distortion coefficients within ±:data:`MAX_DISTORTION`.
"""

from __future__ import annotations

import math
from numbers import Integral
from typing import Any

import numpy as np

#: Orthonormality of a rotation: the largest entry of |RᵀR − I|.
ROTATION_TOL = 1e-5
#: The last row of a rigid transform: each entry within this of 0 0 0 1.
LAST_ROW_TOL = 1e-9
#: Largest translation component of a rigid transform (m): a robot cell is metres wide,
#: and a bigger number is a unit mistake (mm) or garbage.
MAX_TRANSLATION_M = 1e3
#: Largest image side (px) a calibration may declare (a 150 MP sensor is 14204 wide).
MAX_IMAGE_SIDE_PX = 16384
#: Focal lengths (px): below 1 px or above 1e7 px (a 0.1° view at 16384 px) is no camera.
MIN_FOCAL_PX, MAX_FOCAL_PX = 1.0, 1e7
#: Plumb-bob coefficients beyond this are garbage, not a lens (real ones are below ~10).
MAX_DISTORTION = 1e3


def is_number(x: object) -> bool:
    """An int or float (Python or NumPy), not a bool."""
    return isinstance(x, int | float | np.integer | np.floating) and not isinstance(
        x, bool | np.bool_
    )


def number_problem(x: object) -> str | None:
    """Why ``x`` is not one finite number, or None."""
    if not is_number(x):
        return f"expected a number, got {brief(x)}"
    try:
        f = float(x)
    except OverflowError:
        return "a number too large for a float"
    if not math.isfinite(f):
        return f"not finite: {f}"
    return None


def dims(shape: tuple[int, ...]) -> str:
    """A shape as people write it: ``4×4``, ``3``."""
    return "×".join(map(str, shape)) or "a scalar"


def numbers_problem(value: object, shape: tuple[int, ...]) -> str | None:
    """Why ``value`` (nested lists or tuples, or an array) is not finite numbers of
    exactly ``shape``, or None. Walks only ``len(shape)`` levels, so any nesting depth is
    safe."""
    if isinstance(value, np.ndarray):
        if value.shape != shape:
            return f"expected {dims(shape)}, got {dims(value.shape)}"
        if value.dtype.kind not in "iuf":
            return "expected numbers only"
        if not np.all(np.isfinite(value)):
            return "contains NaN or infinity"
        return None
    level = [value]
    for n in shape:
        below = []
        for v in level:
            if isinstance(v, np.ndarray):
                v = v.tolist()
            if not isinstance(v, list | tuple):
                return f"expected {dims(shape)} numbers (nested lists), got {brief(v)}"
            if len(v) != n:
                return f"expected {dims(shape)}, got {_dims_of(value, len(shape))}"
            below.extend(v)
        level = below
    return _leaves_problem(level)


def _leaves_problem(leaves: list) -> str | None:
    """Why the innermost values are not all finite numbers, or None."""
    for x in leaves:
        if type(x) is float:  # the common case first: is_number's isinstance is slower
            if not math.isfinite(x):
                return "contains NaN or infinity"
            continue
        if not is_number(x):
            return "expected numbers only"
        try:
            f = float(x)
        except OverflowError:
            return "a number too large for a float"
        if not math.isfinite(f):
            return "contains NaN or infinity"
    return None


def rotation_problem(R: object) -> str | None:
    """Why ``R`` is not a 3×3 rotation (orthonormal to :data:`ROTATION_TOL`, det > 0)."""
    problem = numbers_problem(R, (3, 3))
    if problem is not None:
        return problem
    rows = np.asarray(R, dtype=np.float64).tolist()
    return _rotation_rows(rows)


def rigid_problem(value: object) -> str | None:
    """Why ``value`` (nested lists or an array) is not a 4×4 rigid transform, or None.

    Numbers only, finite, last row 0 0 0 1 (to :data:`LAST_ROW_TOL`), an orthonormal
    rotation with det +1 (to :data:`ROTATION_TOL`), translation within
    ±:data:`MAX_TRANSLATION_M` m. Fast for a float array (a few µs: the per-frame prior).
    """
    # The common cases in plain floats (several times faster than the general walk): a
    # float array (the per-frame prior), lists of floats (a received message).
    if isinstance(value, np.ndarray) and value.dtype == np.float64 and value.shape == (4, 4):
        rows = value.tolist()
    else:
        rows = value if _is_float_rows(value, 4, 4) else None
    if rows is not None:
        if not all(math.isfinite(x) for r in rows for x in r):
            return "contains NaN or infinity"
    else:
        problem = numbers_problem(value, (4, 4))
        if problem is not None:
            return problem
        rows = value.tolist() if isinstance(value, np.ndarray) else value
        rows = [[float(x) for x in r] for r in rows]
    if any(abs(a - b) > LAST_ROW_TOL for a, b in zip(rows[3], (0.0, 0.0, 0.0, 1.0), strict=True)):
        return "last row must be 0 0 0 1"
    problem = _rotation_rows([r[:3] for r in rows[:3]])
    if problem is not None:
        return "rotation part is not a rotation" + problem.removeprefix("not a rotation")
    t = [r[3] for r in rows[:3]]
    if max(abs(x) for x in t) > MAX_TRANSLATION_M:
        return (
            f"translation {_fmt(t)} beyond ±{MAX_TRANSLATION_M:g} m (metres expected: "
            "millimetres, or garbage?)"
        )
    return None


def _is_float_rows(value: object, n: int, m: int) -> bool:
    """``value`` is a list of ``n`` lists of ``m`` Python floats."""
    return (
        type(value) is list
        and len(value) == n
        and all(type(r) is list and len(r) == m for r in value)
        and all(type(x) is float for r in value for x in r)
    )


def _rotation_rows(R: list[list[float]]) -> str | None:
    """The rotation test on three rows of three finite floats, in plain floats."""
    worst = 0.0
    for i in range(3):
        for j in range(i, 3):
            d = R[0][i] * R[0][j] + R[1][i] * R[1][j] + R[2][i] * R[2][j]
            worst = max(worst, abs(d - (1.0 if i == j else 0.0)))
    if not worst <= ROTATION_TOL:  # also catches an overflow to inf or NaN
        return f"not a rotation: |RᵀR − I| up to {worst:.3g} (tolerance {ROTATION_TOL:g})"
    (a, b, c), (d, e, f), (g, h, k) = R
    det = a * (e * k - f * h) - b * (d * k - f * g) + c * (d * h - e * g)
    if det <= 0.0:
        return f"not a rotation: det {det:.6g} (a reflection)"
    return None


def camera_problem(K: object, D: object, width: object, height: object) -> str | None:
    """Why intrinsics are unusable, or None; the phrase starts with the camera_info
    field: ``image_width``, ``image_height``, ``camera_matrix`` (K, 3×3
    [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], px), ``distortion_coefficients`` (D, up to
    5 plumb-bob values k1 k2 p1 p2 k3)."""
    for key, v in (("image_width", width), ("image_height", height)):
        if not isinstance(v, Integral) or isinstance(v, bool | np.bool_):
            return f"{key}: expected a positive integer, got {brief(v)}"
        if not 1 <= v <= MAX_IMAGE_SIDE_PX:
            return f"{key}: expected 1–{MAX_IMAGE_SIDE_PX} px, got {v}"
    problem = numbers_problem(K, (3, 3))
    if problem is not None:
        return f"camera_matrix: {problem}"
    (fx, s, cx), (z, fy, cy), last = np.asarray(K, dtype=np.float64).tolist()
    if not (MIN_FOCAL_PX <= fx <= MAX_FOCAL_PX and MIN_FOCAL_PX <= fy <= MAX_FOCAL_PX):
        return (
            f"camera_matrix: focal lengths must be {MIN_FOCAL_PX:g}–{MAX_FOCAL_PX:g} px, "
            f"got {fx:g}, {fy:g}"
        )
    if s != 0.0:
        return f"camera_matrix: skew {s:g} unsupported (OpenCV's model has none)"
    if z != 0.0 or last != [0.0, 0.0, 1.0]:
        return "camera_matrix: not of the form [[fx,0,cx],[0,fy,cy],[0,0,1]]"
    if not (-0.5 <= cx <= width - 0.5 and -0.5 <= cy <= height - 0.5):
        return f"camera_matrix: principal point ({cx:g}, {cy:g}) outside the {width}×{height} image"
    d = D.ravel().tolist() if isinstance(D, np.ndarray) else D
    if not isinstance(d, list | tuple) or len(d) > 5:
        return f"distortion_coefficients: expected up to 5 numbers, got {brief(d)}"
    problem = numbers_problem(d, (len(d),))
    if problem is not None:
        return f"distortion_coefficients: {problem}"
    if d and max(abs(float(x)) for x in d) > MAX_DISTORTION:
        return f"distortion_coefficients: {_fmt(d)} beyond ±{MAX_DISTORTION:g}"
    return None


class Refusals:
    """Refused inputs of one stream: how many, the last reason, and when to log.

    :meth:`refuse` counts one and says whether to log it: the first of a burst, then at
    most once every ``interval_ns``, each report carrying how many were refused since
    the one before — a stream of garbage at 500 Hz is one log line per interval, not
    500 a second. Pure: the caller passes the time.
    """

    def __init__(self, interval_ns: int = 10_000_000_000) -> None:
        self.interval_ns = interval_ns
        self.count = 0
        self.last: str | None = None
        self._logged_ns: int | None = None
        self._unreported = 0

    def refuse(self, problem: str, now_ns: int, n: int = 1) -> int | None:
        """Count ``n`` refusals for ``problem``; returns the number to report (refused
        since the last report, these included) when the caller should log now, else
        None."""
        self.count += n
        self.last = problem
        self._unreported += n
        if self._logged_ns is not None and now_ns - self._logged_ns < self.interval_ns:
            return None
        self._logged_ns = now_ns
        n, self._unreported = self._unreported, 0
        return n


def _dims_of(value: object, depth: int) -> str:
    """The shape of nested lists as far as it is regular, for a message."""
    shape, level = [], [value]
    for _ in range(depth):
        if not all(isinstance(v, list | tuple | np.ndarray) for v in level):
            break
        lengths = {len(v) for v in level}
        if len(lengths) != 1:
            return dims(tuple(shape)) + "×(rows of different lengths)" if shape else "ragged"
        shape.append(lengths.pop())
        level = [x for v in level for x in v]
    return dims(tuple(shape))


def brief(x: Any) -> str:
    """A value for an error line, never long (and never a repr that could raise: a
    huge integer's, a deeply nested list's)."""
    if isinstance(x, str):
        return repr(x) if len(x) <= 40 else repr(x[:37]) + "..."
    if isinstance(x, int) and not isinstance(x, bool) and x.bit_length() > 64:
        return f"an integer of {x.bit_length()} bits"
    if isinstance(x, bool | int | float | np.number | None):
        return repr(x)
    if isinstance(x, list | tuple | np.ndarray):
        return f"a list of {len(x)}"
    if isinstance(x, dict):
        return f"an object of {len(x)} keys"
    return f"a {type(x).__name__}"


def _fmt(v: Any) -> str:
    return "[" + ", ".join(f"{float(x):g}" for x in v) + "]"
