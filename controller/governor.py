"""The reference governor: what the position loop is asked to track, within the vehicle's limits.

A reference the vehicle can follow (speed and acceleration within :class:`DemandLimits`)
passes through unchanged, bit for bit: the paper's square never touches a limit (peak
0.26 m/s, 0.87 m/s²), so its figures are the paper's. A reference it cannot follow — a 4 m
step over 0.5 s asks for 92 m/s² — is replaced by a governed one: a critically damped
tracker of the raw reference (natural frequency ``governor_hz``; the raw acceleration fed
forward only near it), the speed limits a soft ceiling on its acceleration, the acceleration
clipped to its limits (horizontal ones on the xy vector, so a diagonal keeps its direction)
and moved at no more than ``jerk_m_s3``. Measured, truth-fed at 1 kHz on a 10 m step: with
hard speed clipping and the raw feedforward everywhere, the governed reference's
acceleration jumped (+3 → −3 m/s² when the raw step began to decelerate, 3 → 0 at the speed
limit) and each jump kicked the position law to the 35° tilt limit. Once the governed reference has caught up
(position within 1 mm, speed within 1 mm/s) and the raw one is within limits again, the raw
one is passed through once more.

Why here and not inside the sliding-mode laws: the laws' fixed-time argument is about the
error ``e = q − qd``; with a feasible ``qd`` the error stays small and the law is the paper's.
Bounding the demand upstream keeps every law (FTFOSMC, FOSMC, BSMC) unchanged; the position
law's own output is still clipped to the tilt limit with conditional integration.

The governor also starts the mission: it is initialised at the vehicle's estimated position
and velocity, so a vehicle released in the air, or lifting off with upward speed, is led
to the reference instead of being stepped to it.

Pure: ``sample(t, raw)`` once per control period, ``dt`` fixed.
"""

from __future__ import annotations

import math

from controller.config import DemandLimits
from controller.reference import ReferenceSample

CAUGHT_UP_M = 1e-3
CAUGHT_UP_M_S = 1e-3
CAUGHT_UP_M_S2 = 0.05
# The raw acceleration is fed forward with weight 1/(1 + (Δp/FF_RANGE_M)² + (Δv/FF_RANGE_M_S)²): whole
# near the raw reference (0.1 and 0.1 made the governed start of the paper's square lag and overshoot
# its first leg by 8.5 %), nothing far behind a step.
FF_RANGE_M = 1.0
FF_RANGE_M_S = 1.0
SPEED_GAIN = 2.0  # 1/s: how the acceleration gives way as the speed nears its limit


class ReferenceGovernor:
    def __init__(self, limits: DemandLimits, dt_s: float) -> None:
        self.limits = limits
        self.dt = dt_s
        w = 2.0 * math.pi * limits.governor_hz
        self._kp, self._kd = w * w, 2.0 * w
        self.p: list[float] | None = None
        self.v = [0.0, 0.0, 0.0]
        self.a = [0.0, 0.0, 0.0]
        self.passing = True
        self.engaged_steps = 0  # periods the governor's reference was used instead of the raw one

    def start(self, position_m, velocity_m_s) -> None:
        """Begin from where the vehicle is (the governed reference then leads it to the raw one)."""
        self.p = [float(v) for v in position_m]
        self.v = [float(v) for v in velocity_m_s]
        self.a = [0.0, 0.0, 0.0]
        self.passing = False

    def _feasible(self, raw: ReferenceSample) -> bool:
        lim = self.limits
        vx, vy, vz = raw.velocity_m_s
        ax, ay, az = raw.accel_m_s2
        return (math.hypot(vx, vy) <= lim.horizontal_speed_m_s and -lim.descent_speed_m_s <= vz <= lim.climb_speed_m_s
                and math.hypot(ax, ay) <= lim.horizontal_accel_m_s2 and abs(az) <= lim.vertical_accel_m_s2)  # fmt: skip

    def sample(self, raw: ReferenceSample) -> ReferenceSample:
        feasible = self._feasible(raw)
        if self.p is None:
            self.p, self.v = list(raw.position_m), list(raw.velocity_m_s)
            self.passing = feasible
        if self.passing and feasible:
            self.p, self.v, self.a = list(raw.position_m), list(raw.velocity_m_s), list(raw.accel_m_s2)
            return raw
        self.passing = False
        lim = self.limits
        p, v, a0, dt = self.p, self.v, self.a, self.dt
        dp = [raw.position_m[k] - p[k] for k in range(3)]
        dv = [raw.velocity_m_s[k] - v[k] for k in range(3)]
        # The raw acceleration is fed forward only near the raw reference: far behind a step, the
        # step's own deceleration (−230 m/s² for 10 m in 0.5 s) would turn the governor round.
        far = (dp[0] ** 2 + dp[1] ** 2 + dp[2] ** 2) / FF_RANGE_M**2
        far += (dv[0] ** 2 + dv[1] ** 2 + dv[2] ** 2) / FF_RANGE_M_S**2
        w = 1.0 / (1.0 + far)
        at = [w * raw.accel_m_s2[k] + self._kp * dp[k] + self._kd * dv[k] for k in range(3)]
        # Speed limits as a soft ceiling on the acceleration (no corner when the speed is reached).
        kv = SPEED_GAIN
        vh = math.hypot(v[0], v[1])
        if vh > 1e-9:
            ux, uy = v[0] / vh, v[1] / vh
            along = at[0] * ux + at[1] * uy
            ceiling = kv * (lim.horizontal_speed_m_s - vh)
            if along > ceiling:
                at[0] += (ceiling - along) * ux
                at[1] += (ceiling - along) * uy
        at[2] = min(max(at[2], kv * (-lim.descent_speed_m_s - v[2])), kv * (lim.climb_speed_m_s - v[2]))
        h = math.hypot(at[0], at[1])
        if h > lim.horizontal_accel_m_s2:
            at[0] *= lim.horizontal_accel_m_s2 / h
            at[1] *= lim.horizontal_accel_m_s2 / h
        at[2] = min(max(at[2], -lim.vertical_accel_m_s2), lim.vertical_accel_m_s2)
        # Jerk limit: the acceleration (the position law's q̈d) moves continuously.
        step = lim.jerk_m_s3 * dt
        da = [at[k] - a0[k] for k in range(3)]
        n = math.sqrt(da[0] ** 2 + da[1] ** 2 + da[2] ** 2)
        if n > step:
            da = [d * step / n for d in da]
        a = [a0[k] + da[k] for k in range(3)]
        nv = [v[k] + a[k] * dt for k in range(3)]
        self.p = [p[k] + v[k] * dt + 0.5 * a[k] * dt * dt for k in range(3)]
        self.v, self.a = nv, a
        self.engaged_steps += 1
        caught_up = all(abs(self.p[k] - raw.position_m[k]) < CAUGHT_UP_M
                        and abs(self.v[k] - raw.velocity_m_s[k]) < CAUGHT_UP_M_S
                        and abs(a[k] - raw.accel_m_s2[k]) < CAUGHT_UP_M_S2 for k in range(3))  # fmt: skip
        if caught_up and feasible:
            self.passing = True
        return ReferenceSample(tuple(self.p), tuple(self.v), tuple(a), raw.yaw_rad, raw.yaw_rate_rad_s,
                               raw.yaw_accel_rad_s2)  # fmt: skip
