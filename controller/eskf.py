"""Error-state Kalman filter (ESKF) for a GPS-aided multirotor: the default estimator.

Nominal state (controller frame: world NWU z-up, body FLU): position p, velocity v,
attitude q (body → world), gyro bias b, barometer bias c, accelerometer bias along body z
a_z. Error state, 14 values: ``δx = [δp, δv, δθ, δb, δc, δa_z]`` with
``R_true = R (I + [δθ]×)`` (body-frame attitude error).

Propagation, on every IMU sample (nominal, plain floats)::

    ω = ω_m − b,   f = f_m − a_z ẑ,   a = R f + g,   p += v dt + ½ a dt²,   v += a dt,
    q ← q ⊗ exp(ω dt)

and on batches of ``covariance_batch`` samples (covariance, numpy; 5 → 200 Hz at a 1 kHz
IMU, as PX4's EKF2 downsamples)::

    Φ = I + F Δt,   F = [[0, I, 0, 0, 0, 0], [0, 0, −R[f]×, 0, 0, −R ẑ], [0, 0, −[ω]×, −I, 0, 0], 0, 0, 0]
    P ← Φ P Φᵀ + Q,  Q = diag(0, σa² Δt, σg² Δt, σb² Δt, σc² Δt, σaz² Δt)

Why this over the complementary filter (:class:`controller.estimator.MahonyEstimator`,
kept as ``--estimator mahony``): on a multirotor the accelerometer sees thrust, not
gravity, so tilt and gyro bias are observable only through the GPS velocity. The ESKF
uses that coupling (``δv̇ = −R[f]× δθ``) with consistent gains, so the bias converges and
the innovation gates mean something; the complementary filter needs hand-tuned gains
that trade manoeuvre-induced tilt error against bias convergence.

Measurements (scalar or 3-vector, each with a χ² gate at ``gate_sigma``): GPS position
and velocity (``H`` selects δp or δv), barometric altitude (``z + c``: δp_z + δc), and the magnetometer
heading (``H = [0, 0, R₂, 0]``: a body error δθ changes the yaw by ``(R δθ)_z``).

GPS delay (Larsen's measurement extrapolation): the filter keeps, over ``history_s``, the
nominal state at every IMU sample and, at every covariance step, P and that step's Φ. A
fix valid at ``t_v`` is compared with the nominal state buffered at ``t_v``; its gate and
innovation covariance use ``P_v`` (the covariance then), and the correction reaches the
present through ``M = Π Φ`` over the steps since ``t_v``: ``K = M P_v Hᵀ S⁻¹``,
``P ← P − K S Kᵀ``; the buffered covariances after ``t_v`` take the correction too, and a
buffered P used as ``P_v`` first takes every present-time reduction made since it was
buffered (barometer, magnetometer, fixes fused without history). Exact for the linearised
filter up to the process noise over the delay. The earlier shortcut (the current P's gain
applied to the past innovation) is right only while the cross-covariances do not change over
the delay: with a 200 ms delay (a standard receiver's, jMAVSim's) the take-off's changing
specific force turned the tilt corrections around and the flight crashed (rtk noise, scenario 2 at 250 Hz: 82 m RMSE,
measured; now within 2× of the 50 ms flight, tested).

Output predictor: the controller is not given the filter's state, whose position and
velocity step at every GPS correction, but an output state propagated with the same IMU
acceleration and pulled towards the filter with time constant ``output_tau_s`` (0.25 s),
as PX4's EKF2 output observer does. Without it, RTK-grade GPS noise alone (2 cm, 2 cm/s
at 10 Hz) steps the outer loop's tilt demand at 10 Hz, the attitude reference filter
turns the steps into acceleration spikes, and the vehicle crashes (measured).

Barometer bias: the front end's offset (mean of the first 20 samples) is itself 3 cm off
with a 0.12 m barometer, and a real one drifts with the weather; with the baro's share of
the altitude, that bias sat in z (measured: −3.4 mm mean z error in scenario 2, 14 mm RMS
against 7 mm in the filter's own covariance on the square; a 0.4 m baro shift moved z by
6 cm). GPS height observes z, so c converges and z stays on GPS (tested).

Accelerometer bias, body z only: along the thrust axis a bias is a vertical acceleration
error that GPS height and the barometer observe in a hover (0.2 m/s² left the estimate
36 mm low and scenario 2's z tracking at 53 mm; as a state, z is unbiased: tested). Across the
body it is indistinguishable from tilt unless the vehicle yaws hard, and as three states
it cost attitude accuracy on the benchmark stream (tilt 0.125° → 0.29°, measured), so the
horizontal part is left to read as tilt, which is what it does to the position.

Gate lock-out: if GPS position is rejected for ``gps_reset_s`` in a row, the filter
resets position and velocity to GPS and widens their covariance (counted as
``gps_resets``), so one bad stretch cannot lock the estimate out forever.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from controller.cascade import StateEstimate
from controller.estimator import ACCEL_LIMIT_M_S2, EstimatorConfig, SampleFrontEnd, quat_times_exp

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


class _TimedSum:
    """A running sum of corrections with the time of each, kept over ``horizon_s``: what was added
    after a given time, for a state or covariance buffered then (:meth:`since`)."""

    def __init__(self, zero, horizon_s: float) -> None:
        self.total = zero
        self._log: deque = deque()  # (t, total after the addition at t)
        self._floor = zero  # the total before the oldest kept addition
        self._horizon = horizon_s

    def add(self, t: float, delta) -> None:
        self.total = self.total + delta
        log = self._log
        log.append((t, self.total))
        while log[0][0] < t - self._horizon:
            self._floor = log.popleft()[1]

    def since(self, t: float):
        """What was added after time ``t`` (additions stamped exactly ``t`` came after a sample
        buffered at ``t``: the buffer is written before a sample's corrections)."""
        then = self._floor
        for t_add, total in reversed(self._log):
            if t_add < t:
                then = total
                break
        return self.total - then

    def restart(self) -> None:
        self._log.clear()
        self._floor = self.total


class _CovarianceRing:
    """The buffered covariance steps of the compiled filter, over ``horizon_s``: time, Φ and P
    of each in preallocated arrays (a ring; it doubles when full), oldest at ``start``."""

    def __init__(self, n: int, horizon_s: float, capacity: int = 128) -> None:
        self.n, self.horizon_s = n, horizon_s
        self.t = np.empty(capacity)
        self.phi = np.empty((capacity, n, n))
        self.P = np.empty((capacity, n, n))
        self.start = self.count = 0

    def clear(self) -> None:
        self.start = self.count = 0

    def slots(self, begin: int, end: int | None = None) -> np.ndarray:
        """The ring slots of the logical entries ``begin .. end − 1`` (oldest first)."""
        end = self.count if end is None else end
        return (self.start + np.arange(begin, end)) % len(self.t)

    def append(self, t: float, phi: np.ndarray, P: np.ndarray) -> np.ndarray:
        """Buffer a step; drop those older than the horizon; return the buffered P (a view)."""
        cap = len(self.t)
        if self.count == cap:
            order = self.slots(0)
            self.t = np.concatenate([self.t[order], np.empty(cap)])
            self.phi = np.concatenate([self.phi[order], np.empty((cap, self.n, self.n))])
            self.P = np.concatenate([self.P[order], np.empty((cap, self.n, self.n))])
            self.start, cap = 0, 2 * cap
        s = (self.start + self.count) % cap
        self.t[s] = t
        self.phi[s] = phi
        self.P[s] = P
        self.count += 1
        oldest = t - self.horizon_s
        while self.t[self.start] < oldest:
            self.start = (self.start + 1) % cap
            self.count -= 1
        return self.P[s]


_WARM = False


def warmup() -> None:
    """Compile (or load from numba's cache) the ESKF kernels and run each once per process."""
    global _WARM
    if _WARM:
        return
    from controller import eskf_kernels as k

    n = N_ERROR
    P, phi = np.eye(n), np.eye(n)
    mask = np.zeros(n, dtype=np.bool_)
    k.covariance_step(P, phi, np.full(7, 1e-3), np.eye(3), np.ones(n))
    for m in (1, 3):
        k.correct(P, np.eye(n)[:m], np.zeros(m), np.ones(m), 9.0, mask)
    ring_phi, ring_p = np.stack([phi, phi]), np.stack([P, P])
    slots = np.array([1, 0])
    k.past_index(np.zeros(2), 0, 2, 0.0)
    k.correct_delayed(P, P.copy(), ring_phi, ring_p, slots, 0, np.zeros(3), np.ones(3), 9.0, mask)
    _WARM = True


class EskfEstimator(SampleFrontEnd):
    def __init__(self, config: EstimatorConfig | None = None, *, gyro_noise_density: float = 1e-4,
                 gyro_bias_random_walk: float = 2e-5, accel_noise_density: float = 2e-3,
                 covariance_batch: int = 5, gps_reset_s: float = 2.0, output_tau_s: float = 0.25,
                 baro_bias_random_walk: float = 1e-2, accel_bias_random_walk: float = 3e-4,
                 kernel: str = "python") -> None:  # fmt: skip
        """``kernel``: "numba" runs the matrix work (covariance step, updates, delayed fusion) in
        :mod:`controller.eskf_kernels`; "python" (numpy) is the reference they are held to."""
        if kernel not in ("python", "numba"):
            raise ValueError(f"kernel: expected 'python' or 'numba', got {kernel!r}")
        super().__init__(config)
        self.health.gated["mag"] = 0
        self.health.fused["mag"] = 0
        self.health.fused["gps_resets"] = 0
        self.p = [0.0, 0.0, 0.0]
        self.v = [0.0, 0.0, 0.0]
        self.p_out = [0.0, 0.0, 0.0]  # output predictor (what the controller sees)
        self.v_out = [0.0, 0.0, 0.0]
        self._output_gain = 1.0 / output_tau_s if output_tau_s > 0 else math.inf  # 1/s
        self._gravity = self.cfg.gravity_m_s2
        self.q = (1.0, 0.0, 0.0, 0.0)
        self.bias = [0.0, 0.0, 0.0]
        self.accel_bias_z = 0.0  # m/s², body z (up): the accelerometer's z reads f_z + this
        self.rate = (0.0, 0.0, 0.0)
        self.accel = (0.0, 0.0, 0.0)  # world acceleration from the last IMU sample
        # Process noise: accelerometer white noise inflated for unmodelled effects (vibration, accel bias).
        self._qa = max(accel_noise_density, ACCEL_PROCESS_NOISE_FLOOR) ** 2
        self._qg = max(gyro_noise_density, 1e-5) ** 2
        self._qb = max(gyro_bias_random_walk, 1e-6) ** 2
        self.baro_bias = 0.0  # m: barometric altitude minus true altitude, beyond the front end's offset
        self._qbb = baro_bias_random_walk**2
        qab = max(accel_bias_random_walk, 1e-5) ** 2
        self._q_density = np.array([0.0] * 3 + [self._qa] * 3 + [self._qg] * 3 + [self._qb] * 3 + [self._qbb]
                                   + [qab])  # fmt: skip
        self._phi = np.eye(N_ERROR)
        self.P = np.diag([1.0] * 3 + [0.25] * 3 + [0.05**2] * 3 + [0.02**2] * 3 + [BARO_BIAS_INITIAL_SIGMA_M**2]
                         + [ACCEL_BIAS_INITIAL_SIGMA**2])  # fmt: skip
        self._batch = covariance_batch
        # A real-time loop sets this: the covariance step (numpy, every ``covariance_batch``-th
        # sample) then waits for :meth:`finish_cycle`, called once the setpoint is out, and the
        # estimate is bit-for-bit the same (the step reads nothing the controller changes; a
        # sample with a magnetometer fusion, which needs P, still propagates at once).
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
        # (t, Φ of the covariance step that ended at t, P after it), over history_s: delayed fusion.
        self._cov_history: deque = deque()
        self._t_last = 0.0
        # Present-time covariance reductions (barometer, magnetometer, a GPS fix fused without
        # history) and injected (p, v) corrections, each with its time: what a P or a nominal state
        # buffered earlier lacks.
        self._reductions = _TimedSum(np.zeros((N_ERROR, N_ERROR)), self._history_s)
        self._injections = _TimedSum(np.zeros(6), self._history_s)
        self.kernel = kernel
        if kernel == "numba":
            from controller import eskf_kernels

            if eskf_kernels.njit is None:
                raise ValueError("kernel: 'numba' asked for, but numba is not installed")
            self._k = eskf_kernels
            self._ring = _CovarianceRing(N_ERROR, self._history_s)
            self._inhibited_mask = np.zeros(N_ERROR, dtype=np.bool_)
            self._inhibited_mask[self._inhibited] = True
            self._h_rows = {3: np.zeros((3, N_ERROR)), 1: np.zeros((1, N_ERROR))}
            self._propagate_covariance = self._propagate_covariance_kernel
            self._correct = self._correct_kernel
            self._past_covariance = self._past_covariance_kernel
            self._correct_delayed = self._correct_delayed_kernel
            warmup()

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
        # The hot path (every IMU sample, ~1 kHz): plain floats in locals, the rotation and
        # the output predictor written out (each attribute or method lookup costs here).
        if self._covariance_due:
            self._covariance_due = False
            self._propagate_covariance()
        begun = self._begin_imu(sample)
        if begun is None:
            return False
        t, dt, fx, fy, fz, gx, gy, gz, mag = begun
        self._t_last = t
        if dt is None:
            self._remember(t)
            return True
        fz -= self.accel_bias_z
        b = self.bias
        wx, wy, wz = gx - b[0], gy - b[1], gz - b[2]
        qw, qx, qy, qz = self.q
        # a = R(q) f − g ẑ, by v' = v + w τ + u × τ with τ = 2 u × v (u = (x, y, z), |q| = 1).
        tx = 2.0 * (qy * fz - qz * fy)
        ty = 2.0 * (qz * fx - qx * fz)
        tz = 2.0 * (qx * fy - qy * fx)
        ax = fx + qw * tx + qy * tz - qz * ty
        ay = fy + qw * ty + qz * tx - qx * tz
        az = fz + qw * tz + qx * ty - qy * tx - self._gravity
        p, v = self.p, self.v
        p0, p1, p2 = p
        v0, v1, v2 = v
        hdt2 = 0.5 * dt * dt
        p[0] = p0 = p0 + v0 * dt + ax * hdt2
        p[1] = p1 = p1 + v1 * dt + ay * hdt2
        p[2] = p2 = p2 + v2 * dt + az * hdt2
        v[0] = v0 = v0 + ax * dt
        v[1] = v1 = v1 + ay * dt
        v[2] = v2 = v2 + az * dt
        self.q = quat_times_exp(qw, qx, qy, qz, wx * dt, wy * dt, wz * dt)
        self.rate = (wx, wy, wz)
        self.accel = (ax, ay, az)
        # Output predictor: the same propagation, pulled towards the filter by k = dt/τ.
        po, vo = self.p_out, self.v_out
        k = dt * self._output_gain if dt * self._output_gain < 1.0 else 1.0
        o = po[0] + vo[0] * dt + ax * hdt2
        po[0] = o + k * (p0 - o)
        o = vo[0] + ax * dt
        vo[0] = o + k * (v0 - o)
        o = po[1] + vo[1] * dt + ay * hdt2
        po[1] = o + k * (p1 - o)
        o = vo[1] + ay * dt
        vo[1] = o + k * (v1 - o)
        o = po[2] + vo[2] * dt + az * hdt2
        po[2] = o + k * (p2 - o)
        o = vo[2] + az * dt
        vo[2] = o + k * (v2 - o)
        acc = self._acc  # Σ f dt, Σ ω dt, Σ dt over the covariance batch
        acc[0] += fx * dt
        acc[1] += fy * dt
        acc[2] += fz * dt
        acc[3] += wx * dt
        acc[4] += wy * dt
        acc[5] += wz * dt
        acc[6] += dt
        mag_now = mag is not None and not self.health.fused["imu"] % MAG_DECIMATION
        self._acc_n += 1
        if self._acc_n >= self._batch:
            if self.defer_covariance and not mag_now:
                self._covariance_due = True  # the controller reads none of P: do it after the setpoint
            else:
                self._propagate_covariance()
        if mag_now:
            self._fuse_mag(mag)
        hist = self._history  # _remember(t), written out with the snapshot already in locals
        hist.append((t, (p0, p1, p2, v0, v1, v2)))
        oldest = t - self._history_s
        while hist[0][0] < oldest:
            hist.popleft()
        return True

    def _accel_clipped(self, dt: float) -> None:
        # The velocity change lost is a·dt with |a| beyond the range: σ = 2 × range × dt per
        # axis, so the first GPS velocity after it is believed, not gated. Without this, a
        # touchdown at 250 Hz left the estimate descending at 0.6 m/s for 2 s on the ground
        # (z −0.31 m, GPS velocity gated 7 times; measured).
        sigma = 2.0 * ACCEL_LIMIT_M_S2 * dt
        for i in (3, 4, 5):
            self.P[i, i] += sigma * sigma

    def _propagate_covariance(self) -> None:
        """P ← Φ P Φᵀ + Q over the batch: F = Σ f dt and W = Σ ω dt, so F Δt's blocks are
        −R[F]× (row i: F × r_i) and −[W]×; Φ's constant parts live in a kept array."""
        acc = self._acc
        fx, fy, fz, wx, wy, wz, dt = acc
        self._acc = [0.0] * 7
        self._acc_n = 0
        (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = self._rotation()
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
        hist = self._cov_history
        t = self._t_last
        hist.append([t, phi.copy(), P])
        oldest = t - self._history_s
        while hist[0][0] < oldest:
            hist.popleft()

    def _snapshot(self):
        return (*self.p, *self.v)

    def _valid_before_history(self, t: float) -> bool:
        """Whether a time is before every buffered covariance (there being any)."""
        if self.kernel == "numba":
            ring = self._ring
            return ring.count > 0 and t < ring.t[ring.start] - 1e-9
        hist = self._cov_history
        return bool(hist) and t < hist[0][0] - 1e-9

    # -- the same, compiled (kernel = "numba"): controller.eskf_kernels ------------------
    def _propagate_covariance_kernel(self) -> None:
        acc = np.array(self._acc)
        self._acc = [0.0] * 7
        self._acc_n = 0
        P = self._k.covariance_step(self.P, self._phi, acc, np.array(self._rotation()), self._q_density)
        # Like the reference, the present P *is* the newest buffered one until a correction replaces it.
        self.P = self._ring.append(self._t_last, self._phi, P)

    def _correct_kernel(self, rows, innovation, r_diag, gate_key, h_rows=None) -> bool:
        if h_rows is None:
            h_rows = self._h_rows[rows.stop - rows.start]
            h_rows[:] = 0.0
            for j in range(rows.stop - rows.start):
                h_rows[j, rows.start + j] = 1.0
        ok, P, dx, reduction = self._k.correct(self.P, h_rows, innovation, r_diag, self.cfg.gate_sigma**2,
                                               self._inhibited_mask)  # fmt: skip
        if not ok:
            self.health.gated[gate_key] = self.health.gated.get(gate_key, 0) + 1
            return False
        self.P = P
        self._reductions.add(self._t_last, reduction)
        self._inject(dx)
        return True

    def _past_covariance_kernel(self, t: float):
        ring = self._ring
        j = self._k.past_index(ring.t, ring.start, ring.count, t)
        if j < 0:
            return None
        later = ring.slots(j + 1)
        slot = (ring.start + j) % len(ring.t)
        return [ring.P[slot] - self._reductions.since(float(ring.t[slot])), None, later]

    def _correct_delayed_kernel(self, rows, innovation, r_diag, gate_key, past):
        p_v, _, later = past
        ring = self._ring
        ok, P, pv_new, dx, dx_v = self._k.correct_delayed(
            self.P, p_v, ring.phi, ring.P, later, rows.start, innovation, r_diag, self.cfg.gate_sigma**2,
            self._inhibited_mask)  # fmt: skip
        if not ok:
            self.health.gated[gate_key] = self.health.gated.get(gate_key, 0) + 1
            return None
        self.P = P
        self._inject(dx)
        past[0] = pv_new
        return dx_v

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
        reduction = k @ ph.T
        P = P - reduction
        P += P.T
        P *= 0.5
        self.P = P
        self._reductions.add(self._t_last, reduction)
        self._inject(dx)
        return True

    def _inject(self, dx) -> None:
        self._injections.add(self._t_last, np.array(dx[0:6], dtype=float))
        d = dx.tolist()
        p, v, b = self.p, self.v, self.bias
        for i in (0, 1, 2):
            p[i] += d[i]
            v[i] += d[3 + i]
            b[i] += d[9 + i]
        self.baro_bias += d[12]
        self.accel_bias_z += d[13]
        self.q = quat_times_exp(*self.q, d[6], d[7], d[8])

    def _fuse_mag(self, mag) -> None:
        # Fused at 50 Hz (every MAG_DECIMATION-th sample, update_imu decides) with a 0.05 rad
        # (3 deg) heading noise: the field is disturbed near motors.
        mx, my, mz = mag
        (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = self._rotation()
        hx = r00 * mx + r01 * my + r02 * mz
        hy = r10 * mx + r11 * my + r12 * mz
        if hx * hx + hy * hy < 1e-8:
            return
        innov = (self._mag_ref_heading - math.atan2(hy, hx) + math.pi) % (2 * math.pi) - math.pi
        h = np.zeros((1, N_ERROR))
        h[0, 6:9] = (r20, r21, r22)
        if self._correct(None, np.array([innov]), np.array([0.05**2]), "mag", h_rows=h):
            self.health.fused["mag"] += 1

    def position_z(self) -> float:
        return self.p[2]

    def _past_covariance(self, t: float):
        """``[P_v, M, later]`` for a measurement valid at ``t``: the covariance after the last
        covariance step at or before ``t``, the product of the steps' Φ since, and those later
        history entries; None if none is buffered (then the plain update, M = I)."""
        hist = self._cov_history
        if not hist or t < hist[0][0] - 1e-9 or t >= hist[-1][0] - 1e-9:
            return None
        later = []
        m = None
        for entry in reversed(hist):
            if entry[0] <= t + 1e-9:
                later.reverse()
                # Without the present-time reductions since, after the first-fix alignment (the
                # history restarts) the next fixes were fused without history, a later one took its
                # gain from a buffered P that had none of them, and P collapsed to zero and below
                # (jMAVSim's 19 Hz GPS, 200 ms late; measured, tested).
                return [entry[2] - self._reductions.since(entry[0]), m, later]
            later.append(entry)
            m = entry[1] if m is None else m @ entry[1]
        return None

    def _correct_delayed(self, rows: slice, innovation: np.ndarray, r_diag: np.ndarray, gate_key: str,
                         past: list) -> np.ndarray | None:  # fmt: skip
        """Kalman update of the present state by a measurement of the ``rows`` of δx at a past
        time (``past`` from :meth:`_past_covariance`). The buffered covariances after that time
        take the correction too: a fix that arrives after the next one's time of validity (a
        200 ms delay at 10 Hz) must not be fused as if the earlier fix had never been. ``past``
        is updated in place, so a second measurement of
        the same time uses the first's result. Returns the past-frame correction
        ``P_v Hᵀ S⁻¹ ν`` (None: gated)."""
        p_v, m, later = past
        ph_v = p_v[:, rows]
        s = p_v[rows, rows] + np.diag(r_diag)
        s_inv = _inverse_spd(s)
        if float(innovation @ s_inv @ innovation) > self.cfg.gate_sigma**2 * len(innovation):
            self.health.gated[gate_key] = self.health.gated.get(gate_key, 0) + 1
            return None
        k_v = ph_v @ s_inv  # the gain at the time of validity
        # P ← P − K (M P_v Hᵀ)ᵀ, K = M P_v Hᵀ S⁻¹: the plain update's form with the cross-covariance
        # carried by M; rows of inhibited states zeroed as in :meth:`_correct`.
        inhibited = self._inhibited
        cross = ph_v
        for entry in later:  # the buffered covariances since, each with the gain carried to it
            cross = entry[1] @ cross
            kj = cross @ s_inv
            if inhibited:
                kj[inhibited, :] = 0.0
            pj = entry[2] - kj @ cross.T
            entry[2] = 0.5 * (pj + pj.T)
        cross = m @ ph_v  # carried to the present
        k = cross @ s_inv
        if inhibited:
            k[inhibited, :] = 0.0
            k_v[inhibited, :] = 0.0
        P = self.P - k @ cross.T
        P += P.T
        P *= 0.5
        self.P = P
        self._inject(k @ innovation)
        past[0] = p_v - k_v @ ph_v.T
        return k_v @ innovation

    def _snapshot_at(self, t: float):
        """The nominal (p, v) at time ``t`` as the filter now knows it: the buffered state plus
        every correction injected since it was buffered (as an offset). Without them, a fix that
        arrived after a later fix's time of validity (a 200 ms delay at 10 Hz), and every
        barometer correction over the delay, were missing from that later fix's innovation:
        the static estimate wandered 3-8 cm and GPS was gated 35 times in 20 s (measured)."""
        entry = self._state_at(t)
        if entry is None:
            return self._snapshot()
        t_i, snap = entry
        c = self._injections.since(t_i)
        return tuple(snap[k] + float(c[k]) for k in range(6))

    def _fuse_gps(self, t: float, local, vel) -> bool:
        pos = np.array(local)
        vel_nwu = np.array(vel)
        snap = self._snapshot_at(t)
        p_then, v_then = np.array(snap[0:3]), np.array(snap[3:6])
        cfg = self.cfg
        sh, sv = cfg.gps_pos_sigma_m
        r_pos = np.array([sh * sh, sh * sh, sv * sv])
        r_vel = np.full(3, cfg.gps_vel_sigma_m_s**2)
        if not self._gps_aligned:
            # The first fix: position and velocity start there (as EKF2 aligns), not at the origin
            # metres away, where the first innovations would be gated or drag the barometer along.
            self._gps_aligned = True
            self._reset_to_gps(pos, vel_nwu, sh, sv, count=False)
            # The barometer's offset was taken against the dead-reckoned altitude (a board whose GPS
            # takes 9.5 s to a fix — jMAVSim's — drifts metres by then): take it again against GPS.
            self._restart_baro_calibration()
            self.baro_bias = 0.0
            return True
        cov = self._past_covariance(t)
        if cov is None and self._valid_before_history(t):
            # Valid before every buffered covariance: the history restarted (the first-fix alignment,
            # a reset to GPS) less than the delay ago. Not fused: the plain update would apply the
            # present gain to a past innovation, and its reduction, subtracted later from a P
            # buffered before it (``_past_covariance``), corrupted the tilt–velocity block — over
            # 150 ms of δv̇ = −R[f]× δθ that block is not the identity. Measured on a jMAVSim tlog
            # (19 Hz GPS, 200 ms late): the tilt estimate then grew 0.8° → 101° within 0.7 s of the
            # fix, on the ground. Counted; a delay's worth of fixes after each restart.
            self.health.reject("gps_before_history")
            return False
        if cov is None:  # no delay to speak of: the plain update
            ok_p = self._correct(slice(0, 3), pos - p_then, r_pos, "gps_position")
            ok_v = self._correct(slice(3, 6), vel_nwu - v_then, r_vel, "gps_velocity")
        else:
            dx_v = self._correct_delayed(slice(0, 3), pos - p_then, r_pos, "gps_position", cov)
            ok_p = dx_v is not None
            if ok_p:
                v_then = v_then + dx_v[3:6]  # the velocity at validity, as the position fix corrected it
            ok_v = self._correct_delayed(slice(3, 6), vel_nwu - v_then, r_vel, "gps_velocity", cov) is not None
        if ok_p:
            self._gps_rejected_since = None
        else:
            if self._gps_rejected_since is None:
                self._gps_rejected_since = t
            elif t - self._gps_rejected_since >= self._gps_reset_s:
                self._reset_to_gps(pos, vel_nwu, sh, sv)
                self._gps_rejected_since = None
        return ok_p or ok_v

    def _reset_to_gps(self, pos, vel, sh, sv, count: bool = True) -> None:
        self.p = [float(v) for v in pos]
        self.v = [float(v) for v in vel]
        self.p_out, self.v_out = list(self.p), list(self.v)
        self.P[0:6, :] = 0.0
        self.P[:, 0:6] = 0.0
        self.P[0:6, 0:6] = np.diag([sh * sh, sh * sh, sv * sv] + [max(self.cfg.gps_vel_sigma_m_s, 0.1) ** 2] * 3)
        self._history.clear()
        self._cov_history.clear()
        if self.kernel == "numba":
            self._ring.clear()
        self._injections.restart()
        self._reductions.restart()
        if count:
            self.health.fused["gps_resets"] += 1

    def _fuse_baro(self, t: float, altitude_m: float) -> bool:
        h = np.zeros((1, N_ERROR))
        h[0, 2] = h[0, 12] = 1.0
        innovation = np.array([altitude_m - self.p[2] - self.baro_bias])
        return self._correct(None, innovation, np.array([self.cfg.baro_sigma_m**2]), "baro", h_rows=h)

    # -- output -------------------------------------------------------------------------
    def state(self) -> StateEstimate:
        # Every step: one sum finds a NaN or an infinity anywhere in P (or in the state), cheaper than
        # an element-wise test; a sum that overflows is a diverged filter too.
        P, p, v, q = self.P, self.p, self.v, self.q
        d = P.diagonal()
        self.health.diverged = not (math.isfinite(float(P.sum())) and float(d[0] + d[1] + d[2]) < 1e6
                                    and math.isfinite(p[0] + p[1] + p[2] + v[0] + v[1] + v[2] + q[0] + q[1] + q[2]
                                                      + q[3]))  # fmt: skip
        return StateEstimate(tuple(self.p_out), tuple(self.v_out), self.euler(), self.rate, self.accel)

    def position_sigma_m(self) -> tuple[float, float, float]:
        a, b, c = self.P.diagonal()[0:3].tolist()
        return (math.sqrt(a if a > 0.0 else 0.0), math.sqrt(b if b > 0.0 else 0.0), math.sqrt(c if c > 0.0 else 0.0))
