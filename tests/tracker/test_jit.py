"""tracker.jit: the switch and where the kernels are cached."""

import re
from pathlib import Path

import pytest

from tracker import jit


def test_the_cache_is_named_for_the_sources_and_not_nested_in_a_child(monkeypatch, tmp_path):
    d = jit.kernel_cache_dir(tmp_path)
    assert d.parent == tmp_path and re.fullmatch(r"kernels-[0-9a-f]{12}", d.name)
    assert d.name == f"kernels-{jit.source_digest()}"
    # A child process inherits NUMBA_CACHE_DIR already pointing at the folder.
    monkeypatch.delitem(jit._state, "cache_base", raising=False)
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(d))
    assert jit.kernel_cache_dir() == d
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "base"))
    assert jit.kernel_cache_dir() == tmp_path / "base" / d.name


def test_the_digest_changes_with_any_source(monkeypatch, tmp_path):
    src = tmp_path / "tracker"
    (src / "detect").mkdir(parents=True)
    (src / "jit.py").write_text("x = 1\n")
    (src / "detect" / "lines.py").write_text("y = 2\n")
    monkeypatch.setattr(jit, "__file__", str(src / "jit.py"))
    digests = []
    for text in ("y = 2\n", "y = 3\n"):
        (src / "detect" / "lines.py").write_text(text)
        monkeypatch.delitem(jit._state, "digest", raising=False)
        digests.append(jit.source_digest())
    monkeypatch.delitem(jit._state, "digest", raising=False)
    assert digests[0] != digests[1]


def test_the_numpy_path_switch_holds_only_within():
    before = jit.enabled()
    with jit.numpy_path():
        assert not jit.enabled()
    assert jit.enabled() == before
    assert Path(jit.__file__).name == "jit.py"


FALLBACK = """
import sys
import numpy as np
from tracker import jit
from tracker.pipeline import Pipeline
from tracker.schema import Status
from tracker.sim import render as rd, trajectory as tj
from tracker.sim.scenes import demo_camera, demo_rig

cam, rig = demo_camera(640, 480), demo_rig()
T = tj.smooth_random(12, 60.0, seed=4, depth=(0.4, 0.6), lateral=0.1, max_tilt=0.9)
pipeline = Pipeline(cam, rd.TOOL_TRIANGLE, T_base_cam=rig.T_base_cam, T_tcp_tool=rig.T_tcp_tool)
reports = rig.report(T)
ok = 0
for i, t in enumerate(T):
    if i == 6:
        pipeline.detector.reset()  # an acquisition in the middle too
    img = rd.render(rd.Scene(cam, T_cam_tool=t, effects=rd.Effects(noise_sigma=2, seed=i)))
    r = pipeline.process(img, i * 16_666_667, i, reports[i])
    ok += r.status == Status.OK and np.linalg.norm(r.T_cam_tool[:3, 3] - t[:3, 3]) < 2e-3
print(ok, jit.enabled(), "numba" in sys.modules)
"""


def test_with_the_kernels_turned_off_numba_is_never_imported_and_poses_come_out():
    """TRACKER_JIT=0, as where numba has no wheel: the whole frame path (acquisition,
    tracking, P3P, the choice with the prior, the MAP, the quality record) on NumPy alone."""
    import os
    import subprocess
    import sys

    env = {**os.environ, "TRACKER_JIT": "0"}
    p = subprocess.run(
        [sys.executable, "-c", FALLBACK], env=env, capture_output=True, text=True, timeout=120
    )
    assert p.returncode == 0, p.stderr[-2000:]
    assert p.stdout.split() == ["12", "False", "False"], p.stdout


def test_array_arg_copies_only_what_a_kernel_could_not_take():
    import numpy as np

    a = np.zeros((3, 3))
    assert jit.array_arg(a) is a
    frozen = np.zeros((3, 3))
    frozen.setflags(write=False)
    b = jit.array_arg(frozen)
    assert b is not frozen and b.flags.writeable and np.array_equal(b, frozen)
    c = jit.array_arg(np.zeros((4, 4))[:, :3])  # not contiguous
    assert c.flags.c_contiguous and c.shape == (4, 3)
    assert jit.array_arg([[1, 2]]).dtype == np.float64


def test_read_only_inputs_compile_nothing_new():
    """The kernels' wrappers take a caller's frozen arrays (a camera buffer, a constant)
    without compiling a read-only specialisation: every kernel's signatures after the
    warm-up are all it has after such calls."""
    import importlib

    import numpy as np

    from tracker import p3p, posterior, singularity
    from tracker.marks import TOOL_TRIANGLE
    from tracker.sim.scenes import demo_camera

    jit.warm_up()
    if not jit.enabled():
        return  # nothing compiles on the NumPy path (the other tests cover its results)

    def signatures() -> dict:
        out = {}
        for name in jit.KERNEL_MODULES:
            mod = importlib.import_module(name)
            for attr, v in vars(mod).items():
                if hasattr(v, "signatures") and hasattr(v, "py_func"):
                    out[f"{name}.{attr}"] = len(v.signatures)
        return out

    def frozen(a):
        a = np.array(a, dtype=np.float64)
        a.setflags(write=False)
        return a

    before = signatures()
    X = frozen(TOOL_TRIANGLE)
    T = frozen([[1, 0, 0, 0.01], [0, -1, 0, 0.02], [0, 0, -1, 0.5], [0, 0, 0, 1]])
    P = X @ T[:3, :3].T + T[:3, 3]
    m = frozen(P[:, :2] / P[:, 2:])
    C = frozen(np.broadcast_to(np.eye(2) * 0.01, (3, 2, 2)))
    cam = demo_camera()
    sols = p3p.solve(X, m)
    p3p.solve_batch(X, m[None])
    W = posterior.vertex_whitening(C)
    W.setflags(write=False)
    infos = posterior.vision_informations(X, W[None], cam, [T])
    posterior.score_branches([T], infos, T, frozen(np.eye(6) * 1e-4))
    posterior.posterior_covariance(X, W, cam, T, T, frozen(np.eye(6) * 1e4))
    others = frozen([np.vstack([np.hstack([R, t[:, None]]), [0, 0, 0, 1]]) for R, t in sols])
    singularity.analyze_pose(X, T, others)
    singularity.analyze_pose(X, T)
    singularity.cylinder_distance_of(X, T)
    assert sols and signatures() == before


def test_stale_kernel_caches_are_pruned_and_the_one_in_use_kept(tmp_path):
    import os
    import time

    live = tmp_path / "kernels-aaaaaaaaaaaa"
    old = tmp_path / "kernels-bbbbbbbbbbbb"
    recent = tmp_path / "kernels-cccccccccccc"
    other = tmp_path / "notes"
    for d in (live, old, recent, other):
        d.mkdir()
        (d / "x.nbi").write_text("x")
    long_ago = time.time() - 40 * 86400
    for d in (live, old, other):
        os.utime(d, (long_ago, long_ago))
    os.utime(recent, (time.time() - 5 * 86400,) * 2)
    assert jit.prune_caches(live) == [old]
    assert live.is_dir() and recent.is_dir() and other.is_dir() and not old.exists()
    assert live.stat().st_mtime > time.time() - 60  # marked as used now


#: The tests that hold each kernel to its NumPy reference.
PAIR_TESTS = (
    "tests/tracker/test_p3p_jit.py",
    "tests/tracker/test_posterior_jit.py",
    "tests/tracker/test_singularity_jit.py",
    "tests/tracker/test_pose_jit.py",
    "tests/tracker/detect/test_edges_jit.py",
    "tests/tracker/detect/test_acquire_jit.py",
)


@pytest.mark.timeout(900)
def test_the_kernels_python_bodies_pass_their_pair_tests_without_numba():
    """Where numba has no wheel the kernels are plain Python, and the pair tests run
    their bodies against the NumPy path: they must hold there too. (One had rotted
    unseen: nothing ran them without numba.)"""
    import os
    import subprocess
    import sys

    repo = Path(__file__).resolve().parents[2]
    env = {**os.environ, "TRACKER_JIT": "0"}
    cmd = [sys.executable, "-m", "pytest", "-p", "no:cacheprovider", *PAIR_TESTS]
    p = subprocess.run(cmd, cwd=repo, env=env, capture_output=True, text=True, timeout=880)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-2000:]
    assert re.search(r"\d+ passed", p.stdout) and "skipped" not in p.stdout, p.stdout[-500:]
