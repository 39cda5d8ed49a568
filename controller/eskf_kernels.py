"""The ESKF's matrix work compiled (numba): the covariance step and the Kalman update
(:mod:`controller.eskf`).

Each kernel does what one method of :class:`controller.eskf.EskfEstimator` does with numpy
(``kernel = "python"``, the reference the tests hold these to), on the same float64 arrays:

* :func:`covariance_step` — Φ from the batch's Σ f dt, Σ ω dt, Σ dt and the rotation, then
  ``P ← Φ P Φᵀ + Q dt`` symmetrised (``_propagate_covariance``);
* :func:`correct` — a χ²-gated update with an explicit H of 1 or 3 rows (``_correct``).

Φ is the identity plus a few blocks (35 non-zeros of 196): the products skip its zeros, and so
sum in another order than numpy's BLAS: each result differs from the reference by rounding
(~1e-16 relative), not bit for bit (measured and bounded in ``tests/test_eskf_kernels.py``).
The 1×1 and 3×3 inverses are the reference's closed forms, operation for operation.
"""

from __future__ import annotations

import numpy as np

try:
    from numba import njit
except ImportError:  # pragma: no cover - numba is a dependency; the reference path needs none of this
    njit = None

N_ERROR = 14


def _jit(fn):
    return njit(cache=True)(fn) if njit is not None else fn


@_jit
def _inverse_spd(s):
    m = s.shape[0]
    out = np.empty((m, m))
    if m == 1:
        out[0, 0] = 1.0 / s[0, 0]
        return out
    a, b, c = s[0, 0], s[0, 1], s[0, 2]
    d, e = s[1, 1], s[1, 2]
    f = s[2, 2]
    c00, c01, c02 = d * f - e * e, c * e - b * f, b * e - c * d
    inv_det = 1.0 / (a * c00 + b * c01 + c * c02)
    c11, c12, c22 = a * f - c * c, b * c - a * e, a * d - b * b
    out[0, 0], out[0, 1], out[0, 2] = c00 * inv_det, c01 * inv_det, c02 * inv_det
    out[1, 0], out[1, 1], out[1, 2] = c01 * inv_det, c11 * inv_det, c12 * inv_det
    out[2, 0], out[2, 1], out[2, 2] = c02 * inv_det, c12 * inv_det, c22 * inv_det
    return out


@_jit
def _phi_left(phi, a, out):
    """out = Φ a (a: n×k), skipping Φ's zeros."""
    n, k = a.shape
    for i in range(n):
        for j in range(k):
            out[i, j] = 0.0
        for m in range(n):
            f = phi[i, m]
            if f != 0.0:
                for j in range(k):
                    out[i, j] += f * a[m, j]


@_jit
def _times_transpose(a, b):
    """``a bᵀ``, skipping b's zeros (Φ and H are mostly zeros)."""
    n, k = a.shape[0], b.shape[0]
    out = np.empty((n, k))
    for i in range(n):
        for j in range(k):
            s = 0.0
            for m in range(a.shape[1]):
                f = b[j, m]
                if f != 0.0:
                    s += a[i, m] * f
            out[i, j] = s
    return out


@_jit
def _symmetrise(p):
    n = p.shape[0]
    for i in range(n):
        for j in range(i + 1, n):
            s = (p[i, j] + p[j, i]) * 0.5
            p[i, j] = s
            p[j, i] = s


@_jit
def covariance_step(P, phi, acc, rot, q_density):
    """Write the batch's Φ into ``phi`` (its constant part already there) and return
    ``Φ P Φᵀ + diag(q_density) Δt``, symmetrised. ``acc`` = (Σf dt ×3, Σω dt ×3, Δt)."""
    fx, fy, fz, wx, wy, wz, dt = acc[0], acc[1], acc[2], acc[3], acc[4], acc[5], acc[6]
    r00, r01, r02 = rot[0, 0], rot[0, 1], rot[0, 2]
    r10, r11, r12 = rot[1, 0], rot[1, 1], rot[1, 2]
    r20, r21, r22 = rot[2, 0], rot[2, 1], rot[2, 2]
    for i in range(3):
        phi[i, 3 + i] = dt
        phi[6 + i, 9 + i] = -dt
    phi[3, 6], phi[3, 7], phi[3, 8] = fy * r02 - fz * r01, fz * r00 - fx * r02, fx * r01 - fy * r00
    phi[4, 6], phi[4, 7], phi[4, 8] = fy * r12 - fz * r11, fz * r10 - fx * r12, fx * r11 - fy * r10
    phi[5, 6], phi[5, 7], phi[5, 8] = fy * r22 - fz * r21, fz * r20 - fx * r22, fx * r21 - fy * r20
    phi[6, 6], phi[6, 7], phi[6, 8] = 1.0, wz, -wy
    phi[7, 6], phi[7, 7], phi[7, 8] = -wz, 1.0, wx
    phi[8, 6], phi[8, 7], phi[8, 8] = wy, -wx, 1.0
    phi[3, 13], phi[4, 13], phi[5, 13] = -r02 * dt, -r12 * dt, -r22 * dt
    n = P.shape[0]
    t = np.empty((n, n))
    _phi_left(phi, P, t)  # Φ P
    out = _times_transpose(t, phi)  # (Φ P) Φᵀ
    for i in range(n):
        out[i, i] += q_density[i] * dt
    _symmetrise(out)
    return out


@_jit
def correct(P, H, innovation, r_diag, gate2, inhibited):
    """The χ²-gated Kalman update of P by ``innovation`` = z − H x (1 or 3 rows). Returns
    ``(accepted, P_new, dx)``: P_new = sym(P − K (P Hᵀ)ᵀ) with K's ``inhibited`` rows zeroed; P
    itself is not written."""
    n = P.shape[0]
    m = H.shape[0]
    ph = _times_transpose(P, H)  # P Hᵀ
    s_mat = np.empty((m, m))  # H P Hᵀ + R
    for a in range(m):
        for b in range(m):
            s = 0.0
            for k in range(n):
                h = H[a, k]
                if h != 0.0:
                    s += h * ph[k, b]
            s_mat[a, b] = s
        s_mat[a, a] += r_diag[a]
    return _gated_update(P, ph, s_mat, innovation, gate2, inhibited)


@_jit
def _gated_update(P, ph, s_mat, innovation, gate2, inhibited):
    n, m = ph.shape
    s_inv = _inverse_spd(s_mat)
    chi2 = 0.0
    for a in range(m):
        row = 0.0
        for b in range(m):
            row += innovation[b] * s_inv[b, a]
        chi2 += row * innovation[a]
    dx = np.zeros(n)
    if chi2 > gate2 * m:
        return False, P, dx
    k = _mat(ph, s_inv)
    for i in range(n):
        if inhibited[i]:
            for j in range(m):
                k[i, j] = 0.0
    for i in range(n):
        s = 0.0
        for j in range(m):
            s += k[i, j] * innovation[j]
        dx[i] = s
    p_new = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            s = 0.0
            for a in range(m):
                s += k[i, a] * ph[j, a]
            p_new[i, j] = P[i, j] - s
    _symmetrise(p_new)
    return True, p_new, dx


@_jit
def _mat(a, b):
    n, m = a.shape
    k = b.shape[1]
    out = np.empty((n, k))
    for i in range(n):
        for j in range(k):
            s = 0.0
            for q in range(m):
                s += a[i, q] * b[q, j]
            out[i, j] = s
    return out


