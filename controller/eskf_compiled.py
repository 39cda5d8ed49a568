"""The ESKF with its IMU path compiled: :class:`CompiledEskfEstimator` (what ``EskfEstimator(...,
kernel="numba")`` builds), its state in flat arrays laid out by :mod:`controller.eskf_layout` and its
kernels in :mod:`controller.eskf_kernels`; the reference filter is :mod:`controller.eskf`'s."""

from __future__ import annotations

import math

import numpy as np

from controller import eskf_layout as L
from controller.cascade import StateEstimate
from controller.eskf import MAG_DECIMATION, N_ERROR, EskfEstimator
from controller.estimator import (
    ACCEL_CLIP_M_S2,
    ACCEL_LIMIT_M_S2,
    ACCEL_REJECT_M_S2,
    GYRO_LIMIT_RAD_S,
    EstimatorConfig,
)
from controller.fixes import fix_kind, fix_sigmas, heading_as_field, measured_velocity


def _slots(name: str, start: int, n: int, doc: str):
    """A property over ``x[start:start + n]``: a view (mutable in place, as the reference's lists
    are) for the list-valued attributes, a tuple of floats for the tuple-valued ones."""

    def set_(self, value):
        self._x[start:start + n] = value

    if name in ("q_filter", "q", "rate", "accel", "_window"):
        return property(lambda self: tuple(self._x[start:start + n].tolist()), set_, doc=doc)
    return property(lambda self: self._x[start:start + n], set_, doc=doc)


def _scalar(i: int, doc: str):
    def set_(self, value):
        self._x[i] = value

    return property(lambda self: float(self._x[i]), set_, doc=doc)


def _counter(i: int, doc: str):
    def set_(self, value):
        self._n[i] = value

    return property(lambda self: int(self._n[i]), set_, doc=doc)


class CompiledEskfEstimator(EskfEstimator):
    """The ESKF with its IMU path compiled (``EskfEstimator(..., kernel="numba")`` builds this).

    The nominal state, the output, the window and the sums live in one float64 array, the
    counters in one int64 array, the samples and outputs waiting for the horizon in two rings
    (:mod:`controller.eskf_kernels`); the attributes of :class:`EskfEstimator` are properties
    over them, so its Python code — the front end, the GPS, barometer and magnetometer fusions,
    the resets — runs unchanged on this state. An IMU sample is one kernel call (the output's
    propagation, the horizon step, the covariance step when the batch is full); the kernel
    pauses and hands back to Python where a fusion is due at the horizon's time.
    """

    p = _slots("p", L.X_P, 3, "m, NWU: the filter's position (at the horizon)")
    v = _slots("v", L.X_V, 3, "m/s, NWU: the filter's velocity")
    q_filter = _slots("q_filter", L.X_QF, 4, "the filter's attitude, body FLU → world NWU, w first")
    bias = _slots("bias", L.X_B, 3, "rad/s, body FLU: the gyro bias")
    accel_bias_z = _scalar(L.X_ABZ, "m/s², body z: the accelerometer's z bias")
    baro_bias = _scalar(L.X_BB, "m: the barometer's bias")
    t_filter = _scalar(L.X_TF, "s: the fusion horizon's time")
    horizon_s = _scalar(L.X_HOR, "s: how far the filter runs behind the newest IMU sample")
    p_out = _slots("p_out", L.X_PO, 3, "m, NWU: the output's position (at the newest IMU sample)")
    v_out = _slots("v_out", L.X_VO, 3, "m/s, NWU: the output's velocity")
    q = _slots("q", L.X_Q, 4, "the output's attitude")
    rate = _slots("rate", L.X_RATE, 3, "rad/s, body FLU: the de-biased gyro of the newest sample")
    accel = _slots("accel", L.X_ACC, 3, "m/s², NWU: the world acceleration of the newest sample")
    _cum_p = _slots("_cum_p", L.X_CUMP, 3, "m: every output correction so far")
    _cum_v = _slots("_cum_v", L.X_CUMV, 3, "m/s: every output correction so far")
    _window = _slots("_window", L.X_WIN, 4, "the gyro's rotation from the filter's time to the present")
    _pending = _slots("_pending", L.X_PEND, 6, "the corrections for the next output step")
    _acc = _slots("_acc", L.X_SUMS, 7, "Σ f dt, Σ ω dt, Σ dt over the covariance batch")
    _t_last = _scalar(L.X_TLAST, "s: the newest IMU sample's time")
    _n_filter = _counter(L.N_FILTER, "IMU samples the filter has taken")
    _acc_n = _counter(L.N_ACC, "samples in the covariance batch")

    @property
    def _snap_output(self) -> bool:
        return bool(self._n[L.N_SNAP])

    @_snap_output.setter
    def _snap_output(self, value: bool) -> None:
        self._n[L.N_SNAP] = 1 if value else 0

    @property
    def _out_t_prev(self) -> float | None:
        return float(self._x[L.X_OUT_T_PREV]) if self._n[L.N_HAS_OUT_T] else None

    @_out_t_prev.setter
    def _out_t_prev(self, value: float | None) -> None:
        self._n[L.N_HAS_OUT_T] = 0 if value is None else 1
        self._x[L.X_OUT_T_PREV] = 0.0 if value is None else value

    def __init__(self, config: EstimatorConfig | None = None, **kwargs) -> None:
        from controller import eskf_kernels as k

        if k.njit is None:
            raise ValueError("kernel: 'numba' asked for, but numba is not installed")
        self._x = np.zeros(L.X_SIZE)
        self._n = np.zeros(L.N_SIZE, dtype=np.int64)
        self._imu_ring = np.zeros((1024, L.IMU_COLS))
        self._out_ring = np.zeros((1024, L.OUT_COLS))
        kwargs["kernel"] = "numba"
        super().__init__(config, **kwargs)
        self._kx = k
        x, n = self._x, self._n
        x[L.X_TLAST] = -math.inf
        x[L.X_GRAV] = self._gravity
        x[L.X_TAU] = self._output_tau_s
        x[L.X_CLIP_SIGMA_RATE] = 2.0 * ACCEL_LIMIT_M_S2
        x[L.X_ACCEL_CLIP], x[L.X_ACCEL_REJECT], x[L.X_GYRO_LIMIT] = ACCEL_CLIP_M_S2, ACCEL_REJECT_M_S2, GYRO_LIMIT_RAD_S
        n[L.N_BATCH] = self._batch
        n[L.N_MAG_DECIMATION] = MAG_DECIMATION
        self._imu_buf = self._out_buf = None  # the rings hold them
        self._warm_kernels()

    def _warm_kernels(self) -> None:
        """Compile (or load) the IMU kernels and run each once, on copies, before the first sample."""
        k = self._kx
        x, n = self._x.copy(), self._n.copy()
        imu, out = self._imu_ring.copy(), self._out_ring.copy()
        x[L.X_TLAST] = 0.0
        k.imu_push(x, n, imu, out, 0.0, math.nan, 0.0, 0.0, 9.8, 0.0, 0.0, 0.0, False, 0.0, 0.0, 0.0)
        k.advance(x, n, imu, out, self.P.copy(), self._phi.copy(), self._q_density, math.inf, False)
        k.advance(x, n, imu, out, self.P.copy(), self._phi.copy(), self._q_density, math.inf, True)
        k.healthy(x, self.P)
        k.inject(x, np.zeros(N_ERROR))
        k.gps_update(x, self.P.copy(), 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 1.0, 1.0, 1.0, 1.0, 9.0, self._inhibited_mask)
        k.mag_update(x, self.P.copy(), 0.2, 0.0, 0.4, 0.0, 0.0025, 9.0, self._inhibited_mask)
        k.imu_sample(x, n, imu, out, self.P.copy(), self._phi.copy(), self._q_density, 0.002, 0.001, 0.0, 0.0, 9.8,
                     0.0, 0.0, 0.0, False, 0.0, 0.0, 0.0, math.inf, True)  # fmt: skip

    def _room(self) -> None:
        """Room in the rings for one more sample: two IMU rows (a clipped sample's widening, then
        the sample) and one output row; a ring that has not is grown in order (a horizon longer
        than it holds)."""
        n = self._n
        if n[L.N_IMU_COUNT] + 2 <= self._imu_ring.shape[0] and n[L.N_OUT_COUNT] + 1 <= self._out_ring.shape[0]:
            return
        for ring_attr, head, count in (("_imu_ring", L.N_IMU_HEAD, L.N_IMU_COUNT),
                                       ("_out_ring", L.N_OUT_HEAD, L.N_OUT_COUNT)):  # fmt: skip
            ring = getattr(self, ring_attr)
            cap = ring.shape[0]
            if n[count] + 2 > cap:
                order = (n[head] + np.arange(n[count])) % cap
                grown = np.zeros((2 * cap, ring.shape[1]))
                grown[: n[count]] = ring[order]
                setattr(self, ring_attr, grown)
                n[head] = 0

    def _accel_clipped(self, t: float, dt: float) -> None:
        self._room()
        self._kx.push_clip(self._n, self._imu_ring, t, dt)

    def update_imu(self, sample) -> bool:
        if self._covariance_due:
            self._covariance_due = False
            self._advance()
        h = self.health
        if not h.attitude_initialised:
            return self._first_imu(sample)
        self._room()
        n = self._n
        (ax, ay, az), (gx, gy, gz), m = sample.accel_frd_m_s2, sample.gyro_frd_rad_s, sample.mag_frd_gauss
        if m is None or self._mag_ref_heading is None:
            has_mag, mx, my, mz = False, 0.0, 0.0, 0.0
        else:
            has_mag, (mx, my, mz) = True, m
        t = sample.time_s
        last = self._last
        k = self._kx
        deferred = self.defer_covariance
        code = k.imu_sample(self._x, n, self._imu_ring, self._out_ring, self.P, self._phi, self._q_density, t,
                            last["imu"], ax, ay, az, gx, gy, gz, has_mag, mx, my, mz, self._next_measurement_t(),
                            not deferred)  # fmt: skip
        if code < 0:
            h.reject(k.REJECT_REASONS[-code])
            return False
        last["imu"] = t
        h.imu_fresh = True
        h.fused["imu"] += 1
        if code & k.CLIPPED:
            h.clipped += 1
        if deferred:
            self._covariance_due = True
        elif code & k.PAUSED:
            self._fuse_paused()
        return True

    def _first_imu(self, sample) -> bool:
        """The first sample, through the Python front end (it sets the initial attitude)."""
        begun = self._begin_imu(sample)
        if begun is None:
            return False
        t, dt, fx, fy, fz, gx, gy, gz, mag = begun
        self._room()
        has_mag, (mx, my, mz) = (False, (0.0, 0.0, 0.0)) if mag is None else (True, mag)
        self._kx.imu_push(self._x, self._n, self._imu_ring, self._out_ring, t, math.nan if dt is None else dt,
                          fx, fy, fz, gx, gy, gz, has_mag, mx, my, mz)  # fmt: skip
        if self.defer_covariance:
            self._covariance_due = True
        else:
            self._advance()
        return True

    def _inject(self, dx) -> None:
        self._kx.inject(self._x, dx)

    def _fuse_mag(self, mag, ref_heading: float | None = None, var: float = 0.05**2, kind: str = "mag") -> None:
        mx, my, mz = mag
        ref = self._mag_ref_heading if ref_heading is None else ref_heading
        code, self.P = self._kx.mag_update(self._x, self.P, mx, my, mz, ref, var, self.cfg.gate_sigma**2,
                                           self._inhibited_mask)  # fmt: skip
        if code == 1:
            self.health.fused[kind] = self.health.fused.get(kind, 0) + 1
        elif code == 2:
            self.health.gated[kind] = self.health.gated.get(kind, 0) + 1

    def _fuse_heading(self, yaw_nwu: float, var: float) -> None:
        q = tuple(float(v) for v in self._x[L.X_QF : L.X_QF + 4])
        self._fuse_mag(heading_as_field(q, yaw_nwu), 0.0, var, "mocap_yaw")

    def _fuse_gps_now(self, t: float, local, vel, fix=None) -> None:
        if not self._gps_aligned:  # the first fix: the alignment, in Python
            super()._fuse_gps_now(t, local, vel, fix)
            return
        cfg = self.cfg
        sh, sv = fix_sigmas(cfg, fix)
        if fix is not None and math.isfinite(fix[1]):
            self._fuse_heading(fix[1], fix[2] ** 2)
        (px, py, pz) = local
        x = self._x
        (vx, vy, vz), (rx, ry, rz) = measured_velocity(vel, x[L.X_V : L.X_V + 3], cfg.gps_vel_sigma_m_s**2)
        ok_p, ok_v, self.P = self._kx.gps_update(x, self.P, px, py, pz, vx, vy, vz, sh * sh, sv * sv, rx, ry, rz,
                                                 cfg.gate_sigma**2, self._inhibited_mask)  # fmt: skip
        vel = (vx, vy, vz)
        gated = self.health.gated
        if not ok_p:
            gated["gps_position"] = gated.get("gps_position", 0) + 1
        if not ok_v:
            gated["gps_velocity"] = gated.get("gps_velocity", 0) + 1
        self._after_gps(t, ok_p, ok_v, local, vel, sh, sv, fix_kind(fix))

    def _next_measurement_t(self) -> float:
        gps, baro = self._gps_buf, self._baro_buf
        t = gps[0][0] if gps else math.inf
        if baro and baro[0][0] < t:
            t = baro[0][0]
        return t

    def _advance(self) -> None:
        k = self._kx
        args = (self._x, self._n, self._imu_ring, self._out_ring)
        if k.advance(*args, self.P, self._phi, self._q_density, self._next_measurement_t(), False):
            self._fuse_paused()

    def _fuse_paused(self) -> None:
        """The kernel paused at the horizon: a fusion is due at its time — the magnetometer of the
        sample just taken, then the measurements valid up to it — in Python on the same state;
        then the kernel goes on (and may pause again)."""
        k = self._kx
        args = (self._x, self._n, self._imu_ring, self._out_ring)
        paused = True
        while paused:
            if self._n[L.N_MAG_DUE]:
                self._fuse_mag(tuple(self._x[L.X_MAG:L.X_MAG + 3].tolist()))
            self._fuse_due(self.t_filter)
            paused = k.advance(*args, self.P, self._phi, self._q_density, self._next_measurement_t(), True)

    def state(self) -> StateEstimate:
        x = self._x
        po0, po1, po2, vo0, vo1, vo2, w, qx, qy, qz, r0, r1, r2, a0, a1, a2 = x[L.X_PO:L.X_ACC + 3].tolist()
        self.health.diverged = not self._kx.healthy(x, self.P)
        euler = (math.atan2(2 * (w * qx + qy * qz), 1 - 2 * (qx * qx + qy * qy)),
                 math.asin(max(-1.0, min(1.0, 2 * (w * qy - qz * qx)))),
                 math.atan2(2 * (w * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz)))  # fmt: skip
        return StateEstimate((po0, po1, po2), (vo0, vo1, vo2), euler, (r0, r1, r2), (a0, a1, a2))
