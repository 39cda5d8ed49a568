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
  ``D^(1−r) ė = I^r ë`` with ë the backward difference of ė, or measured when the
  caller has it (``dde``: the position loop takes it from the accelerometer). Not done,
  measured: a 30 Hz low-pass on the differenced ë (its lag inside σ quadruples the
  position error of scenario 2, 0.0031 → 0.0136 m), and a linear zone of sig^p2 near 0
  against estimate noise (no improvement). Four fractional channels per axis, in one
  :class:`FractionalIntegralBank`.
* :class:`FosmcLaw` — a fractional PD surface ``s = ė + λp e + λ D^α e`` with
  ``b u = −F + q̈d − λp ė − λ D^α ė − k s − η sign s``. **[choice]** The issue's
  surface is ``ė + λ D^α e``; with a Caputo D^α (α < 1) a constant error has
  ``D^α e = 0``, so that surface cannot remove a steady error (and with the
  Riemann–Liouville one it only decays like a power law). ``λp`` adds the
  proportional part of a PD^α surface; ``lam_p = 0`` gives the literal one.
* :class:`BsmcLaw` — Bouabdallah & Siegwart (ICRA 2005): ``e1 = qd − q``,
  ``S = q̇ − q̇d − c1 e1``, ``b u = −F + q̈d + c1 (q̇d − q̇) + e1 − k S − η sign S``.

**[choice] A boundary layer on every switching term** (Slotine's, each law's ``boundary``
gain): ``sign s`` becomes ``s/ε`` inside ``|s| < ε`` and stays ``sign s`` outside; ``ε = 0`` is
the pure relay of the papers. Why: a relay in the outer loop limit-cycles wherever the loop's
phase reaches −180° — through the switching integral, the attitude reference filter, the
attitude loop and the double integrator that is ~11 Hz — with an amplitude set by the relay's
height, not by what excites it (gyro noise of 10⁻⁴ rad/s gave the same ±1.4° as 3·10⁻³). At
1 kHz on the ESKF the hover's motor commands spread 89/253 rad/s (p50/p99) across the four
rotors, FOSMC and BSMC hit both ends of the range; a command held by the board while the
companion is paused is then a large torque. Defaults (0.05 for FTFOSMC's σ, 0.02 for the
FOSMC and BSMC surfaces, at Table 2's time scale, scaled with the gains): the limit cycle is
gone and scenario 2's tracking is unchanged or better (docs/controller.md, "Boundary layer").

Saturation and anti-windup: ``u`` is clipped to ``[u_min, u_max]``. While an axis
was saturated at the previous step, the input of its switching integral ``I^(1−r)``
is clipped so that it cannot push further into the saturation (conditional
integration); the fractional memory still fades, it just stops growing. σ is left
untouched: it is the surface, and it must stay the truth about the error.

``D̂`` (the disturbance as the controller knows it) is 0 by default (MATH.md's
[choice]); a caller with an observer may pass it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from controller.fractional import FractionalIntegralBank


def relay_array(s, eps) -> np.ndarray:
    """The switching function over arrays: ``sign s`` outside the boundary layer ``|s| < eps``,
    ``s/eps`` inside (continuous at ``|s| = eps``; ``eps`` a scalar or one per element, 0: ``sign s``)."""
    s = np.asarray(s, dtype=float)
    eps = np.broadcast_to(np.asarray(eps, dtype=float), s.shape)
    inside = np.abs(s) < eps
    return np.where(inside, s / np.where(inside, eps, 1.0), np.sign(s))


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
    # [choice] The boundary layer of λ sign σ (module docstring): λ σ/ε inside |σ| < ε; 0 = the relay.
    boundary: float | np.ndarray = 0.05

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
            boundary=self.boundary * k ** (2.0 - r),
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
    boundary: float | np.ndarray = 0.02  # m/s (position) of s: η s/ε inside |s| < ε; 0 = the relay

    def time_scaled(self, k: float) -> FosmcGains:
        """Exact time scaling by k: s scales as k, u as k²."""
        return FosmcGains(lam_p=self.lam_p * k, lam=self.lam * k ** (1.0 - self.alpha), alpha=self.alpha,
                          k=self.k * k, eta=self.eta * k * k, boundary=self.boundary * k)  # fmt: skip


@dataclass
class BsmcGains:
    # Chosen on the ideal unit-step axis: about 1.1 s to 2 %.
    c1: float | np.ndarray = 4.0
    k: float | np.ndarray = 6.0
    eta: float | np.ndarray = 0.82
    boundary: float | np.ndarray = 0.02  # m/s (position) of S: η S/ε inside |S| < ε; 0 = the relay

    def time_scaled(self, k: float) -> BsmcGains:
        """Time scaling by k (exact but for the law's fixed ``+e1`` term)."""
        return BsmcGains(c1=self.c1 * k, k=self.k * k, eta=self.eta * k * k, boundary=self.boundary * k)


@dataclass
class LawOutput:
    """Per-axis lists: the (saturated) output, the sliding variable, whether it saturated."""

    u: list
    sliding: list
    saturated: list = field(default_factory=list)


def _per_axis(value, n: int) -> list[float]:
    """A scalar or a sequence as a list of n floats."""
    if np.ndim(value) == 0:
        return [float(value)] * n
    out = [float(v) for v in np.asarray(value).ravel()]
    if len(out) != n:
        raise ValueError(f"expected {n} values per axis, got {len(out)}")
    return out


def _floats(x) -> list:
    return x.tolist() if isinstance(x, np.ndarray) else list(x)


class Law:
    """A control law for three axes at once — the position loop's x, y, z or the attitude loop's
    φ, θ, ψ — and the protocol a law of your own follows (subclass this, ``ftfosmc.Law``).

    ``step(e, de, qdd_ref, f_known, b, u_min, u_max, d_hat=0.0, dde=None)`` is called once a
    control period with per-axis sequences of three: the error ``e = q − q_ref`` and its rate
    ``de`` (m, m/s or rad, rad/s), the reference's acceleration ``qdd_ref``, the model's known
    dynamics ``f_known`` and input gain ``b`` of ``q̈ = f_known + b u + D``, the output's limits,
    an estimate of D (0 unless the disturbance observer is on) and, when measured, ``ë``. It
    returns a :class:`LawOutput`: ``u`` within the limits (Γx, Γy, Γz in m/s² for the position
    loop; Γ2, Γ3, Γ4 in N·m for the attitude loop), a per-axis ``sliding`` value for the logs
    (any scalar of your law; zeros if none) and which axes saturated. ``reset()`` clears the
    law's memory (on the ground, before take-off, after an upset); ``forget_differences()`` says
    the next step comes after a gap of skipped periods; ``mark_saturated(high, low)``
    says a later stage clipped the output (for conditional integration). The period is the
    ``dt_s`` a law is built with."""

    bank: FractionalIntegralBank | None = None

    def reset(self) -> None:
        """Forget the past (the laws wait in reset on the ground)."""

    def forget_differences(self) -> None:
        """The next step is not one period after the last (the caller skipped periods): a
        difference across the gap, divided by one period, would be a spike — start the
        differences afresh, keep the memories."""

    def step(self, e, de, qdd_ref, f_known, b, u_min, u_max, d_hat=0.0, dde=None) -> LawOutput:
        raise NotImplementedError

    @property
    def fractional_channels(self) -> int:
        return 0 if self.bank is None else self.bank.channels

    def mark_saturated(self, high, low) -> None:
        """A stage downstream clipped this step's output (high: above, low: below)."""

    def retune(self, gains) -> None:
        """Fly ``gains`` (the law's own gains type) from the next step on, its memory kept (a ground
        station's set between two cycles). A law that cannot must raise ValueError saying why."""
        self.gains = gains


#: What :class:`Law` asks of a law (its members, by name: a refused law's error names the missing).
LAW_MEMBERS = ("bank", "reset", "forget_differences", "step", "fractional_channels", "mark_saturated", "retune")


class FtfosmcLaw(Law):
    """FTFOSMC on ``axes`` axes. The per-axis arithmetic is plain floats (numpy costs ~1 µs
    per operation on three-element vectors, more than the arithmetic); the fractional
    memories are one numpy bank."""

    name = "ftfosmc"

    def __init__(self, axes: int, dt_s: float, gains: FtfosmcGains | None = None, horizon_s: float = 3600.0,
                 kernel: str = "python") -> None:  # fmt: skip
        self.axes = axes
        self.dt_s = dt_s
        self._inv_dt = 1.0 / dt_s
        self.gains = gains or FtfosmcGains()
        g = self.gains
        if not 0.0 < g.r < 1.0:
            raise ValueError(f"gains.r: fractional order must be in (0, 1), got {g.r}")
        # Channels: [I^r g | I^r ė | I^r ë | I^(1−r) switching], each block one entry per axis.
        orders = np.concatenate([np.full(3 * axes, g.r), np.full(axes, 1.0 - g.r)])
        self.bank = FractionalIntegralBank(orders, dt_s, horizon_s, kernel=kernel)
        self._ln = self.bank.local_now.tolist()
        self._set_axis_gains(g)
        self.reset()

    def _set_axis_gains(self, g: FtfosmcGains) -> None:
        cols = [g.delta1, g.delta2, g.delta3, g.delta4, g.p1, g.p2, g.p3, g.p4, g.gamma, g.lam, g.p3_clip(), g.boundary]
        self._axis_gains = list(zip(*(_per_axis(c, self.axes) for c in cols)))

    def retune(self, gains: FtfosmcGains) -> None:
        """New gains from the next step, the memories kept: the order (their coefficients) must stay."""
        if gains.r != self.gains.r:
            raise ValueError(f"gains.r: the fractional order cannot change in flight ({self.gains.r} → {gains.r})")
        self.gains = gains
        self._set_axis_gains(gains)

    def forget_differences(self) -> None:
        self._de_prev = None

    def reset(self) -> None:
        self.bank.reset()
        self._de_prev = None
        self._sat_hi = [False] * self.axes
        self._sat_lo = [False] * self.axes

    def mark_saturated(self, high, low) -> None:
        self._sat_hi = [a or bool(b) for a, b in zip(self._sat_hi, high)]
        self._sat_lo = [a or bool(b) for a, b in zip(self._sat_lo, low)]

    def step(self, e, de, qdd_ref, f_known, b, u_min, u_max, d_hat=0.0, dde=None) -> LawOutput:
        """``dde``: the error's second derivative when measured; None: differenced from ``de``."""
        n = self.axes
        e, de, qdd, fk, bb = _floats(e), _floats(de), _floats(qdd_ref), _floats(f_known), _floats(b)
        dde_in = None if dde is None else _floats(dde)
        lo = [u_min] * n if isinstance(u_min, (int, float)) else _floats(u_min)
        hi = [u_max] * n if isinstance(u_max, (int, float)) else _floats(u_max)
        dh = [d_hat] * n if isinstance(d_hat, (int, float)) else _floats(d_hat)
        if self.bank.started:
            base = self.bank.predict().tolist()
            ln = self._ln
        else:
            base = ln = [0.0] * (4 * n)
        prev = self._de_prev
        inv_dt = self._inv_dt
        copysign = math.copysign
        shapes, ddes, switches, us, sigmas = [], [], [], [], []
        sat_hi, sat_lo = self._sat_hi, self._sat_lo
        new_hi, new_lo = [False] * n, [False] * n
        for i in range(n):
            d1, d2, d3, d4, p1, p2, p3, p4, gm, lm, clip, eps = self._axis_gains[i]
            ei, dei = e[i], de[i]
            if dde_in is not None:
                ddei = dde_in[i]
            else:
                ddei = 0.0 if prev is None else (dei - prev[i]) * inv_dt
            ae = abs(ei)
            sh = copysign(d1 * ae**p1 + d2 * ae**p2, ei)
            j2, j3 = n + i, 2 * n + i
            sgm = base[i] + ln[i] * sh + gm * (base[j2] + ln[j2] * dei) + base[j3] + ln[j3] * ddei
            if sgm != 0.0:
                a = abs(sgm)
                a3 = a if a < clip else clip
                rl = lm if a >= eps else lm * a / eps  # the boundary layer of λ sign σ
                sw = copysign(d3 * a3**p3 + d4 * a**p4 + rl, sgm)
            else:
                sw = 0.0
            # Conditional integration: no growth into a saturation held at the last step.
            if sat_hi[i] and sw < 0.0:
                sw = 0.0
            elif sat_lo[i] and sw > 0.0:
                sw = 0.0
            j4 = 3 * n + i
            isw = base[j4] + ln[j4] * sw
            u = (-sh - gm * dei - fk[i] - dh[i] + qdd[i] - isw) / bb[i]
            if u > hi[i]:
                new_hi[i] = True
                u = hi[i]
            elif u < lo[i]:
                new_lo[i] = True
                u = lo[i]
            shapes.append(sh)
            ddes.append(ddei)
            switches.append(sw)
            us.append(u)
            sigmas.append(sgm)
        self._de_prev = de
        self.bank.commit(shapes + de + ddes + switches)
        self._sat_hi, self._sat_lo = new_hi, new_lo
        return LawOutput(us, sigmas, [h or l_ for h, l_ in zip(new_hi, new_lo)])


class FosmcLaw(Law):
    name = "fosmc"

    def __init__(self, axes: int, dt_s: float, gains: FosmcGains | None = None, horizon_s: float = 3600.0,
                 kernel: str = "python") -> None:  # fmt: skip
        self.axes = axes
        self.dt_s = dt_s
        self.gains = gains or FosmcGains()
        a = self.gains.alpha
        if not 0.0 < a < 1.0:
            raise ValueError(f"gains.alpha: fractional order must be in (0, 1), got {a}")
        # D^α e = I^(1−α) ė and D^α ė = I^(1−α) ë.
        self.bank = FractionalIntegralBank(np.full(2 * axes, 1.0 - a), dt_s, horizon_s, kernel=kernel)
        self.reset()

    def retune(self, gains: FosmcGains) -> None:
        """New gains from the next step, the memories kept: the order (their coefficients) must stay."""
        if gains.alpha != self.gains.alpha:
            raise ValueError(f"gains.alpha: the fractional order cannot change in flight ({self.gains.alpha} → "
                             f"{gains.alpha})")  # fmt: skip
        self.gains = gains

    def forget_differences(self) -> None:
        self._de_prev = None

    def reset(self) -> None:
        self.bank.reset()
        self._de_prev = None

    def step(self, e, de, qdd_ref, f_known, b, u_min, u_max, d_hat=0.0, dde=None) -> LawOutput:
        g = self.gains
        n = self.axes
        e, de, qdd_ref, f_known = (np.asarray(v, dtype=float) for v in (e, de, qdd_ref, f_known))
        if dde is not None:
            dde = np.asarray(dde, dtype=float)
        else:
            dde = np.zeros(n) if self._de_prev is None else (de - self._de_prev) / self.dt_s
        self._de_prev = de
        out = self.bank.step(np.concatenate([de, dde]))
        d_e, d_de = out[:n], out[n:]
        s = de + g.lam_p * e + g.lam * d_e
        bu = -f_known - d_hat + qdd_ref - g.lam_p * de - g.lam * d_de - g.k * s - g.eta * relay_array(s, g.boundary)
        u = bu / np.asarray(b, dtype=float)
        u_sat = np.clip(u, u_min, u_max)
        return LawOutput(u_sat.tolist(), s.tolist(), ((u > u_max) | (u < u_min)).tolist())


class BsmcLaw(Law):
    name = "bsmc"

    def __init__(self, axes: int, dt_s: float, gains: BsmcGains | None = None, horizon_s: float = 3600.0,
                 kernel: str = "python") -> None:  # fmt: skip
        self.axes = axes
        self.gains = gains or BsmcGains()

    def reset(self) -> None:
        pass

    def step(self, e, de, qdd_ref, f_known, b, u_min, u_max, d_hat=0.0, dde=None) -> LawOutput:
        g = self.gains
        e, de, qdd_ref, f_known = (np.asarray(v, dtype=float) for v in (e, de, qdd_ref, f_known))
        e1 = -e  # qd − q
        s = de - g.c1 * e1  # q̇ − q̇d − c1 e1
        bu = -f_known - d_hat + qdd_ref - g.c1 * de + e1 - g.k * s - g.eta * relay_array(s, g.boundary)
        u = bu / np.asarray(b, dtype=float)
        u_sat = np.clip(u, u_min, u_max)
        return LawOutput(u_sat.tolist(), s.tolist(), ((u > u_max) | (u < u_min)).tolist())


LAWS = {"ftfosmc": FtfosmcLaw, "fosmc": FosmcLaw, "bsmc": BsmcLaw}
