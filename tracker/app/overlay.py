"""What the tracker saw, drawn on the frame: for people (the live view, `tracker replay
--overlay`), never on the frame path.

:func:`draw` is pure — arrays in, arrays out, the input untouched: the mark's three edges,
its vertices labelled P0/P1/P2, the tool's axes (x red, y green, z blue) projected from
``T_cam_tool``, and a panel with the status, its reason, the position and the latencies.
The colour of the edges and of the status says the status (green ok, amber degraded,
magenta ambiguous, red lost).

An edge of the mark is straight in ideal (undistorted) pixels, not in the image: each is
sampled between its undistorted end points and mapped through the camera's distortion, so
in a distorted camera it is drawn as the curve it is. The axes are sampled in 3D and
projected, for the same reason.

Sizes follow the image (line widths and text scale with min(width/640, height/480)), so
the text reads alike at 320×240, 640×480 and 1280×720.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
from numpy.typing import NDArray

from tracker._types import F64
from tracker.camera import CameraModel
from tracker.pipeline import PoseResult
from tracker.schema import Status

#: BGR colour of each status (edges, vertices' rims, the status word).
STATUS_BGR: dict[Status, tuple[int, int, int]] = {
    Status.OK: (60, 210, 60),
    Status.DEGRADED: (0, 190, 255),
    Status.AMBIGUOUS: (230, 80, 230),
    Status.LOST: (60, 60, 235),
}
#: The tool axes' colours, x y z (BGR: red, green, blue).
AXIS_BGR = ((40, 40, 235), (40, 200, 40), (235, 110, 30))
TEXT_BGR = (235, 235, 235)
#: Points per drawn edge and per axis: a curve of this many chords.
EDGE_SAMPLES, AXIS_SAMPLES = 32, 16
_FONT = cv2.FONT_HERSHEY_SIMPLEX
_SHIFT = 4  # cv2's sub-pixel drawing: coordinates in 1/16 px


def axis_length_for(points: F64) -> float:
    """The axes' length (m) for a mark: its longest side. points: (3, 3) tool frame, m."""
    p = np.asarray(points, dtype=np.float64)
    return float(max(np.linalg.norm(p[i] - p[j]) for i, j in ((0, 1), (1, 2), (2, 0))))


def draw(
    image: NDArray[np.uint8],
    camera: CameraModel,
    result: PoseResult,
    *,
    axis_length_m: float = 0.04,
    latency_ns: int | None = None,
) -> NDArray[np.uint8]:
    """A BGR copy of ``image`` with ``result`` drawn on it.

    image: (H, W) grey or (H, W, 3) BGR uint8, the frame ``result`` came from.
    camera: its model (the vertices are in its distorted pixels). axis_length_m: length of
    the drawn tool axes (m). latency_ns: capture → published, when the caller knows it.
    Returns (H, W, 3) uint8. A result without a pose (ambiguous, lost) draws what it has:
    the vertices and edges when detected, and the panel.
    """
    out = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR) if image.ndim == 2 else image.copy()
    h, w = out.shape[:2]
    scale = min(w / 640.0, h / 480.0)
    width = max(1, round(2.0 * scale))
    colour = STATUS_BGR.get(result.status, TEXT_BGR)
    if result.vertices_px is not None:
        v = np.asarray(result.vertices_px, dtype=np.float64).reshape(3, 2)
        if np.all(np.isfinite(v)):
            _edges(out, camera, v, colour, width)
    if result.T_cam_tool is not None:
        _axes(out, camera, np.asarray(result.T_cam_tool, dtype=np.float64), axis_length_m, scale)
    if result.vertices_px is not None and np.all(np.isfinite(result.vertices_px)):
        _vertices(out, np.asarray(result.vertices_px, dtype=np.float64), colour, scale)
    _panel(out, _lines(result, latency_ns), colour, scale)
    return out


def _polyline(out: NDArray[np.uint8], px: F64, colour, width: int) -> None:
    h, w = out.shape[:2]
    if not np.all(np.isfinite(px)):
        return
    # Far off-image points would overflow cv2's fixed-point coordinates: clip (the
    # visible part is unchanged, the chords beyond are not seen anyway).
    px = np.clip(px, [-4.0 * w, -4.0 * h], [5.0 * w, 5.0 * h])
    pts = np.round(px * (1 << _SHIFT)).astype(np.int32).reshape(-1, 1, 2)
    cv2.polylines(out, [pts], False, colour, width, cv2.LINE_AA, _SHIFT)


def _edges(out: NDArray[np.uint8], camera: CameraModel, v: F64, colour, width: int) -> None:
    """The three edges, straight between the undistorted vertices, distorted back."""
    n = camera.undistort(v)  # (3, 2) normalised
    t = np.linspace(0.0, 1.0, EDGE_SAMPLES)[:, None]
    for i in range(3):
        a, b = n[i], n[(i + 1) % 3]
        _polyline(out, camera.normalized_to_pixels(a + t * (b - a)), colour, width)


def _axes(out: NDArray[np.uint8], camera: CameraModel, T: F64, length: float, scale: float):
    """x, y, z of the tool frame from its origin, ``length`` m each, where in front."""
    width = max(2, round(3.0 * scale))
    s = np.linspace(0.0, length, AXIS_SAMPLES)
    for k, name in enumerate("xyz"):
        pts_tool = np.zeros((AXIS_SAMPLES, 3))
        pts_tool[:, k] = s
        pts_cam = pts_tool @ T[:3, :3].T + T[:3, 3]
        if np.any(pts_cam[:, 2] <= 1e-6):
            continue  # reaches behind the camera: no meaningful projection
        px = camera.project(pts_cam)
        _polyline(out, px, AXIS_BGR[k], width)
        if np.all(np.isfinite(px[-1])):
            _text(out, name, px[-1] + 4.0 * scale, AXIS_BGR[k], 0.5 * max(scale, 0.7))


def _vertices(out: NDArray[np.uint8], v: F64, colour, scale: float) -> None:
    """A dot at each vertex, labelled P0/P1/P2 outside the triangle."""
    centre = v.mean(axis=0)
    r = max(2, round(4.0 * scale))
    font = 0.5 * max(scale, 0.7)
    for i, p in enumerate(v):
        c = (round(p[0] * (1 << _SHIFT)), round(p[1] * (1 << _SHIFT)))
        cv2.circle(out, c, (r + 1) << _SHIFT, colour, -1, cv2.LINE_AA, _SHIFT)
        cv2.circle(out, c, (r - 1) << _SHIFT, (255, 255, 255), -1, cv2.LINE_AA, _SHIFT)
        d = p - centre
        d = d / (np.linalg.norm(d) or 1.0)
        label = f"P{i}"
        (tw, th), _ = cv2.getTextSize(label, _FONT, font, 1)
        # The label's centre, pushed out along the centre → vertex direction.
        at = p + d * (r + 4 + 0.6 * max(tw, th)) + np.array([-tw / 2.0, th / 2.0])
        _text(out, label, at, TEXT_BGR, font)


def _text(out: NDArray[np.uint8], s: str, at, colour, font: float) -> None:
    """Text with a dark outline, readable on any background. at: bottom-left (x, y) px."""
    x, y = at
    if not (math.isfinite(x) and math.isfinite(y)):
        return
    org = (round(x), round(y))
    thick = max(1, round(2 * font))
    cv2.putText(out, s, org, _FONT, font, (0, 0, 0), thick + 2, cv2.LINE_AA)
    cv2.putText(out, s, org, _FONT, font, colour, thick, cv2.LINE_AA)


def _ms(ns: float) -> str:
    return f"{ns / 1e6:.2f} ms"


def _lines(result: PoseResult, latency_ns: int | None) -> list[str]:
    """The panel's lines: status, reason (when given), position, latencies."""
    status = str(result.status)
    head = f"{status.upper()}  frame {result.seq}"
    if result.selected_by:
        head += f"  by {result.selected_by}"
    lines = [head]
    reason = result.quality.get("reason") if result.quality else None
    if reason:
        lines.append(f"reason: {reason}")
    if result.T_base_tool is not None or result.T_cam_tool is not None:
        base = result.T_base_tool is not None
        T = result.T_base_tool if base else result.T_cam_tool
        x, y, z = (1e3 * np.asarray(T)[:3, 3]).tolist()
        lines.append(f"{'base' if base else 'camera'} x {x:+.1f} y {y:+.1f} z {z:+.1f} mm")
    elif result.status == Status.AMBIGUOUS:
        lines.append(f"no pose chosen: {len(result.all_candidates)} candidates")
    elif result.vertices_px is None:
        lines.append("no detection")
    else:
        lines.append("no pose explains the detection")
    st = result.stage_ns or {}
    times = []
    if "detect" in st:
        times.append(f"detect {_ms(st['detect'])}")
    if st:
        times.append(f"pipeline {_ms(sum(st.values()))}")
    if latency_ns is not None:
        times.append(f"total {_ms(latency_ns)}")
    if times:
        lines.append("  ".join(times))
    return lines


def _panel(out: NDArray[np.uint8], lines: list[str], colour, scale: float) -> None:
    """``lines`` top-left on a darkened box; the first (the status) in ``colour``."""
    h, w = out.shape[:2]
    font = 0.5 * max(scale, 0.7)
    thick = max(1, round(2 * font))
    pad = max(3, round(6 * scale))
    line_h = cv2.getTextSize("Ag", _FONT, font, thick)[0][1] + 2 * pad
    fitted = [_fit(s, w - 3 * pad, font, thick) for s in lines]
    box_w = min(w, max(cv2.getTextSize(s, _FONT, font, thick)[0][0] for s in fitted) + 2 * pad)
    box_h = min(h, line_h * len(fitted) + pad)
    roi = out[:box_h, :box_w]
    # Darken rather than blank: the image under the panel stays faintly visible.
    roi[:] = (roi.astype(np.uint16) * 2 // 5).astype(np.uint8)
    for k, s in enumerate(fitted):
        y = (k + 1) * line_h - pad
        cv2.putText(out, s, (pad, y), _FONT, font, colour if k == 0 else TEXT_BGR, thick,
                    cv2.LINE_AA)  # fmt: skip


def _fit(s: str, max_w: int, font: float, thick: int) -> str:
    """``s``, cut with '...' to fit ``max_w`` px (Hershey fonts are ASCII only)."""
    s = s.encode("ascii", "replace").decode()
    if cv2.getTextSize(s, _FONT, font, thick)[0][0] <= max_w:
        return s
    while len(s) > 4 and cv2.getTextSize(s + "...", _FONT, font, thick)[0][0] > max_w:
        s = s[:-1]
    return s + "..."
