"""State estimation from IMU, GPS, barometer and magnetometer samples.

Input: sensor samples as a flight board reports them (MAVLink conventions: body FRD,
world NED, SI units), read by attribute name — ``time_s``, ``accel_frd_m_s2``,
``gyro_frd_rad_s``, ``mag_frd_gauss`` (IMU); ``pressure_pa`` (baro); ``lat_deg``,
``lon_deg``, ``alt_m``, ``vel_ned_m_s``, ``fix_type``, ``satellites`` (GPS). They are
converted once, on entry, to the controller's frame (world NWU z-up, body FLU).
Output: :class:`controller.cascade.StateEstimate` plus :class:`EstimatorHealth`.

**Attitude — Mahony complementary filter with gyro-bias estimation** (chosen over an
error-state EKF: a few µs per update in plain floats, no covariance to keep
consistent, and with the two corrections below its accuracy on a multirotor is
within the 1° target). The quaternion integrates the bias-corrected gyro; the
correction rate is ``Kp e`` and the bias follows ``ḃ = −Ki e``, with ``e`` the sum of

* accelerometer: ``f × f̂`` between the measured specific force and the one predicted
  from the attitude and an acceleration estimate from *GPS velocity differences*,
  low-passed (on a multirotor the accelerometer reads thrust, not gravity, during
  manoeuvres). The compensation must not come from the accelerometer itself: then the
  prediction is a filtered copy of the measurement and tilt becomes unobservable;
* magnetometer: the heading error of the horizontal field, applied about the world
  vertical only, so the magnetometer never tilts the estimate.

and, at each GPS fix, a **velocity-aided tilt correction**: a tilt error δθ makes the
IMU-propagated velocity drift at ``g ẑ × δθ``, so the GPS velocity innovation ν gives
``Δθ = c (ẑ × ν)/g`` (world frame), applied to the quaternion and fed to the bias
integral — the coupling a GPS-aided INS uses, in complementary form.

**Translation — three decoupled Kalman filters** (x, y, z; state position and velocity),
driven by the IMU acceleration rotated to the world frame (with gravity removed) at
the IMU rate. With the dynamics and the measurement noises diagonal per axis this
is the exact 6-state filter, at a fraction of the cost. GPS position and velocity
and barometric altitude are scalar updates with χ² innovation gates (a rejected
sample is counted and never fused).

**GPS delay.** A fix is valid ``delay`` seconds before it arrives. The filter keeps a
short history of its per-axis states and covariances; the innovation is formed
against the state at the fix's time of validity, and the correction is carried to
the present by the transition ``[[1, Δt], [0, 1]]`` (state) and ``Φ K S Kᵀ Φᵀ``
(covariance) — exact for the state of this linear filter, slightly optimistic in
covariance (the process noise over the delay is not re-weighted).

**Barometer.** Altitude from the ISA; its offset to the local frame is the mean of
``baro altitude − estimated z`` over the first ``baro_calibration_samples`` samples
(boards calibrate the same way at arming).

**Rejected input** (counted by reason in :attr:`EstimatorHealth.rejected`): non-finite
values, accelerometer beyond ±16 g or gyro beyond ±35 rad/s, a timestamp not after
the previous one of that sensor, a GPS fix below 3D or with fewer than 4 satellites.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

from controller.cascade import StateEstimate
from controller.frames import euler_from_quaternion, local_home, quat_times_exp, quaternion_from_euler

ACCEL_LIMIT_M_S2 = 16 * 9.80665
#: A reading this close to the range is clipped (a touchdown's impact is one): the acceleration
#: was at least this, by how much more is unknown.
ACCEL_CLIP_M_S2 = 0.999 * ACCEL_LIMIT_M_S2
#: Beyond the range a real accelerometer cannot read: bad data, refused.
ACCEL_REJECT_M_S2 = 1.001 * ACCEL_LIMIT_M_S2
GYRO_LIMIT_RAD_S = 35.0
#: s. A GPS or barometer sample stamped this far past the newest IMU sample is refused: the
#: streams share the board's clock, and each comes before the IMU sample of its period.
AHEAD_OF_IMU_LIMIT_S = 0.5


def _isa_altitude_m(pressure_pa: float) -> float:
    return 288.15 / 0.0065 * (1.0 - (pressure_pa / 101325.0) ** (1.0 / 5.25588))



@dataclass
class EstimatorConfig:
    gravity_m_s2: float = 9.81
    home_lat_deg: float | None = None  # None: the first good fix
    home_lon_deg: float | None = None
    home_alt_m: float | None = None
    mag_field_ned_gauss: tuple[float, float, float] | None = (0.21, 0.015, 0.42)  # None: no magnetometer
    kp: float = 0.05  # accelerometer correction gain, rad/s per unit error (small: on a multirotor the
    #                   accelerometer sees thrust; tilt is carried by the GPS velocity aid)
    ki: float = 0.02  # bias integral gain, rad/s² per unit error
    kp_mag: float = 0.5  # heading correction gain, rad/s per rad
    mag_weight: float = 1.0
    accel_noise_psd: float = 0.25  # (m/s²)²/Hz driving the translational filter (covers tilt errors)
    gps_pos_sigma_m: tuple[float, float] = (0.02, 0.03)  # horizontal, vertical
    mocap_sigma_m: float = 0.002  # a motion-capture fix's position, each axis
    mocap_yaw_sigma_rad: float = 0.01  # its heading
    gps_vel_sigma_m_s: float = 0.02
    baro_sigma_m: float = 0.15
    gate_sigma: float = 5.0  # innovation gate, in standard deviations
    history_s: float = 0.5  # longest GPS delay handled (the complementary filter's state history)
    # The ESKF's fusion horizon: it runs this far behind the newest IMU sample, so that every
    # measurement arrives before the filter reaches its time of validity (the longest delay of a
    # source, plus a margin); the output predictor carries its state to the present.
    fusion_horizon_s: float = 0.06
    # How long before its stamp a GPS fix was valid: 0 for a source that stamps the time of
    # validity (the bundled board), the receiver's delay for one that stamps on sending (jMAVSim).
    gps_stamp_delay_s: float = 0.0
    baro_calibration_samples: int = 20
    baro_calibration_sigma_m: float = 0.3  # the altitude's standard deviation below which it calibrates
    baro_calibration_wait_s: float = 2.0  # or after this long without (no GPS)
    accel_compensation_hz: float = 1.0  # low-pass of the GPS-derived acceleration fed to the attitude filter
    gps_tilt_gain: float = 2.0  # c of the velocity-aided tilt correction (dimensionless)
    gps_tilt_bias_gain: float = 0.2  # share of each GPS tilt correction fed to the gyro bias, 1/s


@dataclass
class EstimatorHealth:
    imu_fresh: bool = False
    gps_fresh: bool = False
    baro_fresh: bool = False
    attitude_initialised: bool = False
    diverged: bool = False
    rejected: dict = field(default_factory=dict)
    clipped: int = 0  # IMU samples with an accelerometer axis at its range (integrated, covariance widened)
    gated: dict = field(default_factory=lambda: {"gps_position": 0, "gps_velocity": 0, "baro": 0})
    fused: dict = field(default_factory=lambda: {"imu": 0, "gps": 0, "baro": 0})

    def reject(self, reason: str) -> None:
        self.rejected[reason] = self.rejected.get(reason, 0) + 1


class _AxisFilter:
    """One axis: state (p, v), covariance (ppp, ppv, pvv)."""

    __slots__ = ("p", "v", "ppp", "ppv", "pvv")

    def __init__(self, p0=0.0, var_p=1.0, var_v=0.25) -> None:
        self.p, self.v = p0, 0.0
        self.ppp, self.ppv, self.pvv = var_p, 0.0, var_v

    def predict(self, a: float, dt: float, q: float) -> None:
        self.p += self.v * dt + 0.5 * a * dt * dt
        self.v += a * dt
        ppp, ppv, pvv = self.ppp, self.ppv, self.pvv
        dt2 = dt * dt
        self.ppp = ppp + 2 * dt * ppv + dt2 * pvv + q * dt2 * dt / 3.0
        self.ppv = ppv + dt * pvv + q * dt2 / 2.0
        self.pvv = pvv + q * dt


class SampleFrontEnd:
    """What every estimator here does with a board sample before fusing it.

    Validation (rejected samples are counted by reason and never fused), the one frame
    conversion (FRD → FLU, NED → NWU), the local frame of GPS fixes, the barometer's
    offset, and the dispatch of a sample by its fields. Subclasses implement
    ``update_imu``, ``_fuse_gps(t, position_nwu, velocity_nwu, fix=None)``,
    ``_fuse_baro(t, altitude_m)``, ``position_z()`` and ``state()``.
    """

    #: Whether a measurement counts as fused when it arrives (its update is then made at once);
    #: a filter that fuses later (the ESKF's delayed horizon) counts it then, itself.
    COUNTS_AT_ARRIVAL = True
    #: What the flight core asks (:class:`controller.flight.Estimator`): these fuse the board's GPS
    #: fixes (the GPS timeout watches them), not a flight stack's own estimate.
    uses_gps = True
    takes_autopilot_state = False
    #: True: the work off the latency path (the ESKF's covariance step) waits for finish_cycle().
    defer_covariance = False

    def __init__(self, config: EstimatorConfig | None = None) -> None:
        self.cfg = config or EstimatorConfig()
        self.health = EstimatorHealth()
        self._last = {"imu": -math.inf, "gps": -math.inf, "baro": -math.inf, "mocap": -math.inf}
        self._baro_cal: list[float] = []
        self._baro_offset: float | None = None
        self._baro_first_t: float | None = None
        self._home = None
        if self.cfg.home_lat_deg is not None:
            self._set_home(self.cfg.home_lat_deg, self.cfg.home_lon_deg, self.cfg.home_alt_m or 0.0)
        mf = self.cfg.mag_field_ned_gauss
        self._mag_ref_heading = None if mf is None else math.atan2(-mf[1], mf[0])  # NWU heading of the field
        self._history: deque = deque()  # (t, snapshot) over the last history_s, for delayed GPS fixes
        self._history_s = self.cfg.history_s

    def _snapshot(self):
        """What a delayed measurement needs of the state at a past time (per filter)."""
        raise NotImplementedError

    def _remember(self, t: float) -> None:
        hist = self._history
        hist.append((t, self._snapshot()))
        while hist and hist[0][0] < t - self._history_s:
            hist.popleft()

    def _state_at(self, t: float):
        """The buffered ``(time, snapshot)`` nearest to, and not after, time t (None: older than the buffer)."""
        hist = self._history
        if not hist or t < hist[0][0] - 1e-9:
            return None
        t += 1e-9
        for entry in reversed(hist):  # from the newest: a fix is a few tens of samples old
            if entry[0] <= t:
                return entry
        return hist[0]

    def _set_home(self, lat, lon, alt) -> None:
        self._home = local_home(lat, lon, alt)

    @property
    def home(self) -> tuple[float, float, float, float, float] | None:
        """The local frame's origin (:func:`local_home`), None before the first good fix."""
        return self._home

    def set_origin(self, lat_deg: float, lon_deg: float, alt_m: float) -> None:
        """The local frame's origin from the board (a flight stack's EKF origin), if it has none yet."""
        if self._home is None:
            self._set_home(lat_deg, lon_deg, alt_m)

    def _finite(self, values) -> bool:
        if all(math.isfinite(v) for v in values):
            return True
        self.health.reject("non_finite")
        return False

    def _in_order(self, kind: str, t: float) -> bool:
        if t <= self._last[kind]:
            self.health.reject(f"{kind}_time_not_increasing")
            return False
        imu = self._last["imu"]
        if imu > -math.inf and t > imu + AHEAD_OF_IMU_LIMIT_S:
            # Stamped in the future of the IMU's clock (a forged or corrupt stamp): adopted, it
            # would make every real sample after it "not increasing" — or, for GPS, wait at the
            # head of the fusion buffer and hold every later fix behind it.
            self.health.reject(f"{kind}_time_ahead_of_imu")
            return False
        return True

    def _begin_imu(self, sample):
        """Validate and count an IMU sample: ``(t, dt, fx, fy, fz, ωx, ωy, ωz, mag or None)`` in
        FLU (m/s², rad/s, gauss), dt None on the first one (which initialises the attitude from
        the specific force and the field), or None if rejected (counted by reason). Runs on
        every IMU sample: kept lean."""
        t = sample.time_s
        ax, ay, az = sample.accel_frd_m_s2
        gx, gy, gz = sample.gyro_frd_rad_s
        # One test for all: a NaN or an infinity anywhere makes the sum non-finite.
        if not math.isfinite(t + ax + ay + az + gx + gy + gz):
            self.health.reject("non_finite")
            return None
        lim = ACCEL_CLIP_M_S2
        clipped = not (-lim < ax < lim and -lim < ay < lim and -lim < az < lim)
        if clipped:
            lim = ACCEL_REJECT_M_S2
            if not (-lim <= ax <= lim and -lim <= ay <= lim and -lim <= az <= lim):
                self.health.reject("accel_out_of_range")
                return None
        lim = GYRO_LIMIT_RAD_S
        if not (-lim <= gx <= lim and -lim <= gy <= lim and -lim <= gz <= lim):
            self.health.reject("gyro_out_of_range")
            return None
        last = self._last
        prev = last["imu"]
        if t <= prev:
            self.health.reject("imu_time_not_increasing")
            return None
        mag = None
        m_frd = sample.mag_frd_gauss
        if m_frd is not None and self._mag_ref_heading is not None:
            mx, my, mz = m_frd
            if math.isfinite(mx + my + mz):
                mag = (mx, -my, -mz)
        if clipped and math.isfinite(prev):
            # A saturated reading (the sensor's range, as a real one reports an impact): integrated
            # as read — it is the least the acceleration was — and the filter told how much
            # velocity change it may have missed (``_accel_clipped``). Dropping the sample, as this
            # did before, lost the whole impulse: a touchdown's 0.67 m/s (measured).
            self.health.clipped += 1
            self._accel_clipped(t, min(t - prev, 0.1))
        last["imu"] = t
        h = self.health
        h.imu_fresh = True
        h.fused["imu"] += 1
        if not h.attitude_initialised:
            self.q = self._initial_attitude((ax, -ay, -az), mag)
            h.attitude_initialised = True
            return t, None, ax, -ay, -az, gx, -gy, -gz, mag
        dt = t - prev
        # A gap: integrate no further than 0.1 s at once.
        return t, (dt if dt < 0.1 else 0.1), ax, -ay, -az, gx, -gy, -gz, mag

    def _accel_clipped(self, t: float, dt: float) -> None:
        """The accelerometer sample at ``t`` was at its range: over its ``dt`` s the specific force
        was larger by an unknown amount. Nothing here; the ESKF widens its velocity covariance."""

    def finish_cycle(self) -> None:
        """Work deferred off the control path (see :attr:`defer_covariance` in the ESKF); a no-op here."""

    def update_gps(self, sample) -> bool:
        self.finish_cycle()
        t = sample.time_s - self.cfg.gps_stamp_delay_s
        vel = sample.vel_ned_m_s
        if not self._finite((t, sample.lat_deg, sample.lon_deg, sample.alt_m, *vel)):
            return False
        if sample.fix_type < 3 or sample.satellites < 4:
            self.health.reject("gps_no_3d_fix")
            return False
        if abs(sample.lat_deg) > 90 or abs(sample.lon_deg) > 180:
            self.health.reject("gps_out_of_range")
            return False
        if not self._in_order("gps", t):
            return False
        self._last["gps"] = t
        if self._home is None:
            self._set_home(sample.lat_deg, sample.lon_deg, sample.alt_m)
        lat0, lon0, alt0, r_m, r_e = self._home
        north = math.radians(sample.lat_deg - lat0) * r_m
        east = math.radians(sample.lon_deg - lon0) * r_e
        self.health.gps_fresh = True
        axes = getattr(sample, "velocity_axes", 3)  # (samples are taken by their fields: an older one has all three)
        vel_nwu = (vel[0], -vel[1], -vel[2]) if axes >= 3 else (
            (vel[0], -vel[1], math.nan) if axes == 2 else (math.nan, math.nan, math.nan))  # not measured: NaN
        fused = self._fuse_gps(t, (north, -east, sample.alt_m - alt0), vel_nwu)
        if fused and self.COUNTS_AT_ARRIVAL:
            self.health.fused["gps"] += 1
        return fused

    def update_mocap(self, sample) -> bool:
        """A motion-capture fix (the lab's frame is this estimator's): a GPS fix with its own accuracy
        (``mocap_sigma_m``, ``mocap_yaw_sigma_rad``), a heading and no velocity."""
        self.finish_cycle()
        t, (x, y, z) = sample.time_s, sample.position_ned_m
        if not (self._finite((t, x, y, z)) and self._in_order("mocap", t)):
            return False
        self._last["mocap"] = t
        self.health.gps_fresh = True
        yaw = sample.yaw_ned_rad if self._finite(sample.q_ned_frd_wxyz) else math.nan
        fix = (self.cfg.mocap_sigma_m, -yaw, self.cfg.mocap_yaw_sigma_rad)
        fused = self._fuse_gps(t, (x, -y, -z), (math.nan, math.nan, math.nan), fix)
        if fused and self.COUNTS_AT_ARRIVAL:
            self.health.fused["mocap"] = self.health.fused.get("mocap", 0) + 1
        return fused

    def update_baro(self, sample) -> bool:
        self.finish_cycle()
        t, pressure = sample.time_s, sample.pressure_pa
        if not self._finite((t, pressure)):
            return False
        if not 1000.0 < pressure < 120000.0:
            self.health.reject("baro_out_of_range")
            return False
        if not self._in_order("baro", t):
            return False
        self._last["baro"] = t
        alt = _isa_altitude_m(pressure)
        if self._baro_offset is None:
            # Calibrate against a settled altitude: while the first GPS fixes are still pulling z
            # (a vehicle that powers up away from home), an offset taken now is metres off and the
            # barometer then drags z with it. Without GPS, after baro_calibration_wait_s.
            if self._baro_first_t is None:
                self._baro_first_t = t
            settled = self.position_sigma_m()[2] < self.cfg.baro_calibration_sigma_m
            if not settled and t - self._baro_first_t < self.cfg.baro_calibration_wait_s:
                return False
            self._baro_cal.append(alt - self.position_z())
            if len(self._baro_cal) >= self.cfg.baro_calibration_samples:
                self._baro_offset = sum(self._baro_cal) / len(self._baro_cal)
            return False
        self.health.baro_fresh = True
        ok = self._fuse_baro(t, alt - self._baro_offset)
        if ok and self.COUNTS_AT_ARRIVAL:
            self.health.fused["baro"] += 1
        return ok

    def ready(self, max_position_sigma_m: float = 0.3) -> bool:
        """Usable to fly on: attitude initialised, position fixes fused (GPS or motion capture) and
        the position settled (its standard deviation under ``max_position_sigma_m`` on every axis)."""
        h = self.health
        return (h.attitude_initialised and h.fused["gps"] + h.fused.get("mocap", 0) >= 3 and not h.diverged
                and max(self.position_sigma_m()) < max_position_sigma_m)  # fmt: skip

    def _restart_baro_calibration(self) -> None:
        """Take the barometer's offset again, from the next samples."""
        self._baro_offset, self._baro_cal, self._baro_first_t = None, [], None

    def update(self, sample) -> bool:
        """Dispatch a sample by its fields (IMU, GPS or barometer)."""
        if hasattr(sample, "gyro_frd_rad_s"):
            return self.update_imu(sample)
        if hasattr(sample, "lat_deg"):
            return self.update_gps(sample)
        if hasattr(sample, "pressure_pa"):
            return self.update_baro(sample)
        if hasattr(sample, "position_ned_m"):
            return self.update_mocap(sample)
        self.health.reject("unknown_sample")
        return False

    def euler(self) -> tuple[float, float, float]:
        return euler_from_quaternion(*self.q)

    def _initial_attitude(self, f, mag) -> tuple[float, float, float, float]:
        """Quaternion from the specific force (tilt) and the magnetometer (heading) at rest."""
        fx, fy, fz = f
        roll = math.atan2(fy, fz)
        pitch = math.atan2(-fx, math.hypot(fy, fz))
        yaw = 0.0
        if mag is not None:
            mx, my, mz = mag
            cr, sr, cp, sp = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch)
            # De-rotate the field by roll and pitch, then its heading gives the yaw.
            hx = mx * cp + my * sr * sp + mz * cr * sp
            hy = my * cr - mz * sr
            yaw = self._mag_ref_heading - math.atan2(hy, hx)
        return quaternion_from_euler(roll, pitch, yaw)


class MahonyEstimator(SampleFrontEnd):
    """Attitude (Mahony, GPS-velocity aided) and translation (per-axis KF); ``--estimator mahony``."""

    def __init__(self, config: EstimatorConfig | None = None) -> None:
        super().__init__(config)
        self.q = (1.0, 0.0, 0.0, 0.0)  # body FLU -> world NWU
        self.bias = [0.0, 0.0, 0.0]  # gyro bias, FLU rad/s
        self.rate = (0.0, 0.0, 0.0)
        self.accel = (0.0, 0.0, 0.0)
        self.axes = [_AxisFilter(), _AxisFilter(), _AxisFilter()]
        self._accel_world_lp = [0.0, 0.0, 0.0]
        self._gps_prev = None  # (t, velocity NWU) of the previous fix

    def position_z(self) -> float:
        return self.axes[2].p

    # -- IMU ----------------------------------------------------------------------------
    def update_imu(self, sample) -> bool:
        begun = self._begin_imu(sample)
        if begun is None:
            return False
        t, dt, fx, fy, fz, gx, gy, gz, mag = begun
        if dt is None:
            return True
        cfg = self.cfg
        w, x, y, z = self.q
        # Rotation body -> world (rows of R).
        r00, r01, r02 = 1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)
        r10, r11, r12 = 2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)
        r20, r21, r22 = 2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)
        # Predicted specific force in body: Rᵀ (a_world + g e_z), normalised.
        ax_w, ay_w, az_w = self._accel_world_lp
        sx, sy, sz = ax_w, ay_w, az_w + cfg.gravity_m_s2
        px = r00 * sx + r10 * sy + r20 * sz
        py = r01 * sx + r11 * sy + r21 * sz
        pz = r02 * sx + r12 * sy + r22 * sz
        nf = math.sqrt(fx * fx + fy * fy + fz * fz)
        npred = math.sqrt(px * px + py * py + pz * pz)
        ex = ey = ez = 0.0
        if nf > 1e-3 and npred > 1e-3:
            ux, uy, uz = fx / nf, fy / nf, fz / nf
            vx, vy, vz = px / npred, py / npred, pz / npred
            # e = measured × predicted: rotating the estimate by e aligns the prediction.
            ex, ey, ez = uy * vz - uz * vy, uz * vx - ux * vz, ux * vy - uy * vx
        mxb = myb = mzb = 0.0
        if mag is not None:
            mx, my, mz = mag
            hx = r00 * mx + r01 * my + r02 * mz
            hy = r10 * mx + r11 * my + r12 * mz
            if hx * hx + hy * hy > 1e-8:
                err = self._mag_ref_heading - math.atan2(hy, hx)
                err = (err + math.pi) % (2 * math.pi) - math.pi
                # A world-vertical correction of the heading, expressed in the body frame.
                k = cfg.mag_weight * err
                mxb, myb, mzb = r20 * k, r21 * k, r22 * k
        b = self.bias
        kr = cfg.kp_mag / max(cfg.kp, 1e-9)  # the heading error's weight in the bias integral
        b[0] -= cfg.ki * (ex + kr * mxb) * dt
        b[1] -= cfg.ki * (ey + kr * myb) * dt
        b[2] -= cfg.ki * (ez + kr * mzb) * dt
        wx = gx - b[0] + cfg.kp * ex + cfg.kp_mag * mxb
        wy = gy - b[1] + cfg.kp * ey + cfg.kp_mag * myb
        wz = gz - b[2] + cfg.kp * ez + cfg.kp_mag * mzb
        # q ← q ⊗ exp(ω dt), exact for a constant rate over the step.
        self.q = quat_times_exp(w, x, y, z, wx * dt, wy * dt, wz * dt)
        self.rate = (gx - b[0], gy - b[1], gz - b[2])
        # Translation: world acceleration from the (pre-update) attitude.
        aw = (r00 * fx + r01 * fy + r02 * fz, r10 * fx + r11 * fy + r12 * fz,
              r20 * fx + r21 * fy + r22 * fz - cfg.gravity_m_s2)  # fmt: skip
        for i in (0, 1, 2):
            self.axes[i].predict(aw[i], dt, cfg.accel_noise_psd)
        self.accel = aw
        self._remember(t)
        return True

    def _snapshot(self):
        return tuple((a.p, a.v, a.ppp, a.ppv, a.pvv) for a in self.axes)

    def _fuse(self, axis: int, which: int, z: float, r: float, t_meas: float, gate_key: str) -> bool:
        """Scalar update of an axis' position (which = 0) or velocity (1), valid at t_meas."""
        a = self.axes[axis]
        past = self._state_at(t_meas)
        if past is None:
            tp, (p, v, ppp, ppv, pvv) = self._last["imu"], (a.p, a.v, a.ppp, a.ppv, a.pvv)
        else:
            tp, states = past
            p, v, ppp, ppv, pvv = states[axis]
        if which == 0:
            innov, s, k0, k1 = z - p, ppp + r, ppp, ppv
        else:
            innov, s, k0, k1 = z - v, pvv + r, ppv, pvv
        if innov * innov > self.cfg.gate_sigma**2 * s:
            self.health.gated[gate_key] += 1
            return False
        k0, k1 = k0 / s, k1 / s
        dp, dv = k0 * innov, k1 * innov
        lag = max(self._last["imu"] - tp, 0.0)
        # Carry the correction to now: δx_now = Φ δx, P_now -= Φ K S Kᵀ Φᵀ.
        a.p += dp + lag * dv
        a.v += dv
        c0, c1 = k0 + lag * k1, k1
        a.ppp -= c0 * c0 * s
        a.ppv -= c0 * c1 * s
        a.pvv -= c1 * c1 * s
        # and to the buffered states after t_meas, for later delayed samples.
        hist = self._history
        for idx in range(len(hist)):
            th, states = hist[idx]
            if th <= tp:
                continue
            lst = list(states)
            pp, vv, q0, q1, q2 = lst[axis]
            d = th - tp
            lst[axis] = (pp + dp + d * dv, vv + dv, q0, q1, q2)
            hist[idx] = (th, tuple(lst))
        return True

    # -- GPS and barometer ------------------------------------------------------------
    def _fuse_gps(self, t: float, local, vel_nwu, fix=None) -> bool:
        """``fix``: :mod:`controller.fixes` (a motion-capture fix's heading is the ESKF's, not fused here)."""
        cfg = self.cfg
        self._aid_attitude(t, vel_nwu)
        sh, sv = cfg.gps_pos_sigma_m if fix is None else (fix[0], fix[0])
        rs = (sh * sh, sh * sh, sv * sv)
        rv = cfg.gps_vel_sigma_m_s**2
        fused = False
        for i in (0, 1, 2):
            fused |= self._fuse(i, 0, local[i], rs[i], t, "gps_position")
            if not math.isnan(vel_nwu[i]):  # (an axis the receiver did not measure: GPS_RAW_INT's vertical)
                fused |= self._fuse(i, 1, vel_nwu[i], rv, t, "gps_velocity")
        return fused

    def _aid_attitude(self, t: float, vel_nwu) -> None:
        """GPS-aided attitude: tilt from the velocity innovation, and the acceleration compensation."""
        cfg = self.cfg
        past = self._state_at(t)
        if past is not None and self.health.attitude_initialised:
            states = past[1]
            nx, ny = vel_nwu[0] - states[0][1], vel_nwu[1] - states[1][1]
            # Reject the aid with the same gate as the velocity update.
            s_min = min(states[0][4], states[1][4]) + cfg.gps_vel_sigma_m_s**2
            if nx * nx + ny * ny <= cfg.gate_sigma**2 * s_min * 2:
                c = cfg.gps_tilt_gain / cfg.gravity_m_s2
                tx, ty = -c * ny, c * nx  # c (ẑ × ν), world frame
                # Left-multiply by the small world rotation (tx, ty, 0).
                w, x, y, z = self.q
                hx, hy = 0.5 * tx, 0.5 * ty
                w, x, y, z = (w - hx * x - hy * y, x + hx * w - hy * z, y + hy * w + hx * z, z + hx * y - hy * x)
                n = 1.0 / math.sqrt(w * w + x * x + y * y + z * z)
                w, x, y, z = w * n, x * n, y * n, z * n
                self.q = (w, x, y, z)
                # The same correction in the body frame (Rᵀ t) nudges the gyro bias:
                # Δθ ≈ b̃ Δt per fix, so b -= g Δθ converges with time constant 1/g at any fix rate.
                bx = (1 - 2 * (y * y + z * z)) * tx + 2 * (x * y + w * z) * ty
                by = 2 * (x * y - w * z) * tx + (1 - 2 * (x * x + z * z)) * ty
                bz = 2 * (x * z + w * y) * tx + 2 * (y * z - w * x) * ty
                kb = cfg.gps_tilt_bias_gain
                self.bias[0] -= kb * bx
                self.bias[1] -= kb * by
                self.bias[2] -= kb * bz
        if self._gps_prev is not None:
            t0, v0 = self._gps_prev
            dt = t - t0
            if 0.0 < dt < 1.0:
                alpha = min(1.0, 2 * math.pi * cfg.accel_compensation_hz * dt)
                lp = self._accel_world_lp
                for i in (0, 1, 2):
                    lp[i] += alpha * ((vel_nwu[i] - v0[i]) / dt - lp[i])
        self._gps_prev = (t, vel_nwu)

    def _fuse_baro(self, t: float, altitude_m: float) -> bool:
        return self._fuse(2, 0, altitude_m, self.cfg.baro_sigma_m**2, t, "baro")

    # -- output -------------------------------------------------------------------------
    def state(self) -> StateEstimate:
        ax = self.axes
        self.health.diverged = not all(
            math.isfinite(a.p) and math.isfinite(a.v) and 0 <= a.ppp < 1e6 for a in ax
        ) or not all(math.isfinite(v) for v in self.q)
        return StateEstimate((ax[0].p, ax[1].p, ax[2].p), (ax[0].v, ax[1].v, ax[2].v), self.euler(), self.rate,
                             tuple(self.accel))  # fmt: skip

    def position_sigma_m(self) -> tuple[float, float, float]:
        return tuple(math.sqrt(max(a.ppp, 0.0)) for a in self.axes)  # type: ignore[return-value]
