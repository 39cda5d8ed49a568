"""Per-axis sliding-mode laws for second-order subsystems ``q̈ = F + b u + D``.

Each law is vectorised over the axes it controls (three for the position loop, three
for the attitude loop) and is pure: ``step`` takes the error ``e = q − qd``, its rate
``ė``, the reference acceleration ``q̈d``, the known dynamics ``F`` and the input gain
``b`` (all arrays over axes) and returns ``u`` and the sliding variable.

* :class:`FtfosmcLaw` — MATH.md §3 (paper Eqs. 15–33)::

      σ = I^r(δ1 sig^p1 e + δ2 sig^p2 e) + γ D^(1−r) e + D^(1−r) ė
      b u = −(δ1 sig^p1 e + δ2 sig^p2 e) − γ ė − F − D̂ + q̈d
            − I^(1−r)[δ3 sig^p3 σ + δ4 sig^p4 σ + λ sign σ]

  Caputo derivatives are taken as ``D^(1−r) e = I^r ė`` (ė is measured) and
  ``D^(1−r) ė = I^r ë`` with ë the backward difference of ė. Four fractional
  channels per axis, in one :class:`FractionalIntegralBank`.
* :class:`FosmcLaw` — a fractional PD surface ``s = ė + λp e + λ D^α e`` with
  ``b u = −F + q̈d − λp ė − λ D^α ė − k s − η sign s``. **[choice]** The issue's
  surface is ``ė + λ D^α e``; with a Caputo D^α (α < 1) a constant error has
  ``D^α e = 0``, so that surface cannot remove a steady error (and with the
  Riemann–Liouville one it only decays like a power law). ``λp`` adds the
  proportional part of a PD^α surface; ``lam_p = 0`` gives the literal one.
* :class:`BsmcLaw` — Bouabdallah & Siegwart (ICRA 2005): ``e1 = qd − q``,
  ``S = q̇ − q̇d − c1 e1``, ``b u = −F + q̈d + c1 (q̇d − q̇) + e1 − k S − η sign S``.

Saturation and anti-windup: ``u`` is clipped to ``[u_min, u_max]``. While an axis
was saturated at the previous step, the input of its switching integral ``I^(1−r)``
is clipped so that it cannot push further into the saturation (conditional
integration); the fractional memory still fades, it just stops growing. σ is left
untouched: it is the surface, and it must stay the truth about the error.

``D̂`` (the disturbance as the controller knows it) is 0 by default (MATH.md's
[choice]); a caller with an observer may pass it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from controller.fractional import FractionalIntegralBank


def sig(x, p):
    """``|x|^p · sign(x)``, zero at zero for every p > 0."""
    return np.sign(x) * np.abs(x) ** p


@dataclass
class FtfosmcGains:
    """Table 2 by default (MATH.md §3), one value for every axis unless arrays are given."""

    delta1: float | np.ndarray = 0.21
    delta2: float | np.ndarray = 16.3
    delta3: float | np.ndarray = 0.13
    delta4: float | np.ndarray = 23.4
    p1: float | np.ndarray = 3.96
    p2: float | np.ndarray = 0.69
    p3: float | np.ndarray = 4.52
    p4: float | np.ndarray = 0.9
    gamma: float | np.ndarray = 12.0
    lam: float | np.ndarray = 0.82
    r: float = 0.68  # [choice] κ = 0.68 of Table 2; 0.34 is the documented alternative
    # [choice] Discrete-time guard: σ is clipped to ±sigma_clip inside the δ3 sig^p3 term only.
    # None = the crossover (δ4/δ3)^(1/(p3−p4)) where that term starts to dominate (4.2 with
    # Table 2). Without it a momentary σ spike (σ = 42 when the paper's profile jumps at
    # t = 20 s) makes δ3 σ^4.52 ~ 1e6 and the 1 kHz loop diverges; below the crossover the
    # law is the paper's exactly. inf switches the guard off.
    sigma_clip: float | None = None

    def p3_clip(self) -> np.ndarray:
        if self.sigma_clip is not None:
            return np.asarray(self.sigma_clip, dtype=float)
        return (np.asarray(self.delta4) / np.asarray(self.delta3)) ** (1.0 / (np.asarray(self.p3) - self.p4))

    def time_scaled(self, k: float) -> FtfosmcGains:
        """The gains whose ideal closed loop is this one run ``k`` times faster.

        Under ``t → t/k`` with u scaling as k², σ scales as ``k^(2−r)`` and ``I^(1−r)`` as
        ``k^(r−1)``, so ``γ·k``, ``δ1,2·k²``, ``δ3,4·k^(3−r−(2−r)p3,4)`` and ``λ·k^(3−r)``
        (δ3 *falls* with k for p3 > (3−r)/(2−r)). T1 of Theorem 1 scales as 1/k; the paper's
        T2 is written for an integer-order reaching law and does not follow this scaling.
        """
        r = self.r
        e3 = 3.0 - r - (2.0 - r) * np.asarray(self.p3)
        e4 = 3.0 - r - (2.0 - r) * np.asarray(self.p4)
        return FtfosmcGains(
            delta1=self.delta1 * k * k, delta2=self.delta2 * k * k,
            delta3=self.delta3 * k**e3, delta4=self.delta4 * k**e4,
            p1=self.p1, p2=self.p2, p3=self.p3, p4=self.p4,
            gamma=self.gamma * k, lam=self.lam * k ** (3.0 - r), r=r,
            sigma_clip=None if self.sigma_clip is None else self.sigma_clip * k ** (2.0 - r),
        )  # fmt: skip

    def settling_bound_s(self) -> tuple[float, float]:
        """Theorem 1 and 2 bounds (T1 on the manifold, T2 to reach it), per MATH.md §3."""
        t1 = self.gamma / (self.delta1 * (self.p1 - 1)) + self.gamma / (self.delta2 * (1 - self.p2))
        t2 = 1 / (self.delta3 * (self.p3 - 1)) + 1 / (self.delta4 * (1 - self.p4))
        return float(np.max(t1)), float(np.max(t2))


@dataclass
class FosmcGains:
    # Chosen on the ideal unit-step axis: 2.5 s to 2 % (the fractional memory term gives
    # a slow tail; larger lam lengthens it), against ~1 s for FTFOSMC and BSMC.
    lam_p: float | np.ndarray = 4.0
    lam: float | np.ndarray = 0.3
    alpha: float = 0.68
    k: float | np.ndarray = 4.0
    eta: float | np.ndarray = 0.82


@dataclass
class BsmcGains:
    # Chosen on the ideal unit-step axis: about 1.1 s to 2 %.
    c1: float | np.ndarray = 4.0
    k: float | np.ndarray = 6.0
    eta: float | np.ndarray = 0.82


@dataclass
class LawOutput:
    u: np.ndarray
    sliding: np.ndarray
    saturated: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))


class FtfosmcLaw:
    name = "ftfosmc"

    def __init__(self, axes: int, dt_s: float, gains: FtfosmcGains | None = None, horizon_s: float = 3600.0) -> None:
        self.axes = axes
        self.dt_s = dt_s
        self.gains = gains or FtfosmcGains()
        g = self.gains
        if not 0.0 < g.r < 1.0:
            raise ValueError(f"gains.r: fractional order must be in (0, 1), got {g.r}")
        # Channels: [I^r g | I^r ė | I^r ë | I^(1−r) switching], each block one entry per axis.
        orders = np.concatenate([np.full(3 * axes, g.r), np.full(axes, 1.0 - g.r)])
        self.bank = FractionalIntegralBank(orders, dt_s, horizon_s)
        self._local_now = self.bank.local_now
        self._p3_clip = self.gains.p3_clip()
        self.reset()

    @property
    def fractional_channels(self) -> int:
        return self.bank.channels

    def reset(self) -> None:
        self.bank.reset()
        self._de_prev = None
        self._sat_hi = np.zeros(self.axes, dtype=bool)
        self._sat_lo = np.zeros(self.axes, dtype=bool)

    def mark_saturated(self, high, low) -> None:
        """A stage downstream clipped this step's output (high: above, low: below)."""
        self._sat_hi = self._sat_hi | np.asarray(high, dtype=bool)
        self._sat_lo = self._sat_lo | np.asarray(low, dtype=bool)

    def step(self, e, de, qdd_ref, f_known, b, u_min, u_max, d_hat=0.0) -> LawOutput:
        g = self.gains
        n = self.axes
        dde = np.zeros(n) if self._de_prev is None else (de - self._de_prev) / self.dt_s
        self._de_prev = de
        shape = g.delta1 * sig(e, g.p1) + g.delta2 * sig(e, g.p2)
        base = self.bank.predict()
        ln = self._local_now
        first = not self.bank.started
        if first:
            base = np.zeros_like(base)
            ln = np.zeros_like(ln)
        i_shape = base[:n] + ln[:n] * shape
        d_e = base[n : 2 * n] + ln[n : 2 * n] * de
        d_de = base[2 * n : 3 * n] + ln[2 * n : 3 * n] * dde
        sigma = i_shape + g.gamma * d_e + d_de
        s3 = np.clip(sigma, -self._p3_clip, self._p3_clip)
        switch_in = g.delta3 * sig(s3, g.p3) + g.delta4 * sig(sigma, g.p4) + g.lam * np.sign(sigma)
        # Conditional integration: no growth into a saturation held at the last step.
        switch_in = np.where(self._sat_hi, np.maximum(switch_in, 0.0), switch_in)
        switch_in = np.where(self._sat_lo, np.minimum(switch_in, 0.0), switch_in)
        i_switch = base[3 * n :] + ln[3 * n :] * switch_in
        bu = -shape - g.gamma * de - f_known - d_hat + qdd_ref - i_switch
        self.bank.commit(np.concatenate([shape, de, dde, switch_in]))
        u = bu / b
        u_sat = np.clip(u, u_min, u_max)
        self._sat_hi = u > u_max
        self._sat_lo = u < u_min
        return LawOutput(u_sat, sigma, self._sat_hi | self._sat_lo)


class FosmcLaw:
    name = "fosmc"

    def __init__(self, axes: int, dt_s: float, gains: FosmcGains | None = None, horizon_s: float = 3600.0) -> None:
        self.axes = axes
        self.dt_s = dt_s
        self.gains = gains or FosmcGains()
        a = self.gains.alpha
        if not 0.0 < a < 1.0:
            raise ValueError(f"gains.alpha: fractional order must be in (0, 1), got {a}")
        # D^α e = I^(1−α) ė and D^α ė = I^(1−α) ë.
        self.bank = FractionalIntegralBank(np.full(2 * axes, 1.0 - a), dt_s, horizon_s)
        self.reset()

    @property
    def fractional_channels(self) -> int:
        return self.bank.channels

    def reset(self) -> None:
        self.bank.reset()
        self._de_prev = None

    def mark_saturated(self, high, low) -> None:
        pass

    def step(self, e, de, qdd_ref, f_known, b, u_min, u_max, d_hat=0.0) -> LawOutput:
        g = self.gains
        n = self.axes
        dde = np.zeros(n) if self._de_prev is None else (de - self._de_prev) / self.dt_s
        self._de_prev = de
        out = self.bank.step(np.concatenate([de, dde]))
        d_e, d_de = out[:n], out[n:]
        s = de + g.lam_p * e + g.lam * d_e
        bu = -f_known - d_hat + qdd_ref - g.lam_p * de - g.lam * d_de - g.k * s - g.eta * np.sign(s)
        u = bu / b
        u_sat = np.clip(u, u_min, u_max)
        return LawOutput(u_sat, s, (u > u_max) | (u < u_min))


class BsmcLaw:
    name = "bsmc"
    fractional_channels = 0

    def __init__(self, axes: int, dt_s: float, gains: BsmcGains | None = None, horizon_s: float = 3600.0) -> None:
        self.axes = axes
        self.gains = gains or BsmcGains()

    def reset(self) -> None:
        pass

    def mark_saturated(self, high, low) -> None:
        pass

    def step(self, e, de, qdd_ref, f_known, b, u_min, u_max, d_hat=0.0) -> LawOutput:
        g = self.gains
        e1 = -e  # qd − q
        s = de - g.c1 * e1  # q̇ − q̇d − c1 e1
        bu = -f_known - d_hat + qdd_ref - g.c1 * de + e1 - g.k * s - g.eta * np.sign(s)
        u = bu / b
        u_sat = np.clip(u, u_min, u_max)
        return LawOutput(u_sat, s, (u > u_max) | (u < u_min))


LAWS = {"ftfosmc": FtfosmcLaw, "fosmc": FosmcLaw, "bsmc": BsmcLaw}
