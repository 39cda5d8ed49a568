"""The references the flight phases fly outside the mission: climbs, returns, brakes and descents.

All in the paper's frame (world z up, m), each ``sample(t)`` pure, smooth (position, velocity and
acceleration continuous) and at rest at its end.

* :class:`MinJerkMove` — from rest at one point to rest at another, a minimum-jerk quintic on
  every axis (the take-off's climb to the mission's start, a return above home, a descent).
* :class:`BrakeMove` — from the vehicle's motion (position, velocity, acceleration: the governed
  reference's at the end of the mission) to rest, a quintic per axis whose deceleration peaks at a
  given value. A mission that ends at speed (a circle at 2 m/s) used to be followed by a descent
  from rest where the vehicle was: a step from 2 m/s to 0 in the reference, which the position
  law met at its tilt limit (36-41° on jMAVSim; on a 1.5 kg airframe the landing went 1.07 m
  from its reference at 38.7°).
* :class:`Landing` — a brake (if the vehicle moves) and then the descent to the ground.
"""

from __future__ import annotations

import math

from controller.reference import ReferenceSample, min_jerk

#: s. The shortest brake: below this the vehicle is as good as still.
BRAKE_MIN_S = 0.2
#: m/s, m/s². Slower and gentler than this at the mission's end: no brake, the descent at once.
STILL_M_S = 0.02
STILL_M_S2 = 0.05


class MinJerkMove:
    """From ``p0`` to ``p1`` (m) from ``t0``: a minimum-jerk move on every axis whose vertical peak
    speed is ``speed_m_s`` (at least 0.5 s), yaw held."""

    def __init__(self, p0, p1, yaw_rad: float, t0: float, speed_m_s: float) -> None:
        self.p0, self.p1, self.yaw, self.t0 = tuple(p0), tuple(p1), yaw_rad, t0
        self.duration = max(1.875 * abs(self.p1[2] - self.p0[2]) / speed_m_s, 0.5)
        self.t_end = t0 + self.duration

    @classmethod
    def descent(cls, start: ReferenceSample, t0: float, speed_m_s: float) -> MinJerkMove:
        """Hold x, y and yaw of ``start`` and bring z to the ground."""
        x, y, z = start.position_m
        return cls((x, y, max(z, 0.0)), (x, y, 0.0), start.yaw_rad, t0, speed_m_s)

    def at_least(self, duration_s: float) -> MinJerkMove:
        """The same move over at least ``duration_s`` (a horizontal distance the speed limit needs)."""
        if duration_s > self.duration:
            self.duration = duration_s
            self.t_end = self.t0 + duration_s
        return self

    def sample(self, t: float) -> ReferenceSample:
        pos, vel, acc = [], [], []
        for k in range(3):
            p, v, a = min_jerk(t, self.t0, self.duration, self.p0[k], self.p1[k])
            pos.append(p)
            vel.append(v)
            acc.append(a)
        return ReferenceSample(tuple(pos), tuple(vel), tuple(acc), self.yaw)


def _quintic(p0: float, v0: float, a0: float, p1: float, T: float) -> tuple[float, ...]:
    """Coefficients c0..c5 of the quintic with p, v, a = (p0, v0, a0) at 0 and (p1, 0, 0) at ``T``."""
    d = p1 - p0 - v0 * T - 0.5 * a0 * T * T
    dv = -v0 - a0 * T
    da = -a0
    c3 = (10.0 * d - 4.0 * dv * T + 0.5 * da * T * T) / T**3
    c4 = (-15.0 * d + 7.0 * dv * T - da * T * T) / T**4
    c5 = (6.0 * d - 3.0 * dv * T + 0.5 * da * T * T) / T**5
    return p0, v0, 0.5 * a0, c3, c4, c5


class BrakeMove:
    """From ``p0, v0, a0`` (m, m/s, m/s², world) at ``t0`` to rest: on each axis a quintic whose end
    position is where a smooth stop from that motion comes to rest (``p0 + v0 T/2 + a0 T²/12``, the
    minimum-jerk stop: the velocity falls monotonically to zero, no overshoot back), over the time
    ``T`` in which the speed's fall stays under ``decel_m_s2`` and the jerk it starts with under
    ``jerk_m_s3`` (on an axis starting at ``v``: ``v(u) = v (1 − 3u² + 2u³)``, peak deceleration
    ``1.5 v/T``, initial jerk ``6 v/T²``; at ``a``: initial jerk ``4 a/T``). Yaw held."""

    def __init__(self, p0, v0, a0, yaw_rad: float, t0: float, decel_m_s2: float, jerk_m_s3: float) -> None:
        speed = math.sqrt(sum(v * v for v in v0))
        accel = math.sqrt(sum(a * a for a in a0))
        T = max(1.5 * speed / decel_m_s2, math.sqrt(6.0 * speed / jerk_m_s3), 4.0 * accel / jerk_m_s3, BRAKE_MIN_S)
        self.t0, self.duration, self.t_end, self.yaw = t0, T, t0 + T, yaw_rad
        self.p1 = tuple(p + v * T / 2.0 + a * T * T / 12.0 for p, v, a in zip(p0, v0, a0))
        self._c = [_quintic(p, v, a, e, T) for p, v, a, e in zip(p0, v0, a0, self.p1)]

    def sample(self, t: float) -> ReferenceSample:
        s = min(max(t - self.t0, 0.0), self.duration)
        pos, vel, acc = [], [], []
        for c0, c1, c2, c3, c4, c5 in self._c:
            pos.append(c0 + s * (c1 + s * (c2 + s * (c3 + s * (c4 + s * c5)))))
            vel.append(c1 + s * (2 * c2 + s * (3 * c3 + s * (4 * c4 + s * 5 * c5))))
            acc.append(2 * c2 + s * (6 * c3 + s * (12 * c4 + s * 20 * c5)))
        if t >= self.t_end:
            return ReferenceSample(self.p1, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), self.yaw)
        return ReferenceSample(tuple(pos), tuple(vel), tuple(acc), self.yaw)


class Landing:
    """A brake from the reference's motion (none when it is still), then the descent from where the
    brake ends. ``t0``: when the landing began (its timeout counts from here)."""

    def __init__(self, start: ReferenceSample, t0: float, land_speed_m_s: float, decel_m_s2: float,
                 jerk_m_s3: float) -> None:  # fmt: skip
        self.t0 = t0
        speed = math.sqrt(sum(v * v for v in start.velocity_m_s))
        accel = math.sqrt(sum(a * a for a in start.accel_m_s2))
        self.brake = None
        if speed > STILL_M_S or accel > STILL_M_S2:
            self.brake = BrakeMove(start.position_m, start.velocity_m_s, start.accel_m_s2, start.yaw_rad, t0,
                                   decel_m_s2, jerk_m_s3)  # fmt: skip
            start = self.brake.sample(self.brake.t_end)
        self.descent = MinJerkMove.descent(start, self.brake.t_end if self.brake else t0, land_speed_m_s)
        self.t_end = self.descent.t_end

    @property
    def braking_until_s(self) -> float:
        return self.brake.t_end if self.brake is not None else self.t0

    def sample(self, t: float) -> ReferenceSample:
        if self.brake is not None and t < self.brake.t_end:
            return self.brake.sample(t)
        return self.descent.sample(t)
