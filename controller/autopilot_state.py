"""The flight stack's own estimate as the controller's state (``fly --state autopilot``).

For a board that runs its own estimator (ArduPilot's EKF3, PX4's EKF2) and cannot stream raw IMU
at the loop rate, or when its estimate is the one to trust: ATTITUDE_QUATERNION (attitude and
body rates, FRD → NED) and LOCAL_POSITION_NED (position and velocity from the stack's EKF origin)
in, :class:`controller.cascade.StateEstimate` out — the same interface as the estimators of
:mod:`controller.estimator`, so the companion and the flight phases do not know which one runs.

Frames are converted once, here, on entry: world NED → NWU (the paper's z up), body FRD → FLU.
The IMU samples that pace the loop only give the world acceleration (rotated by the stack's
attitude, gravity removed), which the position loop takes in place of differenced velocities.

Usable (``ready``) when both streams have come within ``stale_s`` of the newest IMU sample (a
stream that stops in flight makes it unusable: the companion's estimate-loss rules apply). Pure:
no I/O, no clock but the samples'."""

from __future__ import annotations

import math

from controller.cascade import StateEstimate
from controller.estimator import EstimatorHealth
from controller.frames import euler_from_quaternion, local_home


def _rotate(q, v) -> tuple[float, float, float]:
    """``v`` (body) rotated by the unit quaternion ``q`` (w, x, y, z) into the world."""
    w, x, y, z = q
    vx, vy, vz = v
    # t = 2 q_vec × v; v' = v + w t + q_vec × t
    tx, ty, tz = 2 * (y * vz - z * vy), 2 * (z * vx - x * vz), 2 * (x * vy - y * vx)
    return (vx + w * tx + (y * tz - z * ty), vy + w * ty + (z * tx - x * tz), vz + w * tz + (x * ty - y * tx))


class AutopilotStateEstimator:
    """The stack's estimate, re-expressed for the controller (module docstring)."""

    COUNTS_AT_ARRIVAL = True
    takes_autopilot_state = True  # the companion hands it ATTITUDE_QUATERNION and LOCAL_POSITION_NED
    uses_gps = True  # the stack's position hangs on its GPS: the core's GPS timeout watches its fixes
    defer_covariance = False  # nothing to defer
    cfg = None  # no settings of its own (the stack's)

    def __init__(self, gravity_m_s2: float = 9.80665, stale_s: float = 0.25) -> None:
        self.gravity_m_s2 = gravity_m_s2
        self.stale_s = stale_s
        self.health = EstimatorHealth()
        self.health.fused = {"imu": 0, "attitude": 0, "position": 0}
        self.q = (1.0, 0.0, 0.0, 0.0)  # body FLU → world NWU
        self._rates = (0.0, 0.0, 0.0)
        self._pos = (0.0, 0.0, 0.0)
        self._vel = (0.0, 0.0, 0.0)
        self._accel: tuple[float, float, float] | None = None
        self._t_att = self._t_pos = -math.inf
        self._t_imu = -math.inf
        self.home: tuple | None = None  # set_origin

    def set_origin(self, lat_deg: float, lon_deg: float, alt_m: float) -> None:
        """The stack's EKF origin (GPS_GLOBAL_ORIGIN): where its local NED frame is, on the globe
        (``home`` as the estimators of :mod:`controller.estimator` keep it: a simulator's truth,
        in latitude and longitude, is put in the same local frame for the verdict)."""
        self.home = local_home(lat_deg, lon_deg, alt_m)

    def update(self, sample) -> bool:
        """One sample from the link: an IMU, attitude or local-position sample (others are not
        this estimator's: refused, counted by kind)."""
        if hasattr(sample, "q_ned_frd_wxyz"):
            w, x, y, z = sample.q_ned_frd_wxyz
            self.q = (w, x, -y, -z)  # NED/FRD → NWU/FLU
            r = sample.rates_frd_rad_s
            self._rates = (r[0], -r[1], -r[2])
            self._t_att = sample.time_s
            self.health.attitude_initialised = True
            self.health.fused["attitude"] += 1
            return True
        if hasattr(sample, "position_ned_m"):
            p, v = sample.position_ned_m, sample.velocity_ned_m_s
            self._pos, self._vel = (p[0], -p[1], -p[2]), (v[0], -v[1], -v[2])
            self._t_pos = sample.time_s
            self.health.gps_fresh = True
            self.health.fused["position"] += 1
            return True
        if hasattr(sample, "accel_frd_m_s2"):
            a = sample.accel_frd_m_s2
            f = _rotate(self.q, (a[0], -a[1], -a[2]))  # specific force, world NWU
            self._accel = (f[0], f[1], f[2] - self.gravity_m_s2)
            self._t_imu = sample.time_s
            self.health.imu_fresh = True
            self.health.fused["imu"] += 1
            return True
        kind = type(sample).__name__
        self.health.reject(f"not_used_{kind}")
        return False

    def state(self) -> StateEstimate:
        self.health.diverged = not all(math.isfinite(v) for v in (*self._pos, *self._vel, *self.q))
        return StateEstimate(self._pos, self._vel, euler_from_quaternion(*self.q), self._rates, self._accel)

    def ready(self) -> bool:
        """Both of the stack's streams within ``stale_s`` of the newest IMU sample."""
        fresh = self._t_imu - self._t_att <= self.stale_s and self._t_imu - self._t_pos <= self.stale_s
        return fresh and not self.health.diverged

    def position_sigma_m(self) -> tuple[float, float, float]:
        """Unknown (the stack's covariance is not streamed): zero when fresh, infinite when stale."""
        return (0.0, 0.0, 0.0) if self._t_imu - self._t_pos <= self.stale_s else (math.inf,) * 3

    def finish_cycle(self) -> None:
        """No deferred work."""
