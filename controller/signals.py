"""Signal helpers of the control step: the attitude reference's filter and the states between two
estimates (what the flight core steps through over a gap)."""

from __future__ import annotations

import math

import numpy as np

from controller.state import StateEstimate


class SecondOrderFilter:
    """Critically damped ``ẍ = ω²(u − x) − 2ω ẋ`` per channel, discretised exactly (ZOH)."""

    def __init__(self, channels: int, natural_hz: float, dt_s: float) -> None:
        from scipy.linalg import expm

        w = 2 * math.pi * natural_hz
        a = np.array([[0.0, 1.0], [-w * w, -2 * w]])
        b = np.array([0.0, w * w])
        m = np.zeros((3, 3))
        m[:2, :2] = a * dt_s
        m[:2, 2] = b * dt_s
        e = expm(m)
        (self._a11, self._a12), (self._a21, self._a22) = e[:2, :2].tolist()
        self._b1, self._b2 = e[:2, 2].tolist()
        self._w2, self._2w = w * w, 2 * w
        self.channels = channels
        self.state = None

    def step(self, u):
        if self.state is None:
            self.state = [(float(v), 0.0) for v in u]  # start at rest on the input
        xs, dxs, ddxs, new = [], [], [], []
        for (x, dx), ui in zip(self.state, u):
            x, dx = self._a11 * x + self._a12 * dx + self._b1 * ui, self._a21 * x + self._a22 * dx + self._b2 * ui
            new.append((x, dx))
            xs.append(x)
            dxs.append(dx)
            ddxs.append(self._w2 * (ui - x) - self._2w * dx)
        self.state = new
        return xs, dxs, ddxs

    def reset(self) -> None:
        self.state = None


class StateInterpolation:
    """States between ``a`` and ``b``: ``at(w)`` is ``w`` of the way (0: a, 1: b), each field
    linearly, the Euler angles along their shorter way round (yaw across ±π); the differences are
    taken once for many ``w``. For the periods between two states the controller did not see
    (``controller.flight``'s catch-up): stepped on ``b`` alone, the laws saw the whole change
    in one period — the first backward difference a spike of Δė/T, the rest of the gap an error
    held constant in their memories (measured: after a 49 ms gap at 1 kHz the first command put
    one rotor at 0 and the others near the top)."""

    def __init__(self, a: StateEstimate, b: StateEstimate) -> None:
        self.a = a
        self._d = [tuple(y - x for x, y in zip(a.position_m, b.position_m)),
                   tuple(y - x for x, y in zip(a.velocity_m_s, b.velocity_m_s)),
                   tuple((y - x + math.pi) % (2.0 * math.pi) - math.pi for x, y in zip(a.euler_rad, b.euler_rad)),
                   tuple(y - x for x, y in zip(a.body_rate_rad_s, b.body_rate_rad_s))]  # fmt: skip
        both = a.accel_m_s2 is not None and b.accel_m_s2 is not None
        self._da = tuple(y - x for x, y in zip(a.accel_m_s2, b.accel_m_s2)) if both else None

    def at(self, w: float) -> StateEstimate:
        a, (dp, dv, de, dw) = self.a, self._d
        p, v, e, r = a.position_m, a.velocity_m_s, a.euler_rad, a.body_rate_rad_s
        acc = None
        if self._da is not None:
            aa, da = a.accel_m_s2, self._da
            acc = (aa[0] + w * da[0], aa[1] + w * da[1], aa[2] + w * da[2])
        return StateEstimate((p[0] + w * dp[0], p[1] + w * dp[1], p[2] + w * dp[2]),
                             (v[0] + w * dv[0], v[1] + w * dv[1], v[2] + w * dv[2]),
                             (e[0] + w * de[0], e[1] + w * de[1], e[2] + w * de[2]),
                             (r[0] + w * dw[0], r[1] + w * dw[1], r[2] + w * dw[2]), acc)  # fmt: skip
