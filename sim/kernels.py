"""The plant's RK4 step compiled (numba), beside its pure-Python reference (:mod:`sim.dynamics`,
:meth:`sim.plant.Plant.step`).

One call advances the state one step: both dynamics models, quadratic or linear rotors, ideal or
lagged (the lag's exact exponential at every stage, as ``Plant._lagged_step``), and the external
wrench of :class:`sim.disturbances.DisturbanceSet` — its time-only part (the direct profiles and
the air velocity) evaluated in Python at the step's three stage times and passed in, the drag on
the stage's own velocity and attitude computed here, in the reference's order of operations.
Quaternion normalisation, the ground and the counters stay in Python.
"""

from __future__ import annotations

import math

import numpy as np

try:
    from numba import njit
except ImportError:  # numba is a dependency; without it the reference runs
    njit = None

#: Parameters: m g ix iy iz jr kax kay kaz kx ky kz, x1..x4, y1..y4, ct cq linear wmax inv_tau,
#: s1..s4, k_drag, cop (3).
P_SIZE = 33
#: Stage inputs, one row per stage time (t, t + h/2, t + h): direct force (3, world) and torque
#: (3, body), air velocity (3), air flag.
STAGE_COLS = 10


def available() -> bool:
    return njit is not None


def params(vehicle, dynamics_constants, k_drag: float, cop) -> np.ndarray:
    xs, ys, ct, cq, linear, wmax, inv_tau = dynamics_constants
    p = [vehicle.mass_kg, vehicle.gravity_m_s2, *vehicle.inertia_kg_m2, vehicle.rotor_inertia_kg_m2,
         *vehicle.rotational_drag_nms_rad, *vehicle.translational_drag_ns_m, *xs, *ys, ct, cq,
         1.0 if linear else 0.0, wmax, inv_tau, *vehicle.rotor_spin, k_drag, *cop]  # fmt: skip
    assert len(p) == P_SIZE
    return np.array(p, dtype=float)


if njit is not None:

    @njit(cache=True)
    def _wrench(p, row, vx, vy, vz, r, w):  # pragma: no cover - compiled
        fx, fy, fz, tx, ty, tz = row[0], row[1], row[2], row[3], row[4], row[5]
        if row[9] != 0.0:
            ux, uy, uz = row[6] - vx, row[7] - vy, row[8] - vz
            k = p[29] * math.sqrt(ux * ux + uy * uy + uz * uz)
            dfx, dfy, dfz = k * ux, k * uy, k * uz
            fx += dfx
            fy += dfy
            fz += dfz
            bx = r[0] * dfx + r[3] * dfy + r[6] * dfz
            by = r[1] * dfx + r[4] * dfy + r[7] * dfz
            bz = r[2] * dfx + r[5] * dfy + r[8] * dfz
            cx, cy, cz = p[30], p[31], p[32]
            tx += cy * bz - cz * by
            ty += cz * bx - cx * bz
            tz += cx * by - cy * bx
        w[0], w[1], w[2], w[3], w[4], w[5] = fx, fy, fz, tx, ty, tz

    @njit(cache=True)
    def _rotor(p, a1, a2, a3, a4, out):  # pragma: no cover - compiled
        ct, cq, wmax = p[20], p[21], p[23]
        if p[22] != 0.0:
            t1, t2, t3, t4 = ct * a1, ct * a2, ct * a3, ct * a4
            w1, w2, w3, w4 = wmax * math.sqrt(a1), wmax * math.sqrt(a2), wmax * math.sqrt(a3), wmax * math.sqrt(a4)
            q1, q2, q3, q4 = cq * a1, cq * a2, cq * a3, cq * a4
        else:
            t1, t2, t3, t4 = ct * a1 * a1, ct * a2 * a2, ct * a3 * a3, ct * a4 * a4
            w1, w2, w3, w4 = a1, a2, a3, a4
            q1, q2, q3, q4 = cq * a1 * a1, cq * a2 * a2, cq * a3 * a3, cq * a4 * a4
        x1, x2, x3, x4, y1, y2, y3, y4 = p[12], p[13], p[14], p[15], p[16], p[17], p[18], p[19]
        s1, s2, s3, s4 = p[25], p[26], p[27], p[28]
        out[0] = t1 + t2 + t3 + t4
        out[1] = y1 * t1 + y2 * t2 + y3 * t3 + y4 * t4
        out[2] = -(x1 * t1 + x2 * t2 + x3 * t3 + x4 * t4)
        out[3] = -(s1 * q1 + s2 * q2 + s3 * q3 + s4 * q4)
        out[4] = s1 * w1 + s2 * w2 + s3 * w3 + s4 * w4

    @njit(cache=True)
    def _paper(p, s, cmd, row, d, has_ext, w):  # pragma: no cover - compiled
        """sim.dynamics._paper_derivative."""
        m, g, ix, iy, iz, jr = p[0], p[1], p[2], p[3], p[4], p[5]
        kax, kay, kaz, kx, ky, kz = p[6], p[7], p[8], p[9], p[10], p[11]
        j1, j2, j3 = (iy - iz) / ix, -jr / ix, -kax / ix
        j4, j5, j6 = (iz - ix) / iy, jr / iy, -kay / iy
        j7, j8 = (ix - iy) / iz, -kaz / iz
        j9, j10, j11 = -kx / m, -ky / m, -kz / m
        inv_m, inv_ix, inv_iy, inv_iz, inv_tau = 1.0 / m, 1.0 / ix, 1.0 / iy, 1.0 / iz, p[24]
        vx, vy, vz, ph, th, ps, dph, dth, dps = s[3], s[4], s[5], s[6], s[7], s[8], s[9], s[10], s[11]
        a1, a2, a3, a4 = s[12], s[13], s[14], s[15]
        ro = np.empty(5)
        _rotor(p, a1, a2, a3, a4, ro)
        g1, g2, g3, g4, om = ro[0], ro[1], ro[2], ro[3], ro[4]
        cph, sph, cth, sth, cps, sps = math.cos(ph), math.sin(ph), math.cos(th), math.sin(th), math.cos(ps), \
            math.sin(ps)  # fmt: skip
        ax = (cph * sth * cps + sph * sps) * g1 * inv_m + j9 * vx
        ay = (cph * sth * sps - sph * cps) * g1 * inv_m + j10 * vy
        az = cph * cth * g1 * inv_m - g + j11 * vz
        aph = j1 * dth * dps + j2 * om * dth + j3 * dph + g2 * inv_ix
        ath = j4 * dph * dps + j5 * om * dph + j6 * dth + g3 * inv_iy
        aps = j7 * dph * dth + j8 * dps + g4 * inv_iz
        if has_ext:
            r = np.array([cps * cth, cps * sth * sph - sps * cph, cps * sth * cph + sps * sph,
                          sps * cth, sps * sth * sph + cps * cph, sps * sth * cph - cps * sph,
                          -sth, cth * sph, cth * cph])  # fmt: skip
            _wrench(p, row, vx, vy, vz, r, w)
            ax += w[0] * inv_m
            ay += w[1] * inv_m
            az += w[2] * inv_m
            aph += w[3] * inv_ix
            ath += w[4] * inv_iy
            aps += w[5] * inv_iz
        d[0], d[1], d[2], d[3], d[4], d[5] = vx, vy, vz, ax, ay, az
        d[6], d[7], d[8], d[9], d[10], d[11] = dph, dth, dps, aph, ath, aps
        d[12] = (cmd[0] - a1) * inv_tau
        d[13] = (cmd[1] - a2) * inv_tau
        d[14] = (cmd[2] - a3) * inv_tau
        d[15] = (cmd[3] - a4) * inv_tau

    @njit(cache=True)
    def _rigid(p, s, cmd, row, d, has_ext, w):  # pragma: no cover - compiled
        """sim.dynamics._rigid_body_derivative."""
        m, g, ix, iy, iz, jr = p[0], p[1], p[2], p[3], p[4], p[5]
        kax, kay, kaz, kx, ky, kz = p[6], p[7], p[8], p[9], p[10], p[11]
        inv_m, inv_ix, inv_iy, inv_iz, inv_tau = 1.0 / m, 1.0 / ix, 1.0 / iy, 1.0 / iz, p[24]
        vx, vy, vz, qw, qx, qy, qz = s[3], s[4], s[5], s[6], s[7], s[8], s[9]
        pr, qr, rr = s[10], s[11], s[12]
        a1, a2, a3, a4 = s[13], s[14], s[15], s[16]
        ro = np.empty(5)
        _rotor(p, a1, a2, a3, a4, ro)
        g1, g2, g3, g4 = ro[0], ro[1], ro[2], ro[3]
        hr = jr * ro[4]
        r02 = 2.0 * (qx * qz + qw * qy)
        r12 = 2.0 * (qy * qz - qw * qx)
        r22 = 1.0 - 2.0 * (qx * qx + qy * qy)
        ax = (r02 * g1 - kx * vx) * inv_m
        ay = (r12 * g1 - ky * vy) * inv_m
        az = (r22 * g1 - kz * vz) * inv_m - g
        lx, ly, lz = ix * pr, iy * qr, iz * rr + hr
        mx = g2 - (qr * lz - rr * ly) - kax * pr
        my = g3 - (rr * lx - pr * lz) - kay * qr
        mz = g4 - (pr * ly - qr * lx) - kaz * rr
        if has_ext:
            r = np.array([1.0 - 2.0 * (qy * qy + qz * qz), 2.0 * (qx * qy - qw * qz), r02,
                          2.0 * (qx * qy + qw * qz), 1.0 - 2.0 * (qx * qx + qz * qz), r12,
                          2.0 * (qx * qz - qw * qy), 2.0 * (qy * qz + qw * qx), r22])  # fmt: skip
            _wrench(p, row, vx, vy, vz, r, w)
            ax += w[0] * inv_m
            ay += w[1] * inv_m
            az += w[2] * inv_m
            mx += w[3]
            my += w[4]
            mz += w[5]
        d[0], d[1], d[2], d[3], d[4], d[5] = vx, vy, vz, ax, ay, az
        d[6] = 0.5 * (-qx * pr - qy * qr - qz * rr)
        d[7] = 0.5 * (qw * pr + qy * rr - qz * qr)
        d[8] = 0.5 * (qw * qr + qz * pr - qx * rr)
        d[9] = 0.5 * (qw * rr + qx * qr - qy * pr)
        d[10], d[11], d[12] = mx * inv_ix, my * inv_iy, mz * inv_iz
        d[13] = (cmd[0] - a1) * inv_tau
        d[14] = (cmd[1] - a2) * inv_tau
        d[15] = (cmd[2] - a3) * inv_tau
        d[16] = (cmd[3] - a4) * inv_tau

    @njit(cache=True)
    def _stage(rigid, p, x, cmd, row, d, has_ext, w, lag, lv, t, t0, inv_lag, d0):  # pragma: no cover
        if lag:
            k = math.exp(-(t - t0) * inv_lag)
            for i in range(4):
                x[lv + i] = cmd[i] + d0[i] * k
        if rigid:
            _rigid(p, x, cmd, row, d, has_ext, w)
        else:
            _paper(p, x, cmd, row, d, has_ext, w)
        if lag:
            for i in range(4):
                d[lv + i] = 0.0

    @njit(cache=True)
    def rk4_step(rigid, p, s, cmd, t, h, stages, has_ext, lag, inv_lag, out, wrench):  # pragma: no cover
        """sim.dynamics.rk4_step of the model (with Plant._lagged_step's exact lag if ``lag``);
        ``wrench``: the last stage's external wrench (the reference's ``last_wrench``)."""
        n = s.shape[0]
        lv = 13 if rigid else 12
        d0 = np.empty(4)
        for i in range(4):
            d0[i] = s[lv + i] - cmd[i]
        k1, k2, k3, k4 = np.empty(n), np.empty(n), np.empty(n), np.empty(n)
        x = s.copy()
        _stage(rigid, p, x, cmd, stages[0], k1, has_ext, wrench, lag, lv, t, t, inv_lag, d0)
        hh = 0.5 * h
        for i in range(n):
            x[i] = s[i] + hh * k1[i]
        _stage(rigid, p, x, cmd, stages[1], k2, has_ext, wrench, lag, lv, t + hh, t, inv_lag, d0)
        for i in range(n):
            x[i] = s[i] + hh * k2[i]
        _stage(rigid, p, x, cmd, stages[1], k3, has_ext, wrench, lag, lv, t + hh, t, inv_lag, d0)
        for i in range(n):
            x[i] = s[i] + h * k3[i]
        _stage(rigid, p, x, cmd, stages[2], k4, has_ext, wrench, lag, lv, t + h, t, inv_lag, d0)
        h6 = h / 6.0
        for i in range(n):
            out[i] = s[i] + h6 * (k1[i] + 2.0 * (k2[i] + k3[i]) + k4[i])
        if lag:
            k = math.exp(-h * inv_lag)
            for i in range(4):
                out[lv + i] = cmd[i] + d0[i] * k
