"""Error-state Kalman filter (ESKF) for a GPS-aided multirotor: the default estimator.

Nominal state (controller frame: world NWU z-up, body FLU): position p, velocity v,
attitude q (body → world), gyro bias b. Error state, 12 values:
``δx = [δp, δv, δθ, δb]`` with ``R_true = R (I + [δθ]×)`` (body-frame attitude error).

Propagation, on every IMU sample (nominal, plain floats)::

    ω = ω_m − b,   a = R f_m + g,   p += v dt + ½ a dt²,   v += a dt,   q ← q ⊗ exp(ω dt)

and on batches of ``covariance_batch`` samples (covariance, numpy; 5 → 200 Hz at a 1 kHz
IMU, as PX4's EKF2 downsamples)::

    Φ = I + F Δt,   F = [[0, I, 0, 0], [0, 0, −R[f]×, 0], [0, 0, −[ω]×, −I], [0, 0, 0, 0]]
    P ← Φ P Φᵀ + Q,  Q = diag(0, σa² Δt, σg² Δt, σb² Δt)

Why this over the complementary filter (:class:`controller.estimator.MahonyEstimator`,
kept as ``--estimator mahony``): on a multirotor the accelerometer sees thrust, not
gravity, so tilt and gyro bias are observable only through the GPS velocity. The ESKF
uses that coupling (``δv̇ = −R[f]× δθ``) with consistent gains, so the bias converges and
the innovation gates mean something; the complementary filter needs hand-tuned gains
that trade manoeuvre-induced tilt error against bias convergence.

Measurements (scalar or 3-vector, each with a χ² gate at ``gate_sigma``): GPS position
and velocity (``H`` selects δp or δv), barometric altitude (δp_z), and the magnetometer
heading (``H = [0, 0, R₂, 0]``: a body error δθ changes the yaw by ``(R δθ)_z``).

GPS delay: the innovation is formed against the nominal state buffered at the fix's time
of validity; the gain uses the current covariance and the correction is applied now
(errors in p and v change little over a 50–200 ms delay; the same approximation as
most flight-stack EKFs without a full delayed-horizon filter).

Output predictor: the controller is not given the filter's state, whose position and
velocity step at every GPS correction, but an output state propagated with the same IMU
acceleration and pulled towards the filter with time constant ``output_tau_s`` (0.25 s),
as PX4's EKF2 output observer does. Without it, RTK-grade GPS noise alone (2 cm, 2 cm/s
at 10 Hz) steps the outer loop's tilt demand at 10 Hz, the attitude reference filter
turns the steps into acceleration spikes, and the vehicle crashes (measured).

Gate lock-out: if GPS position is rejected for ``gps_reset_s`` in a row, the filter
resets position and velocity to GPS and widens their covariance (counted as
``gps_resets``), so one bad stretch cannot lock the estimate out forever.
"""

from __future__ import annotations

import math

import numpy as np

from controller.cascade import StateEstimate
from controller.estimator import EstimatorConfig, SampleFrontEnd

#: m/s²/√Hz. The velocity propagation errs by more than the accelerometer's white noise:
#: attitude error × g, vibration, accelerometer bias (not a state here).
ACCEL_PROCESS_NOISE_FLOOR = 0.05


class EskfEstimator(SampleFrontEnd):
    def __init__(self, config: EstimatorConfig | None = None, *, gyro_noise_density: float = 1e-4,
                 gyro_bias_random_walk: float = 2e-5, accel_noise_density: float = 2e-3,
                 covariance_batch: int = 5, gps_reset_s: float = 2.0, output_tau_s: float = 0.25) -> None:  # fmt: skip
        super().__init__(config)
        self.health.gated["mag"] = 0
        self.health.fused["mag"] = 0
        self.health.fused["gps_resets"] = 0
        self.p = [0.0, 0.0, 0.0]
        self.v = [0.0, 0.0, 0.0]
        self.p_out = [0.0, 0.0, 0.0]  # output predictor (what the controller sees)
        self.v_out = [0.0, 0.0, 0.0]
        self._output_tau_s = output_tau_s
        self.q = (1.0, 0.0, 0.0, 0.0)
        self.bias = [0.0, 0.0, 0.0]
        self.rate = (0.0, 0.0, 0.0)
        self.accel = (0.0, 0.0, 0.0)  # world acceleration from the last IMU sample
        # Process noise: accelerometer white noise inflated for unmodelled effects (vibration, accel bias).
        self._qa = max(accel_noise_density, ACCEL_PROCESS_NOISE_FLOOR) ** 2
        self._qg = max(gyro_noise_density, 1e-5) ** 2
        self._qb = max(gyro_bias_random_walk, 1e-6) ** 2
        self.P = np.diag([1.0] * 3 + [0.25] * 3 + [0.05**2] * 3 + [0.02**2] * 3)
        self._batch = covariance_batch
        # A real-time loop sets this: the covariance step (numpy, every ``covariance_batch``-th
        # sample) then waits for :meth:`finish_cycle`, called once the setpoint is out, and the
        # estimate is bit-for-bit the same (the step reads nothing the controller changes; a
        # sample with a magnetometer fusion, which needs P, still propagates at once).
        self.defer_covariance = False
        self._covariance_due = False
        self._acc_f = [0.0, 0.0, 0.0]
        self._acc_w = [0.0, 0.0, 0.0]
        self._acc_dt = 0.0
        self._acc_n = 0
        # Without a heading source, yaw and the yaw gyro bias are unobservable in a hover: GPS
        # innovations reach them only through covariance noise, and they wander (measured: 1.3x
        # the drift of the bias alone, the bias estimate ending on the wrong side). Both are
        # then inhibited, as EKF2 does for unobservable states: yaw is dead-reckoned on the
        # gyro. The price: no GPS yaw alignment in manoeuvres without a magnetometer.
        self._inhibited = [8, 11] if self._mag_ref_heading is None else []
        self._gps_rejected_since: float | None = None
        self._gps_reset_s = gps_reset_s

    def _rotation(self):
        w, x, y, z = self.q
        return (
            (1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)),
            (2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)),
            (2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)),
        )

    # -- IMU ----------------------------------------------------------------------------
    def finish_cycle(self) -> None:
        """The covariance step deferred by :attr:`defer_covariance`: run it now (idempotent)."""
        if self._covariance_due:
            self._covariance_due = False
            self._propagate_covariance()

    def update_imu(self, sample) -> bool:
        self.finish_cycle()
        begun = self._begin_imu(sample)
        if begun is None:
            return False
        t, dt, (fx, fy, fz), (gx, gy, gz), mag = begun
        if dt is None:
            self._remember(t)
            return True
        b = self.bias
        wx, wy, wz = gx - b[0], gy - b[1], gz - b[2]
        (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = self._rotation()
        g = self.cfg.gravity_m_s2
        ax = r00 * fx + r01 * fy + r02 * fz
        ay = r10 * fx + r11 * fy + r12 * fz
        az = r20 * fx + r21 * fy + r22 * fz - g
        p, v = self.p, self.v
        hdt2 = 0.5 * dt * dt
        p[0] += v[0] * dt + ax * hdt2
        p[1] += v[1] * dt + ay * hdt2
        p[2] += v[2] * dt + az * hdt2
        v[0] += ax * dt
        v[1] += ay * dt
        v[2] += az * dt
        self._rotate_body(wx * dt, wy * dt, wz * dt)
        self.rate = (wx, wy, wz)
        self.accel = (ax, ay, az)
        po, vo = self.p_out, self.v_out
        k = min(dt / self._output_tau_s, 1.0) if self._output_tau_s > 0 else 1.0
        for i, a_i in enumerate((ax, ay, az)):
            po[i] += vo[i] * dt + a_i * hdt2
            vo[i] += a_i * dt
            vo[i] += k * (v[i] - vo[i])
            po[i] += k * (p[i] - po[i])
        af, aw = self._acc_f, self._acc_w
        af[0] += fx * dt
        af[1] += fy * dt
        af[2] += fz * dt
        aw[0] += wx * dt
        aw[1] += wy * dt
        aw[2] += wz * dt
        self._acc_dt += dt
        self._acc_n += 1
        if self._acc_n >= self._batch:
            mag_now = mag is not None and not self.health.fused["imu"] % 20  # _fuse_mag's decimation
            if self.defer_covariance and not mag_now:
                self._covariance_due = True  # the controller reads none of P: do it after the setpoint
            else:
                self._propagate_covariance()
        if mag is not None:
            self._fuse_mag(mag)
        self._remember(t)
        return True

    def _rotate_body(self, rx, ry, rz) -> None:
        """q ← q ⊗ exp(r), r a body-frame rotation vector (rad)."""
        ang = math.sqrt(rx * rx + ry * ry + rz * rz)
        if ang > 1e-12:
            s = math.sin(0.5 * ang) / ang
            dw, dx, dy, dz = math.cos(0.5 * ang), rx * s, ry * s, rz * s
        else:
            dw, dx, dy, dz = 1.0, 0.5 * rx, 0.5 * ry, 0.5 * rz
        w, x, y, z = self.q
        w, x, y, z = (w * dw - x * dx - y * dy - z * dz, w * dx + x * dw + y * dz - z * dy,
                      w * dy - x * dz + y * dw + z * dx, w * dz + x * dy - y * dx + z * dw)  # fmt: skip
        n = 1.0 / math.sqrt(w * w + x * x + y * y + z * z)
        self.q = (w * n, x * n, y * n, z * n)

    def _propagate_covariance(self) -> None:
        dt = self._acc_dt
        f = np.array(self._acc_f) / dt
        w = np.array(self._acc_w) / dt
        self._acc_f = [0.0, 0.0, 0.0]
        self._acc_w = [0.0, 0.0, 0.0]
        self._acc_dt = 0.0
        self._acc_n = 0
        r = np.array(self._rotation())
        phi = np.eye(12)
        phi[0:3, 3:6] = np.eye(3) * dt
        fx = np.array([[0.0, -f[2], f[1]], [f[2], 0.0, -f[0]], [-f[1], f[0], 0.0]])
        wx = np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])
        phi[3:6, 6:9] = -r @ fx * dt
        phi[6:9, 6:9] = np.eye(3) - wx * dt
        phi[6:9, 9:12] = -np.eye(3) * dt
        P = phi @ self.P @ phi.T
        idx = np.arange(3)
        P[3 + idx, 3 + idx] += self._qa * dt
        P[6 + idx, 6 + idx] += self._qg * dt
        P[9 + idx, 9 + idx] += self._qb * dt
        self.P = 0.5 * (P + P.T)

    def _snapshot(self):
        return (tuple(self.p), tuple(self.v))

    # -- corrections --------------------------------------------------------------------
    def _correct(self, rows: list[int], innovation: np.ndarray, r_diag: np.ndarray, gate_key: str,
                 h_rows: np.ndarray | None = None) -> bool:  # fmt: skip
        """Kalman update with H selecting ``rows`` of δx (or explicit ``h_rows``); χ² gated."""
        P = self.P
        if h_rows is None:
            ph = P[:, rows]
            s = P[np.ix_(rows, rows)] + np.diag(r_diag)
        else:
            ph = P @ h_rows.T
            s = h_rows @ ph + np.diag(r_diag)
        s_inv = np.linalg.inv(s)
        if float(innovation @ s_inv @ innovation) > self.cfg.gate_sigma**2 * len(innovation):
            self.health.gated[gate_key] = self.health.gated.get(gate_key, 0) + 1
            return False
        k = ph @ s_inv
        if self._inhibited:
            k[self._inhibited, :] = 0.0  # states no measurement here can observe: not learned
        dx = k @ innovation
        self.P = P - k @ ph.T
        self.P = 0.5 * (self.P + self.P.T)
        self._inject(dx)
        return True

    def _inject(self, dx) -> None:
        for i in (0, 1, 2):
            self.p[i] += float(dx[i])
            self.v[i] += float(dx[3 + i])
            self.bias[i] += float(dx[9 + i])
        self._rotate_body(float(dx[6]), float(dx[7]), float(dx[8]))

    def _fuse_mag(self, mag) -> None:
        # Fused at 50 Hz (every 20th sample; update_imu knows this too) with a 0.05 rad (3 deg)
        # heading noise: the field is disturbed near motors.
        if self.health.fused["imu"] % 20:
            return
        mx, my, mz = mag
        (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = self._rotation()
        hx = r00 * mx + r01 * my + r02 * mz
        hy = r10 * mx + r11 * my + r12 * mz
        if hx * hx + hy * hy < 1e-8:
            return
        innov = (self._mag_ref_heading - math.atan2(hy, hx) + math.pi) % (2 * math.pi) - math.pi
        h = np.zeros((1, 12))
        h[0, 6:9] = (r20, r21, r22)
        if self._correct([], np.array([innov]), np.array([0.05**2]), "mag", h_rows=h):
            self.health.fused["mag"] += 1

    def position_z(self) -> float:
        return self.p[2]

    def _fuse_gps(self, t: float, local, vel) -> bool:
        pos = np.array(local)
        vel_nwu = np.array(vel)
        past = self._state_at(t)
        p_then, v_then = past[1] if past else (self.p, self.v)
        cfg = self.cfg
        sh, sv = cfg.gps_pos_sigma_m
        ok_p = self._correct([0, 1, 2], pos - np.array(p_then), np.array([sh * sh, sh * sh, sv * sv]), "gps_position")
        # The velocity innovation against the state at validity, corrected by what the position fix just did.
        ok_v = self._correct([3, 4, 5], vel_nwu - np.array(v_then), np.full(3, cfg.gps_vel_sigma_m_s**2),
                             "gps_velocity")  # fmt: skip
        if ok_p:
            self._gps_rejected_since = None
        else:
            if self._gps_rejected_since is None:
                self._gps_rejected_since = t
            elif t - self._gps_rejected_since >= self._gps_reset_s:
                self._reset_to_gps(pos, vel_nwu, sh, sv)
                self._gps_rejected_since = None
        return ok_p or ok_v

    def _reset_to_gps(self, pos, vel, sh, sv) -> None:
        self.p = [float(v) for v in pos]
        self.v = [float(v) for v in vel]
        self.p_out, self.v_out = list(self.p), list(self.v)
        self.P[0:6, :] = 0.0
        self.P[:, 0:6] = 0.0
        self.P[0:6, 0:6] = np.diag([sh * sh, sh * sh, sv * sv] + [max(self.cfg.gps_vel_sigma_m_s, 0.1) ** 2] * 3)
        self._history.clear()
        self.health.fused["gps_resets"] += 1

    def _fuse_baro(self, t: float, altitude_m: float) -> bool:
        return self._correct([2], np.array([altitude_m - self.p[2]]), np.array([self.cfg.baro_sigma_m**2]), "baro")

    # -- output -------------------------------------------------------------------------
    def state(self) -> StateEstimate:
        self.health.diverged = not (np.isfinite(self.P).all() and float(np.trace(self.P[0:3, 0:3])) < 1e6
                                    and all(math.isfinite(v) for v in (*self.p, *self.v, *self.q)))  # fmt: skip
        return StateEstimate(tuple(self.p_out), tuple(self.v_out), self.euler(), self.rate, self.accel)

    def position_sigma_m(self) -> tuple[float, float, float]:
        d = np.diag(self.P)[0:3]
        return tuple(float(math.sqrt(max(v, 0.0))) for v in d)  # type: ignore[return-value]
