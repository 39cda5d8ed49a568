"""The board's sensor samples, in the wire's frames (FRD body, NED world) and SI units.

One definition for both sides of the link: the plant's sensor models (:mod:`sim.sensors`)
produce them, the codec (:mod:`firmware_link.codec`) decodes them off the wire, and the
estimator reads them by field name. Plain data, no imports: the plant can use them without
pulling in MAVLink, and the companion never imports the plant.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class ImuSample:
    time_s: float
    accel_frd_m_s2: tuple[float, float, float]  # specific force; level at rest ≈ (0, 0, −g)
    gyro_frd_rad_s: tuple[float, float, float]
    mag_frd_gauss: tuple[float, float, float]


@dataclass(frozen=True)
class BaroSample:
    time_s: float
    pressure_pa: float
    temperature_c: float
    pressure_altitude_m: float  # ISA altitude of the measured pressure (AMSL)


@dataclass(frozen=True)
class GpsSample:
    time_s: float  # time of validity (a source that stamps on sending: the estimator is told the delay)
    lat_deg: float
    lon_deg: float
    alt_m: float  # AMSL
    vel_ned_m_s: tuple[float, float, float]
    fix_type: int  # GPS_FIX_TYPE: 3 = 3D, 6 = RTK fixed
    satellites: int
    eph_m: float
    epv_m: float
    # Which of vel_ned_m_s were measured: 3 all (HIL_GPS); 2 north and east only (GPS_RAW_INT's ground
    # speed and course: no vertical velocity, the down component 0 and not to be fused); 0 none.
    velocity_axes: int = 3


@dataclass(frozen=True)
class MocapSample:
    """A motion-capture fix (ATT_POS_MOCAP, VISION_POSITION_ESTIMATE): the position in the local
    NED frame (m) and the attitude (body FRD → world NED, w x y z), valid at ``time_s``."""

    time_s: float
    position_ned_m: tuple[float, float, float]
    q_ned_frd_wxyz: tuple[float, float, float, float]

    @property
    def yaw_ned_rad(self) -> float:
        w, x, y, z = self.q_ned_frd_wxyz
        return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


@dataclass(frozen=True)
class AttitudeSample:
    """A flight stack's own attitude estimate (ATTITUDE_QUATERNION): body FRD → world NED."""

    time_s: float
    q_ned_frd_wxyz: tuple[float, float, float, float]
    rates_frd_rad_s: tuple[float, float, float]


@dataclass(frozen=True)
class LocalPositionSample:
    """A flight stack's own position estimate (LOCAL_POSITION_NED): its EKF origin, NED."""

    time_s: float
    position_ned_m: tuple[float, float, float]
    velocity_ned_m_s: tuple[float, float, float]
