"""Error-state Kalman filter (ESKF) for a GPS-aided multirotor: the default estimator.

Nominal state (controller frame: world NWU z-up, body FLU): position p, velocity v,
attitude q (body → world), gyro bias b, barometer bias c, accelerometer bias along body z
a_z. Error state, 14 values: ``δx = [δp, δv, δθ, δb, δc, δa_z]`` with
``R_true = R (I + [δθ]×)`` (body-frame attitude error).

Propagation, on every IMU sample (nominal, plain floats)::

    ω = ω_m − b,   f = f_m − a_z ẑ,   a = R f + g,   p += v dt + ½ a dt²,   v += a dt,
    q ← q ⊗ exp(ω dt)

and on batches of ``covariance_batch`` samples (covariance; 5 → 200 Hz at a 1 kHz IMU, as
PX4's EKF2 downsamples)::

    Φ = I + F Δt,   F = [[0, I, 0, 0, 0, 0], [0, 0, −R[f]×, 0, 0, −R ẑ], [0, 0, −[ω]×, −I, 0, 0], 0, 0, 0]
    P ← Φ P Φᵀ + Q,  Q = diag(0, σa² Δt, σg² Δt, σb² Δt, σc² Δt, σaz² Δt)

Why this over the complementary filter (:class:`controller.estimator.MahonyEstimator`,
kept as ``--estimator mahony``): on a multirotor the accelerometer sees thrust, not
gravity, so tilt and gyro bias are observable only through the GPS velocity. The ESKF
uses that coupling (``δv̇ = −R[f]× δθ``) with consistent gains, so the bias converges and
the innovation gates mean something; the complementary filter needs hand-tuned gains
that trade manoeuvre-induced tilt error against bias convergence.

Measurements (scalar or 3-vector, each with a χ² gate at ``gate_sigma``): GPS position
and velocity (``H`` selects δp or δv), barometric altitude (``z + c``: δp_z + δc), and the
magnetometer heading (``H = [0, 0, R₂, 0]``: a body error δθ changes the yaw by ``(R δθ)_z``).

**The delayed fusion horizon** (PX4's EKF2 design). A GPS fix is valid up to 200 ms before it
arrives (a standard receiver, jMAVSim). The filter runs ``fusion_horizon_s`` behind the newest
IMU sample: IMU samples and measurements wait in buffers, and the filter takes them in the order
of their times of validity, every one a plain update at its own time — exact for the linearised
filter whatever the delays, the rates and the events between (the present-time filter with
Larsen's extrapolation it replaced went indefinite after a touchdown: docs/estimation.md). A
measurement that arrives after the horizon has passed its time is fused at once and counted
(``fused["gps_late"]``), and the horizon grows to take the next ones in order; one more than
``LATE_LIMIT_S`` older is refused (``gps_too_old``).

**Output predictor** (what the controller is given): the present state. Its attitude is the
filter's carried to the present by the gyro samples since the filter's time (a sliding window of
their rotations), its position and velocity propagated at every IMU sample from the output's own
previous values and steered towards the filter as EKF2's output observer does (the output buffered
at the horizon's time compared with the filter there, both taking ``dt/τ`` of the difference, τ =
``output_tau_s``). The corrections of a horizon step reach the output at the next sample, so
deferring the horizon step (:attr:`defer_covariance`, the real-time loop) changes no estimate.
Without the smoothing RTK-grade GPS noise stepped the tilt demand at 10 Hz and the vehicle crashed;
what else was tried and measured is in docs/estimation.md.

Barometer bias (the front end's offset is itself centimetres off, and a real barometer drifts)
and the accelerometer's bias along body z (a vertical acceleration error in a hover) are states:
GPS height observes both, so the altitude stays on GPS (tested; the figures in docs/estimation.md).
Across the body an accelerometer bias reads as tilt, which is what it does to the position.

Gate lock-out: if GPS position is rejected for ``gps_reset_s`` in a row, the filter
resets position and velocity to GPS and widens their covariance (counted as
``gps_resets``), so one bad stretch cannot lock the estimate out forever.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from controller.cascade import StateEstimate
from controller.estimator import ACCEL_LIMIT_M_S2, EstimatorConfig, SampleFrontEnd
from controller.fixes import fix_kind, fix_sigmas, heading_as_field, measured_velocity
from controller.frames import quat_times_exp, rotation_matrix

#: m/s²/√Hz. The velocity propagation errs by more than the accelerometer's white noise:
#: attitude error × g, vibration, the horizontal accelerometer bias (not a state).
ACCEL_PROCESS_NOISE_FLOOR = 0.05
#: m. The front end's barometer offset is the mean of its first samples (20 × 0.12 m noise
#: → 3 cm); the filter goes on estimating what is left of it, and the baro's drift.
BARO_BIAS_INITIAL_SIGMA_M = 0.1
#: m/s². The prior on a calibrated MEMS accelerometer's z bias. 0.2 let the first GPS
#: velocities (2 cm/s over 0.1 s ≈ 0.2 m/s²) throw it to −0.18 at take-off, and the estimated
#: acceleration the position law uses with it: 21/21/31 mm tracking at 250 Hz instead of
#: 7/8/8 (measured); 0.1 still learns a 0.2 bias within 1 % in 30 s (tested).
ACCEL_BIAS_INITIAL_SIGMA = 0.1
N_ERROR = 14  # δp, δv, δθ, δb (gyro), δc (baro), δa_z (accelerometer bias along body z)
_PV = (np.arange(0, 3), np.arange(3, 6))  # Φ's ∂p/∂v diagonal
_THB = (np.arange(6, 9), np.arange(9, 12))  # Φ's ∂θ/∂b diagonal
_DIAG = (np.arange(N_ERROR), np.arange(N_ERROR))

#: The magnetometer heading is fused on every MAG_DECIMATION-th IMU sample (50 Hz at 1 kHz).
MAG_DECIMATION = 20
#: s. A measurement valid this long before the fusion horizon has passed it is refused.
LATE_LIMIT_S = 0.5
#: s. A late fix grows the fusion horizon to its age plus this.
HORIZON_MARGIN_S = 0.005
#: Marks a dropped (clipped) accelerometer sample in the IMU buffer: its covariance widening
#: is applied when the horizon reaches its time.
_CLIP = "clip"


def _propagate_pv(p: list, v: list, q, fx: float, fy: float, fz: float, gravity: float, dt: float):
    """p, v (lists, in place) one IMU sample on with the specific force f (body) at attitude q;
    returns the world acceleration ``a = R(q) f − g ẑ`` — by v' = v + w τ + u × τ with
    τ = 2 u × v (u = (x, y, z), |q| = 1), cheaper than building R."""
    qw, qx, qy, qz = q
    tx = 2.0 * (qy * fz - qz * fy)
    ty = 2.0 * (qz * fx - qx * fz)
    tz = 2.0 * (qx * fy - qy * fx)
    ax = fx + qw * tx + qy * tz - qz * ty
    ay = fy + qw * ty + qz * tx - qx * tz
    az = fz + qw * tz + qx * ty - qy * tx - gravity
    hdt2 = 0.5 * dt * dt
    p[0] += v[0] * dt + ax * hdt2
    p[1] += v[1] * dt + ay * hdt2
    p[2] += v[2] * dt + az * hdt2
    v[0] += ax * dt
    v[1] += ay * dt
    v[2] += az * dt
    return (ax, ay, az)


def _qmul(a, b):
    """``a ⊗ b``, normalised (Hamilton, w first)."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    w, x, y, z = (aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
                  aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw)  # fmt: skip
    n = 1.0 / math.sqrt(w * w + x * x + y * y + z * z)
    return (w * n, x * n, y * n, z * n)


def _inverse_spd(s: np.ndarray) -> np.ndarray:
    """Inverse of a 1×1 or 3×3 innovation covariance (symmetric), in floats: ~10× cheaper
    than ``np.linalg.inv`` at this size. Bigger ones go to numpy."""
    if s.shape == (1, 1):
        return 1.0 / s
    if s.shape != (3, 3):
        return np.linalg.inv(s)
    (a, b, c), (_, d, e), (_, _, f) = s.tolist()
    c00, c01, c02 = d * f - e * e, c * e - b * f, b * e - c * d
    inv_det = 1.0 / (a * c00 + b * c01 + c * c02)
    c11, c12, c22 = a * f - c * c, b * c - a * e, a * d - b * b
    return np.array(((c00, c01, c02), (c01, c11, c12), (c02, c12, c22))) * inv_det


_WARM = False


def warmup() -> None:
    """Compile (or load from numba's cache) every ESKF kernel and run each once per process."""
    global _WARM
    if _WARM:
        return
    from controller import eskf_kernels as k

    n = N_ERROR
    P, phi = np.eye(n), np.eye(n)
    mask = np.zeros(n, dtype=np.bool_)
    k.covariance_step(P, phi, np.full(7, 1e-3), np.eye(3), np.ones(n))
    for m in (1, 3):
        k.correct(P, np.ascontiguousarray(np.eye(n)[:m]), np.zeros(m), np.ones(m), 9.0, mask)
    _WARM = True
    from controller.eskf_compiled import CompiledEskfEstimator

    CompiledEskfEstimator()  # the IMU path's kernels, each run once on copies when it is built


class EskfEstimator(SampleFrontEnd):
    COUNTS_AT_ARRIVAL = False  # measurements are counted when the horizon fuses them

    def __new__(cls, *args, kernel: str = "python", **kwargs):
        # ``kernel="numba"`` builds the compiled filter (same interface, same results).
        if kernel == "numba" and cls is EskfEstimator:
            from controller.eskf_compiled import CompiledEskfEstimator

            cls = CompiledEskfEstimator
        return super().__new__(cls)

    def __init__(self, config: EstimatorConfig | None = None, *, gyro_noise_density: float = 1e-4,
                 gyro_bias_random_walk: float = 2e-5, accel_noise_density: float = 2e-3,
                 covariance_batch: int = 5, gps_reset_s: float = 2.0, output_tau_s: float = 0.25,
                 baro_bias_random_walk: float = 1e-2, accel_bias_random_walk: float = 3e-4,
                 kernel: str = "python") -> None:  # fmt: skip
        """``kernel``: "numba" runs the matrix work (covariance step, updates) in
        :mod:`controller.eskf_kernels`; "python" (numpy) is the reference they are held to."""
        if kernel not in ("python", "numba"):
            raise ValueError(f"kernel: expected 'python' or 'numba', got {kernel!r}")
        super().__init__(config)
        h = self.health
        h.gated["mag"] = 0
        for key in ("mag", "gps_resets", "gps_late"):
            h.fused[key] = 0
        self._gravity = self.cfg.gravity_m_s2
        # The filter, at the fusion horizon (time t_filter).
        self.p = [0.0, 0.0, 0.0]
        self.v = [0.0, 0.0, 0.0]
        self.q_filter = (1.0, 0.0, 0.0, 0.0)
        self.bias = [0.0, 0.0, 0.0]
        self.accel_bias_z = 0.0  # m/s², body z (up): the accelerometer's z reads f_z + this
        self.baro_bias = 0.0  # m: barometric altitude minus true altitude, beyond the front end's offset
        self.t_filter = -math.inf
        self.horizon_s = max(float(self.cfg.fusion_horizon_s), 0.0)
        # The output (what the controller sees), at the newest IMU sample.
        self.p_out = [0.0, 0.0, 0.0]
        self.v_out = [0.0, 0.0, 0.0]
        self.q = (1.0, 0.0, 0.0, 0.0)
        self.rate = (0.0, 0.0, 0.0)
        self.accel = (0.0, 0.0, 0.0)  # world acceleration from the last IMU sample
        self._imu_buf: deque = deque()  # (t, dt, fx, fy, fz, ωx, ωy, ωz, mag) FLU, or (t, _CLIP, dt_lost)
        self._out_buf: deque = deque()  # (t, p_out, v_out, q_out, cum_p, cum_v) after each sample
        self._gps_buf: deque = deque()  # (t_valid, position NWU, velocity NWU)
        self._baro_buf: deque = deque()  # (t, altitude − offset)
        self._cum_p = [0.0, 0.0, 0.0]  # every output correction so far (the buffered outputs lack the later ones)
        self._cum_v = [0.0, 0.0, 0.0]
        self._window = (1.0, 0.0, 0.0, 0.0)  # the gyro's rotation from the filter's time to the present
        self._pending = [0.0] * 6  # position and velocity corrections for the next output step
        self._snap_output = False  # after an alignment or reset: the output takes the whole difference
        self._out_t_prev: float | None = None
        self._output_tau_s = max(output_tau_s, 1e-3)
        self._n_filter = 0  # IMU samples the filter has taken (the magnetometer's decimation)
        # Process noise: accelerometer white noise inflated for unmodelled effects (vibration, accel bias).
        qa = max(accel_noise_density, ACCEL_PROCESS_NOISE_FLOOR) ** 2
        qg = max(gyro_noise_density, 1e-5) ** 2
        qb = max(gyro_bias_random_walk, 1e-6) ** 2
        qbb = baro_bias_random_walk**2
        qab = max(accel_bias_random_walk, 1e-5) ** 2
        self._q_density = np.array([0.0] * 3 + [qa] * 3 + [qg] * 3 + [qb] * 3 + [qbb] + [qab])
        self._phi = np.eye(N_ERROR)
        self.P = np.diag([1.0] * 3 + [0.25] * 3 + [0.05**2] * 3 + [0.02**2] * 3 + [BARO_BIAS_INITIAL_SIGMA_M**2]
                         + [ACCEL_BIAS_INITIAL_SIGMA**2])  # fmt: skip
        self._batch = covariance_batch
        # A real-time loop sets this: the horizon step (the filter's propagation, the fusions, the
        # output corrections) then waits for :meth:`finish_cycle`, called once the setpoint is out;
        # the estimate is bit for bit the same (the controller reads only the output, which takes a
        # horizon step's corrections at the next sample either way).
        self.defer_covariance = False
        self._covariance_due = False
        self._acc = [0.0] * 7
        self._acc_n = 0
        # Without a heading source, yaw and the yaw gyro bias are unobservable in a hover: GPS
        # innovations reach them only through covariance noise, and they wander (measured: 1.3x
        # the drift of the bias alone, the bias estimate ending on the wrong side). Both are
        # then inhibited, as EKF2 does for unobservable states: yaw is dead-reckoned on the
        # gyro. The price: no GPS yaw alignment in manoeuvres without a magnetometer.
        self._inhibited = [8, 11] if self._mag_ref_heading is None else []
        self._gps_rejected_since: float | None = None
        self._gps_reset_s = gps_reset_s
        self._gps_aligned = False
        self.kernel = kernel
        if kernel == "numba":
            from controller import eskf_kernels

            if eskf_kernels.njit is None:
                raise ValueError("kernel: 'numba' asked for, but numba is not installed")
            self._k = eskf_kernels
            self._inhibited_mask = np.zeros(N_ERROR, dtype=np.bool_)
            self._inhibited_mask[self._inhibited] = True
            self._h_select: dict[tuple[int, int], np.ndarray] = {}  # H selecting a slice of δx, per slice
            self._propagate_covariance = self._propagate_covariance_kernel
            self._correct = self._correct_kernel
            warmup()

    _rotation_of = staticmethod(rotation_matrix)

    # -- IMU: the output at the present, the filter at the horizon ------------------------
    def finish_cycle(self) -> None:
        """The horizon step deferred by :attr:`defer_covariance`: run it now (idempotent)."""
        if self._covariance_due:
            self._covariance_due = False
            self._advance()

    def update_imu(self, sample) -> bool:
        if self._covariance_due:
            self._covariance_due = False
            self._advance()
        begun = self._begin_imu(sample)
        if begun is None:
            return False
        t, dt, fx, fy, fz, gx, gy, gz, mag = begun
        self._t_last = t
        self._imu_buf.append((t, dt, fx, fy, fz, gx, gy, gz, mag))
        if dt is None:
            self.q_filter = self.q  # the front end's initial attitude, for both
            delta = (1.0, 0.0, 0.0, 0.0)
        else:
            delta = self._propagate_output(dt, fx, fy, fz, gx, gy, gz)
        self._out_buf.append((t, tuple(self.p_out), tuple(self.v_out), delta, tuple(self._cum_p),
                              tuple(self._cum_v)))  # fmt: skip
        if self.defer_covariance:
            self._covariance_due = True
        else:
            self._advance()
        return True

    def _propagate_output(self, dt, fx, fy, fz, gx, gy, gz):
        """The present state one sample on, with the last horizon step's corrections; returns the
        sample's rotation (for the window). The hot path (every IMU sample): plain floats."""
        cp = self._pending
        po, vo = self.p_out, self.v_out
        for i in (0, 1, 2):
            po[i] += cp[i]
            vo[i] += cp[3 + i]
        self._pending = [0.0] * 6
        b = self.bias
        wx, wy, wz = gx - b[0], gy - b[1], gz - b[2]
        self.accel = _propagate_pv(po, vo, self.q, fx, fy, fz - self.accel_bias_z, self._gravity, dt)
        # The attitude: the filter's, carried to the present by the gyro over the horizon — the
        # window's rotation W, one sample's rotation δ appended here and the oldest's taken off at
        # the horizon (the product, not the output's own integral: no attitude correction lags).
        d = quat_times_exp(1.0, 0.0, 0.0, 0.0, wx * dt, wy * dt, wz * dt)
        self._window = _qmul(self._window, d)
        self.q = _qmul(self.q_filter, self._window)
        self.rate = (wx, wy, wz)
        return d

    def _accel_clipped(self, t: float, dt: float) -> None:
        # The velocity change missed is (a − range)·dt, a beyond the range by an unknown amount:
        # σ = 2 × range × dt per axis, so the first GPS velocity after it is believed, not gated.
        # Without this, a touchdown at 250 Hz left the estimate descending at 0.6 m/s for 2 s on the
        # ground (z −0.31 m, GPS velocity gated 7 times; measured). Applied at the horizon, in order
        # (before the sample itself, which follows it in the buffer).
        self._imu_buf.append((t, _CLIP, dt))

    def _advance(self) -> None:
        """The horizon step: the filter takes every buffered IMU sample at or before the newest
        one's time less the horizon, each followed by the measurements valid up to its time (in
        time order), and the output is steered towards it."""
        horizon = self._t_last - self.horizon_s + 1e-9
        buf = self._imu_buf
        while buf and buf[0][0] <= horizon:
            s = buf.popleft()
            if s[1] is _CLIP:
                sigma = 2.0 * ACCEL_LIMIT_M_S2 * s[2]
                for i in (3, 4, 5):
                    self.P[i, i] += sigma * sigma
                continue
            self._filter_step(s)
            self.t_filter = s[0]
            self._fuse_due(s[0])
            self._track(self._out_buf.popleft())

    def _filter_step(self, s) -> None:
        t, dt, fx, fy, fz, gx, gy, gz, mag = s
        self._n_filter += 1
        if dt is None:
            return
        fz -= self.accel_bias_z
        b = self.bias
        wx, wy, wz = gx - b[0], gy - b[1], gz - b[2]
        _propagate_pv(self.p, self.v, self.q_filter, fx, fy, fz, self._gravity, dt)
        self.q_filter = quat_times_exp(*self.q_filter, wx * dt, wy * dt, wz * dt)
        acc = self._acc  # Σ f dt, Σ ω dt, Σ dt over the covariance batch
        acc[0] += fx * dt
        acc[1] += fy * dt
        acc[2] += fz * dt
        acc[3] += wx * dt
        acc[4] += wy * dt
        acc[5] += wz * dt
        acc[6] += dt
        self._acc_n += 1
        if self._acc_n >= self._batch:
            self._propagate_covariance()
        if mag is not None and not self._n_filter % MAG_DECIMATION:
            self._fuse_mag(mag)

    def _fuse_due(self, t: float) -> None:
        """Every buffered GPS fix and barometer sample valid at or before ``t``, in time order."""
        gps, baro = self._gps_buf, self._baro_buf
        t += 1e-9
        while (gps and gps[0][0] <= t) or (baro and baro[0][0] <= t):
            if gps and (not baro or gps[0][0] <= baro[0][0]):
                self._fuse_gps_now(*gps.popleft())
            else:
                self._fuse_baro_now(*baro.popleft())

    def _track(self, out) -> None:
        """The horizon has taken the sample of ``out``: its rotation leaves the window, and the
        output's position and velocity are steered towards the filter — the output as it was at
        the filter's time, with every correction made since, against the filter (EKF2's output
        observer, with τ; the corrections go to every buffered output too)."""
        t, p_o, v_o, delta, cum_p, cum_v = out
        dw, dx, dy, dz = delta
        self._window = _qmul((dw, -dx, -dy, -dz), self._window)
        dt = 0.0 if self._out_t_prev is None else t - self._out_t_prev
        self._out_t_prev = t
        snap = self._snap_output
        if snap:
            self._snap_output = False
        elif dt <= 0.0:
            return
        k = 1.0 if snap else min(dt / self._output_tau_s, 1.0)
        p, v = self.p, self.v
        C_p, C_v, pend = self._cum_p, self._cum_v, self._pending
        for i in (0, 1, 2):
            cp = k * (p[i] - (p_o[i] + C_p[i] - cum_p[i]))
            cv = k * (v[i] - (v_o[i] + C_v[i] - cum_v[i]))
            C_p[i] += cp
            C_v[i] += cv
            pend[i] += cp
            pend[3 + i] += cv

    def _propagate_covariance(self) -> None:
        """P ← Φ P Φᵀ + Q over the batch: F = Σ f dt and W = Σ ω dt, so F Δt's blocks are
        −R[F]× (row i: F × r_i) and −[W]×; Φ's constant parts live in a kept array."""
        acc = self._acc
        fx, fy, fz, wx, wy, wz, dt = acc
        self._acc = [0.0] * 7
        self._acc_n = 0
        (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = self._rotation_of(self.q_filter)
        phi = self._phi
        phi[_PV] = dt
        phi[3:6, 6:9] = ((fy * r02 - fz * r01, fz * r00 - fx * r02, fx * r01 - fy * r00),
                         (fy * r12 - fz * r11, fz * r10 - fx * r12, fx * r11 - fy * r10),
                         (fy * r22 - fz * r21, fz * r20 - fx * r22, fx * r21 - fy * r20))  # fmt: skip
        phi[6:9, 6:9] = ((1.0, wz, -wy), (-wz, 1.0, wx), (wy, -wx, 1.0))
        phi[_THB] = -dt
        phi[3:6, 13] = (-r02 * dt, -r12 * dt, -r22 * dt)
        P = phi @ self.P @ phi.T
        P[_DIAG] += self._q_density * dt
        P += P.T
        P *= 0.5
        self.P = P

    def _propagate_covariance_kernel(self) -> None:
        acc = np.array(self._acc)
        self._acc = [0.0] * 7
        self._acc_n = 0
        self.P = self._k.covariance_step(self.P, self._phi, acc, np.array(self._rotation_of(self.q_filter)),
                                         self._q_density)  # fmt: skip

    # -- corrections --------------------------------------------------------------------
    def _correct(self, rows: slice | None, innovation: np.ndarray, r_diag: np.ndarray, gate_key: str,
                 h_rows: np.ndarray | None = None) -> bool:  # fmt: skip
        """Kalman update with H selecting the ``rows`` slice of δx (or explicit ``h_rows``); χ² gated."""
        P = self.P
        if h_rows is None:
            ph = P[:, rows]
            s = P[rows, rows] + np.diag(r_diag)
        else:
            ph = P @ h_rows.T
            s = h_rows @ ph + np.diag(r_diag)
        s_inv = _inverse_spd(s)
        if float(innovation @ s_inv @ innovation) > self.cfg.gate_sigma**2 * len(innovation):
            self.health.gated[gate_key] = self.health.gated.get(gate_key, 0) + 1
            return False
        k = ph @ s_inv
        if self._inhibited:
            k[self._inhibited, :] = 0.0  # states no measurement here can observe: not learned
        dx = k @ innovation
        P = P - k @ ph.T
        P += P.T
        P *= 0.5
        self.P = P
        self._inject(dx)
        return True

    def _correct_kernel(self, rows, innovation, r_diag, gate_key, h_rows=None) -> bool:
        if h_rows is None:
            key = (rows.start, rows.stop)
            h_rows = self._h_select.get(key)
            if h_rows is None:
                h_rows = self._h_select[key] = np.eye(N_ERROR)[rows.start:rows.stop].copy()
        ok, P, dx = self._k.correct(self.P, h_rows, innovation, r_diag, self.cfg.gate_sigma**2,
                                       self._inhibited_mask)  # fmt: skip
        if not ok:
            self.health.gated[gate_key] = self.health.gated.get(gate_key, 0) + 1
            return False
        self.P = P
        self._inject(dx)
        return True

    def _inject(self, dx) -> None:
        d = dx.tolist()
        p, v, b = self.p, self.v, self.bias
        for i in (0, 1, 2):
            p[i] += d[i]
            v[i] += d[3 + i]
            b[i] += d[9 + i]
        self.baro_bias += d[12]
        self.accel_bias_z += d[13]
        self.q_filter = quat_times_exp(*self.q_filter, d[6], d[7], d[8])

    def _fuse_mag(self, mag, ref_heading: float | None = None, var: float = 0.05**2, kind: str = "mag") -> None:
        # Fused at 50 Hz (every MAG_DECIMATION-th sample) with a 0.05 rad (3 deg) heading noise:
        # the field is disturbed near motors.
        mx, my, mz = mag
        ref = self._mag_ref_heading if ref_heading is None else ref_heading
        (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = self._rotation_of(self.q_filter)
        hx = r00 * mx + r01 * my + r02 * mz
        hy = r10 * mx + r11 * my + r12 * mz
        if hx * hx + hy * hy < 1e-8:
            return
        innov = (ref - math.atan2(hy, hx) + math.pi) % (2 * math.pi) - math.pi
        h = np.zeros((1, N_ERROR))
        h[0, 6:9] = (r20, r21, r22)
        if self._correct(None, np.array([innov]), np.array([var]), kind, h_rows=h):
            self.health.fused[kind] = self.health.fused.get(kind, 0) + 1

    def _fuse_heading(self, yaw_nwu: float, var: float) -> None:
        """A measured heading (motion capture) through the magnetometer's update (:func:`heading_as_field`)."""
        self._fuse_mag(heading_as_field(self.q_filter, yaw_nwu), 0.0, var, "mocap_yaw")

    def position_z(self) -> float:
        return self.p_out[2]

    def _fuse_gps(self, t: float, local, vel, fix=None) -> bool:
        """A fix valid at ``t`` (``fix``: :mod:`controller.fixes`): buffered for the horizon, or
        fused at once if the horizon has passed its time (counted), or refused if far older."""
        if t >= self.t_filter - 1e-9:
            self._gps_buf.append((t, tuple(local), tuple(vel), fix))
            return True
        if self.t_filter - t > LATE_LIMIT_S:
            self.health.reject("gps_too_old")
            return False
        # The source is later than the horizon was set for (a board whose delay nobody told us):
        # fused now, off by the time it missed, and the horizon grows to take the next ones in order.
        self.health.fused["gps_late"] += 1
        self.horizon_s = min(max(self.horizon_s, self._t_last - t + HORIZON_MARGIN_S), LATE_LIMIT_S)
        self._fuse_gps_now(t, tuple(local), tuple(vel), fix)
        return True

    def _fuse_gps_now(self, t: float, local, vel, fix=None) -> None:
        pos = np.array(local)
        cfg = self.cfg
        v_meas, v_var = measured_velocity(vel, self.v, cfg.gps_vel_sigma_m_s**2)
        vel_nwu = np.array(v_meas)
        sh, sv = fix_sigmas(cfg, fix)
        if fix is not None and math.isfinite(fix[1]):
            self._fuse_heading(fix[1], fix[2] ** 2)
        if not self._gps_aligned:
            # The first fix: position and velocity start there (as EKF2 aligns), not at the origin
            # metres away, where the first innovations would be gated or drag the barometer along.
            self._gps_aligned = True
            self._reset_to_gps(pos, vel_nwu, sh, sv, count=False)
            # The barometer's offset was taken against the dead-reckoned altitude (a board whose GPS
            # takes 9.5 s to a fix — jMAVSim's — drifts metres by then): take it again against GPS.
            self._restart_baro_calibration()
            self._baro_buf.clear()
            self.baro_bias = 0.0
            self.health.fused[fix_kind(fix)] = self.health.fused.get(fix_kind(fix), 0) + 1
            return
        r_pos = np.array([sh * sh, sh * sh, sv * sv])
        r_vel = np.array(v_var)
        ok_p = self._correct(slice(0, 3), pos - np.array(self.p), r_pos, "gps_position")
        ok_v = self._correct(slice(3, 6), vel_nwu - np.array(self.v), r_vel, "gps_velocity")
        self._after_gps(t, ok_p, ok_v, pos, vel_nwu, sh, sv, fix_kind(fix))

    def _after_gps(self, t: float, ok_p: bool, ok_v: bool, pos, vel, sh: float, sv: float, kind: str = "gps") -> None:
        """A fix's updates made: the gate lock-out's reset, the count."""
        if ok_p:
            self._gps_rejected_since = None
        else:
            if self._gps_rejected_since is None:
                self._gps_rejected_since = t
            elif t - self._gps_rejected_since >= self._gps_reset_s:
                self._reset_to_gps(pos, vel, sh, sv)
                self._gps_rejected_since = None
        if ok_p or ok_v:
            self.health.fused[kind] = self.health.fused.get(kind, 0) + 1

    def _reset_to_gps(self, pos, vel, sh, sv, count: bool = True) -> None:
        self.p = [float(v) for v in pos]
        self.v = [float(v) for v in vel]
        self._snap_output = True  # the output follows at once, not over τ
        self.P[0:6, :] = 0.0
        self.P[:, 0:6] = 0.0
        self.P[0:6, 0:6] = np.diag([sh * sh, sh * sh, sv * sv] + [max(self.cfg.gps_vel_sigma_m_s, 0.1) ** 2] * 3)
        if count:
            self.health.fused["gps_resets"] += 1

    def _fuse_baro(self, t: float, altitude_m: float) -> bool:
        if t >= self.t_filter - 1e-9:
            self._baro_buf.append((t, altitude_m))
            return True
        self._fuse_baro_now(t, altitude_m)  # behind the horizon (a horizon shorter than a step): now
        return True

    def _fuse_baro_now(self, t: float, altitude_m: float) -> None:
        h = np.zeros((1, N_ERROR))
        h[0, 2] = h[0, 12] = 1.0
        innovation = np.array([altitude_m - self.p[2] - self.baro_bias])
        if self._correct(None, innovation, np.array([self.cfg.baro_sigma_m**2]), "baro", h_rows=h):
            self.health.fused["baro"] += 1

    # -- output -------------------------------------------------------------------------
    def state(self) -> StateEstimate:
        # Every step: one sum finds a NaN or an infinity anywhere in P (or in the state), cheaper than
        # an element-wise test; a sum that overflows is a diverged filter too.
        P, p, v, q = self.P, self.p, self.v, self.q_filter
        d = P.diagonal()
        po, vo, qo = self.p_out, self.v_out, self.q
        self.health.diverged = not (
            math.isfinite(float(P.sum())) and float(d[0] + d[1] + d[2]) < 1e6
            and math.isfinite(p[0] + p[1] + p[2] + v[0] + v[1] + v[2] + q[0] + q[1] + q[2] + q[3] + po[0] + po[1]
                              + po[2] + vo[0] + vo[1] + vo[2] + qo[0] + qo[1] + qo[2] + qo[3]))  # fmt: skip
        return StateEstimate(tuple(po), tuple(vo), self.euler(), self.rate, self.accel)

    def position_sigma_m(self) -> tuple[float, float, float]:
        a, b, c = self.P.diagonal()[0:3].tolist()
        return (math.sqrt(a if a > 0.0 else 0.0), math.sqrt(b if b > 0.0 else 0.0), math.sqrt(c if c > 0.0 else 0.0))
