"""`tracker mark` through the command: the SVG at 1 unit = 1 mm with the config's points,
the PDF an A4 page with the same drawing at the same scale, and one line for bad input."""

import re
import shutil
import tomllib
import xml.etree.ElementTree as ET

import numpy as np
import pytest
from helpers import REPO

from tracker.app.config import MarkerConfig

SVG = "{http://www.w3.org/2000/svg}"
PT = 72 / 25.4
A4 = (210.0, 297.0)
ODD = [[0.03, 0.05, 0.01], [-0.01, 0.01, 0.01], [0.06, 0.015, 0.01]]


def config(folder, points, front=(0.0, 0.0, 1.0)):
    shutil.copy(REPO / "config" / "camera-demo.yaml", folder / "cal.yaml")
    p = folder / "cell.toml"
    p.write_text(
        '[camera]\nname = "c"\ndriver = "opencv"\ncalibration = "cal.yaml"\n'
        f"[marker]\npoints = {points}\nfront = {list(front)}\ncolor_bgr = [200, 60, 10]\n"
        '[extrinsics]\nsource = "none"\n'
    )
    return p


def svg_items(path) -> tuple[ET.Element, dict[str, np.ndarray]]:
    """The root and each polygon's/polyline's points (n, 2) by id."""
    root = ET.parse(path).getroot()
    shapes = {}
    for el in root:
        if el.tag in (SVG + "polygon", SVG + "polyline"):
            shapes[el.get("id")] = np.array(
                [[float(c) for c in p.split(",")] for p in el.get("points").split()]
            )
    return root, shapes


def pdf_paths(data: bytes) -> dict[str, np.ndarray]:
    """Each path's points in mm from the page's top-left corner, by the id the writer
    puts in a comment before it; and checks the file's cross-reference table."""
    start = int(re.search(rb"startxref\n(\d+)", data).group(1))
    assert data[start:].startswith(b"xref")
    for i, off in enumerate(re.findall(rb"(\d{10}) 00000 n", data), start=1):
        assert data[int(off) :].startswith(b"%d 0 obj" % i)
    stream = re.search(rb"stream\n(.*)\nendstream", data, re.S).group(1).decode("latin-1")
    length = int(re.search(rb"/Length (\d+)", data).group(1))
    assert length == len(stream.encode("latin-1"))
    paths = {}
    for block in re.split(r"^% ", stream, flags=re.M)[1:]:
        name, body = block.split("\n", 1)
        nums = re.findall(r"(-?[\d.]+) (-?[\d.]+) [ml]\b", body)
        if nums:
            xy = np.array(nums, dtype=float) / PT
            paths[name] = np.column_stack([xy[:, 0], A4[1] - xy[:, 1]])
    return paths


def test_the_default_mark_is_config_default_tomls(tmp_path, run_cli):
    shipped = tomllib.loads((REPO / "config" / "default.toml").read_text())["marker"]
    default = MarkerConfig()
    assert [list(p) for p in default.points] == shipped["points"]
    assert list(default.color_bgr) == shipped["color_bgr"]
    assert list(default.front) == shipped["front"]
    out = tmp_path / "mark.svg"
    p = run_cli("mark", "--out", out)
    assert p.returncode == 0, p.stderr
    assert p.stdout.startswith(f"wrote {out}: the sheet is ") and p.stderr == ""
    _, shapes = svg_items(out)
    key = shapes["key-mark"] - shapes["origin"].mean(axis=0)
    P = np.array(shipped["points"]) * 1e3
    assert np.allclose(key, np.column_stack([P[:, 0], -P[:, 1]]), atol=1e-3)


@pytest.mark.parametrize("front", [(0.0, 0.0, 1.0), (0.0, 0.0, -1.0)])
def test_svg_and_pdf_draw_the_configs_points_at_exact_scale(tmp_path, run_cli, front):
    cfg = config(tmp_path, ODD, front)
    out = tmp_path / "mark.svg"
    p = run_cli("mark", "--out", out, "--pdf", "--config", cfg)
    assert p.returncode == 0, p.stderr
    assert sorted(f.name for f in tmp_path.iterdir()) == ["cal.yaml", "cell.toml", "mark.pdf",
                                                          "mark.svg"]  # fmt: skip
    root, shapes = svg_items(out)
    # Size in mm, and the viewBox in mm: one user unit is one millimetre.
    w, h = (root.get(k) for k in ("width", "height"))
    assert w.endswith("mm") and h.endswith("mm")
    assert root.get("viewBox").split() == ["0", "0", w[:-2], h[:-2]]
    o = shapes["origin"].mean(axis=0)
    up = -1 if front[2] > 0 else 1
    P = np.array(ODD) * 1e3
    expected = np.column_stack([P[:, 0], up * P[:, 1]])
    assert np.allclose(shapes["key-mark"] - o, expected, atol=1e-3)
    plate_mark = shapes["mark"]
    assert np.allclose(plate_mark - plate_mark[0], expected - expected[0], atol=1e-3)
    assert np.isclose(np.ptp(shapes["scale-bar"][:, 0]), 50.0, atol=1e-3)
    texts = {el.get("id"): el.text for el in root if el.tag == SVG + "text"}
    assert texts["scale-text"] == "check: this bar is 50.0 mm"
    assert "P1 (-10.0, 10.0, 10.0)" in texts["dims-0"]

    data = (tmp_path / "mark.pdf").read_bytes()
    assert data.startswith(b"%PDF-1.4") and data.rstrip().endswith(b"%%EOF")
    box = [float(x) for x in re.search(rb"/MediaBox \[([\d. ]+)\]", data).group(1).split()]
    assert np.allclose(np.array(box) / PT, [0, 0, *A4], atol=1e-2)  # A4
    assert b"/PrintScaling /None" in data
    paths = pdf_paths(data)
    assert set(paths) == set(shapes)  # every drawn path is in both
    # Every point of every path is the SVG's, moved to centre the sheet on the page: the
    # same drawing at the same scale.
    centre = (np.array(A4) - (float(w[:-2]), float(h[:-2]))) / 2
    for name, svg_pts in shapes.items():
        assert np.allclose(paths[name] - svg_pts, centre, atol=2e-3), name
    assert np.isclose(np.ptp(paths["scale-bar"][:, 0]), 50.0, atol=2e-3)
    mark = paths["mark"]
    assert np.allclose(np.linalg.norm(mark - np.roll(mark, -1, axis=0), axis=1),
                       np.linalg.norm(P - np.roll(P, -1, axis=0), axis=1), atol=2e-3)  # fmt: skip


def one_line(p) -> str:
    assert p.returncode == 2, p.stderr
    assert "Traceback" not in p.stderr and p.stdout == ""
    assert len(p.stderr.strip().splitlines()) == 1, p.stderr
    return p.stderr.strip()


def test_bad_input_is_one_line_and_nothing_is_written(tmp_path, run_cli):
    nowhere = tmp_path / "no" / "mark.svg"
    assert f"no folder {tmp_path / 'no'}" in one_line(run_cli("mark", "--out", nowhere))
    assert "ending in .svg" in one_line(run_cli("mark", "--out", tmp_path / "mark.png"))
    missing = tmp_path / "missing.toml"
    line = one_line(run_cli("mark", "--out", tmp_path / "m.svg", "--config", missing))
    assert line == f"tracker: {missing}: file not found"
    tilted = config(tmp_path, [[0, 0, 0], [-0.025, 0.04, 0], [0.025, 0.04, 0.003]])
    line = one_line(run_cli("mark", "--out", tmp_path / "m.svg", "--config", tilted))
    assert line.startswith(f"tracker: {tilted}: marker.points: a flat print needs")
    # A mark too big for an A4 page: no PDF, and no SVG either (both or nothing).
    big = config(tmp_path, [[0, 0, 0], [-0.15, 0.2, 0], [0.15, 0.2, 0]])
    line = one_line(run_cli("mark", "--out", tmp_path / "m.svg", "--pdf", "--config", big))
    assert "--pdf: the sheet is" in line and "larger than A4" in line
    assert sorted(f.name for f in tmp_path.iterdir()) == ["cal.yaml", "cell.toml"]
