"""Compiled kernels (numba) for the per-step arithmetic, each beside its pure-Python reference.

The reference is the class that calls the kernel (``FractionalIntegralBank`` for the
fractional memories); the tests hold each kernel to it. numba compiles ``@njit(cache=True)``
functions on first call and keeps them in its on-disk cache (``NUMBA_CACHE_DIR`` moves it), so
:func:`warmup` compiles or loads everything before a flight: never compile in the air. No
``fastmath``: the kernels keep IEEE semantics (the sums run in the same order as numpy's
``vecdot`` over a row only up to rounding: results agree to ~1e-16 relative, not bit for bit).
"""

from __future__ import annotations

import time

import numpy as np

try:
    from numba import njit
except ImportError:  # numba is a dependency; without it the Python reference runs
    njit = None

KERNELS = ("python", "numba")


def available() -> bool:
    return njit is not None


if njit is not None:

    @njit(cache=True)
    def bank_predict(y, wa, local_prev, f_prev, started, out):  # pragma: no cover - compiled
        """``out[c] = Σ_j y[c, j] wa[c, j] + local_prev[c] f_prev[c]`` (0 where not started)."""
        channels, nodes = y.shape
        for c in range(channels):
            if not started[c]:
                out[c] = 0.0
                continue
            acc = 0.0
            for j in range(nodes):
                acc += y[c, j] * wa[c, j]
            out[c] = acc + local_prev[c] * f_prev[c]

    @njit(cache=True)
    def bank_commit(y, a, b0, b1, f_prev, f, started, flush):  # pragma: no cover - compiled
        """Advance every mode one step (``y ← a y + b0 f_prev + b1 f``), a channel's first sample
        at its t = 0; ``flush``: take subnormal-bound modes to zero (see the reference)."""
        channels, nodes = y.shape
        for c in range(channels):
            fp, fn = f_prev[c], f[c]
            if not started[c]:
                for j in range(nodes):
                    y[c, j] = 0.0
                started[c] = True
            else:
                for j in range(nodes):
                    v = a[c, j] * y[c, j] + b0[c, j] * fp + b1[c, j] * fn
                    if flush:
                        v = (v + 1e-100) - 1e-100
                    y[c, j] = v
            f_prev[c] = fn


def warmup() -> dict:
    """Compile (or load from the cache) every kernel and run each once: seconds spent, by kernel."""
    if njit is None:
        return {}
    out = {}
    y = np.zeros((2, 3))
    w = np.ones((2, 3))
    v = np.ones(2)
    started = np.zeros(2, dtype=np.bool_)
    t0 = time.perf_counter()
    bank_commit(y, w, w, w, v.copy(), v, started, True)
    out["bank_commit"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    bank_predict(y, w, v, v, started, np.empty(2))
    out["bank_predict"] = time.perf_counter() - t0
    return out
