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

from controller.eskf_layout import (  # the slots of x, ni and the rings
    KIND_CLIP,
    KIND_FIRST,
    KIND_SAMPLE,
    N_ACC,
    N_BATCH,
    N_FILTER,
    N_HAS_OUT_T,
    N_IMU_COUNT,
    N_IMU_HEAD,
    N_MAG_DECIMATION,
    N_MAG_DUE,
    N_OUT_COUNT,
    N_OUT_HEAD,
    N_SNAP,
    X_ABZ,
    X_ACC,
    X_ACCEL_CLIP,
    X_ACCEL_REJECT,
    X_B,
    X_BB,
    X_CLIP_SIGMA_RATE,
    X_CUMP,
    X_CUMV,
    X_GRAV,
    X_GYRO_LIMIT,
    X_HOR,
    X_MAG,
    X_OUT_T_PREV,
    X_P,
    X_PEND,
    X_PO,
    X_Q,
    X_QF,
    X_RATE,
    X_SUMS,
    X_TAU,
    X_TF,
    X_TLAST,
    X_V,
    X_VO,
    X_WIN,
)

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




# -- the IMU path: the output at the present, the filter at the horizon ------------------
# The ESKF's plain-float state in one float64 array (``x``) and its counters in one int64 array
# (``ni``), the IMU samples and the outputs waiting for the horizon in two rings: the slots are
# controller.eskf_layout's (the Python side's properties use the same ones).


@_jit
def _quat_times_exp(w, x, y, z, rx, ry, rz):
    """``controller.estimator.quat_times_exp``, operation for operation."""
    ang2 = rx * rx + ry * ry + rz * rz
    if ang2 > 1e-24:
        ang = np.sqrt(ang2)
        s = np.sin(0.5 * ang) / ang
        dw, dx, dy, dz = np.cos(0.5 * ang), rx * s, ry * s, rz * s
    else:
        dw, dx, dy, dz = 1.0, 0.5 * rx, 0.5 * ry, 0.5 * rz
    w, x, y, z = (w * dw - x * dx - y * dy - z * dz, w * dx + x * dw + y * dz - z * dy,
                  w * dy - x * dz + y * dw + z * dx, w * dz + x * dy - y * dx + z * dw)  # fmt: skip
    n = 1.0 / np.sqrt(w * w + x * x + y * y + z * z)
    return w * n, x * n, y * n, z * n


@_jit
def _qmul(aw, ax, ay, az, bw, bx, by, bz):
    """``controller.eskf._qmul`` (a ⊗ b, normalised), operation for operation."""
    w, x, y, z = (aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
                  aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw)  # fmt: skip
    n = 1.0 / np.sqrt(w * w + x * x + y * y + z * z)
    return w * n, x * n, y * n, z * n


@_jit
def _propagate_pv(x, ip, iv, iq, fx, fy, fz, gravity, dt):
    """``controller.eskf._propagate_pv`` on the slots ``ip``, ``iv`` at the attitude in ``iq``."""
    qw, qx, qy, qz = x[iq], x[iq + 1], x[iq + 2], x[iq + 3]
    tx = 2.0 * (qy * fz - qz * fy)
    ty = 2.0 * (qz * fx - qx * fz)
    tz = 2.0 * (qx * fy - qy * fx)
    ax = fx + qw * tx + qy * tz - qz * ty
    ay = fy + qw * ty + qz * tx - qx * tz
    az = fz + qw * tz + qx * ty - qy * tx - gravity
    hdt2 = 0.5 * dt * dt
    x[ip] += x[iv] * dt + ax * hdt2
    x[ip + 1] += x[iv + 1] * dt + ay * hdt2
    x[ip + 2] += x[iv + 2] * dt + az * hdt2
    x[iv] += ax * dt
    x[iv + 1] += ay * dt
    x[iv + 2] += az * dt
    return ax, ay, az


@_jit
def imu_push(x, ni, imu, out, t, dt, fx, fy, fz, gx, gy, gz, has_mag, mx, my, mz):
    """``EskfEstimator.update_imu`` up to its horizon step: the sample into the IMU ring (``dt``
    NaN: the first, the filter takes the front end's attitude), the output one sample on
    (``_propagate_output``: the pending corrections, p/v, the window's rotation), and the output
    into its ring. The rings have room (the caller grows them)."""
    x[X_TLAST] = t
    cap = imu.shape[0]
    r = (ni[N_IMU_HEAD] + ni[N_IMU_COUNT]) % cap
    ni[N_IMU_COUNT] += 1
    first = np.isnan(dt)
    imu[r, 0] = t
    imu[r, 1] = KIND_FIRST if first else KIND_SAMPLE
    imu[r, 2] = 0.0 if first else dt
    imu[r, 3], imu[r, 4], imu[r, 5], imu[r, 6], imu[r, 7], imu[r, 8] = fx, fy, fz, gx, gy, gz
    imu[r, 9] = 1.0 if has_mag else 0.0
    imu[r, 10], imu[r, 11], imu[r, 12] = mx, my, mz
    if first:
        for i in range(4):
            x[X_QF + i] = x[X_Q + i]
        dw, dx, dy, dz = 1.0, 0.0, 0.0, 0.0
    else:
        for i in range(3):
            x[X_PO + i] += x[X_PEND + i]
            x[X_VO + i] += x[X_PEND + 3 + i]
        for i in range(6):
            x[X_PEND + i] = 0.0
        wx, wy, wz = gx - x[X_B], gy - x[X_B + 1], gz - x[X_B + 2]
        ax, ay, az = _propagate_pv(x, X_PO, X_VO, X_Q, fx, fy, fz - x[X_ABZ], x[X_GRAV], dt)
        x[X_ACC], x[X_ACC + 1], x[X_ACC + 2] = ax, ay, az
        dw, dx, dy, dz = _quat_times_exp(1.0, 0.0, 0.0, 0.0, wx * dt, wy * dt, wz * dt)
        w0, w1, w2, w3 = _qmul(x[X_WIN], x[X_WIN + 1], x[X_WIN + 2], x[X_WIN + 3], dw, dx, dy, dz)
        x[X_WIN], x[X_WIN + 1], x[X_WIN + 2], x[X_WIN + 3] = w0, w1, w2, w3
        q0, q1, q2, q3 = _qmul(x[X_QF], x[X_QF + 1], x[X_QF + 2], x[X_QF + 3], w0, w1, w2, w3)
        x[X_Q], x[X_Q + 1], x[X_Q + 2], x[X_Q + 3] = q0, q1, q2, q3
        x[X_RATE], x[X_RATE + 1], x[X_RATE + 2] = wx, wy, wz
    cap = out.shape[0]
    r = (ni[N_OUT_HEAD] + ni[N_OUT_COUNT]) % cap
    ni[N_OUT_COUNT] += 1
    out[r, 0] = t
    for i in range(3):
        out[r, 1 + i] = x[X_PO + i]
        out[r, 4 + i] = x[X_VO + i]
        out[r, 11 + i] = x[X_CUMP + i]
        out[r, 14 + i] = x[X_CUMV + i]
    out[r, 7], out[r, 8], out[r, 9], out[r, 10] = dw, dx, dy, dz


@_jit
def push_clip(ni, imu, t, dt_lost):
    """``EskfEstimator._accel_clipped``: a clipped accelerometer's covariance widening, queued
    for the horizon (before the sample itself)."""
    cap = imu.shape[0]
    r = (ni[N_IMU_HEAD] + ni[N_IMU_COUNT]) % cap
    ni[N_IMU_COUNT] += 1
    imu[r, 0] = t
    imu[r, 1] = KIND_CLIP
    imu[r, 2] = dt_lost


@_jit
def _rotation(x, i):
    w, a, b, c = x[i], x[i + 1], x[i + 2], x[i + 3]
    rot = np.empty((3, 3))
    rot[0, 0], rot[0, 1], rot[0, 2] = 1 - 2 * (b * b + c * c), 2 * (a * b - w * c), 2 * (a * c + w * b)
    rot[1, 0], rot[1, 1], rot[1, 2] = 2 * (a * b + w * c), 1 - 2 * (a * a + c * c), 2 * (b * c - w * a)
    rot[2, 0], rot[2, 1], rot[2, 2] = 2 * (a * c - w * b), 2 * (b * c + w * a), 1 - 2 * (a * a + b * b)
    return rot


@_jit
def _filter_step(x, ni, imu, r, P, phi, q_density):
    """``EskfEstimator._filter_step`` on the ring's row ``r``: the filter one sample on, the
    covariance step when the batch is full. Returns whether the magnetometer is due."""
    ni[N_FILTER] += 1
    if imu[r, 1] == KIND_FIRST:
        return False
    dt = imu[r, 2]
    fx, fy, fz = imu[r, 3], imu[r, 4], imu[r, 5] - x[X_ABZ]
    wx, wy, wz = imu[r, 6] - x[X_B], imu[r, 7] - x[X_B + 1], imu[r, 8] - x[X_B + 2]
    _propagate_pv(x, X_P, X_V, X_QF, fx, fy, fz, x[X_GRAV], dt)
    q0, q1, q2, q3 = _quat_times_exp(x[X_QF], x[X_QF + 1], x[X_QF + 2], x[X_QF + 3], wx * dt, wy * dt, wz * dt)
    x[X_QF], x[X_QF + 1], x[X_QF + 2], x[X_QF + 3] = q0, q1, q2, q3
    s = X_SUMS
    x[s] += fx * dt
    x[s + 1] += fy * dt
    x[s + 2] += fz * dt
    x[s + 3] += wx * dt
    x[s + 4] += wy * dt
    x[s + 5] += wz * dt
    x[s + 6] += dt
    ni[N_ACC] += 1
    if ni[N_ACC] >= ni[N_BATCH]:
        acc = x[s:s + 7].copy()
        for i in range(7):
            x[s + i] = 0.0
        ni[N_ACC] = 0
        P[:, :] = covariance_step(P, phi, acc, _rotation(x, X_QF), q_density)
    return imu[r, 9] != 0.0 and ni[N_FILTER] % ni[N_MAG_DECIMATION] == 0


@_jit
def _track(x, ni, out):
    """``EskfEstimator._track`` on the oldest output in the ring (taken off it)."""
    cap = out.shape[0]
    r = ni[N_OUT_HEAD]
    ni[N_OUT_HEAD] = (r + 1) % cap
    ni[N_OUT_COUNT] -= 1
    t = out[r, 0]
    w0, w1, w2, w3 = _qmul(out[r, 7], -out[r, 8], -out[r, 9], -out[r, 10],
                           x[X_WIN], x[X_WIN + 1], x[X_WIN + 2], x[X_WIN + 3])  # fmt: skip
    x[X_WIN], x[X_WIN + 1], x[X_WIN + 2], x[X_WIN + 3] = w0, w1, w2, w3
    dt = 0.0 if ni[N_HAS_OUT_T] == 0 else t - x[X_OUT_T_PREV]
    x[X_OUT_T_PREV] = t
    ni[N_HAS_OUT_T] = 1
    snap = ni[N_SNAP] != 0
    if snap:
        ni[N_SNAP] = 0
    elif dt <= 0.0:
        return
    k = 1.0
    if not snap:
        k = dt / x[X_TAU]
        if k > 1.0:
            k = 1.0
    for i in range(3):
        cp = k * (x[X_P + i] - (out[r, 1 + i] + x[X_CUMP + i] - out[r, 11 + i]))
        cv = k * (x[X_V + i] - (out[r, 4 + i] + x[X_CUMV + i] - out[r, 14 + i]))
        x[X_CUMP + i] += cp
        x[X_CUMV + i] += cv
        x[X_PEND + i] += cp
        x[X_PEND + 3 + i] += cv


@_jit
def advance(x, ni, imu, out, P, phi, q_density, next_measurement_t, resume):
    """``EskfEstimator._advance``: the filter takes every queued IMU sample at or before the
    newest one's time less the horizon, and the output is steered towards it after each.
    Returns 1, paused, after a sample whose magnetometer fusion is due (``ni[N_MAG_DUE]``, the
    field in ``x[X_MAG:]``) or at whose time a measurement is due (``next_measurement_t``): the
    caller fuses in Python and calls again with ``resume`` (which does the sample's tracking
    first); 0 when done. P is written in place."""
    if resume:
        _track(x, ni, out)
    horizon = x[X_TLAST] - x[X_HOR] + 1e-9
    cap = imu.shape[0]
    while ni[N_IMU_COUNT] > 0 and imu[ni[N_IMU_HEAD], 0] <= horizon:
        r = ni[N_IMU_HEAD]
        ni[N_IMU_HEAD] = (r + 1) % cap
        ni[N_IMU_COUNT] -= 1
        if imu[r, 1] == KIND_CLIP:
            sigma = x[X_CLIP_SIGMA_RATE] * imu[r, 2]
            for i in range(3, 6):
                P[i, i] += sigma * sigma
            continue
        mag_due = _filter_step(x, ni, imu, r, P, phi, q_density)
        t = imu[r, 0]
        x[X_TF] = t
        if mag_due or next_measurement_t <= t + 1e-9:
            ni[N_MAG_DUE] = 1 if mag_due else 0
            x[X_MAG], x[X_MAG + 1], x[X_MAG + 2] = imu[r, 10], imu[r, 11], imu[r, 12]
            return 1
        _track(x, ni, out)
    return 0


@_jit
def imu_update(x, ni, imu, out, P, phi, q_density, t, dt, fx, fy, fz, gx, gy, gz, has_mag, mx, my, mz,
               next_measurement_t, horizon_step):  # fmt: skip
    """:func:`imu_push`, then (``horizon_step``) :func:`advance`, in one call: one IMU sample."""
    imu_push(x, ni, imu, out, t, dt, fx, fy, fz, gx, gy, gz, has_mag, mx, my, mz)
    if not horizon_step:
        return 0
    resume = horizon_step and False  # a bool variable, not a literal: the same compiled advance as Python's
    return advance(x, ni, imu, out, P, phi, q_density, next_measurement_t, resume)


@_jit
def healthy(x, P):
    """``EskfEstimator.state``'s divergence test: P and the state finite (a sum that overflows
    counts as not), the position variance under 1e6 m²."""
    s = 0.0
    n = P.shape[0]
    for i in range(n):
        for j in range(n):
            s += P[i, j]
    xs = 0.0
    for i in range(X_PO):
        if i < X_B:
            xs += x[i]
    for i in range(X_PO, X_RATE):
        xs += x[i]
    return np.isfinite(s) and P[0, 0] + P[1, 1] + P[2, 2] < 1e6 and np.isfinite(xs)


#: :func:`imu_sample`'s result: a refusal (negative, the reason's index in ``REJECT_REASONS``),
#: else flags.
REJECT_REASONS = ("", "non_finite", "accel_out_of_range", "gyro_out_of_range", "imu_time_not_increasing")
PAUSED, CLIPPED = 1, 2


def _imu_sample(x, ni, imu, out, P, phi, q_density, t, t_prev, ax, ay, az, gx, gy, gz, has_mag, mx, my, mz,
                next_measurement_t, horizon_step):  # fmt: skip
    """One IMU sample after the first, front end included: ``SampleFrontEnd._begin_imu``'s
    checks on the raw FRD sample (``t_prev``: the last accepted sample's time), then
    :func:`imu_update`. Returns −reason for a refused sample (nothing changed), else
    ``CLIPPED`` if the accelerometer was at its range (its widening queued) | ``PAUSED``."""
    if not np.isfinite(t + ax + ay + az + gx + gy + gz):
        return -1
    lim = x[X_ACCEL_CLIP]
    clipped = not (-lim < ax < lim and -lim < ay < lim and -lim < az < lim)
    if clipped:
        lim = x[X_ACCEL_REJECT]
        if not (-lim <= ax <= lim and -lim <= ay <= lim and -lim <= az <= lim):
            return -2
    lim = x[X_GYRO_LIMIT]
    if not (-lim <= gx <= lim and -lim <= gy <= lim and -lim <= gz <= lim):
        return -3
    if t <= t_prev:
        return -4
    if has_mag and not np.isfinite(mx + my + mz):
        has_mag = False
    flags = 0
    if clipped and np.isfinite(t_prev):
        flags = CLIPPED
        gap = t - t_prev
        push_clip(ni, imu, t, gap if gap < 0.1 else 0.1)
    dt = t - t_prev
    paused = imu_update(x, ni, imu, out, P, phi, q_density, t, dt if dt < 0.1 else 0.1, ax, -ay, -az, gx, -gy, -gz,
                        has_mag, mx, -my, -mz, next_measurement_t, horizon_step)  # fmt: skip
    return flags | paused


if njit is not None:
    # An explicit signature: a sample's int or numpy fields convert, never compile a new version in flight.
    imu_sample = njit("int64(float64[::1], int64[::1], float64[:, ::1], float64[:, ::1], float64[:, ::1], "
                      "float64[:, ::1], float64[::1], float64, float64, float64, float64, float64, float64, float64, "
                      "float64, boolean, float64, float64, float64, float64, boolean)", cache=True)(_imu_sample)
else:  # pragma: no cover
    imu_sample = _imu_sample


@_jit
def inject(x, dx):
    """``EskfEstimator._inject``: the error state ``dx`` into the nominal state (the filter's)."""
    for i in range(3):
        x[X_P + i] += dx[i]
        x[X_V + i] += dx[3 + i]
        x[X_B + i] += dx[9 + i]
    x[X_BB] += dx[12]
    x[X_ABZ] += dx[13]
    q0, q1, q2, q3 = _quat_times_exp(x[X_QF], x[X_QF + 1], x[X_QF + 2], x[X_QF + 3], dx[6], dx[7], dx[8])
    x[X_QF], x[X_QF + 1], x[X_QF + 2], x[X_QF + 3] = q0, q1, q2, q3


@_jit
def gps_update(x, P, px, py, pz, vx, vy, vz, var_h, var_v, var_vx, var_vy, var_vz, gate2, inhibited):
    """``EskfEstimator._fuse_gps_now`` after the alignment: the position update, then the velocity
    update (a variance per axis: :data:`controller.fixes.UNMEASURED_VARIANCE` on one not measured)
    on the state the first left, each gated and injected. Returns ``(position accepted, velocity
    accepted, P)``."""
    h = np.zeros((3, N_ERROR))
    innovation = np.empty(3)
    r = np.empty(3)
    innovation[0], innovation[1], innovation[2] = px - x[X_P], py - x[X_P + 1], pz - x[X_P + 2]
    r[0], r[1], r[2] = var_h, var_h, var_v
    for i in range(3):
        h[i, i] = 1.0
    ok_p, p_new, dx = correct(P, h, innovation, r, gate2, inhibited)
    if ok_p:
        P = p_new
        inject(x, dx)
    h[:, :] = 0.0
    for i in range(3):
        h[i, 3 + i] = 1.0
    r[0], r[1], r[2] = var_vx, var_vy, var_vz
    innovation[0], innovation[1], innovation[2] = vx - x[X_V], vy - x[X_V + 1], vz - x[X_V + 2]
    ok_v, p_new, dx = correct(P, h, innovation, r, gate2, inhibited)
    if ok_v:
        P = p_new
        inject(x, dx)
    return ok_p, ok_v, P


@_jit
def mag_update(x, P, mx, my, mz, ref_heading, var, gate2, inhibited):
    """``EskfEstimator._fuse_mag``: the heading of the field (FLU) against the reference, gated
    and injected. Returns ``(0 no heading (field along body z) | 1 fused | 2 gated, P)``."""
    rot = _rotation(x, X_QF)
    hx = rot[0, 0] * mx + rot[0, 1] * my + rot[0, 2] * mz
    hy = rot[1, 0] * mx + rot[1, 1] * my + rot[1, 2] * mz
    if hx * hx + hy * hy < 1e-8:
        return 0, P
    innovation = np.empty(1)
    innovation[0] = (ref_heading - np.arctan2(hy, hx) + np.pi) % (2 * np.pi) - np.pi
    h = np.zeros((1, N_ERROR))
    h[0, 6], h[0, 7], h[0, 8] = rot[2, 0], rot[2, 1], rot[2, 2]
    r = np.empty(1)
    r[0] = var
    ok, p_new, dx = correct(P, h, innovation, r, gate2, inhibited)
    if not ok:
        return 2, P
    inject(x, dx)
    return 1, p_new
