"""External disturbances: the paper's profile, a fan, constant wind, Dryden turbulence.

Two kinds, composed by :class:`DisturbanceSet`:

* *direct* disturbances give an acceleration as a function of time. The paper's
  profile (Eqs. 13–14) is one: m/s² on x, y, z and rad/s² on φ, θ, ψ, turned into a
  world force ``m·D`` and a body torque ``I∘D``.
* *air* disturbances give the velocity of the air (world frame, m/s). Their sum
  ``w`` acts through the vehicle's bluff-body drag (:class:`sim.vehicle.Aero`):
  ``F = ½ ρ Cd A |w − v| (w − v)``, applied at the centre of pressure, so a fan
  off-centre also gives a torque ``r_cp × Rᵀ F``. Drag is quadratic, so air
  velocities are summed before the drag is taken, not the drags.

Everything random is seeded and advanced only by :meth:`DisturbanceSet.advance`,
once per plant step, so that a step's Runge–Kutta stages see one consistent air
field and the same seed gives the same flight.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Annotated

import numpy as np
from pydantic import Field, model_validator
from scipy import linalg

from firmware_link.files import ConfigError
from firmware_link.schema import (
    Boolean,
    Integer,
    Number,
    Schema,
    choice,
    field_error,
    number,
    table_or,
    tagged,
    validate,
    vector,
)
from sim.vehicle import Vehicle


def paper_profile(t: float, phase_rad: float = 0.0) -> float:
    """The paper's disturbance D(t) (Eqs. 13–14), the same on every axis; ``phase_rad`` shifts each
    segment's sinusoid (sin(ωt + φ)), the segments staying at 10 and 20 s (a campaign's variation)."""
    if t < 10.0:
        return math.sin(t + phase_rad)
    if t < 20.0:
        return 2.0 * math.sin(10.0 * t + phase_rad)
    return 2.0 * math.sin(12.0 * t + phase_rad)


@dataclass
class PaperDisturbance:
    """Eqs. 13–14 on the axes selected by ``axes`` (x y z roll pitch yaw), times ``scale``, each
    sinusoid shifted by ``phase_rad``."""

    scale: float = 1.0
    axes: tuple[bool, bool, bool, bool, bool, bool] = (True,) * 6
    phase_rad: float = 0.0

    def acceleration(self, t: float) -> tuple[float, ...]:
        d = self.scale * paper_profile(t, self.phase_rad)
        a = self.axes
        return (d if a[0] else 0.0, d if a[1] else 0.0, d if a[2] else 0.0, d if a[3] else 0.0,
                d if a[4] else 0.0, d if a[5] else 0.0)  # fmt: skip


@dataclass
class Knock:
    """A short push from ``start_s`` for ``duration_s``: a collision, a bird, a hand — what upsets
    a flying vehicle. Accelerations as the paper's profile gives them (x y z in m/s², roll pitch
    yaw in rad/s²), constant over the pulse."""

    start_s: float
    duration_s: float
    accel: tuple[float, float, float, float, float, float]

    def acceleration(self, t: float) -> tuple[float, ...]:
        if self.start_s <= t < self.start_s + self.duration_s:
            return self.accel
        return (0.0,) * 6


PROFILE_SHAPES = ("step", "ramp", "gust", "sinusoid")


@dataclass
class AirProfile:
    """Air velocity ``speed(t) · direction`` (world frame, m/s): a fan or a gust.

    Shapes, with ``t0 = start_s``:

    * ``step``: ``speed_m_s`` from t0 for ``duration_s`` (forever when 0);
    * ``ramp``: 0 at t0 rising linearly to ``speed_m_s`` over ``rise_s``, held for ``duration_s``;
    * ``gust``: the 1 − cos pulse ``speed_m_s · (1 − cos(2π (t − t0)/duration_s))/2``;
    * ``sinusoid``: ``speed_m_s + amplitude_m_s · sin(2π frequency_hz (t − t0))`` from t0
      for ``duration_s`` (forever when 0).
    """

    shape: str
    direction: tuple[float, float, float]
    speed_m_s: float
    start_s: float = 0.0
    duration_s: float = 0.0
    rise_s: float = 1.0
    amplitude_m_s: float = 0.0
    frequency_hz: float = 0.0

    def speed(self, t: float) -> float:
        tau = t - self.start_s
        if tau < 0.0:
            return 0.0
        if self.duration_s > 0.0 and tau > self.duration_s + (self.rise_s if self.shape == "ramp" else 0.0):
            return 0.0
        if self.shape == "step":
            return self.speed_m_s
        if self.shape == "ramp":
            return self.speed_m_s * min(tau / self.rise_s, 1.0)
        if self.shape == "gust":
            return 0.5 * self.speed_m_s * (1.0 - math.cos(2.0 * math.pi * tau / self.duration_s))
        return self.speed_m_s + self.amplitude_m_s * math.sin(2.0 * math.pi * self.frequency_hz * tau)

    def air_velocity(self, t: float) -> tuple[float, float, float]:
        s = self.speed(t)
        d = self.direction
        return (s * d[0], s * d[1], s * d[2])


class DrydenTurbulence:
    """Dryden gust velocities (MIL-HDBK-1797, low altitude) on the three world axes.

    Shaping filters, driven by unit white noise, with airspeed ``V`` and scale
    lengths ``L``::

        H_u(s) = σ_u √(2 L_u / (π V)) / (1 + s L_u/V)
        H_v(s) = σ_v √(L_v / (π V)) (1 + √3 s L_v/V) / (1 + s L_v/V)²      (and w alike)

    Each filter is discretised exactly for the update period (zero-order hold on the
    states, Van Loan for the noise covariance) and its output scaled so that the
    stationary standard deviation equals σ exactly. Low-altitude values
    (h in ft, W20 the wind at 20 ft): ``L_w = h``, ``L_u = L_v = h/(0.177 + 0.000823 h)^1.2``,
    ``σ_w = 0.1 W20``, ``σ_u = σ_v = σ_w/(0.177 + 0.000823 h)^0.4``. The u axis is
    along the mean wind ``direction``, w vertical, v completing the triad.
    """

    FT = 0.3048

    def __init__(
        self,
        wind_speed_20ft_m_s: float,
        altitude_m: float,
        airspeed_m_s: float,
        direction: tuple[float, float, float],
        update_hz: float,
        seed: int,
    ) -> None:
        h_ft = max(altitude_m / self.FT, 10.0)
        scale = 0.177 + 0.000823 * h_ft
        self.length_m = (h_ft / scale**1.2 * self.FT, h_ft / scale**1.2 * self.FT, h_ft * self.FT)
        sigma_w = 0.1 * wind_speed_20ft_m_s
        self.sigma_m_s = (sigma_w / scale**0.4, sigma_w / scale**0.4, sigma_w)
        self.airspeed_m_s = max(airspeed_m_s, 0.1)
        self.period_s = 1.0 / update_hz
        self._rng = np.random.default_rng(seed)
        self._filters = [
            self._discretise(self.length_m[0], self.sigma_m_s[0], second_order=False),
            self._discretise(self.length_m[1], self.sigma_m_s[1], second_order=True),
            self._discretise(self.length_m[2], self.sigma_m_s[2], second_order=True),
        ]
        self._states = [np.zeros(a.shape[0]) for a, _, _ in self._filters]
        u = np.asarray(direction, dtype=float)
        u[2] = 0.0
        u = u / np.linalg.norm(u) if np.linalg.norm(u) > 0 else np.array([1.0, 0.0, 0.0])
        w = np.array([0.0, 0.0, 1.0])
        self._axes = np.column_stack([u, np.cross(w, u), w])
        self._next_update_s = 0.0
        self.velocity = (0.0, 0.0, 0.0)

    def _discretise(self, length_m: float, sigma: float, *, second_order: bool):
        tc = length_m / self.airspeed_m_s
        if second_order:
            # (1 + √3 tc s)/(1 + tc s)² in controllable form: x'' = (n − 2 tc x' − x)/tc².
            a = np.array([[0.0, 1.0], [-1.0 / tc**2, -2.0 / tc]])
            b = np.array([0.0, 1.0 / tc**2])
            c = np.array([1.0, math.sqrt(3.0) * tc])
        else:
            a = np.array([[-1.0 / tc]])
            b = np.array([1.0 / tc])
            c = np.array([1.0])
        n = a.shape[0]
        dt = self.period_s
        # Van Loan: the discrete covariance of unit-intensity white noise through (a, b).
        block = np.zeros((2 * n, 2 * n))
        block[:n, :n] = -a
        block[:n, n:] = np.outer(b, b)
        block[n:, n:] = a.T
        e = linalg.expm(block * dt)
        ad = e[n:, n:].T
        qd = ad @ e[:n, n:]
        qd = 0.5 * (qd + qd.T)
        p = linalg.solve_discrete_lyapunov(ad, qd)
        c = c * (sigma / math.sqrt(float(c @ p @ c))) if sigma > 0 else c * 0.0
        chol = np.linalg.cholesky(qd + 1e-300 * np.eye(n))
        return ad, chol, c

    def advance(self, t: float) -> None:
        while t >= self._next_update_s:
            out = []
            for k, (ad, chol, c) in enumerate(self._filters):
                x = ad @ self._states[k] + chol @ self._rng.standard_normal(ad.shape[0])
                self._states[k] = x
                out.append(float(c @ x))
            v = self._axes @ np.asarray(out)
            self.velocity = (float(v[0]), float(v[1]), float(v[2]))
            self._next_update_s += self.period_s

    def air_velocity(self, t: float) -> tuple[float, float, float]:
        return self.velocity


@dataclass
class SwitchedFan:
    """A fan the flight board switches, as on the paper's Figure 10 bench: a relay (on at
    ``max_speed_m_s``, or off) or a servo output whose PWM sets the speed linearly between
    ``pwm_off_us`` (stopped) and ``pwm_full_us`` (``max_speed_m_s``). The air's speed follows the
    command with the fan's first-order spin-up ``time_constant_s``; ``profile`` is the air source the
    plant flies (its speed changed in place, step by step). ``events``: every command taken, as
    (plant time s, "relay" or "servo", the value, the speed it asked for)."""

    direction: tuple[float, float, float]
    max_speed_m_s: float
    time_constant_s: float = 0.3
    relay: int | None = 0
    servo: int | None = None
    pwm_off_us: float = 1000.0
    pwm_full_us: float = 2000.0

    def __post_init__(self) -> None:
        self.profile = AirProfile("step", self.direction, 0.0)
        self.target_m_s = 0.0
        self.events: list[tuple[float, str, float, float]] = []

    def command_relay(self, t: float, instance: int, on: bool) -> bool:
        """MAV_CMD_DO_SET_RELAY: False if the relay is not this fan's."""
        if self.relay is None or instance != self.relay:
            return False
        self.target_m_s = self.max_speed_m_s if on else 0.0
        self.events.append((t, "relay", 1.0 if on else 0.0, self.target_m_s))
        return True

    def command_servo(self, t: float, instance: int, pwm_us: float) -> bool:
        """MAV_CMD_DO_SET_SERVO: False if the output is not this fan's."""
        if self.servo is None or instance != self.servo:
            return False
        span = self.pwm_full_us - self.pwm_off_us
        frac = min(max((pwm_us - self.pwm_off_us) / span, 0.0), 1.0)
        self.target_m_s = frac * self.max_speed_m_s
        self.events.append((t, "servo", float(pwm_us), self.target_m_s))
        return True

    def advance(self, dt: float) -> None:
        """One plant step of the spin-up lag (exact for a constant command over the step)."""
        p = self.profile
        if self.time_constant_s <= 0.0:
            p.speed_m_s = self.target_m_s
        else:
            p.speed_m_s += (self.target_m_s - p.speed_m_s) * (1.0 - math.exp(-dt / self.time_constant_s))


class DisturbanceSet:
    """All disturbances acting on one vehicle, as the plant's external wrench.

    ``wrench(t, vx, vy, vz, r)`` has the signature :mod:`sim.dynamics` expects.
    ``last_air_velocity`` and ``last_wrench`` record what the last call applied (for
    telemetry and tests).
    """

    def __init__(self, vehicle: Vehicle, direct=(), air=(), turbulence=(), clock: str = "plant") -> None:
        if clock not in CLOCKS:
            raise ConfigError(f"disturbances.clock: {clock!r}; expected one of {', '.join(CLOCKS)}")
        self.vehicle = vehicle
        # The time origin of the profiles (the paper's, fans'): plant time 0, or the first
        # lift-off (the plant sets it), so that a profile written from "t = 0, the vehicle
        # leaves the origin" — the paper's — meets the vehicle as it does there, whatever the
        # phases before take-off took. Before the origin, those profiles are off.
        self.clock = clock
        self.origin_s: float | None = 0.0 if clock == "plant" else None
        self.direct = list(direct)
        self.air = list(air)
        self.turbulence = list(turbulence)
        self.switched: SwitchedFan | None = None  # a fan the board switches (add_switched_fan)
        aero = vehicle.aero
        self._k_drag = 0.5 * aero.air_density_kg_m3 * aero.drag_coefficient * aero.frontal_area_m2
        self._cop = aero.center_of_pressure_m
        self._last_air_velocity = (0.0, 0.0, 0.0)
        self._last_wrench = (0.0,) * 6
        # While a compiled plant flies this set: views of its running values (sim.kernels' aux
        # array) holding the wrench and the air velocity it applied, read from there.
        self._live_wrench = self._live_air = None

    @property
    def last_wrench(self) -> tuple[float, float, float, float, float, float]:
        """The external wrench the plant's last stage applied: world force (N), body torque (N·m)."""
        live = self._live_wrench
        return self._last_wrench if live is None else tuple(live.tolist())

    @last_wrench.setter
    def last_wrench(self, value) -> None:
        self._last_wrench = value

    @property
    def last_air_velocity(self) -> tuple[float, float, float]:
        """The air velocity (world, m/s) the plant's last stage with drag saw."""
        live = self._live_air
        return self._last_air_velocity if live is None else tuple(live.tolist())

    @last_air_velocity.setter
    def last_air_velocity(self, value) -> None:
        self._last_air_velocity = value

    @property
    def empty(self) -> bool:
        return not (self.direct or self.air or self.turbulence)

    def add_switched_fan(self, fan: SwitchedFan) -> None:
        """The board's fan (one): its air source joins the others (still, until it is switched on)."""
        self.switched = fan
        self.air.append(fan.profile)

    def advance(self, t: float) -> None:
        """Advance the random processes to time ``t`` (once per plant step)."""
        for turb in self.turbulence:
            turb.advance(t)

    def _turbulence_velocity(self) -> tuple[float, float, float]:
        wx = wy = wz = 0.0
        for src in self.turbulence:
            a = src.velocity
            wx += a[0]
            wy += a[1]
            wz += a[2]
        return wx, wy, wz

    def air_velocity(self, t: float) -> tuple[float, float, float]:
        wx, wy, wz = self._turbulence_velocity()
        for src in self.air:
            a = src.air_velocity(t)
            wx += a[0]
            wy += a[1]
            wz += a[2]
        return wx, wy, wz

    def sustained(self) -> list:
        """The direct profiles that last (the paper's): a knock is an impulse, an upset for the
        recovery to level, not an acceleration the vehicle's authority must hold."""
        return [d for d in self.direct if not isinstance(d, Knock)]

    def direct_series(self, duration_s: float, step_s: float = 0.002) -> np.ndarray:
        """The sustained direct profiles' accelerations every ``step_s`` over ``duration_s`` of flight:
        an (n, 6) array, x y z in m/s² and roll pitch yaw in rad/s² (the pre-flight check's input)."""
        t = np.arange(0.0, duration_s + step_s, step_s)
        out = np.zeros((len(t), 6))
        for d in self.sustained():
            out += np.array([d.acceleration(float(x)) for x in t])
        return out

    def peak_accelerations(self, duration_s: float, step_s: float = 0.002,
                           series: np.ndarray | None = None) -> tuple[float, float, float, float]:  # fmt: skip
        """The largest accelerations the disturbances can give over ``duration_s`` of flight, for the
        pre-flight check (:mod:`controller.airframe`): (horizontal m/s², vertical m/s², roll/pitch
        rad/s², yaw rad/s²). The direct profiles sampled every ``step_s`` (the paper's 12 rad/s is 260
        samples a period at 2 ms; ``series``: :meth:`direct_series` already taken); the air sources at
        their peak speed through the drag on a vehicle at rest (a vehicle moving with the air feels
        less), each along its direction, turbulence at 3 σ on every axis."""
        m = self.vehicle.mass_kg
        if series is None:
            series = self.direct_series(duration_s, step_s) if self.sustained() else np.zeros((1, 6))
        a = series
        h, v = float(np.hypot(a[:, 0], a[:, 1]).max()), float(np.abs(a[:, 2]).max())
        rp, yaw = float(np.abs(a[:, 3:5]).max()), float(np.abs(a[:, 5]).max())
        # Air: each source's peak speed along its direction, summed (they may all blow at once).
        air = np.zeros(3)
        for src in self.air:
            top = src.speed_m_s + src.amplitude_m_s if src.shape == "sinusoid" else src.speed_m_s
            d = np.asarray(src.direction, dtype=float)
            air += abs(top) * np.abs(d) / max(float(np.linalg.norm(d)), 1e-12)
        if self.switched is not None:
            d = np.asarray(self.switched.direction, dtype=float)
            air += self.switched.max_speed_m_s * np.abs(d) / max(float(np.linalg.norm(d)), 1e-12)
        for turb in self.turbulence:
            air += 3.0 * np.asarray(turb.sigma_m_s, dtype=float)
        k = self._k_drag * float(np.linalg.norm(air)) / m  # the drag ½ρCdA|w|w per kilogram
        return h + k * float(np.hypot(air[0], air[1])), v + k * float(air[2]), rp, yaw

    def start_clock(self, t: float) -> None:
        """The vehicle left the ground at plant time ``t`` (first time only)."""
        if self.origin_s is None:
            self.origin_s = t

    def _time_part(self, t: float):
        """What of the wrench depends on time alone: the direct profiles' force (world) and torque
        (body) at ``t``, and the air velocity (None: no drag)."""
        m = self.vehicle.mass_kg
        ix, iy, iz = self.vehicle.inertia_kg_m2
        fx = fy = fz = tx = ty = tz = 0.0
        origin = self.origin_s
        if origin is None:
            direct, air = (), ()
        else:
            direct, air = self.direct, self.air
            t = t - origin
        for d in direct:
            ax, ay, az, aph, ath, aps = d.acceleration(t)
            fx += m * ax
            fy += m * ay
            fz += m * az
            tx += ix * aph
            ty += iy * ath
            tz += iz * aps
        wind = None
        if air or self.turbulence:
            wind = self.air_velocity(t) if origin is not None else self._turbulence_velocity()
        return fx, fy, fz, tx, ty, tz, wind

    def stage_inputs(self, t: float, row) -> None:
        """The time-only part of :meth:`wrench` at ``t`` into ``row`` (the compiled plant's stage
        input, :mod:`sim.kernels`): direct force and torque, air velocity, whether there is drag."""
        fx, fy, fz, tx, ty, tz, wind = self._time_part(t)
        row[0], row[1], row[2], row[3], row[4], row[5] = fx, fy, fz, tx, ty, tz
        if wind is None:
            row[9] = 0.0
        else:
            row[6], row[7], row[8] = wind
            row[9] = 1.0

    def wrench(self, t, vx, vy, vz, r):
        fx, fy, fz, tx, ty, tz, wind = self._time_part(t)
        if wind is not None:
            wx, wy, wz = wind
            ux, uy, uz = wx - vx, wy - vy, wz - vz
            k = self._k_drag * math.sqrt(ux * ux + uy * uy + uz * uz)
            dfx, dfy, dfz = k * ux, k * uy, k * uz
            fx += dfx
            fy += dfy
            fz += dfz
            # Torque of the drag at the centre of pressure, in body axes: r_cp × (Rᵀ F).
            bx = r[0] * dfx + r[3] * dfy + r[6] * dfz
            by = r[1] * dfx + r[4] * dfy + r[7] * dfz
            bz = r[2] * dfx + r[5] * dfy + r[8] * dfz
            cx, cy, cz = self._cop
            tx += cy * bz - cz * by
            ty += cz * bx - cx * bz
            tz += cx * by - cy * bx
            self._last_air_velocity = (wx, wy, wz)
        w = (fx, fy, fz, tx, ty, tz)
        self._last_wrench = w
        return w


CLOCKS = ("plant", "liftoff")


class PaperTable(Schema):
    """``paper = {…}``: Eqs. 13-14 on some axes, scaled, phase-shifted (:class:`PaperDisturbance`)."""

    scale: Number = 1.0
    axes: tuple[(Boolean,) * 6] = (True,) * 6  # x y z roll pitch yaw
    phase_rad: Number = 0.0


class KnockTable(Schema):
    """One ``[[disturbances.knock]]`` (:class:`Knock`)."""

    start_s: number(ge=0.0)
    duration_s: number(gt=0.0)
    accel_m_s2: vector(3) = (0.0, 0.0, 0.0)
    angular_accel_rad_s2: vector(3) = (0.0, 0.0, 0.0)


class FanTable(Schema):
    """One ``[[disturbances.fan]]``: an air profile (:class:`AirProfile`)."""

    shape: choice(*PROFILE_SHAPES)
    direction: vector(3)
    speed_m_s: number(ge=0.0)
    start_s: number(ge=0.0) = 0.0
    duration_s: number(ge=0.0) = 0.0
    rise_s: number(gt=0.0) = 1.0
    amplitude_m_s: number(ge=0.0) = 0.0
    frequency_hz: number(ge=0.0) = 0.0

    @model_validator(mode="after")
    def _check(self):
        if math.sqrt(sum(c * c for c in self.direction)) == 0.0:
            raise field_error("direction", "must not be the zero vector")
        if self.shape == "gust" and self.duration_s <= 0.0:
            raise field_error("duration_s", "a gust needs a duration > 0")
        return self


class WindTable(Schema):
    """``[disturbances.wind]``: a constant air velocity (world frame)."""

    velocity_m_s: vector(3)


class DrydenTable(Schema):
    """``[disturbances.dryden]`` (:class:`DrydenTurbulence`)."""

    wind_speed_20ft_m_s: number(ge=0.0)
    altitude_m: number(gt=0.0) = 10.0
    airspeed_m_s: number(gt=0.0) = 5.0
    direction: vector(3) = (1.0, 0.0, 0.0)
    update_hz: number(gt=0.0) = 100.0


class BenchFanTable(Schema):
    """``[disturbances.bench_fan]``: a fan the board switches (:class:`SwitchedFan`), by a relay
    (``MAV_CMD_DO_SET_RELAY`` on ``relay``) or a servo output (``MAV_CMD_DO_SET_SERVO`` on ``servo``)."""

    direction: vector(3)
    max_speed_m_s: number(gt=0.0)
    time_constant_s: number(ge=0.0) = 0.3
    relay: Annotated[Integer, Field(ge=0)] | None = None
    servo: Annotated[Integer, Field(ge=0)] | None = None
    pwm_off_us: number(ge=0.0) = 1000.0
    pwm_full_us: number(gt=0.0) = 2000.0

    @model_validator(mode="after")
    def _check(self):
        if self.relay is None and self.servo is None:
            raise field_error("relay", "a bench fan needs a relay or a servo output to be switched by")
        if math.sqrt(sum(c * c for c in self.direction)) == 0.0:
            raise field_error("direction", "must not be the zero vector")
        if not self.pwm_full_us > self.pwm_off_us:
            raise field_error("pwm_full_us", f"must be > pwm_off_us ({self.pwm_off_us}), got {self.pwm_full_us}")
        return self


class DisturbancesTable(Schema):
    """A scenario's ``[disturbances]``.

    ``clock``: "liftoff" (default: the profiles' t = 0 is the first lift-off) or "plant".
    ``paper = true`` (or a table with ``scale`` and ``axes``), ``[[disturbances.knock]]`` entries,
    ``[[disturbances.fan]]`` entries (an :class:`AirProfile` each), ``[disturbances.wind]`` and
    ``[disturbances.dryden]``."""

    paper: tagged(table_or("bool"), table=PaperTable, bool=Boolean) = False
    knock: list[KnockTable] = []
    fan: list[FanTable] = []
    wind: WindTable | None = None
    dryden: DrydenTable | None = None
    bench_fan: BenchFanTable | None = None
    clock: choice(*CLOCKS) = "liftoff"


def parse_disturbances(data: dict | DisturbancesTable, vehicle: Vehicle, seed: int,
                       path: str = "disturbances") -> DisturbanceSet:  # fmt: skip
    """The disturbance set of a scenario's ``[disturbances]`` (its data at ``path``, or the table
    already validated); a fresh one per flight (the sources keep state)."""
    t = data if isinstance(data, DisturbancesTable) else validate(DisturbancesTable, data, path)
    direct: list = []
    air: list = []
    turbulence: list = []
    if isinstance(t.paper, PaperTable):
        direct.append(PaperDisturbance(scale=t.paper.scale, axes=tuple(t.paper.axes), phase_rad=t.paper.phase_rad))
    elif t.paper:
        direct.append(PaperDisturbance())
    for k in t.knock:
        direct.append(Knock(k.start_s, k.duration_s, (*k.accel_m_s2, *k.angular_accel_rad_s2)))
    for f in t.fan:
        norm = math.sqrt(sum(c * c for c in f.direction))
        air.append(AirProfile(shape=f.shape, direction=tuple(c / norm for c in f.direction), speed_m_s=f.speed_m_s,
                              start_s=f.start_s, duration_s=f.duration_s, rise_s=f.rise_s,
                              amplitude_m_s=f.amplitude_m_s, frequency_hz=f.frequency_hz))  # fmt: skip
    if t.wind is not None:
        vel = t.wind.velocity_m_s
        speed = math.sqrt(sum(c * c for c in vel))
        if speed > 0:
            air.append(AirProfile("step", tuple(c / speed for c in vel), speed))
    if t.dryden is not None:
        d = t.dryden
        turbulence.append(DrydenTurbulence(wind_speed_20ft_m_s=d.wind_speed_20ft_m_s, altitude_m=d.altitude_m,
                                           airspeed_m_s=d.airspeed_m_s, direction=d.direction,
                                           update_hz=d.update_hz, seed=seed))  # fmt: skip
    out = DisturbanceSet(vehicle, direct, air, turbulence, clock=t.clock)
    if t.bench_fan is not None:
        b = t.bench_fan
        norm = math.sqrt(sum(c * c for c in b.direction))
        out.add_switched_fan(SwitchedFan(tuple(c / norm for c in b.direction), b.max_speed_m_s, b.time_constant_s,
                                         b.relay, b.servo, b.pwm_off_us, b.pwm_full_us))  # fmt: skip
    return out
