"""How many candidates an acquisition frame can carry (docs/pose-schema.md, "How many
candidates"): 3 cyclic labellings × up to 4 P3P solutions, none removed by the
front-facing filter when the image triangle has the mark's winding, all removed when it
is mirrored. At working distance 6 or 8; 12 only with the camera within ~2ρ of the mark."""

import types
from dataclasses import replace

import numpy as np

from tracker.camera import CameraModel
from tracker.marks import TOOL_TRIANGLE
from tracker.pipeline import Pipeline
from tracker.sim.problems import triangle_set
from tracker.singularity import circumcircle
from tracker.transforms import angle_between

CAM = CameraModel.ideal(800.0, 640, 480)


def _candidates(pl: Pipeline, m: np.ndarray, tracked: bool = False):
    # The pipeline needs only the normalised vertices and whether labels are tracked.
    return pl._candidates(types.SimpleNamespace(normalized=m, tracked=tracked))


def test_at_working_distance_an_acquisition_has_6_or_8_candidates_and_tracking_2_or_4():
    P = triangle_set(1500, seed=4)  # the tool mark at 0.4–0.8 m, tilted up to 60°
    pl = Pipeline(CAM, TOOL_TRIANGLE)
    no_filter = Pipeline(CAM, TOOL_TRIANGLE, selection=replace(pl.sel, front_only=False))
    totals = set()
    for m in P.m:
        cands = _candidates(pl, m)
        per_shift = [sum(c.shift == s for c in cands) for s in range(3)]
        totals.add(len(cands))
        # The true labelling gives 2 or 4; each wrong one 2 — so never more than 8.
        assert per_shift[0] in (2, 4) and per_shift[1:] == [2, 2], per_shift
        assert len(_candidates(no_filter, m)) == len(cands)  # the filter removed none
        assert len(_candidates(pl, m, tracked=True)) == per_shift[0]
    assert totals == {6, 8}


def test_a_mirrored_image_triangle_has_no_front_facing_candidate():
    m = triangle_set(50, seed=5).m * np.array([-1.0, 1.0])  # the winding reversed
    pl = Pipeline(CAM, TOOL_TRIANGLE)
    assert all(_candidates(pl, mi) == [] for mi in m)


def test_close_above_the_mark_all_twelve_candidates_are_distinct_exact_poses():
    c, rho, _ = circumcircle(TOOL_TRIANGLE)
    C = c + np.array([0.0, 0.0, 1.6 * rho])  # the camera 1.6 ρ (45 mm) above the centre
    R = np.diag([1.0, -1.0, -1.0])  # looking down at the printed face
    Pc = (R @ TOOL_TRIANGLE.T).T - R @ C
    m = Pc[:, :2] / Pc[:, 2:3]
    cands = _candidates(Pipeline(CAM, TOOL_TRIANGLE), m)
    assert len(cands) == 12
    for k in cands:
        P = (k.T_cam_tool[:3, :3] @ TOOL_TRIANGLE.T).T + k.T_cam_tool[:3, 3]
        labelled = m[[(i + k.shift) % 3 for i in range(3)]]
        np.testing.assert_allclose(P[:, :2] / P[:, 2:3], labelled, atol=1e-9)
    for i, a in enumerate(cands):
        for b in cands[i + 1 :]:
            Ra, Rb = a.T_cam_tool[:3, :3], b.T_cam_tool[:3, :3]
            dist = np.linalg.norm(a.T_cam_tool[:3, 3] - b.T_cam_tool[:3, 3])
            assert angle_between(Ra.tolist(), Rb.tolist()) > 1e-3 or dist > 1e-4
