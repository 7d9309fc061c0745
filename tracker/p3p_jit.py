"""numba kernels for P3P: :mod:`tracker._p3p_scalar`'s solver, compiled as it is.

No second copy of the maths: the scalar solver is written in the subset numba compiles
(scalars, tuples, a fixed number of candidates, outputs passed in), its helpers are
registered as callable from kernels, and the two kernels below are its own functions.
Both kernels' source is therefore one file, whose change invalidates numba's cache of
either (numba checks only the kernel's own file).

Layouts (normalised by the callers in :mod:`tracker.p3p`, so nothing recompiles):
float64 C-contiguous everywhere, counts int64.
"""

from __future__ import annotations

import numpy as np

from tracker import _p3p_scalar as _s
from tracker import jit

for _fn in (
    _s._cross,
    _s._dot,
    _s._unit,
    _s._form,
    _s._adj,
    _s._minors,
    _s._inner,
    _s.gn_step,
    _s._quadratic,
    _s._cubic_roots,
    _s._ray,
    _s._on_ray,
    _s._same_depths,
    _s._put,
    _s._clear,
    _s.solve_into,  # called by solve_many's kernel
):
    jit.helper(_fn)

#: One problem: (X (3, 3), m (3, 2), R (4, 3, 3), t (4, 3)) → count; slots ≥ count untouched.
solve_one = jit.kernel(_s.solve_into)
#: One problem, one flat tuple in: (X by rows, m by rows: 15 floats) → [(R as 3 row
#: tuples, t)].
solve_frame = jit.kernel(_s.solve_frame)
#: N problems: (X (K, 3, 3) with K ∈ {1, N}, m (N, 3, 2), R (N, 4, 3, 3) zeros,
#: t (N, 4, 3) zeros, count (N,) int64) → None.
solve_many = jit.kernel(_s.solve_many)


def warm_up() -> None:
    """Compile or load both kernels, on the dtypes and layouts :mod:`tracker.p3p` passes."""
    X = np.array([[0.0, 0.0, 0.0], [-0.025, 0.04, 0.0], [0.025, 0.04, 0.0]])
    m = np.array([[0.0, 0.0], [-0.05, 0.08], [0.05, 0.08]])
    solve_one(X, m, np.zeros((4, 3, 3)), np.zeros((4, 3)))
    solve_frame((*X.ravel().tolist(), *m.ravel().tolist()))
    solve_many(X[None], m[None], np.zeros((1, 4, 3, 3)), np.zeros((1, 4, 3)), np.zeros(1, np.int64))
