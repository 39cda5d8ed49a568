"""Reference trajectories: position, velocity, acceleration and yaw with its rates.

All in the paper's frame (world z up). ``sample(t)`` is pure.

* :class:`PaperSquare` — MATH.md §5: xd 0.6 → 0.3 at 10 s and back at 30 s, yd at
  20 s and 40 s, zd 0.6 → 0 at 50 s, ψd = 0.5 rad, from rest at the origin.
  **[choice]** "Square continuous": every jump, the initial ones at t = 0 included,
  is a minimum-jerk quintic of ``smoothing_s`` seconds (default 2 s) starting at the
  jump time, so q̇d and q̈d are continuous and zero at both ends.
* :class:`Hover`, :class:`Step` — constant and a single smoothed step; :func:`waypoints` —
  timed moves between points, starting at the first.
* :class:`Circle`, :class:`Lemniscate` — smooth 3D paths with closed-form rates.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class ReferenceSample:
    position_m: tuple[float, float, float]
    velocity_m_s: tuple[float, float, float]
    accel_m_s2: tuple[float, float, float]
    yaw_rad: float
    yaw_rate_rad_s: float = 0.0
    yaw_accel_rad_s2: float = 0.0


def min_jerk(t: float, t0: float, duration: float, start: float, end: float) -> tuple[float, float, float]:
    """Value, rate, acceleration of a quintic from ``start`` to ``end`` over [t0, t0 + duration]."""
    if t <= t0:
        return start, 0.0, 0.0
    if t >= t0 + duration:
        return end, 0.0, 0.0
    s = (t - t0) / duration
    d = end - start
    pos = start + d * (10 * s**3 - 15 * s**4 + 6 * s**5)
    vel = d * (30 * s**2 - 60 * s**3 + 30 * s**4) / duration
    acc = d * (60 * s - 180 * s**2 + 120 * s**3) / duration**2
    return pos, vel, acc


@dataclass(frozen=True)
class StepSchedule:
    """A piecewise-constant signal (value after each switch time) with smoothed jumps."""

    initial: float
    switches: tuple[tuple[float, float], ...]  # (time, new value)
    smoothing_s: float

    def sample(self, t: float) -> tuple[float, float, float]:
        value, rate, acc = self.initial, 0.0, 0.0
        prev = self.initial
        for t_switch, new in self.switches:
            if t < t_switch:
                break
            value, rate, acc = min_jerk(t, t_switch, self.smoothing_s, prev, new)
            prev = new
        return value, rate, acc


class ScheduleReference:
    """Independent step schedules per axis (x, y, z, yaw)."""

    def __init__(self, x: StepSchedule, y: StepSchedule, z: StepSchedule, yaw: StepSchedule) -> None:
        self.axes = (x, y, z)
        self.yaw = yaw

    def sample(self, t: float) -> ReferenceSample:
        x, y, z = self.axes
        (px, vx, ax), (py, vy, ay), (pz, vz, az) = x.sample(t), y.sample(t), z.sample(t)
        psi, dpsi, ddpsi = self.yaw.sample(t)
        return ReferenceSample((px, py, pz), (vx, vy, vz), (ax, ay, az), psi, dpsi, ddpsi)

    def step_times(self) -> list[float]:
        """The times at which some axis starts a step: the legs' boundaries."""
        times = {t for a in (*self.axes, self.yaw) for t, _ in a.switches}
        return sorted(times)


def paper_square(smoothing_s: float = 2.0) -> ScheduleReference:
    s = smoothing_s
    return ScheduleReference(
        x=StepSchedule(0.0, ((0.0, 0.6), (10.0, 0.3), (30.0, 0.6)), s),
        y=StepSchedule(0.0, ((0.0, 0.6), (20.0, 0.3), (40.0, 0.6)), s),
        z=StepSchedule(0.0, ((0.0, 0.6), (50.0, 0.0)), s),
        yaw=StepSchedule(0.0, ((0.0, 0.5),), s),
    )


def hover(position_m=(0.0, 0.0, 1.0), yaw_rad: float = 0.0, smoothing_s: float = 2.0) -> ScheduleReference:
    x, y, z = position_m
    return ScheduleReference(
        StepSchedule(0.0, ((0.0, x),), smoothing_s), StepSchedule(0.0, ((0.0, y),), smoothing_s),
        StepSchedule(0.0, ((0.0, z),), smoothing_s), StepSchedule(0.0, ((0.0, yaw_rad),), smoothing_s),
    )  # fmt: skip


def step(axis: int, size: float, at_s: float = 5.0, altitude_m: float = 1.0, smoothing_s: float = 0.5):
    """Hover at ``altitude_m``, then a step of ``size`` on axis 0/1/2 (x/y/z) at ``at_s``."""
    base = [0.0, 0.0, altitude_m]
    scheds = []
    for k in range(3):
        sw = [(0.0, base[k])] + ([(at_s, base[k] + size)] if k == axis else [])
        scheds.append(StepSchedule(0.0, tuple(sw), 2.0 if k == 2 else smoothing_s))
    return ScheduleReference(*scheds, StepSchedule(0.0, (), smoothing_s))


def waypoints(points, smoothing_s: float = 0.5, yaw_rad: float = 0.0) -> ScheduleReference:
    """Go to each point ``[t, x, y, z]`` at its time (a minimum-jerk move of ``smoothing_s``);
    the first point is where the reference starts. A move faster than the vehicle can fly is
    the reference governor's to slow down (:mod:`controller.governor`)."""
    pts = [tuple(float(v) for v in p) for p in points]
    if not pts or any(len(p) != 4 for p in pts):
        raise TypeError("points: a list of [t, x, y, z]")
    if any(b[0] <= a[0] for a, b in zip(pts, pts[1:])):
        raise TypeError("points: times must increase")
    axes = [StepSchedule(pts[0][k + 1], tuple((p[0], p[k + 1]) for p in pts[1:]), smoothing_s) for k in range(3)]
    return ScheduleReference(*axes, StepSchedule(yaw_rad, (), smoothing_s))


@dataclass(frozen=True)
class Circle:
    """Climb to ``altitude_m`` over ``climb_s``, then a horizontal circle of ``radius_m``.

    The angular rate ramps up with a quintic over ``spin_up_s`` so that the reference
    stays continuous in acceleration.
    """

    radius_m: float = 1.0
    period_s: float = 10.0
    altitude_m: float = 1.0
    climb_s: float = 3.0
    spin_up_s: float = 3.0

    def _phase(self, t: float) -> tuple[float, float, float]:
        w = 2 * math.pi / self.period_s
        t0, tu = self.climb_s, self.spin_up_s
        if t <= t0:
            return 0.0, 0.0, 0.0
        tau = t - t0
        if tau >= tu:
            return w * (tau - tu / 2.0), w, 0.0
        # ω(τ) = w · mj(τ/tu) with mj the min-jerk profile 0 → 1; θ = ∫ω.
        s = tau / tu
        mj = 10 * s**3 - 15 * s**4 + 6 * s**5
        dmj = (30 * s**2 - 60 * s**3 + 30 * s**4) / tu
        integral = tu * (2.5 * s**4 - 3 * s**5 + s**6)
        return w * integral, w * mj, w * dmj

    def sample(self, t: float) -> ReferenceSample:
        z, vz, az = min_jerk(t, 0.0, self.climb_s, 0.0, self.altitude_m)
        th, om, al = self._phase(t)
        r = self.radius_m
        c, s = math.cos(th), math.sin(th)
        # Start at (0, 0): centre at (-r, 0).
        pos = (r * c - r, r * s, z)
        vel = (-r * s * om, r * c * om, vz)
        acc = (-r * c * om * om - r * s * al, -r * s * om * om + r * c * al, az)
        return ReferenceSample(pos, vel, acc, 0.0)

    def step_times(self) -> list[float]:
        """None: a continuous path has no legs (no step to settle to)."""
        return []


@dataclass(frozen=True)
class Lemniscate:
    """A figure-eight (lemniscate of Gerono) at ``altitude_m`` with a gentle vertical wave."""

    size_m: float = 1.0
    period_s: float = 12.0
    altitude_m: float = 1.0
    climb_s: float = 3.0

    def sample(self, t: float) -> ReferenceSample:
        z0, vz0, az0 = min_jerk(t, 0.0, self.climb_s, 0.0, self.altitude_m)
        if t <= self.climb_s:
            return ReferenceSample((0.0, 0.0, z0), (0.0, 0.0, vz0), (0.0, 0.0, az0), 0.0)
        w = 2 * math.pi / self.period_s
        tau = t - self.climb_s
        # Envelope e(τ) from 0 to 1 over one period keeps the start smooth.
        e, de, dde = min_jerk(tau, 0.0, self.period_s, 0.0, 1.0)
        a = self.size_m
        sx, cx = math.sin(w * tau), math.cos(w * tau)
        s2, c2 = math.sin(2 * w * tau), math.cos(2 * w * tau)
        fx, dfx, ddfx = a * sx, a * w * cx, -a * w * w * sx
        fy, dfy, ddfy = 0.5 * a * s2, a * w * c2, -2 * a * w * w * s2
        fz, dfz, ddfz = 0.1 * a * s2, 0.2 * a * w * c2, -0.4 * a * w * w * s2
        pos = (e * fx, e * fy, z0 + e * fz)
        vel = (de * fx + e * dfx, de * fy + e * dfy, vz0 + de * fz + e * dfz)
        acc = (dde * fx + 2 * de * dfx + e * ddfx, dde * fy + 2 * de * dfy + e * ddfy,
               az0 + dde * fz + 2 * de * dfz + e * ddfz)  # fmt: skip
        return ReferenceSample(pos, vel, acc, 0.0)

    def step_times(self) -> list[float]:
        """None: a continuous path has no legs (no step to settle to)."""
        return []


REFERENCES = {
    "paper-square": paper_square,
    "hover": hover,
    "step": step,
    "waypoints": waypoints,
    "circle": Circle,
    "lemniscate": Lemniscate,
}
