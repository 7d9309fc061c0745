import os

import pytest
from hypothesis import HealthCheck, settings

# CI is reproducible (derandomized); "explore" searches new examples at length.
settings.register_profile(
    "ci",
    max_examples=200,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow],
)
settings.register_profile("dev", max_examples=60, deadline=None)
settings.register_profile(
    "explore", max_examples=3000, deadline=None, suppress_health_check=list(HealthCheck)
)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))


def pytest_sessionstart(session):
    """The numba kernels compiled (or loaded) once, before any test: a cold compile
    takes tens of seconds, which no test (nor a daemon it starts in a subprocess, which
    inherits the cache directory) should pay, or time out on."""
    from tracker import jit

    if jit.enabled():
        _compile_apart(jit)
    jit.warm_up()


def _compile_apart(jit) -> None:
    """Compile the kernel modules not yet in the cache in child processes, as many at
    once as there are cores (one module compiles on one core: 15–35 s each, cold), so
    that the session's own warm-up only loads them."""
    import subprocess
    import sys

    cache = jit.kernel_cache_dir()
    cold = [m for m in jit.KERNEL_MODULES if not any(cache.glob(f"*/{m.rsplit('.', 1)[1]}.*.nbi"))]
    running: list[subprocess.Popen] = []
    for m in cold:
        if len(running) >= max(1, os.cpu_count() or 1):
            running.pop(0).wait()
        code = f"from tracker import jit; jit.warm_up(({m!r},))"
        running.append(subprocess.Popen([sys.executable, "-c", code]))
    for p in running:
        p.wait()


@pytest.fixture(scope="session")
def small_recording(tmp_path_factory):
    """A rendered recording: 30 frames, 320×240, robot poses and ground truth."""
    from tracker.app.rendering import render_recording
    from tracker.sim import scenes

    out = tmp_path_factory.mktemp("rec") / "small"
    opt = scenes.RenderOptions(frames=30, fps=60.0, width=320, height=240, noise=1.0)
    render_recording(out, opt)
    return out


@pytest.fixture
def json_log():
    """The JSON log lines of this test, as a StringIO (the root handler is removed after)."""
    import io
    import logging

    from tracker.app import logs

    stream = io.StringIO()
    handler = logs.configure("info", stream)
    yield stream
    logging.getLogger().removeHandler(handler)


@pytest.fixture
def run_cli():
    """``run_cli("inspect", path)``: the `tracker` command in a subprocess, captured."""
    from helpers import run_cli

    return run_cli
