"""What a printed mark shows, in millimetres: the sheet `tracker mark` writes (SVG, PDF).

Sheet coordinates are mm, u to the right and v down from the sheet's top-left corner. The
mark is drawn as seen from its front — the printed face, the side the camera looks at —
and never mirrored: with ``front`` = +z the tool's x is to the right, y up and z towards
the viewer, so P0 → P1 → P2 turns on the sheet as in the camera's image (the sign
:func:`tracker.marks.front_orientation` gives).

The triangle is drawn twice at 1:1. The *plate* is the part to cut out and mount: the mark
on its plate and nothing else, as the detector looks for clean edges around the mark;
ticks outside its outline show where the tool's x and y axes cross it. The *key* is the
triangle's outline with the tool frame through it (origin, x and y, labelled) and P0, P1,
P2 named. Below them, a scale bar to check the print with a ruler, and the dimensions.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from tracker.marks import front_orientation

RGB = tuple[int, int, int]
BLACK: RGB = (0, 0, 0)
WHITE: RGB = (255, 255, 255)
GREY: RGB = (128, 128, 128)
X_COLOUR: RGB = (200, 30, 30)
Y_COLOUR: RGB = (20, 140, 20)

MARGIN = 10.0  # around everything, mm
GAP = 9.0  # between the blocks, mm
TEXT = 3.0  # font size, mm (8.5 pt)
TICK = 4.0  # the axis ticks outside the plate, mm
ARROW = (3.0, 1.2)  # arrowhead length and half-width, mm
#: Layout's guess of a character's width, in font sizes (Helvetica averages about 0.55).
EM = 0.58
#: A flat print holds points that share one z in the tool frame (mm).
FLAT_MM = 1e-3


@dataclass(frozen=True)
class Path:
    """A polyline, or a polygon if ``closed``; ``points`` in mm, ``width`` and ``dash``
    (on, off, … lengths) in mm; no ``fill`` or no ``stroke`` leaves it out."""

    id: str
    points: tuple[tuple[float, float], ...]
    closed: bool = False
    fill: RGB | None = None
    stroke: RGB | None = BLACK
    width: float = 0.3
    dash: tuple[float, ...] = ()


@dataclass(frozen=True)
class Text:
    """One line of text starting at ``at`` (its baseline, mm); ``size``: font size, mm."""

    id: str
    at: tuple[float, float]
    text: str
    size: float = TEXT
    color: RGB = BLACK


Item = Path | Text


@dataclass(frozen=True)
class Sheet:
    """``width`` × ``height`` mm and what is drawn on it, in drawing order."""

    width: float
    height: float
    items: tuple[Item, ...]

    def get(self, id: str) -> Item:
        """The item called ``id``."""
        return next(i for i in self.items if i.id == id)


def _path(id: str, pts, **kw) -> Path:
    return Path(id, tuple((float(u), float(v)) for u, v in pts), **kw)


def _bbox(items: Sequence[Item]) -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper corners (u, v) of ``items``, text by :data:`EM`'s estimate."""
    pts = []
    for it in items:
        if isinstance(it, Path):
            pts.extend(it.points)
        else:
            u, v = it.at
            pts += [(u, v - it.size), (u + EM * it.size * len(it.text), v + 0.25 * it.size)]
    a = np.array(pts)
    return a.min(axis=0), a.max(axis=0)


def _moved(items: Sequence[Item], du: float, dv: float) -> list[Item]:
    out: list[Item] = []
    for it in items:
        if isinstance(it, Path):
            out.append(replace(it, points=tuple((u + du, v + dv) for u, v in it.points)))
        else:
            out.append(replace(it, at=(it.at[0] + du, it.at[1] + dv)))
    return out


def _arrow(id: str, a, b, colour: RGB) -> list[Path]:
    """A line a → b and its head at b."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    d = (b - a) / np.linalg.norm(b - a)
    n = np.array([-d[1], d[0]])
    length, half = ARROW
    head = [b, b - length * d + half * n, b - length * d - half * n]
    return [
        _path(id, [a, b - 0.5 * length * d], stroke=colour, width=0.35),
        _path(f"{id}-head", head, closed=True, fill=colour, stroke=None),
    ]


def _circle(id: str, c, r: float, **kw) -> Path:
    t = np.linspace(0, 2 * np.pi, 24, endpoint=False)
    return _path(id, np.column_stack([c[0] + r * np.cos(t), c[1] + r * np.sin(t)]), closed=True,
                 **kw)  # fmt: skip


def _num(x: float) -> str:
    return f"{x + 0.0:.1f}"  # + 0.0: no "-0.0"


def flat_points(points: np.ndarray) -> str | None:
    """Why ``points`` (3, 3) m cannot be printed flat (not all at one tool z), or None."""
    z = np.asarray(points, dtype=np.float64)[:, 2] * 1e3
    if np.ptp(z) > FLAT_MM:
        return (
            "a flat print needs the points at one z in the tool frame, got z = "
            + ", ".join(f"{v:g}" for v in z)
            + " mm"
        )
    return None


def _plate(Q: np.ndarray, margin: float, mark: RGB, plate: RGB) -> list[Item]:
    """The plate around the triangle ``Q`` (3, 2) (sheet axes, tool origin at 0)."""
    lo, hi = Q.min(axis=0) - margin, Q.max(axis=0) + margin
    corners = [lo, (hi[0], lo[1]), hi, (lo[0], hi[1])]
    items: list[Item] = [
        _path("plate", corners, closed=True, fill=plate, stroke=GREY, width=0.2, dash=(2.0, 1.0)),
        _path("mark", Q, closed=True, fill=mark, stroke=None),
    ]
    # Where the axes cross the outline, just outside it (the plate itself stays clean).
    g = 1.0
    if lo[1] <= 0 <= hi[1]:
        items.append(_path("x-tick-left", [(lo[0] - g - TICK, 0), (lo[0] - g, 0)], stroke=X_COLOUR))
        items.append(
            _path("x-tick-right", [(hi[0] + g, 0), (hi[0] + g + TICK, 0)], stroke=X_COLOUR)
        )
    if lo[0] <= 0 <= hi[0]:
        items.append(_path("y-tick-top", [(0, lo[1] - g - TICK), (0, lo[1] - g)], stroke=Y_COLOUR))
        items.append(
            _path("y-tick-bottom", [(0, hi[1] + g), (0, hi[1] + g + TICK)], stroke=Y_COLOUR)
        )
    return items


def _key(Q: np.ndarray, up: float) -> list[Item]:
    """The key: the triangle ``Q``'s outline, the tool frame, the vertices' names. ``up``:
    −1 if the tool's +y is up on the sheet, +1 if down."""
    lo, hi = Q.min(axis=0), Q.max(axis=0)
    items: list[Item] = [_path("key-mark", Q, closed=True, stroke=BLACK, width=0.25)]
    x0, x1 = min(lo[0], 0) - 5, max(hi[0], 0) + 12
    items += _arrow("x-axis", (x0, 0), (x1, 0), X_COLOUR)
    items.append(Text("x-label", (x1 + 1.5, 0.35 * TEXT), "x", color=X_COLOUR))
    ys = Q[:, 1] * up  # the tool's y of each vertex
    y0, y1 = min(ys.min(), 0) - 5, max(ys.max(), 0) + 12
    items += _arrow("y-axis", (0, up * y0), (0, up * y1), Y_COLOUR)
    items.append(Text("y-label", (1.5, up * y1 + (0.35 * TEXT if up > 0 else 0)), "y",
                      color=Y_COLOUR))  # fmt: skip
    items.append(_circle("origin", (0, 0), 1.0, stroke=BLACK, width=0.25))
    items.append(Text("origin-label", (-1.5 - EM * TEXT * 11, -1.5), "tool origin"))
    centre = Q.mean(axis=0)
    for i, q in enumerate(Q):
        d = (q - centre) / np.linalg.norm(q - centre)
        at = q + 3.5 * d + (0, 0.35 * TEXT)
        if d[0] < 0:  # left of its vertex: end at the vertex, not start
            at[0] -= EM * TEXT * 2
        if abs(q[0]) < 1.0:  # on the y axis: beside it, not across it
            at[0] = max(at[0], q[0] + 1.5)
        items.append(Text(f"P{i}-label", (at[0], at[1]), f"P{i}"))
    items.append(_circle("P0-dot", Q[0], 0.7, fill=BLACK, stroke=None))
    return items


def _scale_bar(length: float) -> list[Item]:
    items: list[Item] = [_path("scale-bar", [(0, 0), (length, 0)], width=0.4)]
    for i in range(int(length // 10) + 1):
        tall = 3.0 if i in (0, length // 10) else 1.5
        items.append(_path(f"scale-tick-{i}", [(10 * i, 0), (10 * i, -tall)], width=0.3))
    items.append(Text("scale-text", (0, 4.0 + TEXT), f"check: this bar is {length:.1f} mm"))
    return items


def _stack(blocks: Sequence[Sequence[Item]], top: float) -> tuple[list[Item], float]:
    """The blocks one under the other from ``top``, left edges at the margin; the items and
    the height used."""
    out: list[Item] = []
    v = top
    for block in blocks:
        lo, hi = _bbox(block)
        out += _moved(block, MARGIN - lo[0], v - lo[1])
        v += hi[1] - lo[1] + GAP
    return out, v - GAP


def sheet(
    points,
    color_bgr: Sequence[int],
    front,
    *,
    bright_plate: bool = False,
) -> Sheet:
    """The sheet for the mark ``points`` (3, 3) in the tool frame, m, of colour
    ``color_bgr`` with its printed face along ``front`` (3,). ``bright_plate``: a black
    plate (a grey mark brighter than its plate). Raises ValueError for points that are
    not flat in the tool's z or a ``front`` across their plane."""
    P = np.asarray(points, dtype=np.float64)
    if (why := flat_points(P)) is not None:
        raise ValueError(why)
    front_orientation(P, front)  # raises for a front in the mark's plane
    P = P * 1e3
    up = -1.0 if float(np.asarray(front, dtype=np.float64)[2]) > 0 else 1.0
    Q = np.column_stack([P[:, 0], up * P[:, 1]])
    sides = [float(np.linalg.norm(P[(i + 1) % 3] - P[i])) for i in range(3)]
    margin = max(8.0, round(0.2 * max(sides), 1))
    mark = (int(color_bgr[2]), int(color_bgr[1]), int(color_bgr[0]))
    plate = _plate(Q, margin, mark, BLACK if bright_plate else WHITE)
    size = Q.max(axis=0) - Q.min(axis=0) + 2 * margin
    below = (Q.min(axis=0)[0] - margin, Q.max(axis=0)[1] + margin + TICK + 2 + TEXT)
    plate += [
        Text("plate-label", below, "the plate: cut along the outline; this printed face "
             "looks at the camera"),
        Text("plate-label-2", (below[0], below[1] + 1.6 * TEXT), "the ticks outside it: where "
             "the tool's x (red) and y (green) axes cross it"),
    ]  # fmt: skip
    z_dir = "towards you" if up < 0 else "away from you"
    key = _key(Q, up)
    kl = _bbox(key)
    key.append(Text("key-label", (kl[0][0], kl[1][1] + 2 + TEXT), "the key (1:1): the tool "
                    f"frame seen from the front, x right, y {'up' if up < 0 else 'down'}, z "
                    f"{z_dir}"))  # fmt: skip
    bar = 100.0 if size[0] > 100 else 50.0
    p = ", ".join(f"P{i} ({', '.join(_num(c) for c in P[i])})" for i in range(3))
    lines = [
        f"the mark in the tool frame, mm: {p}",
        f"sides: P0–P1 {sides[0]:.2f} mm, P1–P2 {sides[1]:.2f} mm, P2–P0 {sides[2]:.2f} mm; "
        f"plate {size[0]:.1f} × {size[1]:.1f} mm",
        f"colour BGR ({', '.join(str(int(c)) for c in color_bgr)}); front (the printed face) "
        f"[{', '.join(f'{float(c):g}' for c in front)}] in the tool frame",
        "print at 100 % (actual size), no fit to page; measure the bar with a ruler",
    ]
    text = [Text(f"dims-{i}", (0, i * 1.6 * TEXT), line) for i, line in enumerate(lines)]
    title = [Text("title", (0, 0), "marker-tracker mark: print at 100 % / actual size",
                  size=4.0)]  # fmt: skip
    items, bottom = _stack([title, plate, key, _scale_bar(bar), text], MARGIN)
    right = _bbox(items)[1][0]
    return Sheet(width=math.ceil(right + MARGIN), height=math.ceil(bottom + MARGIN),
                 items=tuple(items))  # fmt: skip
