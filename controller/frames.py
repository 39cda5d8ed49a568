"""Rotations and the local frame on the Earth, as the estimators and the flight stacks' adapters use
them: quaternions (w, x, y, z) and ZYX Euler angles, the WGS-84 local origin."""

from __future__ import annotations

import math

WGS84_A_M = 6378137.0
WGS84_E2 = 6.69437999014e-3


def euler_from_quaternion(w: float, x: float, y: float, z: float) -> tuple[float, float, float]:
    """A unit quaternion (w, x, y, z) → ZYX Euler angles (roll, pitch, yaw), rad, in its frames."""
    return (math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y)),
            math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x)))),
            math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))  # fmt: skip


def quaternion_from_euler(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """ZYX Euler angles (rad) → the unit quaternion (w, x, y, z), in the angles' own frames. (The plant
    has its own, sim.plant.quaternion_from_euler: sim never imports the controller.)"""
    cr, sr = math.cos(0.5 * roll), math.sin(0.5 * roll)
    cp, sp = math.cos(0.5 * pitch), math.sin(0.5 * pitch)
    cy, sy = math.cos(0.5 * yaw), math.sin(0.5 * yaw)
    return (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)  # fmt: skip


def local_home(lat_deg: float, lon_deg: float, alt_m: float) -> tuple[float, float, float, float, float]:
    """A local frame's origin on the WGS-84 ellipsoid: (lat, lon, alt, meridian radius, the radius
    of its parallel), m — north = Δlat (rad) × the first, east = Δlon (rad) × the second."""
    lat0 = math.radians(lat_deg)
    k = 1.0 - WGS84_E2 * math.sin(lat0) ** 2
    return (lat_deg, lon_deg, alt_m, WGS84_A_M * (1 - WGS84_E2) / k**1.5, WGS84_A_M / math.sqrt(k) * math.cos(lat0))


def quat_times_exp(w, x, y, z, rx, ry, rz) -> tuple[float, float, float, float]:
    """``q ⊗ exp(r)``, normalised: q = (w, x, y, z), r a body-frame rotation vector (rad)."""
    ang2 = rx * rx + ry * ry + rz * rz
    if ang2 > 1e-24:
        ang = math.sqrt(ang2)
        s = math.sin(0.5 * ang) / ang
        dw, dx, dy, dz = math.cos(0.5 * ang), rx * s, ry * s, rz * s
    else:
        dw, dx, dy, dz = 1.0, 0.5 * rx, 0.5 * ry, 0.5 * rz
    w, x, y, z = (w * dw - x * dx - y * dy - z * dz, w * dx + x * dw + y * dz - z * dy,
                  w * dy - x * dz + y * dw + z * dx, w * dz + x * dy - y * dx + z * dw)  # fmt: skip
    n = 1.0 / math.sqrt(w * w + x * x + y * y + z * z)
    return (w * n, x * n, y * n, z * n)


def rotation_matrix(q) -> tuple[tuple[float, float, float], ...]:
    """The rotation matrix (rows) of the unit quaternion (w, x, y, z): body → world."""
    w, x, y, z = q
    return (
        (1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)),
        (2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)),
        (2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)),
    )
