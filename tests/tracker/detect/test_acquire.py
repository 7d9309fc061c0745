"""Acquisition: coarse blobs, the seed's chain split (tables 1–2), three lines to ±½ px."""

import itertools
import math

import numpy as np
import pytest

from tracker.camera import CameraModel
from tracker.detect import DetectorConfig
from tracker.detect.acquire import (
    best_split,
    candidate_boxes,
    chains_to_lines,
    mark_mask,
    scan_triangle,
)
from tracker.detect.lines import vertices_from_lines
from tracker.detect.score import MarkScore
from tracker.sim import render as rd
from tracker.sim import trajectory as tj

CAM = CameraModel.ideal(800.0, 640, 480)
CONFIG = DetectorConfig()
SCORE = MarkScore(CONFIG)


def frame(spin=0.4, pos=(0.0, 0.0, 0.5), **effects):
    p = (np.array([pos]), np.array([0.3]), np.array([1.0]), np.array([spin]))
    T = tj.facing_pose(*p, rd.TOOL_TRIANGLE.mean(axis=0))[0]
    scene = rd.Scene(CAM, T_cam_tool=T, effects=rd.Effects(noise_sigma=1.0, **effects))
    return rd.render(scene), rd.project_points(CAM, T, rd.TOOL_TRIANGLE)


def matched(found, true):
    """Largest vertex error (px) under the best vertex order."""
    return min(np.abs(found[list(p)] - true).max() for p in itertools.permutations(range(3)))


def test_best_split_finds_the_kink_of_a_chain():
    x = np.arange(40.0)
    y = np.where(x < 15, 0.5 * x, 7.5 - (x - 15))  # slopes ½ then −1, meeting at x = 15
    left, right, whole = best_split(x, y)
    for (a, b, c), slope, x0, y0 in ((left, 0.5, 0.0, 0.0), (right, -1.0, 30.0, -7.5)):
        assert -a / b == pytest.approx(slope) and abs(a * x0 + b * y0 + c) < 1e-9
    assert math.hypot(whole[0], whole[1]) == pytest.approx(1.0)
    assert best_split(x[:5], y[:5]) is None  # three points a side at least


def test_chains_to_lines_of_a_rasterised_triangle():
    true = np.array([[12.3, 8.7], [51.2, 30.1], [20.6, 44.9]])
    r, c = np.mgrid[0:56, 0:64]
    inside = np.ones_like(r, dtype=bool)
    for i in range(3):  # pixel centres on the inner side of each edge
        p, q, o = true[(i + 1) % 3], true[(i + 2) % 3], true[i]
        side = lambda x, y: (q[0] - p[0]) * (y - p[1]) - (q[1] - p[1]) * (x - p[0])  # noqa: E731, B023
        inside &= np.sign(side(c, r)) == np.sign(side(*o))
    lines, quality = chains_to_lines(inside, 3.0)
    assert lines.shape == (3, 3) and quality > 0
    assert matched(np.array(vertices_from_lines(lines.tolist())), true) < 1.0


def test_one_box_per_mark_and_scan_to_half_a_pixel():
    img, true = frame()
    (box,) = candidate_boxes(img, SCORE, CONFIG)
    s = CONFIG.acquire_scale  # the box is in whole coarse pixels
    assert box[0] - s <= true[:, 0].min() and true[:, 0].max() <= box[2] + s
    assert box[1] - s <= true[:, 1].min() and true[:, 1].max() <= box[3] + s
    assert matched(scan_triangle(img, box, SCORE, CONFIG), true) < 0.5


def test_blobs_that_cannot_be_a_triangle_give_no_box():
    square = np.full((480, 640, 3), 128, np.uint8)
    square[200:260, 300:360] = rd.MARK_BGR  # fills its box
    assert candidate_boxes(square, SCORE, CONFIG) == []
    sliver = np.full((480, 640, 3), 128, np.uint8)
    for i in range(120):  # a diagonal stroke 12 px wide: fills a tenth of its box
        sliver[100 + i, 200 + i : 212 + i] = rd.MARK_BGR
    assert candidate_boxes(sliver, SCORE, CONFIG) == []
    cut, _ = frame(pos=(0.205, 0.0, 0.5))  # touches the border of the coarse mask
    assert candidate_boxes(cut, SCORE, CONFIG) == []
    img, _ = frame()
    assert candidate_boxes(img, SCORE, DetectorConfig(max_candidates=1, min_side_px=200)) == []


def test_grey_mask_takes_the_side_of_the_polarity():
    img = np.full((20, 20), 200, np.uint8)
    img[5:15, 5:15] = 40
    for polarity, mark in (("dark", 1), ("bright", 0)):
        cfg = DetectorConfig(mode="grey", grey_polarity=polarity)
        m = mark_mask(img, MarkScore(cfg), cfg)
        assert m.dtype == np.uint8 and m[10, 10] == mark and m[0, 0] == 1 - mark
