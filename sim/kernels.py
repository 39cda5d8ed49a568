"""The plant's step compiled (numba), beside its pure-Python reference (:mod:`sim.dynamics`,
:meth:`sim.plant.Plant.step`).

One call, :func:`plant_step`, advances the plant one step and writes its truth: both dynamics
models, quadratic or linear rotors, ideal or lagged (the lag's exact exponential at every stage,
as ``Plant._lagged_step``), the external wrench of :class:`sim.disturbances.DisturbanceSet` (the
paper's profile, knocks and air profiles from a table of their parameters, :func:`source_table`;
the drag on each stage's own velocity and attitude), the quaternion's normalisation, the ground
(flat or holding) and the mean acceleration — in the reference's order of operations, so the
result is the reference's bit for bit. What stays in Python: Dryden turbulence (its random state
advances once per step and enters as a velocity), a disturbance source of a kind the table does
not know (its stage inputs are then computed in Python and passed in), and the command's checks.
"""

from __future__ import annotations

import math

import numpy as np

try:
    from numba import njit
except ImportError:  # numba is a dependency; without it the reference runs
    njit = None

from sim.disturbances import AirProfile, Knock, PaperDisturbance

#: Parameters: m g ix iy iz jr kax kay kaz kx ky kz, x1..x4, y1..y4, ct cq linear wmax inv_tau,
#: s1..s4, k_drag, cop (3).
P_SIZE = 33
#: Stage inputs, one row per stage time (t, t + h/2, t + h): direct force (3, world) and torque
#: (3, body), air velocity (3), air flag.
STAGE_COLS = 10


#: Disturbance sources the kernel evaluates itself, one row each (:func:`source_table`).
SRC_COLS = 12
SRC_PAPER, SRC_KNOCK, SRC_AIR = 0.0, 1.0, 2.0
SRC_AIR_SPEED = 5  # an air row's speed column (a switched fan's is written there each step)
AIR_SHAPE_CODES = {"step": 0.0, "ramp": 1.0, "gust": 2.0, "sinusoid": 3.0}
#: Ground and step constants: ground on, holding, release speed, max hold, weight, mass, dt, rate,
#: ideal actuator, sources from the table, lagged actuator, 1/τ of the lag, external wrench on.
G_SIZE = 13
#: A step's inputs: its time, the next step's, turbulence on, the turbulence's velocity (3), the
#: rotor command (4).
U_T, U_T_NEXT, U_HAS_TURB, U_TURB, U_CMD = 0, 1, 2, 3, 6
U_SIZE = 10
#: The plant's running values beside its state: on ground, held speed, held time, the disturbance
#: clock's origin (NaN: not started), mean acceleration (3), last wrench (6), last air velocity (3),
#: whether the clock started in this step.
A_ON_GROUND, A_HELD_SPEED, A_HELD_S, A_ORIGIN, A_ACCEL, A_WRENCH, A_AIR, A_STARTED = 0, 1, 2, 3, 4, 7, 13, 16
AUX_SIZE = 17
#: The truth vector: position 3, velocity 3, acceleration 3, quaternion 4, Euler 3, body rates 3,
#: actuator levels 4, Γ1, Γ2..Γ4, on ground.
TRUTH_SIZE = 28


def source_table(dist) -> np.ndarray | None:
    """The set's direct and air sources as kernel rows, or None when one is of a kind the kernel
    does not evaluate (a user's own class): then the stage inputs come from Python."""
    rows = []
    for d in dist.direct:
        if type(d) is PaperDisturbance:
            rows.append([SRC_PAPER, d.scale, *(1.0 if a else 0.0 for a in d.axes), d.phase_rad, 0.0, 0.0, 0.0])
        elif type(d) is Knock:
            rows.append([SRC_KNOCK, d.start_s, d.duration_s, *d.accel, 0.0, 0.0, 0.0])
        else:
            return None
    for a in dist.air:
        if type(a) is not AirProfile:
            return None
        rows.append([SRC_AIR, AIR_SHAPE_CODES[a.shape], *a.direction, a.speed_m_s, a.start_s, a.duration_s,
                     a.rise_s, a.amplitude_m_s, a.frequency_hz, 0.0])  # fmt: skip
    table = np.zeros((len(rows), SRC_COLS))
    for i, r in enumerate(rows):
        table[i] = r
    return table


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
    # inline="always" on the three helpers a stage calls with arrays: a call between compiled
    # functions increments and decrements every array argument's reference count, and inlining them
    # took the kernel from 2.85 to 2.3 us a step (compile 5.3 -> 6.9 s on an empty cache; inlining
    # every helper reached 1.8 us but compiled in 24 s). docs/hot-path.md has the measurements.

    @njit(cache=True, inline="always")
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

    @njit(cache=True, inline="always")
    def _rotor(p, a1, a2, a3, a4):  # pragma: no cover - compiled
        """(Γ1, Γ2, Γ3, Γ4, Ω_r) of the actuator levels (sim.dynamics.RotorModel.outputs)."""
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
        return (t1 + t2 + t3 + t4, y1 * t1 + y2 * t2 + y3 * t3 + y4 * t4, -(x1 * t1 + x2 * t2 + x3 * t3 + x4 * t4),
                -(s1 * q1 + s2 * q2 + s3 * q3 + s4 * q4), s1 * w1 + s2 * w2 + s3 * w3 + s4 * w4)  # fmt: skip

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
        g1, g2, g3, g4, om = _rotor(p, a1, a2, a3, a4)
        cph, sph, cth, sth, cps, sps = math.cos(ph), math.sin(ph), math.cos(th), math.sin(th), math.cos(ps), \
            math.sin(ps)  # fmt: skip
        ax = (cph * sth * cps + sph * sps) * g1 * inv_m + j9 * vx
        ay = (cph * sth * sps - sph * cps) * g1 * inv_m + j10 * vy
        az = cph * cth * g1 * inv_m - g + j11 * vz
        aph = j1 * dth * dps + j2 * om * dth + j3 * dph + g2 * inv_ix
        ath = j4 * dph * dps + j5 * om * dph + j6 * dth + g3 * inv_iy
        aps = j7 * dph * dth + j8 * dps + g4 * inv_iz
        if has_ext:
            r = (cps * cth, cps * sth * sph - sps * cph, cps * sth * cph + sps * sph,
                 sps * cth, sps * sth * sph + cps * cph, sps * sth * cph - cps * sph,
                 -sth, cth * sph, cth * cph)  # fmt: skip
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
        g1, g2, g3, g4, om = _rotor(p, a1, a2, a3, a4)
        hr = jr * om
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
            r = (1.0 - 2.0 * (qy * qy + qz * qz), 2.0 * (qx * qy - qw * qz), r02,
                 2.0 * (qx * qy + qw * qz), 1.0 - 2.0 * (qx * qx + qz * qz), r12,
                 2.0 * (qx * qz - qw * qy), 2.0 * (qy * qz + qw * qx), r22)  # fmt: skip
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

    @njit(cache=True, inline="always")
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
    def rk4_step(rigid, p, s, cmd, t, h, stages, has_ext, lag, inv_lag, out, wrench, wk):  # pragma: no cover
        """sim.dynamics.rk4_step of the model (with Plant._lagged_step's exact lag if ``lag``);
        ``wrench``: the last stage's external wrench (the reference's ``last_wrench``); ``wk``:
        scratch, 6 rows of the state's size."""
        n = s.shape[0]
        lv = 13 if rigid else 12
        k1, k2, k3, k4, x, d0 = wk[0], wk[1], wk[2], wk[3], wk[4], wk[5]
        for i in range(4):
            d0[i] = s[lv + i] - cmd[i]
        for i in range(n):
            x[i] = s[i]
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

    @njit(cache=True)
    def _air_speed(r, t):  # pragma: no cover - compiled
        """sim.disturbances.AirProfile.speed of a table row."""
        shape, speed, start, duration, rise = r[1], r[5], r[6], r[7], r[8]
        tau = t - start
        if tau < 0.0:
            return 0.0
        if duration > 0.0 and tau > duration + (rise if shape == 1.0 else 0.0):
            return 0.0
        if shape == 0.0:
            return speed
        if shape == 1.0:
            return speed * min(tau / rise, 1.0)
        if shape == 2.0:
            return 0.5 * speed * (1.0 - math.cos(2.0 * math.pi * tau / duration))
        return speed + r[9] * math.sin(2.0 * math.pi * r[10] * tau)

    @njit(cache=True)
    def _stage_inputs(p, src, t, origin, turb, has_turb, row):  # pragma: no cover - compiled
        """sim.disturbances.DisturbanceSet.stage_inputs from the source table (origin NaN: the
        profiles' clock has not started; ``turb``: the turbulence's velocity, summed in Python)."""
        m, ix, iy, iz = p[0], p[2], p[3], p[4]
        fx = fy = fz = tx = ty = tz = 0.0
        started = origin == origin
        n_air = 0
        tt = t - origin
        for i in range(src.shape[0]):
            r = src[i]
            kind = r[0]
            if kind == 2.0:
                n_air += 1
                continue
            if not started:
                continue
            if kind == 0.0:
                if tt < 10.0:
                    base = math.sin(tt + r[8])
                elif tt < 20.0:
                    base = 2.0 * math.sin(10.0 * tt + r[8])
                else:
                    base = 2.0 * math.sin(12.0 * tt + r[8])
                d = r[1] * base
                ax = d if r[2] != 0.0 else 0.0
                ay = d if r[3] != 0.0 else 0.0
                az = d if r[4] != 0.0 else 0.0
                aph = d if r[5] != 0.0 else 0.0
                ath = d if r[6] != 0.0 else 0.0
                aps = d if r[7] != 0.0 else 0.0
            elif r[1] <= tt < r[1] + r[2]:
                ax, ay, az, aph, ath, aps = r[3], r[4], r[5], r[6], r[7], r[8]
            else:
                ax = ay = az = aph = ath = aps = 0.0
            fx += m * ax
            fy += m * ay
            fz += m * az
            tx += ix * aph
            ty += iy * ath
            tz += iz * aps
        row[0], row[1], row[2], row[3], row[4], row[5] = fx, fy, fz, tx, ty, tz
        if (started and n_air > 0) or has_turb:
            wx, wy, wz = turb[0], turb[1], turb[2]
            if started:
                for i in range(src.shape[0]):
                    r = src[i]
                    if r[0] == 2.0:
                        s = _air_speed(r, tt)
                        wx += s * r[2]
                        wy += s * r[3]
                        wz += s * r[4]
            row[6], row[7], row[8] = wx, wy, wz
            row[9] = 1.0
        else:
            row[9] = 0.0

    @njit(cache=True)
    def _hold_attitude(rigid, s, prev):  # pragma: no cover - compiled
        if rigid:
            for i in range(6, 10):
                s[i] = prev[i]
            s[10] = s[11] = s[12] = 0.0
        else:
            for i in range(6, 9):
                s[i] = prev[i]
            s[9] = s[10] = s[11] = 0.0

    @njit(cache=True)
    def _apply_ground(rigid, p, g, s, prev, fz_ext, aux):  # pragma: no cover - compiled
        """sim.plant.Plant._apply_ground."""
        holding = g[1] != 0.0
        on_ground = aux[A_ON_GROUND] != 0.0
        if s[2] > 0.0 and not (on_ground and holding):
            aux[A_ON_GROUND] = 0.0
            return
        s[2] = 0.0
        if s[5] < 0.0:
            s[5] = 0.0
        lv = 13 if rigid else 12
        g1 = _rotor(p, s[lv], s[lv + 1], s[lv + 2], s[lv + 3])[0]
        up = 1.0 - 2.0 * (s[7] * s[7] + s[8] * s[8]) if rigid else math.cos(s[6]) * math.cos(s[7])
        lift = g1 * up + fz_ext - g[4]
        dt = g[6]
        if holding and lift > 0.0 and on_ground:
            aux[A_HELD_SPEED] += lift / g[5] * dt
            aux[A_HELD_S] += dt
            if aux[A_HELD_SPEED] < g[2] and aux[A_HELD_S] < g[3]:
                lift = 0.0  # still stuck
            else:
                release = aux[A_HELD_SPEED]
                aux[A_HELD_SPEED] = aux[A_HELD_S] = 0.0
                aux[A_ON_GROUND] = 0.0
                s[0], s[1] = prev[0], prev[1]
                s[3] = s[4] = 0.0
                s[5] = release
                s[2] = release * dt
                _hold_attitude(rigid, s, prev)
                return
        elif lift <= 0.0:
            aux[A_HELD_SPEED] = aux[A_HELD_S] = 0.0
        if lift <= 0.0:
            aux[A_ON_GROUND] = 1.0
            s[0], s[1] = prev[0], prev[1]
            s[3] = s[4] = s[5] = 0.0
            _hold_attitude(rigid, s, prev)
        else:
            aux[A_ON_GROUND] = 0.0

    @njit(cache=True)
    def _truth(rigid, p, s, aux, tr):  # pragma: no cover - compiled
        """sim.plant.Plant.truth's numbers (the time and the on-ground flag beside them)."""
        for i in range(6):
            tr[i] = s[i]
        tr[6], tr[7], tr[8] = aux[A_ACCEL], aux[A_ACCEL + 1], aux[A_ACCEL + 2]
        lv = 13 if rigid else 12
        if rigid:
            w, x, y, z = s[6], s[7], s[8], s[9]
            tr[9], tr[10], tr[11], tr[12] = w, x, y, z
            tr[13] = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
            tr[14] = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
            tr[15] = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
            tr[16], tr[17], tr[18] = s[10], s[11], s[12]
        else:
            roll, pitch, yaw = s[6], s[7], s[8]
            cr, sr = math.cos(0.5 * roll), math.sin(0.5 * roll)
            cp, sp = math.cos(0.5 * pitch), math.sin(0.5 * pitch)
            cy, sy = math.cos(0.5 * yaw), math.sin(0.5 * yaw)
            tr[9] = cr * cp * cy + sr * sp * sy
            tr[10] = sr * cp * cy - cr * sp * sy
            tr[11] = cr * sp * cy + sr * cp * sy
            tr[12] = cr * cp * sy - sr * sp * cy
            tr[13], tr[14], tr[15] = roll, pitch, yaw
            dph, dth, dps = s[9], s[10], s[11]
            cph, sph, cth, sth = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch)
            tr[16] = dph - sth * dps
            tr[17] = cph * dth + sph * cth * dps
            tr[18] = -sph * dth + cph * cth * dps
        for i in range(4):
            tr[19 + i] = s[lv + i]
        g1, g2, g3, g4, _ = _rotor(p, s[lv], s[lv + 1], s[lv + 2], s[lv + 3])
        tr[23], tr[24], tr[25], tr[26] = g1, g2, g3, g4
        tr[27] = aux[A_ON_GROUND]

    @njit(cache=True)
    def plant_step(rigid, p, g, s, u, src, stages, wk, aux, tr):  # pragma: no cover - compiled
        """sim.plant.Plant.step from its state ``s`` (updated in place) with the inputs ``u``
        (:data:`U_SIZE`: the time, the command held...), and its truth after the step into ``tr``.
        ``g``: :data:`G_SIZE` constants; ``aux``: the running values (:data:`AUX_SIZE`); ``stages``:
        the three stage times' disturbance inputs, computed here from ``src`` when ``g[9]`` is set
        (else passed in); ``wk``: scratch, 8 rows of the state's size. Few arguments: a call's cost
        from Python is mostly its arguments' unboxing."""
        h = g[6]
        t = u[U_T]
        cmd = u[U_CMD:U_CMD + 4]
        has_ext = g[12] != 0.0
        lag = g[10] != 0.0
        inv_lag = g[11]
        lv = 13 if rigid else 12
        if g[8] != 0.0:
            for i in range(4):
                s[lv + i] = cmd[i]
        if has_ext and g[9] != 0.0:
            origin = aux[A_ORIGIN]
            turb = u[U_TURB:U_TURB + 3]
            has_turb = u[U_HAS_TURB] != 0.0
            _stage_inputs(p, src, t, origin, turb, has_turb, stages[0])
            _stage_inputs(p, src, t + 0.5 * h, origin, turb, has_turb, stages[1])
            _stage_inputs(p, src, t + h, origin, turb, has_turb, stages[2])
        v0x, v0y, v0z = s[3], s[4], s[5]
        out, w = wk[6], wk[7]
        rk4_step(rigid, p, s, cmd, t, h, stages, has_ext, lag, inv_lag, out, w, wk)
        if has_ext:
            for i in range(6):
                aux[A_WRENCH + i] = w[i]
            if stages[2, 9] != 0.0:
                aux[A_AIR], aux[A_AIR + 1], aux[A_AIR + 2] = stages[2, 6], stages[2, 7], stages[2, 8]
        if rigid:
            qw, qx, qy, qz = out[6], out[7], out[8], out[9]
            n = 1.0 / math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
            out[6], out[7], out[8], out[9] = qw * n, qx * n, qy * n, qz * n
        if g[0] != 0.0 and (out[2] <= 0.0 or aux[A_ON_GROUND] != 0.0):
            _apply_ground(rigid, p, g, out, s, aux[A_WRENCH + 2] if has_ext else 0.0, aux)
        for i in range(s.shape[0]):
            s[i] = out[i]
        aux[A_STARTED] = 0.0
        if aux[A_ORIGIN] != aux[A_ORIGIN] and aux[A_ON_GROUND] == 0.0 and s[2] > 0.0:
            aux[A_ORIGIN] = u[U_T_NEXT]
            aux[A_STARTED] = 1.0
        inv = g[7]
        aux[A_ACCEL] = (s[3] - v0x) * inv
        aux[A_ACCEL + 1] = (s[4] - v0y) * inv
        aux[A_ACCEL + 2] = (s[5] - v0z) * inv
        _truth(rigid, p, s, aux, tr)

    truth_of = _truth

    @njit(cache=True)
    def imu_sample(qw, qx, qy, qz, ax, ay, az, p, q, r, c, bias, normals, i, out):  # pragma: no cover
        """sim.sensors.Imu.sample's arithmetic, in its order: the truth's attitude (body FLU → world
        NWU), mean acceleration (world) and body rates in; ``out``: accelerometer (m/s²), gyroscope
        (rad/s) and magnetometer (gauss), body FRD. ``c``: gravity, the field (world NWU, 3), the
        noise's σ and walks (sa, sg, sm, wa, wg), the ranges (accel, gyro), noise on; ``bias``:
        accelerometer and gyroscope biases (FRD, updated); ``normals[i]``: this sample's 15 draws."""
        w, x, y, z = qw, qx, qy, qz
        r00, r01, r02 = 1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y)
        r10, r11, r12 = 2 * (x * y - w * z), 1 - 2 * (x * x + z * z), 2 * (y * z + w * x)
        r20, r21, r22 = 2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)
        az += c[0]
        mx, my, mz = c[1], c[2], c[3]
        out[0] = r00 * ax + r01 * ay + r02 * az
        out[1] = -(r10 * ax + r11 * ay + r12 * az)
        out[2] = -(r20 * ax + r21 * ay + r22 * az)
        out[3], out[4], out[5] = p, -q, -r
        out[6] = r00 * mx + r01 * my + r02 * mz
        out[7] = -(r10 * mx + r11 * my + r12 * mz)
        out[8] = -(r20 * mx + r21 * my + r22 * mz)
        if c[11] != 0.0:
            sa, sg, sm, wa, wg = c[4], c[5], c[6], c[7], c[8]
            for k in range(3):
                bias[k] += wa * normals[i, 9 + k]
                bias[3 + k] += wg * normals[i, 12 + k]
                out[k] += bias[k] + sa * normals[i, k]
                out[3 + k] += bias[3 + k] + sg * normals[i, 3 + k]
                out[6 + k] += sm * normals[i, 6 + k]
        # Python's min(max(v, -lim), lim), NaN included: max keeps v unless -lim > v, min unless lim < v.
        ra, rg = c[9], c[10]
        for k in range(3):
            v = out[k]
            v = -ra if -ra > v else v
            out[k] = ra if ra < v else v
            v = out[3 + k]
            v = -rg if -rg > v else v
            out[3 + k] = rg if rg < v else v
