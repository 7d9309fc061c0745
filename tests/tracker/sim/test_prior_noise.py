"""Rendered recordings with a robot prior of known σ at the mark (`render --prior-sigma-*`)."""

from dataclasses import replace

import numpy as np
import pytest
from helpers import run_cli

from drivers.recording import Recording
from tracker.posterior import difference
from tracker.sim import scenes
from tracker.transforms import R_from_rotvec, inv, make_T

S, A = 0.002, np.radians(0.6)


def _prior_cam(rig, reports):
    """The prior's T_cam_tool, as the pipeline maps a report."""
    return inv(rig.T_base_cam) @ reports @ rig.T_tcp_tool


def _previous_reports(opt: scenes.RenderOptions, T: np.ndarray) -> np.ndarray:
    """The reports as the renderer made them before prior σ existed: the demo rig's bias
    (drawn first from the seed's generator) and per-report TCP jitter, written out."""
    demo = scenes.demo_rig(opt.seed)
    rng = np.random.default_rng(opt.seed)
    d = rng.normal(size=(2, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    bias = make_T(R_from_rotvec(d[1] * np.radians(0.1)), d[0] * 0.0005)
    jit = make_T(
        R_from_rotvec(rng.normal(scale=np.radians(0.02), size=(len(T), 3))),
        rng.normal(scale=0.0001, size=(len(T), 3)),
    )
    return demo.true_tcp(T) @ bias @ jit


def test_without_prior_sigma_the_reports_are_the_previous_ones_exactly(tmp_path):
    from tracker.app.rendering import render_recording

    opt = scenes.RenderOptions(frames=6, width=160, height=120, seed=4)
    T = scenes.tool_poses(opt)
    expected = _previous_reports(opt, T)
    assert np.array_equal(scenes.rig_for(opt).report(T), expected)
    render_recording(tmp_path / "rec", opt)
    got = np.array([f.T_base_tcp for f in Recording(tmp_path / "rec").frames])
    assert np.array_equal(got, expected)  # JSON floats round-trip: bit for bit


def test_the_prior_error_has_the_configured_sigma_and_no_bias():
    opt = scenes.RenderOptions(
        frames=600, trajectory="smooth", seed=7, prior_sigma_m=S, prior_sigma_rad=A
    )
    T = scenes.tool_poses(opt)
    rig = scenes.rig_for(opt)
    prior = _prior_cam(rig, rig.report(T))
    # In the convention the covariance uses (camera axes) ...
    d = np.array([difference(P, Ti) for P, Ti in zip(prior, T, strict=True)])
    # ... and at the mark, where it is applied (tool axes).
    local = inv(T) @ prior
    n = len(d)
    for e, sigma in ((d[:, :3], S), (d[:, 3:], A), (local[:, :3, 3], S)):
        assert np.all(np.abs(e.mean(axis=0)) < 4 * sigma / np.sqrt(n)), e.mean(axis=0)
        assert np.allclose(e.std(axis=0), sigma, rtol=0.12), (e.std(axis=0), sigma)
    # Independent axes: no correlation beyond sampling.
    c = np.corrcoef(d.T)
    assert np.all(np.abs(c[~np.eye(6, dtype=bool)]) < 0.15)
    # The mark's frame is the one perturbed: its origin, not the TCP's, carries σ S.
    assert np.allclose(np.linalg.norm(d[:, :3], axis=1), np.linalg.norm(local[:, :3, 3], axis=1))


def test_prior_noise_is_seeded_and_reproducible():
    opt = scenes.RenderOptions(frames=20, seed=3, prior_sigma_m=S, prior_sigma_rad=A)
    T = scenes.tool_poses(opt)
    a, b = scenes.rig_for(opt).report(T), scenes.rig_for(opt).report(T)
    assert np.array_equal(a, b)
    other = scenes.rig_for(replace(opt, seed=4)).report(T)
    assert not np.allclose(a, other)


def test_render_cli_records_the_prior_noise_in_si_units(tmp_path):
    out = tmp_path / "rec"
    p = run_cli(
        "render", "--out", out, "--preset", "test", "--frames", 5, "--width", 160,
        "--height", 120, "--prior-sigma-mm", 2, "--prior-sigma-deg", 0.6, "--seed", 2,
        timeout=120,
    )  # fmt: skip
    assert p.returncode == 0, p.stderr
    opt = replace(scenes.PRESETS["test"], frames=5, width=160, height=120, seed=2)
    opt = replace(opt, prior_sigma_m=0.002, prior_sigma_rad=np.radians(0.6))
    expected = scenes.rig_for(opt).report(scenes.tool_poses(opt))
    got = np.array([f.T_base_tcp for f in Recording(out).frames])
    assert np.allclose(got, expected, atol=1e-15)


@pytest.mark.parametrize(
    ("flag", "value", "what"),
    [("--prior-sigma-mm", -1, "0–100"), ("--prior-sigma-deg", 45, "0–30"),
     ("--max-tilt-deg", 95, "0–80")],
)  # fmt: skip
def test_render_refuses_a_prior_sigma_out_of_range(tmp_path, flag, value, what):
    p = run_cli("render", "--out", tmp_path / "rec", flag, value)
    assert p.returncode == 2 and f"{flag}: " in p.stderr and what in p.stderr, p.stderr
    assert not (tmp_path / "rec").exists()
