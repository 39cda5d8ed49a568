"""The cascade of Figure 2: position loop → (Γ1, φd, θd) → attitude loop → (Γ2, Γ3, Γ4) → mixer.

Pure: ``step(state, reference)`` once per control period, no clock, no I/O.

* Outer loop: x, y, z with ``b = 1``, ``F = j9 ẋ, j10 ẏ, j11 ż`` → Γx, Γy, Γz, limited to
  ``±g·tan(max_tilt)`` horizontally and ``[−(1 − f_min) g, +g]`` vertically, ``f_min`` the
  least collective as a fraction of the weight (``min_thrust_fraction``, 0.2). The attitude
  targets are taken as if Γz + g were at least ``tilt_floor_fraction``·g (0.5): when a vehicle
  shoots up off a sticky ground at 0.5 m/s the z law brakes at the floor, and with Γz + g at
  0.2 g any horizontal demand became a large tilt (tan θ = Γx/(Γz + g)) that near-idle rotors
  cannot hold: 38° at lift-off (measured, scenario 1 on the ESKF at 250 Hz); 12° now. Raising
  the thrust floor itself to 0.5 did the same for the take-off but doubled the z error under
  the paper's disturbance in rates mode (10 → 24 mm, SITL at 250 Hz, measured).
* Eq. 3 turns them into Γ1, θd, φd (with ψd from the reference). The tilt is limited
  to ``max_tilt_rad`` with vertical priority: (Γx, Γy) is scaled down to fit, and the
  position law is told (its switching integrals stop growing into the limit).
* φd and θd have no closed-form rates: a critically damped second-order filter
  (natural frequency ``attitude_filter_hz``, default 15 Hz) gives the filtered
  reference and its first two derivatives, which are what the attitude loop tracks. Its
  second derivative is ω²(u − x) − 2ω ẋ: the position law's chatter reaches the attitude law
  through ω². At 20 Hz the 1 kHz square burst into a 14 Hz outer-loop limit cycle on 4 seeds
  of 24 (z RMSE 14–37 mm against 8–12); at 15 Hz on none of 29, and 250 Hz tracking was the
  same or 0.1 mm better on 12 seeds of 12; at 10 Hz one of 5 burst and at 7 Hz the lag
  destabilised the loop (measured, ESKF-fed rtk, the paper square).
* Inner loop: φ, θ, ψ with ``b = 1/I`` and ``F`` from Eq. 1 (Euler rates from the
  body rates; Ω_r from the last rotor command). Moments are limited to what one axis
  can have at the hover collective. **[choice]** Its gains are the position gains
  time-scaled exactly by ``attitude_speedup`` (default 3, the same rule for all three
  laws): an inner loop no faster than the outer one makes BSMC and FOSMC limit-cycle
  even without disturbance. ``attitude_speedup = 1`` is the paper's one set for all six.
* Mixer: attitude first (:mod:`controller.mixer`).
* **[choice] D̂ of the x and y laws** (MATH.md leaves D̂ = 0; the laws take it): the world
  acceleration the estimator measures, less what the last period's *achieved* collective along
  the estimated body z axis and the drag model ``F`` explain, through a first-order low-pass
  (``disturbance_observer_hz``, 4 Hz; with ``"auto"`` at most the attitude loop's bandwidth over 5,
  :data:`controller.config.DOB_ATTITUDE_RATIO`). On by default only for a loop the bandwidth rule
  slowed (``disturbance_observer = "auto"``, position scale < 0.5: a weak or lagging actuator); an
  estimate without an accelerometer (truth-fed, the paper's comparison) leaves it at 0; it is reset
  with the laws. Why: on the estimate the slowed sliding-mode loop rejects the paper's 1 rad/s
  disturbance less, and compact at 250 Hz and the 20 ms-lag rotor left x's first leg unsettled
  (26 mm over its last second); with D̂ compact flies 12/13/13 mm against 16/14/13, and 11 of 16
  seeds settle every leg against 2 of 16. Horizontal only: on z it made PX4-simulator timing worse
  (z 12 → 24 mm). Not at full bandwidth: the paper vehicle at 1 kHz on the rigid-body plant burst
  into the outer-loop limit cycle with it (z 8 → 24–106 mm at 1–4 Hz). Achieved, not demanded,
  collective: a thrust the mixer cut is not a disturbance. The paper's fixed-time argument needs
  |D − D̂| bounded, which a low-passed bounded acceleration keeps (docs/robust-flight.md).

Landing: when the reference is on the ground (``z_ref ≤ land_height_m``, not climbing)
and the vehicle is there too (``z ≤ land_height_m``, ``|ż| < 0.3 m/s``), the vehicle
is landed: the rotors go to their minimum command and the laws are reset, so no
integrator winds up against the ground (a real stack's land detector does the same).
Landed latches until the reference leaves the ground: the touchdown's impact (a ~1 ms,
16 g accelerometer spike) moves the *estimated* z and ż, and un-landing on it restarted the
reset laws against the ground — a hop of up to 7.5 cm sideways (measured, scenario 2 at
250 Hz on the ESKF).

Bad input: a non-finite state or reference reaches no output. The step is refused,
counted in :attr:`CascadeController.faults`, the fractional memories are not fed, and
the documented safe output is returned: the last good collective thrust with zero
moments (a level, thrust-holding command that a board's failsafe then takes over).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from controller import kernels
from controller.config import RecoveryConfig
from controller.laws import LAWS, BsmcGains, FosmcGains, FtfosmcGains, _per_axis
from controller.mixer import Mixer
from controller.model import VehicleModel
from controller.reference import ReferenceSample
from controller.signals import SecondOrderFilter
from controller.state import StateEstimate


@dataclass
class ControlOutput:
    thrust_n: float  # Γ1 demanded
    moments_nm: np.ndarray  # Γ2, Γ3, Γ4 demanded
    levels: np.ndarray  # rotor commands after the mixer
    achieved: np.ndarray  # Γ1..Γ4 the rotor commands produce
    attitude_ref_rad: np.ndarray  # φr, θr, ψr (filtered)
    attitude_rate_ref_rad_s: np.ndarray
    sliding: np.ndarray  # six sliding variables: x y z φ θ ψ
    errors: np.ndarray  # six tracking errors
    virtual_accel: np.ndarray  # Γx, Γy, Γz
    valid: bool


def euler_rates(euler, rates) -> tuple[float, float, float]:
    """ZYX Euler-angle rates from body rates (p, q, r)."""
    ph, th, _ = euler
    p, q, r = rates
    cph, sph, cth, tth = math.cos(ph), math.sin(ph), math.cos(th), math.tan(th)
    return (p + sph * tth * q + cph * tth * r, cph * q - sph * r, (sph * q + cph * r) / cth)


def _kernel_gains(law) -> list[list[float]]:
    """A law's gains per axis in the fused kernel's order (controller.kernels.LAW_KINDS)."""
    if law.name == "ftfosmc":
        return [list(g) for g in law._axis_gains]
    g = law.gains
    cols = (g.lam_p, g.lam, g.k, g.eta, g.boundary) if law.name == "fosmc" else (g.c1, g.k, g.eta, g.boundary)
    return [list(axis) for axis in zip(*(_per_axis(c, law.axes) for c in cols))]


def make_law(name: str, axes: int, dt_s: float, gains=None, kernel: str = "python"):
    if name not in LAWS:
        raise ValueError(f"controller: unknown law {name!r}; expected one of {', '.join(LAWS)}")
    return LAWS[name](axes, dt_s, gains, kernel=kernel)


DEFAULT_GAINS = {"ftfosmc": FtfosmcGains, "fosmc": FosmcGains, "bsmc": BsmcGains}


class CascadeController:
    def __init__(
        self,
        model: VehicleModel,
        law: str = "ftfosmc",
        dt_s: float = 1e-3,
        position_gains=None,
        attitude_gains=None,
        max_tilt_rad: float = math.radians(35.0),
        attitude_filter_hz: float = 15.0,
        land_height_m: float = 0.03,
        attitude_speedup: float = 3.0,
        position_scale: float = 1.0,
        min_thrust_fraction: float = 0.2,
        tilt_floor_fraction: float = 0.5,
        kernel: str = "python",
        measured_accel: bool = False,
        disturbance_observer_hz: float = 0.0,
    ) -> None:
        self.land_height_m = land_height_m
        # The mass the collective is computed for (Eq. 3): the file's until a hover-thrust estimate
        # says otherwise (set_hover_thrust, controller.hover_thrust).
        self.mass_kg = model.mass_kg
        self.measured_accel = measured_accel  # the position law's ë from state.accel_m_s2 (config.py)
        self.landed = False
        self.model = model
        self.law_name = law
        self.dt_s = dt_s
        if law not in DEFAULT_GAINS:
            raise ValueError(f"controller: unknown law {law!r}; expected one of {', '.join(DEFAULT_GAINS)}")
        base = position_gains or DEFAULT_GAINS[law]()
        if attitude_gains is None:
            attitude_gains = base.time_scaled(attitude_speedup) if attitude_speedup != 1.0 else base
        position_gains = base.time_scaled(position_scale) if position_scale != 1.0 else base
        self.attitude_speedup = attitude_speedup
        self.position_scale = position_scale
        self.position_gains, self.attitude_gains = position_gains, attitude_gains
        self.kernel = kernel
        self.position_law = make_law(law, 3, dt_s, position_gains, kernel)
        self.attitude_law = make_law(law, 3, dt_s, attitude_gains, kernel)
        self.mixer = Mixer(model)
        self.max_tilt_rad = max_tilt_rad
        self.filter = SecondOrderFilter(2, attitude_filter_hz, dt_s)
        self._j = model.j_coefficients()
        g = model.gravity_m_s2
        a_xy = g * math.tan(max_tilt_rad)
        self._pos_lo = np.array([-a_xy, -a_xy, -(1.0 - min_thrust_fraction) * g])
        self._gz_floor = min_thrust_fraction * g
        self._gz_tilt_floor = max(tilt_floor_fraction, min_thrust_fraction) * g
        self._pos_hi = np.array([a_xy, a_xy, g])
        lim = self.mixer.moment_limits()
        self._mom_lo, self._mom_hi = -lim, lim
        self._b_att = [1.0 / i for i in model.inertia_kg_m2]
        self._b_pos = [1.0, 1.0, 1.0]
        self._pos_lo, self._pos_hi = self._pos_lo.tolist(), self._pos_hi.tolist()
        self._mom_lo, self._mom_hi = self._mom_lo.tolist(), self._mom_hi.tolist()
        self._tan_tilt = math.tan(max_tilt_rad)
        self._thrust_max = 4.0 * self.mixer.t_max
        self.faults = 0
        # The horizontal disturbance observer's gain per period (0: off; module docstring).
        if not (disturbance_observer_hz >= 0.0 and math.isfinite(disturbance_observer_hz)):
            raise ValueError(f"controller.disturbance_observer_hz: {disturbance_observer_hz!r}; expected >= 0")
        self.disturbance_observer_hz = disturbance_observer_hz
        self._dob_gain = 1.0 - math.exp(-2.0 * math.pi * disturbance_observer_hz * dt_s)
        self._dob = [0.0, 0.0]
        self._applied_thrust = model.weight_n
        self._fast = kernel == "numba"  # the fused kernel (controller.kernels.cascade_step), any of the laws
        if self._fast:
            self._kernel_setup()
        self.reset()

    @property
    def fractional_channels(self) -> int:
        laws = (self.position_law, self.attitude_law)
        return sum(law.fractional_channels for law in laws)

    @property
    def disturbance_estimate_m_s2(self) -> tuple[float, float]:
        """D̂ of the x and y laws (world, m/s²): what the observer makes of the external force."""
        if self._fast:
            return float(self._kst[kernels.ST_DOB]), float(self._kst[kernels.ST_DOB + 1])
        return self._dob[0], self._dob[1]

    def resume(self) -> None:
        """The next step comes after a gap of periods the laws were not stepped through (a paused
        companion, a burst of loss): the laws' backward differences start afresh (ë across the
        gap divided by one period was a spike: after a 0.1 s pause at 1 kHz the first command
        put one rotor at 0 and the others near the top); memories and the reference filter
        carry on."""
        self.position_law.forget_differences()
        self.attitude_law.forget_differences()
        if self._fast:
            for law in range(2):
                self._kst[kernels.ST_PER_LAW * law + kernels.ST_DIFF_VALID] = 0.0

    def _reset_laws(self) -> None:
        self.position_law.reset()
        self.attitude_law.reset()
        self.filter.reset()
        self._dob = [0.0, 0.0]
        if self._fast:
            self._kst[: kernels.ST_LEVELS] = 0.0
            self._kst[kernels.ST_DOB : kernels.ST_DOB + 2] = 0.0
            self._ky[:] = 0.0

    def _observe_disturbance(self, state: StateEstimate, j) -> list[float]:
        """D̂ for the position laws: the measured world acceleration less what the last period's
        achieved collective along the body z axis and the drag model explain, low-passed
        (``disturbance_observer_hz``); horizontal only, z's D̂ stays 0 (module docstring)."""
        acc, k = state.accel_m_s2, self._dob_gain
        d = self._dob
        if acc is not None and k > 0.0:
            phi, theta, psi = state.euler_rad
            cph, sph, sth = math.cos(phi), math.sin(phi), math.sin(theta)
            cps, sps = math.cos(psi), math.sin(psi)
            a_t = self._applied_thrust / self.mass_kg
            vx, vy = state.velocity_m_s[0], state.velocity_m_s[1]
            d[0] += k * (acc[0] - a_t * (cph * sth * cps + sph * sps) - j[8] * vx - d[0])
            d[1] += k * (acc[1] - a_t * (cph * sth * sps - sph * cps) - j[9] * vy - d[1])
        return [d[0], d[1], 0.0]

    def _kernel_setup(self) -> None:
        """The fused kernel's parameters and state (layouts in :mod:`controller.kernels`)."""
        if not kernels.available():
            raise ValueError("kernel: numba is not installed")
        m, mx = self.model, self.mixer
        p = np.zeros(kernels.P_SIZE)
        self._write_kernel_gains(p)
        f = self.filter
        scalars = [1.0 / self.dt_s, self.mass_kg, m.gravity_m_s2, self._tan_tilt, self._gz_floor, self._gz_tilt_floor,
                   self._thrust_max, *self._j, *self._b_att, *self._pos_lo, *self._pos_hi, *self._mom_lo,
                   *self._mom_hi, f._a11, f._a12, f._a21, f._a22, f._b1, f._b2, f._w2, f._2w,
                   1.0 if m.actuator == "linear" else 0.0, m.speed_max_rad_s, *m.rotor_spin,
                   *mx.inverse.ravel(), *mx.allocation.ravel(), mx.t_min, mx.t_max, m.thrust_coefficient,
                   m.command_min, m.command_max]  # fmt: skip
        p[kernels.P_SCALARS : kernels.P_SCALARS + len(scalars)] = scalars
        assert kernels.P_SCALARS + len(scalars) == kernels.P_LAND
        p[kernels.P_LAND] = self.land_height_m
        p[kernels.P_DOB_GAIN] = self._dob_gain
        p[kernels.P_MEASURED_ACCEL] = 1.0 if self.measured_accel else 0.0
        p[kernels.P_LAW] = kernels.LAW_KINDS.index(self.law_name)
        p[kernels.P_DT] = self.dt_s
        self._kp = p
        banks = (self.position_law.bank, self.attitude_law.bank)
        if banks[0] is None:  # BSMC: no fractional memory (one-element placeholders for the kernel)
            self._kcoef = tuple(np.zeros((2, 1, 1)) for _ in range(4)) + (np.zeros((2, 1)), np.zeros((2, 1)))
            self._ky = np.zeros((2, 1, 1))
        else:
            self._kcoef = tuple(np.ascontiguousarray(np.stack([getattr(b, name) for b in banks]))
                                for name in ("_a", "_b0", "_b1", "_wa", "local_prev", "local_now"))  # fmt: skip
            self._ky = np.zeros((2, *banks[0]._y.shape))
        self._kst = np.zeros(kernels.STATE_SIZE)
        self._kin = np.zeros(kernels.IN_SIZE)
        self._kout = np.zeros(kernels.OUT_SIZE)
        # One step on copies (hover at 1 m): compiled, or loaded from numba's cache, now — never at
        # the first step in flight.
        x = np.zeros(kernels.IN_SIZE)
        x[2] = x[14] = 1.0
        st = self._kst.copy()
        st[kernels.ST_LEVELS : kernels.ST_LEVELS + 4] = self.mixer.hover_levels()
        kernels.cascade_step(self._kp, st, self._ky.copy(), *self._kcoef, x, self._kout.copy())

    def _write_kernel_gains(self, p: np.ndarray) -> None:
        for law_i, law in enumerate((self.position_law, self.attitude_law)):
            for axis, gains in enumerate(_kernel_gains(law)):
                start = kernels.P_GAINS + kernels.GAINS_PER_LAW * law_i + kernels.GAINS_PER_AXIS * axis
                p[start : start + len(gains)] = gains

    @property
    def applied_thrust_n(self) -> float:
        """The collective the last output's rotor commands give (N): what was applied since."""
        return self._applied_thrust

    def set_hover_thrust(self, thrust_n: float) -> None:
        """Fly with this hover collective (N) from the next step: Eq. 3's mass becomes
        ``thrust_n / g`` (:mod:`controller.hover_thrust`) and the attitude law's moment limits what
        one axis can have around it (a lighter vehicle hovers lower, with less room below); a value
        that is not finite and positive is refused (a ValueError, nothing changed)."""
        mass = float(thrust_n) / self.model.gravity_m_s2
        if not (math.isfinite(mass) and mass > 0.0):
            raise ValueError(f"hover thrust: {thrust_n!r} N; expected finite and > 0")
        self.mass_kg = mass
        lim = self.mixer.moment_limits(float(thrust_n))  # what one axis can have around that collective
        self._mom_lo, self._mom_hi = (-lim).tolist(), lim.tolist()
        if self._fast:
            self._kp[kernels.P_MASS] = mass
            self._kp[kernels.P_MOMENT_LO : kernels.P_MOMENT_LO + 3] = self._mom_lo
            self._kp[kernels.P_MOMENT_HI : kernels.P_MOMENT_HI + 3] = self._mom_hi

    def retune(self, gains) -> None:
        """Fly the law's base gains ``gains`` (Table 2's form, before the time scaling) from the next
        step: both loops' laws get them scaled as at construction, every memory, filter and the
        disturbance estimate carried on — the same law, the same fractional order (a ValueError
        otherwise, nothing changed). Called between two steps, it changes the whole set at once."""
        if not isinstance(gains, DEFAULT_GAINS[self.law_name]):
            raise ValueError(f"gains: {type(gains).__name__} for the {self.law_name} law")
        pos = gains.time_scaled(self.position_scale) if self.position_scale != 1.0 else gains
        att = gains.time_scaled(self.attitude_speedup) if self.attitude_speedup != 1.0 else gains
        old = (self.position_law.gains, self.attitude_law.gains)
        try:
            self.position_law.retune(pos)
            self.attitude_law.retune(att)
        except ValueError:
            self.position_law.retune(old[0])
            self.attitude_law.retune(old[1])
            raise
        self.position_gains, self.attitude_gains = pos, att
        if self._fast:
            self._write_kernel_gains(self._kp)

    def reset(self) -> None:
        self._reset_laws()
        self._levels = self.mixer.hover_levels()
        self._last_thrust = self.model.weight_n
        self._applied_thrust = self.model.weight_n

    @classmethod
    def from_config(cls, model: VehicleModel, cfg, dt_s: float) -> CascadeController:
        """The cascade of a :class:`controller.config.ControllerConfig`, its bandwidth resolved
        for this vehicle (:func:`controller.config.cascade_scales`)."""
        from controller.airframe import authority, fit_to_vehicle
        from controller.config import cascade_scales, disturbance_observer_hz

        cfg = fit_to_vehicle(cfg, model)
        alpha = min(authority(model).angular_accel_rad_s2[:2])  # the smaller roll/pitch authority at hover
        s_pos, k_att = cascade_scales(cfg, model.rotor_time_constant_s, alpha, period_s=dt_s)
        return cls(model, cfg.law, dt_s, position_gains=cfg.gains, max_tilt_rad=math.radians(cfg.max_tilt_deg),
                   attitude_filter_hz=cfg.attitude_filter_hz, land_height_m=cfg.land_height_m,
                   attitude_speedup=k_att, position_scale=s_pos,
                   min_thrust_fraction=cfg.min_thrust_fraction,
                   tilt_floor_fraction=cfg.tilt_floor_fraction, kernel=cfg.kernel,
                   measured_accel=cfg.measured_accel,
                   disturbance_observer_hz=disturbance_observer_hz(cfg, s_pos, k_att))  # fmt: skip

    def hold(self, thrust_n: float, ref: ReferenceSample) -> ControlOutput:
        """On the ground (spool-up, take-off ramp): ``thrust_n`` with zero moments, every law
        and filter held in reset so nothing winds up against the legs."""
        self._reset_laws()
        thrust = min(max(float(thrust_n), 0.0), self._thrust_max)
        mix = self.mixer.mix(thrust, (0.0, 0.0, 0.0))
        self._levels = mix.levels
        self._last_thrust = thrust
        self._applied_thrust = float(mix.achieved[0])
        z3, z6 = np.zeros(3), np.zeros(6)
        return ControlOutput(thrust, z3, mix.levels, mix.achieved, np.array([0.0, 0.0, ref.yaw_rad]), z3, z6, z6,
                             z3, True)  # fmt: skip

    def _step_kernel(self, state: StateEstimate, ref: ReferenceSample) -> ControlOutput:
        """The same step in one compiled call (:func:`controller.kernels.cascade_step`)."""
        x, st, out = self._kin, self._kst, self._kout
        acc = state.accel_m_s2
        x[:] = (*state.position_m, *state.velocity_m_s, *state.euler_rad, *state.body_rate_rad_s, *ref.position_m,
                *ref.velocity_m_s, *ref.accel_m_s2, ref.yaw_rad, ref.yaw_rate_rad_s, ref.yaw_accel_rad_s2,
                *(acc if acc is not None else (0.0, 0.0, 0.0)), 0.0 if acc is None else 1.0)  # fmt: skip
        st[kernels.ST_LEVELS : kernels.ST_LEVELS + 4] = self._levels
        st[kernels.ST_LANDED] = 1.0 if self.landed else 0.0
        st[kernels.ST_APPLIED] = self._applied_thrust
        status = kernels.cascade_step(self._kp, st, self._ky, *self._kcoef, x, out)
        if status == kernels.STEP_REFUSED:
            self.faults += 1
            return self._safe_output()
        if status == kernels.STEP_LANDED:
            if not self.landed:
                self._reset_laws()  # the kernel has reset its own state; this resets the rest
                self.landed = True
            return self._landed_output(ref.yaw_rad)
        self.landed = False
        o = out.copy()
        self._levels = o[4:8]
        self._last_thrust = float(o[0])
        self._applied_thrust = float(o[8])
        return ControlOutput(self._last_thrust, o[1:4], self._levels, o[8:12], o[12:15], o[15:18], o[18:24],
                             o[24:30], o[30:33], True)  # fmt: skip

    def _landed_output(self, yaw_rad: float) -> ControlOutput:
        idle = np.full(4, self.model.command_min)
        z3, z6 = np.zeros(3), np.zeros(6)
        self._levels = idle
        self._applied_thrust = 0.0
        return ControlOutput(0.0, z3, idle, np.zeros(4), np.array([0.0, 0.0, yaw_rad]), z3, z6, z6, z3, True)

    def recover(self, state: StateEstimate, cfg: RecoveryConfig | None = None) -> ControlOutput:
        """Upset recovery (a release, a throw, a gust past the tilt limit): level the vehicle and
        hold its heading; the position is left to drift and the mission restarts from it.

        Not the sliding-mode laws: their memories, charged by the upset, kept the moments
        saturated for seconds after a release at 60° and 3 rad/s (measured, 250 Hz: the vehicle
        drifted 2 m), and with their memory held in reset they are an overdamped PD whose slow
        pole (δ2 k²/(γ k) = 3 s⁻¹ at 250 Hz) took 0.8 s to level, long enough to gain 3.6 m/s
        sideways. Instead, as flight stacks level: a rate demand proportional to the tilt error
        (a body-frame rotation vector, defined past 90° where Euler angles are not), limited,
        and a moment proportional to the rate error, both gains from the attitude loop's own
        time scale (γ of Table 2 × the attitude speed-up: the rate bandwidth the bandwidth rule
        found flyable for this actuator). The collective holds ``m (g − k ż)`` vertically but
        gives at most ``max_lateral_accel`` sideways (``T ≤ m a / sin tilt``): at 60° a
        weight-holding thrust would push 1.7 g sideways. Position law and attitude filter are
        held in reset. ``cfg``: a :class:`controller.config.RecoveryConfig` (default one)."""
        cfg = cfg or RecoveryConfig()
        values = (*state.position_m, *state.velocity_m_s, *state.euler_rad, *state.body_rate_rad_s)
        if not all(math.isfinite(v) for v in values):
            self.faults += 1
            return self._safe_output()
        self.landed = False
        m = self.model
        phi, theta, psi = (float(a) for a in state.euler_rad)
        rates = [float(w) for w in state.body_rate_rad_s]
        # World up in the body frame is (−sθ, cθ sφ, cθ cφ); the rotation taking body z there is
        # about (−cθ sφ, −sθ, 0): the error is minus that rotation vector.
        ex, ey = math.cos(theta) * math.sin(phi), math.sin(theta)
        c_tilt = math.cos(theta) * math.cos(phi)
        angle = math.acos(min(max(c_tilt, -1.0), 1.0))
        norm = math.hypot(ex, ey)
        if norm > 1e-9:
            ex, ey = ex * angle / norm, ey * angle / norm
        else:  # level (angle 0) or exactly inverted (angle π, any axis does): roll
            ex, ey = angle, 0.0
        self._reset_laws()
        k_rate = cfg.rate_gain_per_s * self.attitude_speedup
        k_angle = k_rate / cfg.rate_to_angle_gain_ratio
        lim = cfg.rate_limit_rad_s
        wanted = [min(max(-k_angle * e, -lim), lim) for e in (ex, ey, 0.0)]
        axes = zip(m.inertia_kg_m2, wanted, rates, self._mom_lo, self._mom_hi)
        moments = [min(max(i * k_rate * (w_d - w), lo), hi) for i, w_d, w, lo, hi in axes]
        mass = self.mass_kg
        top = min(self._thrust_max, cfg.max_thrust_fraction * mass * m.gravity_m_s2)
        floor = self._gz_floor * mass
        want = mass * (m.gravity_m_s2 - cfg.climb_gain_per_s * float(state.velocity_m_s[2]))
        s_tilt = math.sin(angle)
        thrust = want / c_tilt if c_tilt > 1e-3 else floor
        if s_tilt > 1e-6:
            thrust = min(thrust, mass * cfg.max_lateral_accel_m_s2 / s_tilt)
        thrust = min(max(thrust, floor), top)
        mix = self.mixer.mix(thrust, moments)
        self._levels = mix.levels
        self._last_thrust = thrust
        self._applied_thrust = float(mix.achieved[0])
        z3 = np.zeros(3)
        errors = np.array([0.0, 0.0, 0.0, ex, ey, 0.0])
        return ControlOutput(thrust, np.array(moments), mix.levels, mix.achieved, np.array([0.0, 0.0, psi]),
                             np.array(wanted), np.zeros(6), errors, z3, True)  # fmt: skip

    def _safe_output(self) -> ControlOutput:
        mix = self.mixer.mix(self._last_thrust, (0.0, 0.0, 0.0))
        self._applied_thrust = float(mix.achieved[0])
        z = np.zeros(3)
        nan6 = np.full(6, np.nan)
        return ControlOutput(self._last_thrust, z, mix.levels, mix.achieved, z, z, nan6, nan6, z, False)

    def step(self, state: StateEstimate, ref: ReferenceSample) -> ControlOutput:
        if self._fast:
            return self._step_kernel(state, ref)
        px, py, pz = state.position_m
        vx, vy, vz = state.velocity_m_s
        eul = state.euler_rad
        rates = state.body_rate_rad_s
        pd, vd, ad = ref.position_m, ref.velocity_m_s, ref.accel_m_s2
        values = (px, py, pz, vx, vy, vz, *eul, *rates, *pd, *vd, *ad,
                  ref.yaw_rad, ref.yaw_rate_rad_s, ref.yaw_accel_rad_s2, *(state.accel_m_s2 or ()))  # fmt: skip
        isfinite = math.isfinite
        if not all(isfinite(v) for v in values) or abs(eul[1]) >= 0.5 * math.pi - 1e-6:
            self.faults += 1
            return self._safe_output()
        m = self.model
        j = self._j
        g = m.gravity_m_s2
        h = self.land_height_m
        if pd[2] <= h and vd[2] <= 1e-9 and (self.landed or (pz <= h and abs(vz) < 0.3)):
            if not self.landed:
                self._reset_laws()
                self.landed = True
            return self._landed_output(ref.yaw_rad)
        self.landed = False

        # Outer loop → virtual accelerations.
        e_pos = [px - pd[0], py - pd[1], pz - pd[2]]
        de_pos = [vx - vd[0], vy - vd[1], vz - vd[2]]
        f_pos = [j[8] * vx, j[9] * vy, j[10] * vz]
        acc = state.accel_m_s2 if self.measured_accel else None
        dde_pos = None if acc is None else [acc[0] - ad[0], acc[1] - ad[1], acc[2] - ad[2]]
        d_hat = self._observe_disturbance(state, j)
        outer = self.position_law.step(e_pos, de_pos, ad, f_pos, self._b_pos, self._pos_lo, self._pos_hi,
                                       d_hat=d_hat, dde=dde_pos)  # fmt: skip
        gx, gy, gz = outer.u

        # Tilt limit with vertical priority: scale Γx, Γy so that Eq. 3 stays within max tilt. The
        # angles are taken as if Γz + g were at least tilt_floor·g (the thrust is not): braking hard
        # on a low collective is no time to tilt (module docstring).
        gz_g = max(gz + g, self._gz_floor)
        gz_t = max(gz_g, self._gz_tilt_floor)
        horizontal = math.hypot(gx, gy)
        room = self._tan_tilt * gz_t
        if horizontal > room:
            scale = room / horizontal
            self.position_law.mark_saturated([gx > 0, gy > 0, False], [gx < 0, gy < 0, False])
            gx, gy = gx * scale, gy * scale

        # Eq. 3.
        psi_d = ref.yaw_rad
        cpsi, spsi = math.cos(psi_d), math.sin(psi_d)
        thrust = self.mass_kg * math.sqrt(gx * gx + gy * gy + gz_g * gz_g)
        theta_d = math.atan((gx * cpsi + gy * spsi) / gz_t)
        phi_d = math.atan(math.cos(theta_d) * (gx * spsi - gy * cpsi) / gz_t)
        thrust = min(max(thrust, 0.0), self._thrust_max)
        self._last_thrust = thrust

        # Filtered attitude reference with its rates, started where the vehicle is when the laws
        # engage (at lift-off the demand is already a few degrees: a step there is a jolt).
        if self.filter.state is None:
            self.filter.state = [(float(eul[0]), 0.0), (float(eul[1]), 0.0)]
        (phi_r, theta_r), (dphi_r, dtheta_r), (ddphi_r, ddtheta_r) = self.filter.step((phi_d, theta_d))

        # Inner loop → moments.
        dph, dth, dps = euler_rates(eul, rates)
        om = m.net_rotor_spin(self._levels)
        f_att = [
            j[0] * dth * dps + j[1] * om * dth + j[2] * dph,
            j[3] * dph * dps + j[4] * om * dph + j[5] * dth,
            j[6] * dph * dth + j[7] * dps,
        ]
        e_yaw = (eul[2] - psi_d + math.pi) % (2 * math.pi) - math.pi
        e_att = [eul[0] - phi_r, eul[1] - theta_r, e_yaw]
        de_att = [dph - dphi_r, dth - dtheta_r, dps - ref.yaw_rate_rad_s]
        dd_ref = [ddphi_r, ddtheta_r, ref.yaw_accel_rad_s2]
        inner = self.attitude_law.step(e_att, de_att, dd_ref, f_att, self._b_att, self._mom_lo, self._mom_hi)

        mix = self.mixer.mix(thrust, inner.u)
        self._levels = mix.levels
        self._applied_thrust = float(mix.achieved[0])
        return ControlOutput(
            thrust_n=thrust,
            moments_nm=np.array(inner.u),
            levels=mix.levels,
            achieved=mix.achieved,
            attitude_ref_rad=np.array([phi_r, theta_r, psi_d]),
            attitude_rate_ref_rad_s=np.array([dphi_r, dtheta_r, ref.yaw_rate_rad_s]),
            sliding=np.array(outer.sliding + inner.sliding),
            errors=np.array(e_pos + e_att),
            virtual_accel=np.array([gx, gy, gz]),
            valid=True,
        )
