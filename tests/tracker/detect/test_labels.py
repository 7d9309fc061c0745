"""The labeller: which image vertex is P0, P1, P2, from the image alone."""

import itertools
import math

import numpy as np
import pytest

from tracker.camera import CameraModel
from tracker.detect.labels import Labeller
from tracker.marks import TOOL_TRIANGLE
from tracker.sim import render as rd
from tracker.sim import trajectory as tj

CAM = CameraModel.ideal(800.0, 640, 480)
FRONT = (0.0, 0.0, 1.0)


def view(points, spin=0.0, tilt=0.0, tilt_dir=0.0):
    """The image (3, 2) of the mark's points (3, 3), its front facing the camera (tilt π:
    its back)."""
    p = (np.array([[0.0, 0.0, 0.5]]), np.array([tilt]), np.array([tilt_dir]), np.array([spin]))
    T = tj.facing_pose(*p, points.mean(axis=0))[0]
    return rd.project_points(CAM, T, points)


@pytest.mark.parametrize("spin", np.radians([0, 40, 133, 250]))
@pytest.mark.parametrize("perm", list(itertools.permutations(range(3))))
def test_any_vertex_order_comes_back_as_p0_p1_p2(spin, perm):
    # Square on: a tilt changes the proportions, and the tool mark's sides are within 6 %
    # of each other (the pipeline's prior corrects the labels of a tilted acquisition).
    true = view(TOOL_TRIANGLE, spin)
    given = true[list(perm)]
    result = Labeller(TOOL_TRIANGLE, FRONT).label(given)
    assert np.array_equal(given[result.order], true)
    assert result.margin > 1e-3 and not result.mirrored


def test_a_view_from_behind_is_mirrored():
    skewed = TOOL_TRIANGLE.copy()
    skewed[1, 0] -= 0.015  # not symmetric, so that its mirror image has other proportions
    labeller = Labeller(skewed, FRONT)
    assert not labeller.label(view(skewed, 0.7)).mirrored
    assert labeller.label(view(skewed, 0.7, tilt=math.pi)).mirrored
    # The symmetric tool mark looks the same from behind: nothing to tell.
    assert not Labeller(TOOL_TRIANGLE, FRONT).label(view(TOOL_TRIANGLE, 0.7, tilt=math.pi)).mirrored


def test_an_equilateral_mark_has_no_margin():
    h = math.sqrt(3.0) / 2.0 * 0.05
    equilateral = np.array([[0.0, 0.0, 0.0], [-0.025, h, 0.0], [0.025, h, 0.0]])
    result = Labeller(equilateral, FRONT).label(view(equilateral, 0.3))
    assert result.margin == pytest.approx(0.0, abs=1e-9)
