"""numba for the hot paths, when it can be imported: one switch, one cache, one warm-up.

The NumPy implementations stay the reference and the fallback (numba has no wheel for
32-bit ARM or musl, and each release supports a bounded NumPy range). A kernel module
(``*_jit.py``) decorates its functions with :func:`kernel`; the code that calls it asks
:func:`enabled` and keeps its NumPy path for when it is not.

Environment (read once, at the first :func:`enabled`):

- ``TRACKER_JIT=0`` turns the kernels off (the NumPy path everywhere);
- ``NUMBA_CACHE_DIR`` (numba's own) or :func:`configure`'s ``cache_dir``: the folder
  under which compiled kernels are kept, in a subfolder named for a hash of the sources
  (:func:`kernel_cache_dir`); without either, ``~/.cache/marker-tracker``.

A cold compile costs seconds per module; a cached load ~0.1 s. The daemon calls
:func:`warm_up` before it opens its camera, so no frame waits for a compile.
"""

from __future__ import annotations

import contextlib
import hashlib
import importlib
import os
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

F = TypeVar("F", bound=Callable[..., Any])

#: The kernel modules :func:`warm_up` compiles or loads, each with a ``warm_up()`` that
#: calls its kernels once on inputs of the dtypes and layouts they get at run time.
KERNEL_MODULES: tuple[str, ...] = (
    "tracker.detect.edges_jit",
    "tracker.p3p_jit",
    "tracker.posterior_jit",
    "tracker.singularity_jit",
    "tracker.pose_jit",
)

_state: dict[str, Any] = {}


def lazy_module(name: str) -> Callable[[], Any]:
    """A function returning the module ``name``, imported at its first call: a caller's
    kernel module imports numba, which a process on the NumPy path never needs."""
    module: list[Any] = []

    def get() -> Any:
        if not module:
            module.append(importlib.import_module(name))
        return module[0]

    return get


def _numba():
    """The numba module, or None (not installed, refused to import, or turned off)."""
    if "numba" not in _state:
        mod = None
        why = None
        if os.environ.get("TRACKER_JIT", "1").strip() in ("0", "off", "false", "no"):
            why = "turned off (TRACKER_JIT=0, or [daemon] jit = false)"
        else:
            # Before numba is imported: its config reads the variable once, then.
            os.environ["NUMBA_CACHE_DIR"] = str(kernel_cache_dir())
            try:
                import numba as mod  # optional, and slow to import: only when asked
            except Exception as e:  # ImportError, or numba's own NumPy-version check
                why = f"numba cannot be imported: {e}"
        _state["numba"], _state["why_not"] = mod, why
    return _state["numba"]


def enabled() -> bool:
    """True when the numba kernels run (False: the NumPy path). Callers ask at every
    call (a dict lookup), so :func:`numpy_path` switches a running process."""
    return not _state.get("forced_off", False) and _numba() is not None


@contextlib.contextmanager
def numpy_path() -> Iterator[None]:
    """Within: the NumPy path everywhere, kernels compiled or not (the benchmarks' and
    the equivalence tests' other side)."""
    before = _state.get("forced_off", False)
    _state["forced_off"] = True
    try:
        yield
    finally:
        _state["forced_off"] = before


def why_not() -> str | None:
    """Why the kernels do not run, or None when they do."""
    _numba()
    return _state["why_not"]


def source_digest() -> str:
    """12 hex digits of a hash of every ``tracker/**/*.py`` (its path and bytes). A kernel
    compiles functions of other modules into itself, and numba checks only the kernel's
    own file for changes: a cache keyed by all the sources never serves a kernel built
    from other code."""
    if "digest" not in _state:
        root = Path(__file__).resolve().parent
        h = hashlib.sha1()
        for p in sorted(root.rglob("*.py")):
            h.update(p.relative_to(root).as_posix().encode() + b"\0" + p.read_bytes())
        _state["digest"] = h.hexdigest()[:12]
    return _state["digest"]


def kernel_cache_dir(base: str | Path | None = None) -> Path:
    """Where the kernels are cached: ``kernels-<source_digest()>`` under ``base``, else
    under ``NUMBA_CACHE_DIR`` (or that itself when it already is such a folder, as a
    child process inherits it), else under ``$XDG_CACHE_HOME`` or ``~/.cache``,
    ``marker-tracker``."""
    name = f"kernels-{source_digest()}"
    if base is None:
        if "cache_base" in _state:
            base = _state["cache_base"]
        elif env := os.environ.get("NUMBA_CACHE_DIR"):
            if Path(env).name == name:
                return Path(env)
            base = env
        else:
            xdg = os.environ.get("XDG_CACHE_HOME")
            base = (Path(xdg) if xdg else Path.home() / ".cache") / "marker-tracker"
    return Path(base).expanduser() / name


def configure(cache_dir: str | Path | None = None, enable: bool | None = None) -> None:
    """Set the cache directory's base (:func:`kernel_cache_dir`) and/or turn the kernels on or
    off; call before the first kernel module is imported (numba fixes a function's
    cache locator when it is decorated). ``enable=False`` always wins; ``True`` only
    undoes an earlier False."""
    if cache_dir is not None:
        _state["cache_base"] = Path(cache_dir).expanduser()
        path = str(kernel_cache_dir())
        os.environ["NUMBA_CACHE_DIR"] = path
        mod = _state.get("numba")
        if mod is not None:
            mod.config.CACHE_DIR = path
    if enable is not None:
        os.environ["TRACKER_JIT"] = "1" if enable else "0"
        _state.pop("numba", None)


def array_arg(a: Any, dtype: Any = np.float64) -> np.ndarray:
    """``a`` as the array type the kernels are compiled for: ``dtype``, C-contiguous and
    writable; ``a`` itself when it is one, else a copy. numba types a read-only array
    apart from a writable one, so a caller's frozen array (a camera buffer, a constant)
    would otherwise compile the kernel again, for seconds, on the frame path."""
    a = np.ascontiguousarray(a, dtype=dtype)
    return a if a.flags.writeable else a.copy()


def kernel(fn: F) -> F:
    """``numba.njit(cache=True, nogil=True)`` when numba runs, else ``fn`` unchanged (the
    kernel's pure-Python body: correct, slow, and only used by the equivalence tests
    when numba is absent — the callers take their NumPy path then)."""
    nb = _numba()
    if nb is None:
        return fn
    return nb.njit(cache=True, nogil=True, error_model="numpy")(fn)


def helper(fn: F) -> F:
    """Make ``fn`` callable from kernels and return it unchanged (numba's
    ``register_jitable``): a plain Python function still, for the NumPy path that shares
    it, and compiled into whichever kernel calls it. A no-op when the kernels are off.
    Call it in the kernel module, before the first kernel that uses ``fn`` compiles."""
    if _numba() is not None:
        from numba.extending import register_jitable

        register_jitable(fn)
    return fn


def helper_for(py_fn: Callable[..., Any], fn: F) -> F:
    """Within kernels, calls of ``py_fn`` run ``fn`` instead (numba's ``overload``): for a
    shared function whose Python body numba cannot compile (NumPy on a small array,
    say), ``fn`` the same maths in scalars. Returns ``fn``; a no-op when the kernels are
    off (the kernels' pure-Python bodies then call ``py_fn`` itself)."""
    if _numba() is not None:
        from numba.extending import overload

        overload(py_fn, strict=False)(lambda *args: fn)
    return fn


def warm_up(modules: tuple[str, ...] | None = None) -> dict[str, float]:
    """Compile or load every kernel (calling each module's ``warm_up()``); the seconds
    each module took, {} when the kernels are off."""
    if not enabled():
        return {}
    took: dict[str, float] = {}
    for name in KERNEL_MODULES if modules is None else modules:
        t0 = time.perf_counter()
        importlib.import_module(name).warm_up()
        took[name] = time.perf_counter() - t0
    if modules is None and "pruned" not in _state:
        _state["pruned"] = prune_caches()
    return took


#: A kernel cache folder of other sources unused this long (days) is removed.
STALE_CACHE_DAYS = 30.0


def prune_caches(folder: Path | None = None, max_age_days: float = STALE_CACHE_DAYS) -> list[Path]:
    """Mark ``folder`` (the kernel cache in use, by default) as used now, and remove its
    sibling ``kernels-*`` folders unused for ``max_age_days`` (each upgrade of the sources
    leaves one, ~10 MB). A folder another install on this machine still uses is touched
    by that install's warm-up and stays. Returns what was removed; never raises."""
    import shutil

    folder = kernel_cache_dir() if folder is None else Path(folder)
    removed: list[Path] = []
    try:
        if folder.is_dir():
            os.utime(folder)
        cutoff = time.time() - max_age_days * 86400.0
        for other in folder.parent.glob("kernels-*"):
            if other != folder and other.is_dir() and other.stat().st_mtime < cutoff:
                shutil.rmtree(other, ignore_errors=True)
                removed.append(other)
    except OSError:
        pass  # a cache we cannot tidy is still a cache
    return removed
