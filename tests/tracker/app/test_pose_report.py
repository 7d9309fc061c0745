"""`tracker replay --report`: per-frame error, σ and NEES against the truth, the CSV, the
plot, and the figures over frames (tracker.app.evaluate.judge / accuracy)."""

import csv
import io
import math

import numpy as np
import pytest
from helpers import run_cli

from tracker.app import pose_report
from tracker.app.evaluate import CHI2_6_95, accuracy, judge, nees
from tracker.errors import InputError
from tracker.pipeline import PoseResult
from tracker.posterior import difference, perturb
from tracker.schema import Status
from tracker.transforms import R_from_rotvec, make_T

#: ISSUE 15 — the ONE place that tolerates a pipeline without covariances: until the MAP
#: pose fills ``PoseResult.covariance``, replay's σ and NEES cells are empty. Lead: after
#: the merge set this True; then every chosen pose of the end-to-end replay must have a
#: finite σ and NEES, and the summary a NEES line.
PIPELINE_FILLS_COVARIANCE = True

RNG = np.random.default_rng(15)
T_TRUE = make_T(R_from_rotvec([0.3, -0.2, 0.1]), [0.02, -0.01, 0.55])
#: Another P3P branch: the mark turned 40° away (a mirror-like candidate).
T_OTHER = make_T(R_from_rotvec([0.3, 0.5, 0.1]), [0.021, -0.012, 0.56])


def _cov(sigmas_m=(3e-4, 2e-4, 1.5e-3), sigmas_rad=(2e-3, 3e-3, 5e-4), corr=0.6) -> np.ndarray:
    """A correlated (6, 6) covariance, symmetric positive definite."""
    s = np.array([*sigmas_m, *sigmas_rad])
    C = np.eye(6)
    C[2, 3] = C[3, 2] = corr  # depth against a tilt: what three points confuse
    C[0, 4] = C[4, 0] = -corr / 2
    return C * np.outer(s, s)


def _result(T_est, cov=None, status=Status.OK, candidates=None, seq=0, **quality) -> PoseResult:
    return PoseResult(
        seq=seq, t_capture_ns=seq * 16_666_667, status=status, T_cam_tool=T_est,
        all_candidates=candidates if candidates is not None else [T_est, T_OTHER],
        chosen_index=0 if status.chosen else None,
        covariance=cov, selected_by="prior", quality=dict(quality),
    )  # fmt: skip


# --- the maths, on constructed results ---------------------------------------------------


def test_nees_is_the_error_whitened_by_the_covariance():
    S = _cov()
    d = RNG.multivariate_normal(np.zeros(6), S)
    T_est = perturb(T_TRUE, d)
    row = judge(_result(T_est, S), T_TRUE)
    assert np.allclose(row.error, d, atol=1e-12)  # difference() inverts perturb()
    assert math.isclose(row.nees, d @ np.linalg.solve(S, d), rel_tol=1e-9)
    assert np.allclose(row.sigma, np.sqrt(np.diag(S)))
    assert row.right_branch is True


def test_a_calibrated_covariance_averages_six_and_95_percent_inside():
    S = _cov()
    rows = []
    for i in range(3000):
        d = RNG.multivariate_normal(np.zeros(6), S)
        rows.append(judge(_result(perturb(T_TRUE, d), S, seq=i), T_TRUE))
    a = accuracy(rows)
    assert len(a.nees) == 3000
    assert 5.7 < np.mean(a.nees) < 6.3
    assert 94.0 < a.nees_inside_pct < 96.0
    # A covariance twice too small: NEES doubles, and far fewer inside.
    small = [judge(_result(perturb(T_TRUE, r.error), S / 2), T_TRUE) for r in rows[:500]]
    assert 11.0 < np.mean(accuracy(small).nees) < 13.0


def test_rotation_is_about_the_cameras_axes_not_the_tools():
    # A pure rotation of the estimate about the camera's x axis through the camera's
    # origin would move the position too; the convention moves R alone: error (0,0,0,ω,0,0).
    w = np.array([0.0, 0.0, 0.0, 2e-3, 0.0, 0.0])
    T_est = perturb(T_TRUE, w)
    S = np.diag([1e-6] * 3 + [1e-6, 4e-6, 4e-6])
    row = judge(_result(T_est, S), T_TRUE)
    assert np.allclose(row.error, w, atol=1e-15)
    assert math.isclose(row.nees, 4.0, rel_tol=1e-9)  # (2e-3)² / 1e-6


@pytest.mark.parametrize(
    "cov",
    [None, np.full((6, 6), np.inf), np.zeros((6, 6)), np.diag([1.0, np.nan, 1, 1, 1, 1])],
    ids=["none", "inf", "singular", "nan"],
)
def test_nees_is_not_available_without_a_usable_covariance(cov):
    d = np.full(6, 1e-3)
    assert nees(d, cov) is None
    row = judge(_result(perturb(T_TRUE, d), cov), T_TRUE)
    assert row.nees is None and row.error is not None
    assert (row.sigma is None) == (cov is None)
    a = accuracy([row])
    assert len(a.nees) == 0 and math.isnan(a.nees_inside_pct)
    assert "NEES: no chosen pose has a covariance" in a.lines()


def test_a_wrong_branch_called_ok_is_counted():
    rows = [
        judge(_result(T_OTHER, seq=0), T_TRUE),  # the other branch, said ok
        judge(_result(T_OTHER, status=Status.DEGRADED, seq=1), T_TRUE),  # said degraded
        judge(_result(T_TRUE, seq=2), T_TRUE),
        judge(PoseResult(seq=3, t_capture_ns=3, status=Status.AMBIGUOUS), T_TRUE),
        judge(PoseResult(seq=4, t_capture_ns=4, status=Status.LOST), None),
    ]
    assert [r.right_branch for r in rows] == [False, False, True, None, None]
    a = accuracy(rows)
    assert (a.frames, a.chosen, a.right, a.wrong_ok, a.truth_frames) == (5, 3, 1, 1, 4)
    assert a.share("ambiguous") == 20.0 and a.right_pct == 20.0
    lines = a.lines()
    assert "branch correct: 33.3 % of 3 chosen poses; wrong but ok: 1; ambiguous: 20.0 %" in lines


def test_rotation_within_the_prior_compares_each_frame_with_the_priors_own_error():
    good, bad = np.array([0, 0, 0, 1e-3, 0, 0]), np.array([0, 0, 0, 0, 4e-3, 0])
    prior = perturb(T_TRUE, [1e-3, 0, 0, 0, 0, 2e-3])
    rows = [
        judge(_result(perturb(T_TRUE, good), seq=0), T_TRUE, prior),
        judge(_result(perturb(T_TRUE, bad), seq=1), T_TRUE, prior),
    ]
    assert np.allclose(rows[0].prior_error, difference(prior, T_TRUE))
    a = accuracy(rows)
    assert list(a.within_prior) == [True, False]
    line = next(x for x in a.lines() if x.startswith("rotation error within the prior's own"))
    assert "50.0 % of 2 chosen poses" in line and "position median 1.000 mm" in line
    # Without a prior: no such line.
    assert not any(
        "within the prior" in x for x in accuracy([judge(_result(T_TRUE), T_TRUE)]).lines()
    )


def test_quality_keys_are_shown_when_present_and_never_required():
    with_q = judge(
        _result(T_TRUE, sigma_position_m=4e-4, sigma_rotation_rad=math.radians(0.2),
                branch_ratio=1e6),
        T_TRUE,
    )  # fmt: skip
    line = next(x for x in accuracy([with_q]).lines() if x.startswith("quality"))
    assert "σ position 0.4 mm" in line and "σ rotation 0.2 deg" in line and "1e+06" in line
    assert not any(
        x.startswith("quality") for x in accuracy([judge(_result(T_TRUE), T_TRUE)]).lines()
    )


def test_pooling_is_the_figures_of_the_frames_together():
    a = [judge(_result(perturb(T_TRUE, [1e-3, 0, 0, 0, 0, 0]), seq=i), T_TRUE) for i in range(3)]
    b = [judge(_result(perturb(T_TRUE, [3e-3, 0, 0, 0, 0, 0]), seq=i), T_TRUE) for i in range(1)]
    pooled = accuracy(a + b)
    assert pooled.frames == 4 and np.allclose(sorted(pooled.position_mm), [1, 1, 1, 3])


# --- the CSV and the plot ----------------------------------------------------------------


def _rows(n=40, cov=True):
    S = _cov()
    out = []
    for i in range(n):
        if i % 10 == 7:
            out.append(judge(PoseResult(seq=i, t_capture_ns=i * 16_666_667,
                                        status=Status.AMBIGUOUS, quality={"reason": "prior_far"}),
                             T_TRUE))  # fmt: skip
            continue
        d = RNG.multivariate_normal(np.zeros(6), S)
        out.append(judge(_result(perturb(T_TRUE, d), S if cov else None, seq=i), T_TRUE, T_TRUE))
    return out


def test_the_csv_has_a_row_per_frame_in_mm_and_degrees():
    rows = _rows()
    table = list(csv.DictReader(io.StringIO(pose_report.csv_text(rows))))
    assert len(table) == len(rows)
    assert tuple(table[0]) == pose_report.COLUMNS
    r, row = table[0], rows[0]
    assert r["status"] == "ok" and r["selected_by"] == "prior" and r["right_branch"] == "1"
    assert np.allclose([float(r[f"err_{a}_mm"]) for a in "xyz"], row.error[:3] * 1e3, rtol=1e-5)
    assert np.allclose(
        [float(r[f"err_r{a}_deg"]) for a in "xyz"], np.degrees(row.error[3:]), rtol=1e-5
    )
    assert np.allclose(
        [float(r[f"sigma_r{a}_deg"]) for a in "xyz"], np.degrees(row.sigma[3:]), rtol=1e-5
    )
    assert math.isclose(float(r["nees"]), row.nees, rel_tol=1e-5)
    assert math.isclose(float(r["pos_err_mm"]), np.linalg.norm(row.error[:3]) * 1e3, rel_tol=1e-5)
    assert r["prior_rot_err_deg"] == "0" and r["q_branch_ratio"] == ""
    amb = table[7]
    assert amb["status"] == "ambiguous" and amb["reason"] == "prior_far"
    assert all(amb[k] == "" for k in ("err_x_mm", "sigma_x_mm", "nees", "right_branch"))


@pytest.mark.parametrize("cov", [True, False])
def test_the_plot_is_a_png(cov):
    png = pose_report.plot_png(_rows(cov=cov), "constructed")
    assert png.startswith(b"\x89PNG\r\n\x1a\n") and len(png) > 20_000


def test_the_report_directory_is_all_or_nothing(tmp_path, monkeypatch):
    out = tmp_path / "report"
    rd = pose_report.ReportDir(out)
    rd.write(_rows(), "t")
    assert not out.exists()  # nothing in place before the commit
    rd.commit()
    assert sorted(p.name for p in out.iterdir()) == ["frames.csv", "report.png"]
    with pytest.raises(InputError, match=r"exists \(use --force"):
        pose_report.ReportDir(out)

    def fail(*a, **kw):
        raise RuntimeError("disk full, say")

    monkeypatch.setattr(pose_report, "plot_png", fail)
    rd = pose_report.ReportDir(out, force=True)
    with pytest.raises(RuntimeError):
        rd.write(_rows(5), "t")
    rd.discard()
    # The old report is untouched and nothing else is left.
    assert sorted(p.name for p in tmp_path.iterdir()) == ["report"]
    assert len((out / "frames.csv").read_text().splitlines()) == 41


# --- end to end: `tracker replay --report` ----------------------------------------------


def test_replay_report_end_to_end(small_recording, tmp_path):
    out = tmp_path / "rep"
    p = run_cli("replay", small_recording, "--report", out, timeout=120)
    assert p.returncode == 0, p.stderr
    assert f"report: frames.csv, report.png in {out}" in p.stdout
    table = list(csv.DictReader(io.StringIO((out / "frames.csv").read_text())))
    assert [int(r["seq"]) for r in table] == list(range(30))
    chosen = [r for r in table if r["status"] in ("ok", "degraded")]
    assert len(chosen) >= 25
    for r in chosen:
        assert r["right_branch"] == "1" and float(r["rot_err_deg"]) < 2.0
        assert float(r["prior_rot_err_deg"]) < 0.5  # the demo rig: 0.1° bias, 0.02° jitter
        for k in ("sigma_x_mm", "sigma_rx_deg", "nees"):
            # A cell is a finite number ≥ 0 or empty (PIPELINE_FILLS_COVARIANCE: never empty).
            assert (r[k] == "" and not PIPELINE_FILLS_COVARIANCE) or 0 <= float(r[k]) < math.inf
    nees_line = any(x.startswith("NEES over") for x in p.stdout.splitlines())
    assert nees_line or not PIPELINE_FILLS_COVARIANCE, p.stdout
    assert (out / "report.png").read_bytes().startswith(b"\x89PNG")
    # An existing report is refused (before any work), and --force replaces it.
    (out / "frames.csv").write_text("old")
    p = run_cli("replay", small_recording, "--report", out, timeout=120)
    assert (
        p.returncode == 2
        and p.stderr.strip() == f"tracker: {out}: exists (use --force to replace it)"
    )
    assert (out / "frames.csv").read_text() == "old"
    p = run_cli("replay", small_recording, "--report", out, "--force", timeout=120)
    assert p.returncode == 0, p.stderr
    assert len((out / "frames.csv").read_text().splitlines()) == 31
    assert sorted(x.name for x in tmp_path.iterdir()) == ["rep"]  # no temporary left


def test_chi2_bound_is_the_95_percent_quantile():
    # P(χ²(6) ≤ x) = 1 − e^(−x/2) (1 + x/2 + (x/2)²/2): closed form for 6 degrees of freedom.
    h = CHI2_6_95 / 2
    assert math.isclose(1 - math.exp(-h) * (1 + h + h * h / 2), 0.95, abs_tol=1e-12)
