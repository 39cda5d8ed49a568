"""What a position fix is to the estimators: a GPS fix or a motion-capture fix, the axes of its
velocity it measured, its accuracy and its heading.

A GPS fix has a position and a velocity (NaN on an axis the receiver did not measure: GPS_RAW_INT
has no vertical velocity); a motion-capture fix a position and a heading and no velocity. Both go
through the estimators' one GPS update (:meth:`controller.eskf.EskfEstimator._fuse_gps`), told
apart by the ``fix`` they carry: None for a GPS fix, ``(position sigma m, yaw NWU rad, yaw sigma
rad)`` for a motion-capture one.
"""

from __future__ import annotations

import math

from controller.frames import euler_from_quaternion, quaternion_from_euler, rotation_matrix

#: m²/s². The variance given a GPS velocity axis the receiver did not measure (GPS_RAW_INT has no
#: vertical velocity): its innovation is zero, so the update learns nothing from it.
UNMEASURED_VARIANCE = 1e12


def measured_velocity(vel_nwu, current, var: float) -> tuple[list[float], list[float]]:
    """A fix's velocity (NWU, NaN on an axis not measured) as the update takes it: each axis not
    measured at the current estimate with :data:`UNMEASURED_VARIANCE`. Returns (velocity, variances)."""
    v = [float(c) if math.isnan(m) else float(m) for m, c in zip(vel_nwu, current)]
    return v, [UNMEASURED_VARIANCE if math.isnan(m) else var for m in vel_nwu]


def fix_sigmas(cfg, fix) -> tuple[float, float]:
    """A fix's position sigmas (horizontal, vertical), m: the GPS's configured ones, or a
    motion-capture fix's own (``fix[0]`` on every axis)."""
    return cfg.gps_pos_sigma_m if fix is None else (fix[0], fix[0])


def fix_kind(fix) -> str:
    """What a fix is counted as: ``"gps"``, or ``"mocap"`` for a motion-capture fix."""
    return "gps" if fix is None else "mocap"


def heading_as_field(q_wxyz, yaw_nwu: float) -> tuple[float, float, float]:
    """The body-frame unit vector that a field pointing north (heading 0) would be if the vehicle
    had the estimate's roll and pitch and the yaw ``yaw_nwu``: fused as a magnetometer reading
    against a reference heading of 0, its innovation is the measured yaw minus the estimate's."""
    roll, pitch, _ = euler_from_quaternion(*q_wxyz)
    return rotation_matrix(quaternion_from_euler(roll, pitch, yaw_nwu))[0]  # Rᵀ (1, 0, 0): R's first row
