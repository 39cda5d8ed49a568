"""Compiled kernels (numba) for the per-step arithmetic, each beside its pure-Python reference.

The reference is the class that calls the kernel (``FractionalIntegralBank`` for the
fractional memories); the tests hold each kernel to it. numba compiles ``@njit(cache=True)``
functions on first call and keeps them in its on-disk cache (``NUMBA_CACHE_DIR`` moves it), so
:func:`warmup` compiles or loads everything before a flight: never compile in the air. No
``fastmath``: the kernels keep IEEE semantics (the sums run in the same order as numpy's
``vecdot`` over a row only up to rounding: results agree to ~1e-16 relative, not bit for bit).
"""

from __future__ import annotations

import math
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

    @njit(cache=True, inline="always")
    def _advance_modes(y, a, b0, b1, fp, fn, flush):  # pragma: no cover - compiled
        """One channel's modes one step on, ``y ← a y + b0 f_prev + b1 f`` (rows of the bank's
        arrays); ``flush``: take subnormal-bound modes to zero (see the reference)."""
        for j in range(y.shape[0]):
            v = a[j] * y[j] + b0[j] * fp + b1[j] * fn
            if flush:
                v = (v + 1e-100) - 1e-100
            y[j] = v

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
                _advance_modes(y[c], a[c], b0[c], b1[c], fp, fn, flush)
            f_prev[c] = fn


# -- the cascade (FTFOSMC, FOSMC or BSMC), one fused step ----------------------------------------
# Layouts shared by the kernel and controller.cascade (the one place they are written down).
#: Inputs: position (3), velocity (3), Euler (3), body rates (3), reference position, velocity,
#: acceleration (3 each), yaw, yaw rate, yaw acceleration, world acceleration (3), has-acceleration.
IN_SIZE = 28
#: Outputs: thrust, moments (3), levels (4), achieved (4), attitude ref (3), attitude rate ref (3),
#: sliding (6), errors (6), virtual acceleration (3).
OUT_SIZE = 33
#: State: per law (position 0, attitude 1) at 24·law: bank steps, bank started, de_prev valid,
#: de_prev (3), sat_hi (3), sat_lo (3), f_prev (12); then the filter (x, ẋ per channel, valid) at
#: 48, the last levels (4) at 53, the last thrust at 57, landed at 58, the disturbance observer's
#: D̂x, D̂y, 0 (D̂z, never set: the slice is the law's D̂ input) at 59, the last period's achieved
#: collective (N, written by the caller) at 62.
STATE_SIZE = 63
ST_PER_LAW, ST_DIFF_VALID = 24, 2  # a law's block, and its 'de_prev valid' flag within it
ST_FILTER, ST_LEVELS, ST_THRUST, ST_LANDED, ST_DOB, ST_APPLIED = 48, 53, 57, 58, 59, 62
#: What :func:`cascade_step` answers.
STEP_OK, STEP_REFUSED, STEP_LANDED = 0, 1, 2
#: Parameters (controller.cascade.CascadeController._kernel_params writes them): at 0, per law and
#: axis, δ1 δ2 δ3 δ4 p1 p2 p3 p4 γ λ clip ε (72); at 72: 1/dt, mass, g, tan(max tilt), the two Γz
#: floors, the thrust ceiling, j1…j11, 1/I (3), the position and moment limits (4 × 3), the filter's
#: a11 a12 a21 a22 b1 b2 ω² 2ω, linear actuator flag, top speed, rotor spins (4); at 113, the
#: mixer: inverse and allocation (16 each, row-major), thrust min/max, kf, command min/max.
P_GAINS = 0
GAINS_PER_AXIS = 12
GAINS_PER_LAW = 3 * GAINS_PER_AXIS
P_SCALARS = 2 * GAINS_PER_LAW
P_MASS = P_SCALARS + 1  # the mass Eq. 3's collective is computed for (CascadeController.set_hover_thrust)
P_MOMENT_LO, P_MOMENT_HI = P_SCALARS + 27, P_SCALARS + 30  # the attitude law's moment limits (3 each)
P_LAND = P_SCALARS + 84  # land_height_m
P_DOB_GAIN = P_LAND + 1  # the disturbance observer's gain per period (0: off)
P_MEASURED_ACCEL = P_LAND + 2  # 1: the position law's ë from the measured acceleration
P_ZEROS = P_LAND + 3  # three zeros: the attitude law's D̂ (no allocation per step)
P_LAW = P_LAND + 6  # which law: LAW_KINDS' index
P_DT = P_LAND + 7  # the period (s): FOSMC differences ė over it by division, as its reference does
P_SIZE = P_LAND + 8
#: The laws the fused step runs, by P_LAW. Per law and axis at P_GAINS + GAINS_PER_LAW·law +
#: GAINS_PER_AXIS·axis: FTFOSMC δ1 δ2 δ3 δ4 p1 p2 p3 p4 γ λ clip ε; FOSMC λp λ k η ε; BSMC c1 k η ε
#: (ε: the switching term's boundary layer, controller.laws).
LAW_KINDS = ("ftfosmc", "fosmc", "bsmc")
#: The bank coefficients per law (a, b0, b1, wa: law × channel × node; local_prev, local_now:
#: law × channel) are the laws' own FractionalIntegralBank arrays, stacked.


if njit is not None:

    @njit(cache=True, inline="always")
    def _bank_base(law, st, y, wa, lp, c):  # pragma: no cover - compiled
        """A law's bank, channel ``c``: this step's output less its local term
        (FractionalIntegralBank.predict), the previous input at st[24·law + 12 + c]."""
        acc = 0.0
        for j in range(y.shape[2]):
            acc += y[law, c, j] * wa[law, c, j]
        return acc + lp[law, c] * st[24 * law + 12 + c]

    @njit(cache=True, inline="always")
    def _bank_commit(law, st, y, a, b0, b1, f, channels, started):  # pragma: no cover - compiled
        """A law's bank takes this step's inputs ``f`` (FractionalIntegralBank.commit; its flush
        every 8th step): the step counter, the modes, the previous inputs and the started flag in st."""
        s0 = 24 * law
        steps = st[s0] + 1.0
        st[s0] = steps
        do_flush = int(steps) % 8 == 0
        for c in range(channels):
            fp, fn = st[s0 + 12 + c], f[c]
            if not started:
                for j in range(y.shape[2]):
                    y[law, c, j] = 0.0
            else:
                _advance_modes(y[law, c], a[law, c], b0[law, c], b1[law, c], fp, fn, do_flush)
            st[s0 + 12 + c] = fn
        st[s0 + 1] = 1.0

    @njit(cache=True, inline="always")
    def _relay(s, eps):  # pragma: no cover - compiled
        """controller.laws.relay_array for one value."""
        if abs(s) < eps:
            return s / eps
        return 1.0 if s > 0.0 else (-1.0 if s < 0.0 else 0.0)

    @njit(cache=True)
    def _law_step(law, p, st, y, a, b0, b1, wa, lp, ln, e, de, qdd, fk, dh, bb, lo, hi, dde, use_dde, u, sig):
        """FtfosmcLaw.step for three axes (the reference: controller.laws), its bank inline."""
        s0 = 24 * law
        started = st[s0 + 1] != 0.0
        base = np.zeros(12)
        lnow = np.zeros(12)
        if started:
            for c in range(12):
                base[c] = _bank_base(law, st, y, wa, lp, c)
                lnow[c] = ln[law, c]
        prev_ok = st[s0 + 2] != 0.0
        f = np.empty(12)
        new_hi = np.zeros(3)
        new_lo = np.zeros(3)
        g0 = P_GAINS + GAINS_PER_LAW * law
        for i in range(3):
            gi = g0 + GAINS_PER_AXIS * i
            d1, d2, d3, d4 = p[gi], p[gi + 1], p[gi + 2], p[gi + 3]
            p1, p2, p3, p4 = p[gi + 4], p[gi + 5], p[gi + 6], p[gi + 7]
            gm, lm, clip, eps = p[gi + 8], p[gi + 9], p[gi + 10], p[gi + 11]
            ei, dei = e[i], de[i]
            if use_dde:
                ddei = dde[i]
            elif prev_ok:
                ddei = (dei - st[s0 + 3 + i]) * p[P_SCALARS]
            else:
                ddei = 0.0
            ae = abs(ei)
            sh = math.copysign(d1 * ae**p1 + d2 * ae**p2, ei)
            sgm = base[i] + lnow[i] * sh + gm * (base[3 + i] + lnow[3 + i] * dei) + base[6 + i] + lnow[6 + i] * ddei
            if sgm != 0.0:
                aa = abs(sgm)
                a3 = aa if aa < clip else clip
                rl = lm if aa >= eps else lm * aa / eps
                sw = math.copysign(d3 * a3**p3 + d4 * aa**p4 + rl, sgm)
            else:
                sw = 0.0
            if st[s0 + 6 + i] != 0.0 and sw < 0.0:
                sw = 0.0
            elif st[s0 + 9 + i] != 0.0 and sw > 0.0:
                sw = 0.0
            isw = base[9 + i] + lnow[9 + i] * sw
            ui = (-sh - gm * dei - fk[i] - dh[i] + qdd[i] - isw) / bb[i]
            if ui > hi[i]:
                new_hi[i] = 1.0
                ui = hi[i]
            elif ui < lo[i]:
                new_lo[i] = 1.0
                ui = lo[i]
            u[i] = ui
            sig[i] = sgm
            f[i] = sh
            f[3 + i] = dei
            f[6 + i] = ddei
            f[9 + i] = sw
        for i in range(3):
            st[s0 + 3 + i] = de[i]
            st[s0 + 6 + i] = new_hi[i]
            st[s0 + 9 + i] = new_lo[i]
        st[s0 + 2] = 1.0
        _bank_commit(law, st, y, a, b0, b1, f, 12, started)

    @njit(cache=True)
    def _fosmc_step(law, p, st, y, a, b0, b1, wa, lp, ln, e, de, qdd, fk, dh, bb, lo, hi, dde, use_dde, u, sig):
        """FosmcLaw.step for three axes (the reference: controller.laws): its bank's six channels
        (ė, ë; order 1−α) stepped inline, output then commit, as FractionalIntegralBank.step."""
        s0 = 24 * law
        started = st[s0 + 1] != 0.0
        prev_ok = st[s0 + 2] != 0.0
        f = np.empty(6)
        for i in range(3):
            f[i] = de[i]
            if use_dde:
                f[3 + i] = dde[i]
            elif prev_ok:
                f[3 + i] = (de[i] - st[s0 + 3 + i]) / p[P_DT]
            else:
                f[3 + i] = 0.0
        d = np.zeros(6)
        if started:
            for c in range(6):
                d[c] = _bank_base(law, st, y, wa, lp, c) + ln[law, c] * f[c]
        g0 = P_GAINS + GAINS_PER_LAW * law
        for i in range(3):
            gi = g0 + GAINS_PER_AXIS * i
            lam_p, lam, kk, eta, eps = p[gi], p[gi + 1], p[gi + 2], p[gi + 3], p[gi + 4]
            dei = de[i]
            s = dei + lam_p * e[i] + lam * d[i]
            sgn = _relay(s, eps)
            bu = -fk[i] - dh[i] + qdd[i] - lam_p * dei - lam * d[3 + i] - kk * s - eta * sgn
            ui = bu / bb[i]
            u[i] = min(max(ui, lo[i]), hi[i])
            sig[i] = s
        for i in range(3):
            st[s0 + 3 + i] = de[i]
        st[s0 + 2] = 1.0
        _bank_commit(law, st, y, a, b0, b1, f, 6, started)

    @njit(cache=True)
    def _bsmc_step(law, p, e, de, qdd, fk, dh, bb, lo, hi, u, sig):
        """BsmcLaw.step for three axes (the reference: controller.laws): no memory."""
        g0 = P_GAINS + GAINS_PER_LAW * law
        for i in range(3):
            gi = g0 + GAINS_PER_AXIS * i
            c1, kk, eta, eps = p[gi], p[gi + 1], p[gi + 2], p[gi + 3]
            e1 = -e[i]
            s = de[i] - c1 * e1
            sgn = _relay(s, eps)
            bu = -fk[i] - dh[i] + qdd[i] - c1 * de[i] + e1 - kk * s - eta * sgn
            ui = bu / bb[i]
            u[i] = min(max(ui, lo[i]), hi[i])
            sig[i] = s

    @njit(cache=True)
    def _law(law, p, st, y, a, b0, b1, wa, lp, ln, e, de, qdd, fk, dh, bb, lo, hi, dde, use_dde, u, sig):
        kind = int(p[P_LAW])
        if kind == 0:
            _law_step(law, p, st, y, a, b0, b1, wa, lp, ln, e, de, qdd, fk, dh, bb, lo, hi, dde, use_dde, u, sig)
        elif kind == 1:
            _fosmc_step(law, p, st, y, a, b0, b1, wa, lp, ln, e, de, qdd, fk, dh, bb, lo, hi, dde, use_dde, u, sig)
        else:
            _bsmc_step(law, p, e, de, qdd, fk, dh, bb, lo, hi, u, sig)

    @njit(cache=True)
    def cascade_step(p, st, y, a, b0, b1, wa, lp, ln, x, out):  # pragma: no cover - compiled
        """CascadeController.step (the reference: controller.cascade), its law by P_LAW: STEP_REFUSED for a
        non-finite input or a pitch at ±90° (nothing changed), STEP_LANDED when the land detector
        holds (the laws reset), else STEP_OK with ``out`` (OUT_SIZE) written."""
        n_in = 27 if x[27] != 0.0 else 24
        for i in range(n_in):
            if not math.isfinite(x[i]):
                return STEP_REFUSED
        if abs(x[7]) >= 0.5 * math.pi - 1e-6:
            return STEP_REFUSED
        h = p[P_LAND]
        if x[14] <= h and x[17] <= 1e-9 and (st[ST_LANDED] != 0.0 or (x[2] <= h and abs(x[5]) < 0.3)):
            if st[ST_LANDED] == 0.0:
                st[:ST_LEVELS] = 0.0
                st[ST_DOB] = 0.0
                st[ST_DOB + 1] = 0.0
                y[:] = 0.0
                st[ST_LANDED] = 1.0
            return STEP_LANDED
        st[ST_LANDED] = 0.0
        k = P_SCALARS
        mass, g, tan_tilt = p[P_MASS], p[k + 2], p[k + 3]
        gz_floor, gz_tilt_floor, thrust_max = p[k + 4], p[k + 5], p[k + 6]
        j = p[k + 7 : k + 18]
        px, py, pz, vx, vy, vz = x[0], x[1], x[2], x[3], x[4], x[5]
        phi, theta, psi = x[6], x[7], x[8]
        pr, qr, rr = x[9], x[10], x[11]
        has_acc = x[27] != 0.0
        e_pos = np.array([px - x[12], py - x[13], pz - x[14]])
        de_pos = np.array([vx - x[15], vy - x[16], vz - x[17]])
        ad = np.array([x[18], x[19], x[20]])
        f_pos = np.array([j[8] * vx, j[9] * vy, j[10] * vz])
        dde = np.array([x[24] - x[18], x[25] - x[19], x[26] - x[20]])
        b_pos = np.ones(3)
        pos_lo, pos_hi = p[k + 21 : k + 24], p[k + 24 : k + 27]
        mom_lo, mom_hi = p[P_MOMENT_LO : P_MOMENT_LO + 3], p[P_MOMENT_HI : P_MOMENT_HI + 3]
        # The disturbance observer (CascadeController._observe_disturbance).
        kd = p[P_DOB_GAIN]
        if has_acc and kd > 0.0:
            cph, sph, sth = math.cos(phi), math.sin(phi), math.sin(theta)
            cps, sps = math.cos(psi), math.sin(psi)
            a_t = st[ST_APPLIED] / mass
            st[ST_DOB] += kd * (x[24] - a_t * (cph * sth * cps + sph * sps) - j[8] * vx - st[ST_DOB])
            st[ST_DOB + 1] += kd * (x[25] - a_t * (cph * sth * sps - sph * cps) - j[9] * vy - st[ST_DOB + 1])
        d_hat = st[ST_DOB : ST_DOB + 3]
        u = np.empty(3)
        sig_pos = np.empty(3)
        use_dde = has_acc and p[P_MEASURED_ACCEL] != 0.0
        _law(0, p, st, y, a, b0, b1, wa, lp, ln, e_pos, de_pos, ad, f_pos, d_hat, b_pos, pos_lo, pos_hi, dde,
                  use_dde, u, sig_pos)
        gx, gy, gz = u[0], u[1], u[2]
        gz_g = max(gz + g, gz_floor)
        gz_t = max(gz_g, gz_tilt_floor)
        horizontal = math.hypot(gx, gy)
        room = tan_tilt * gz_t
        if horizontal > room:
            scale = room / horizontal
            if gx > 0:
                st[6] = 1.0
            if gy > 0:
                st[7] = 1.0
            if gx < 0:
                st[9] = 1.0
            if gy < 0:
                st[10] = 1.0
            gx, gy = gx * scale, gy * scale
        psi_d = x[21]
        cpsi, spsi = math.cos(psi_d), math.sin(psi_d)
        thrust = mass * math.sqrt(gx * gx + gy * gy + gz_g * gz_g)
        theta_d = math.atan((gx * cpsi + gy * spsi) / gz_t)
        phi_d = math.atan(math.cos(theta_d) * (gx * spsi - gy * cpsi) / gz_t)
        thrust = min(max(thrust, 0.0), thrust_max)
        st[ST_THRUST] = thrust
        # The attitude reference filter (SecondOrderFilter), started at the vehicle's attitude.
        f0 = ST_FILTER
        if st[f0 + 4] == 0.0:
            st[f0], st[f0 + 1], st[f0 + 2], st[f0 + 3] = phi, 0.0, theta, 0.0
            st[f0 + 4] = 1.0
        a11, a12, a21, a22, fb1, fb2, w2, w2x = p[k + 33], p[k + 34], p[k + 35], p[k + 36], p[k + 37], p[k + 38], \
            p[k + 39], p[k + 40]
        refs = np.empty(6)
        for c in range(2):
            ui = phi_d if c == 0 else theta_d
            xf, dxf = st[f0 + 2 * c], st[f0 + 2 * c + 1]
            xf, dxf = a11 * xf + a12 * dxf + fb1 * ui, a21 * xf + a22 * dxf + fb2 * ui
            st[f0 + 2 * c], st[f0 + 2 * c + 1] = xf, dxf
            refs[c], refs[2 + c], refs[4 + c] = xf, dxf, w2 * (ui - xf) - w2x * dxf
        phi_r, theta_r, dphi_r, dtheta_r, ddphi_r, ddtheta_r = refs[0], refs[1], refs[2], refs[3], refs[4], refs[5]
        # Euler rates (controller.cascade.euler_rates).
        cph, sph, cth, tth = math.cos(phi), math.sin(phi), math.cos(theta), math.tan(theta)
        dph = pr + sph * tth * qr + cph * tth * rr
        dth = cph * qr - sph * rr
        dps = (sph * qr + cph * rr) / cth
        lv = st[ST_LEVELS : ST_LEVELS + 4]
        om = 0.0
        linear = p[k + 41] != 0.0
        for i in range(4):
            spin = p[k + 43 + i]
            if linear:
                om += spin * (p[k + 42] * math.sqrt(max(lv[i], 0.0)))
            else:
                om += spin * lv[i]
        f_att = np.array([j[0] * dth * dps + j[1] * om * dth + j[2] * dph,
                          j[3] * dph * dps + j[4] * om * dph + j[5] * dth,
                          j[6] * dph * dth + j[7] * dps])
        e_yaw = (psi - psi_d + math.pi) % (2 * math.pi) - math.pi
        e_att = np.array([phi - phi_r, theta - theta_r, e_yaw])
        de_att = np.array([dph - dphi_r, dth - dtheta_r, dps - x[22]])
        dd_ref = np.array([ddphi_r, ddtheta_r, x[23]])
        b_att = p[k + 18 : k + 21]
        mom = np.empty(3)
        sig_att = np.empty(3)
        _law(1, p, st, y, a, b0, b1, wa, lp, ln, e_att, de_att, dd_ref, f_att, p[P_ZEROS : P_ZEROS + 3], b_att,
                  mom_lo, mom_hi, dde, False, mom, sig_att)
        _mix(p, thrust, mom, st, out)
        out[0] = thrust
        out[1], out[2], out[3] = mom[0], mom[1], mom[2]
        out[12], out[13], out[14] = phi_r, theta_r, psi_d
        out[15], out[16], out[17] = dphi_r, dtheta_r, x[22]
        for i in range(3):
            out[18 + i] = sig_pos[i]
            out[21 + i] = sig_att[i]
            out[24 + i] = e_pos[i]
            out[27 + i] = e_att[i]
        out[30], out[31], out[32] = gx, gy, gz
        return STEP_OK

    @njit(cache=True)
    def _mix(p, thrust_n, m, st, out):
        """Mixer.mix (the reference: controller.mixer): levels at out[4:8], achieved at out[8:12]."""
        k = P_SCALARS + 47
        inv = p[k : k + 16]
        alloc = p[k + 16 : k + 32]
        t_min, t_max, kf, c_lo, c_hi = p[k + 32], p[k + 33], p[k + 34], p[k + 35], p[k + 36]
        linear = p[P_SCALARS + 41] != 0.0
        rp = np.empty(4)
        yaw = np.empty(4)
        for r in range(4):
            rp[r] = inv[4 * r + 1] * m[0] + inv[4 * r + 2] * m[1]
            yaw[r] = inv[4 * r + 3] * m[2]
        span = t_max - t_min
        spread = rp.max() - rp.min()
        if spread > span:
            kk = span / spread
            for r in range(4):
                rp[r] = rp[r] * kk
        collective = thrust_n / 4.0
        shift_lo = t_min - rp.min()
        shift_hi = t_max - rp.max()
        if collective < shift_lo:
            collective = shift_lo
        elif collective > shift_hi:
            collective = shift_hi
        f = 1.0
        for r in range(4):
            if yaw[r] > 0.0:
                f = min(f, (t_max - collective - rp[r]) / yaw[r])
            elif yaw[r] < 0.0:
                f = min(f, (t_min - collective - rp[r]) / yaw[r])
        f = max(f, 0.0)
        diff = np.empty(4)
        for r in range(4):
            diff[r] = rp[r] + f * yaw[r]
        th = np.empty(4)
        for r in range(4):
            th[r] = min(max(collective + diff[r], t_min), t_max)
            if linear:
                lev = min(max(th[r] / kf, c_lo), c_hi)
            else:
                lev = min(max(math.sqrt(th[r] / kf), c_lo), c_hi)
            out[4 + r] = lev
            st[ST_LEVELS + r] = lev
        for r in range(4):
            out[8 + r] = alloc[4 * r] * th[0] + alloc[4 * r + 1] * th[1] + alloc[4 * r + 2] * th[2] + \
                alloc[4 * r + 3] * th[3]


_WARM: dict = {}


if njit is not None:

    @njit(cache=True)
    def bank_step(y, a, b0, b1, wa, local_prev, local_now, f_prev, f, started, flush, out):  # pragma: no cover
        """``FractionalIntegralBank.step`` in one call: this step's output (``predict`` plus the local
        term; 0 for a channel at its first sample), then ``commit``."""
        channels, nodes = y.shape
        for c in range(channels):
            fp, fn = f_prev[c], f[c]
            if not started[c]:
                out[c] = 0.0
                for j in range(nodes):
                    y[c, j] = 0.0
                started[c] = True
            else:
                acc = 0.0
                for j in range(nodes):
                    acc += y[c, j] * wa[c, j]
                out[c] = acc + local_prev[c] * fp + local_now[c] * fn
                _advance_modes(y[c], a[c], b0[c], b1[c], fp, fn, flush)
            f_prev[c] = fn


def warmup() -> dict:
    """Compile (or load from the cache) the bank kernels and run each once, the first time in a
    process: seconds spent, by kernel (empty later, or without numba). The fused cascade step is
    warmed by each numba :class:`controller.cascade.CascadeController` as it is built (it needs a
    real parameter set): nothing compiles in flight."""
    if njit is None or _WARM:
        return {}
    y = np.zeros((2, 3))
    w = np.ones((2, 3))
    v = np.ones(2)
    started = np.zeros(2, dtype=np.bool_)
    t0 = time.perf_counter()
    bank_commit(y, w, w, w, v.copy(), v, started, True)
    _WARM["bank_commit"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    bank_predict(y, w, v, v, started, np.empty(2))
    _WARM["bank_predict"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    bank_step(y, w, w, w, w, v, v, v.copy(), v, started, False, np.empty(2))
    _WARM["bank_step"] = time.perf_counter() - t0
    return dict(_WARM)
