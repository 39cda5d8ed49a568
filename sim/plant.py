"""The plant: a vehicle, a dynamics model, a fixed-step integrator, disturbances, ground.

A Drake-like system with explicit input, state and output:

* input — four rotor commands in the actuator's unit (rad/s for a quadratic
  actuator, 0..1 for a linear one), held for one step. A NaN or infinite command is
  rejected (the previous valid command is held) and an out-of-range one clamped;
  both are counted in :attr:`Plant.counters` and never reach the state.
* state — the model's state vector (:mod:`sim.dynamics`), advanced by ``step``.
* output — :meth:`Plant.truth`, the true state in the paper's frame (world NWU z-up,
  body FLU) for sensors, evaluation and telemetry.

Ground: the vehicle starts at rest on the ground (z = 0) unless told otherwise and
never sinks below it. After each step a position below ground is projected back to
z = 0 with the downward velocity removed, and while the thrust cannot carry the
weight the vehicle rests on its legs (velocity and body rates zero, attitude held).
Lift-off is smooth: once the thrust exceeds the weight the vehicle accelerates
upward from rest at ``(T − m g)/m``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from firmware_link.files import ConfigError
from sim import kernels as sim_kernels
from sim.disturbances import DisturbanceSet
from sim.dynamics import (
    INTEGRATORS,
    LEVELS_START,
    MODEL_NAMES,
    STATE_SIZE,
    RotorModel,
    _rotor_constants,
    make_derivative,
)
from sim.vehicle import Vehicle


@dataclass(frozen=True)
class TruthState:
    """The true vehicle state at ``time_s``, in the paper's frame (SI units)."""

    time_s: float
    position_m: tuple[float, float, float]  # world NWU, z up
    velocity_m_s: tuple[float, float, float]  # world
    accel_m_s2: tuple[float, float, float]  # world, mean over the last step
    quaternion_wxyz: tuple[float, float, float, float]  # body FLU -> world
    euler_rad: tuple[float, float, float]  # roll φ, pitch θ, yaw ψ (ZYX)
    body_rate_rad_s: tuple[float, float, float]  # body FLU (p, q, r)
    actuator_levels: tuple[float, float, float, float]
    thrust_n: float  # Γ1
    moments_nm: tuple[float, float, float]  # Γ2, Γ3, Γ4 body
    on_ground: bool


@dataclass
class CommandCounters:
    """What the plant did with the commands it was given."""

    accepted: int = 0
    rejected_non_finite: int = 0
    clamped: int = 0


GROUND_KINDS = ("flat", "holding")


@dataclass(frozen=True)
class GroundModel:
    """``flat``: the vehicle lifts off as soon as the thrust exceeds the weight. ``holding``: legs
    that stick (mud, grass, a sim's contact model): the vehicle is held until the upward impulse
    beyond its weight would have given it ``release_speed_m_s``, or for ``max_hold_s`` of excess
    thrust, and leaves with that speed."""

    kind: str = "flat"
    release_speed_m_s: float = 0.5
    max_hold_s: float = 1.0


@dataclass
class InitialState:
    position_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    velocity_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    euler_rad: tuple[float, float, float] = (0.0, 0.0, 0.0)
    body_rate_rad_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    actuator_levels: tuple[float, float, float, float] | None = None  # None: motors stopped


def quaternion_from_euler(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """Unit quaternion (w, x, y, z) of the ZYX rotation R = Rz(ψ) Ry(θ) Rx(φ)."""
    cr, sr = math.cos(0.5 * roll), math.sin(0.5 * roll)
    cp, sp = math.cos(0.5 * pitch), math.sin(0.5 * pitch)
    cy, sy = math.cos(0.5 * yaw), math.sin(0.5 * yaw)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


def euler_from_quaternion(q) -> tuple[float, float, float]:
    """ZYX Euler angles (roll, pitch, yaw) of a unit quaternion (w, x, y, z)."""
    w, x, y, z = q
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


def body_rates_from_euler_rates(euler, euler_rates) -> tuple[float, float, float]:
    """Body rates (p, q, r) from ZYX Euler angles and their rates."""
    ph, th, _ = euler
    dph, dth, dps = euler_rates
    cph, sph, cth, sth = math.cos(ph), math.sin(ph), math.cos(th), math.sin(th)
    return (dph - sth * dps, cph * dth + sph * cth * dps, -sph * dth + cph * cth * dps)


def euler_rates_from_body_rates(euler, rates) -> tuple[float, float, float]:
    """ZYX Euler-angle rates from body rates (singular at θ = ±90°)."""
    ph, th, _ = euler
    p, q, r = rates
    cph, sph, cth, tth = math.cos(ph), math.sin(ph), math.cos(th), math.tan(th)
    return (p + sph * tth * q + cph * tth * r, cph * q - sph * r, (sph * q + cph * r) / cth)


@dataclass
class Plant:
    """The vehicle in flight. ``step(command)`` advances it by ``1/rate_hz`` seconds."""

    vehicle: Vehicle
    model: str = "rigid-body"
    rate_hz: float = 1000.0
    integrator: str = "rk4"
    disturbances: DisturbanceSet | None = None
    initial: InitialState = field(default_factory=InitialState)
    ground: bool = True
    ground_model: GroundModel = field(default_factory=GroundModel)
    # "numba": the RK4 step compiled (sim.kernels); "python": the reference (sim.dynamics). An
    # Euler integrator always runs the reference.
    kernel: str = "numba"

    def __post_init__(self) -> None:
        if self.model not in MODEL_NAMES:
            raise ConfigError(f"model: unknown dynamics model {self.model!r}; expected one of {', '.join(MODEL_NAMES)}")
        if self.integrator not in INTEGRATORS:
            known = ", ".join(INTEGRATORS)
            raise ConfigError(f"integrator: unknown integrator {self.integrator!r}; expected one of {known}")
        if not (math.isfinite(self.rate_hz) and self.rate_hz > 0):
            raise ConfigError(f"rate_hz: must be a positive number, got {self.rate_hz}")
        self.dt_s = 1.0 / self.rate_hz
        tau = self.vehicle.actuator.time_constant_s
        self._tau = tau
        self._f = make_derivative(self.model, self.vehicle)
        self.rotors = RotorModel(self.vehicle)
        self._step = INTEGRATORS[self.integrator]
        self._levels = LEVELS_START[self.model]
        self._ideal_actuator = tau == 0.0
        act = self.vehicle.actuator
        self._cmd_min, self._cmd_max = act.command_min, act.command_max
        self.counters = CommandCounters()
        if self.disturbances is None:
            self.disturbances = DisturbanceSet(self.vehicle)
        self._ext = None if self.disturbances.empty else self.disturbances.wrench
        self._quaternion = self.model == "rigid-body"
        if self.kernel not in ("python", "numba"):
            raise ConfigError(f"kernel: {self.kernel!r}; expected python or numba")
        self._fast = self.kernel == "numba" and self.integrator == "rk4" and sim_kernels.available()
        if self._fast:
            dist = self.disturbances
            n = STATE_SIZE[self.model]
            self._kp = sim_kernels.params(self.vehicle, _rotor_constants(self.vehicle), dist._k_drag, dist._cop)
            table = sim_kernels.source_table(dist)
            self._ktable = np.zeros((0, sim_kernels.SRC_COLS)) if table is None else table
            self._ktable_known = table is not None  # else: stage inputs from Python (a user's own source)
            # The switched fan's row in the table: its speed is written there each step.
            fan = dist.switched
            self._fan_row = (len(dist.direct) + dist.air.index(fan.profile)) if fan is not None and table is not None \
                else None  # fmt: skip
            gm = self.ground_model
            self._kg = np.array([1.0 if self.ground else 0.0, 1.0 if gm.kind == "holding" else 0.0,
                                 gm.release_speed_m_s, gm.max_hold_s, self.vehicle.weight_n, self.vehicle.mass_kg,
                                 self.dt_s, self.rate_hz, 1.0 if self._ideal_actuator else 0.0,
                                 0.0 if table is None else 1.0, 0.0 if self._ideal_actuator else 1.0,
                                 1.0 / tau if tau > 0.0 else 0.0, 0.0 if dist.empty else 1.0])  # fmt: skip
            self._kstages = np.zeros((3, sim_kernels.STAGE_COLS))
            self._ku = np.zeros(sim_kernels.U_SIZE)
            self._kwk = np.zeros((8, n))  # the kernel's scratch
            self._kx = np.zeros(n)
            self._kaux = np.zeros(sim_kernels.AUX_SIZE)
            self._ktruth = np.zeros(sim_kernels.TRUTH_SIZE)
            self._kstage_key = None
            self._truth_cache = None
            # Compiled (or loaded from the cache) now, not at the first step: on copies.
            sim_kernels.plant_step(self._quaternion, self._kp, self._kg, np.zeros(n) + 0.5, self._ku.copy(),
                                   self._ktable, self._kstages.copy(), self._kwk, self._kaux.copy(),
                                   self._ktruth.copy())  # fmt: skip
        self.reset(self.initial)

    # -- state -------------------------------------------------------------------------
    def reset(self, initial: InitialState | None = None) -> None:
        init = initial or self.initial
        levels = init.actuator_levels or (self._cmd_min,) * 4
        if self.model == "paper":
            rates = euler_rates_from_body_rates(init.euler_rad, init.body_rate_rad_s)
            s = [*init.position_m, *init.velocity_m_s, *init.euler_rad, *rates, *levels]
        else:
            q = quaternion_from_euler(*init.euler_rad)
            s = [*init.position_m, *init.velocity_m_s, *q, *init.body_rate_rad_s, *levels]
        assert len(s) == STATE_SIZE[self.model]
        self.steps = 0
        self.command = tuple(float(v) for v in levels)
        self._accel = (0.0, 0.0, 0.0)
        on_ground = self.ground and float(s[2]) <= 0.0
        dist = self.disturbances
        if self._fast:
            aux = self._kaux
            dist._live_wrench = aux[sim_kernels.A_WRENCH : sim_kernels.A_WRENCH + 6]
            dist._live_air = aux[sim_kernels.A_AIR : sim_kernels.A_AIR + 3]
        else:
            dist._live_wrench = dist._live_air = None
        if self._fast:
            self._kx[:] = s
            aux = self._kaux
            aux[:] = 0.0
            aux[sim_kernels.A_ON_GROUND] = 1.0 if on_ground else 0.0
            origin = self.disturbances.origin_s
            aux[sim_kernels.A_ORIGIN] = math.nan if origin is None else origin
            self._truth_cache = None
            self._kfill_truth()
        else:
            self._state = [float(v) for v in s]
        self._on_ground = on_ground
        self._held_speed = 0.0  # holding ground: the upward speed the excess thrust has built
        self._held_s = 0.0

    @property
    def state(self) -> list:
        """The model's state vector (:mod:`sim.dynamics`), a copy when the step is compiled."""
        return self._kx.tolist() if self._fast else self._state

    @state.setter
    def state(self, s) -> None:
        if self._fast:
            self._kx[:] = s
            self._truth_cache = None
            self._kfill_truth()
        else:
            self._state = [float(v) for v in s]

    def _kfill_truth(self) -> None:
        """The compiled truth vector of the state as it is (after a reset or a state set)."""
        sim_kernels.truth_of(self._quaternion, self._kp, self._kx, self._kaux, self._ktruth)

    @property
    def time_s(self) -> float:
        return self.steps * self.dt_s

    # -- input -------------------------------------------------------------------------
    def set_command(self, command) -> tuple[float, float, float, float]:
        """Validate a rotor command: non-finite → rejected, out of range → clamped."""
        if len(command) != 4:
            raise ValueError(f"rotor command: expected 4 values, got {len(command)}")
        c0, c1, c2, c3 = command
        lo, hi = self._cmd_min, self._cmd_max
        # NaN fails every comparison, so only finite in-range commands take the fast path.
        if lo <= c0 <= hi and lo <= c1 <= hi and lo <= c2 <= hi and lo <= c3 <= hi:
            self.counters.accepted += 1
            self.command = (float(c0), float(c1), float(c2), float(c3))
            return self.command
        c = [float(v) for v in command]
        if not all(math.isfinite(v) for v in c):
            self.counters.rejected_non_finite += 1
            return self.command
        self.counters.clamped += 1
        self.counters.accepted += 1
        self.command = tuple(min(max(v, lo), hi) for v in c)  # type: ignore[assignment]
        return self.command

    # -- dynamics ----------------------------------------------------------------------
    def step(self, command=None) -> None:
        """Advance one step with ``command`` (or the last accepted one) held."""
        if command is not None:
            self.set_command(command)
        fan = self.disturbances.switched
        if fan is not None:  # the board's fan spins up or down over the step, then the step flies it
            fan.advance(self.dt_s)
            if self._fast and self._fan_row is not None:
                self._ktable[self._fan_row, sim_kernels.SRC_AIR_SPEED] = fan.profile.speed_m_s
        if self._fast:
            self._fused_step()
            return
        t = self.steps * self.dt_s
        ext = self._ext
        if ext is not None:
            self.disturbances.advance(t)
        s = self._state
        cmd = self.command
        if self._ideal_actuator:
            lv = self._levels
            s[lv], s[lv + 1], s[lv + 2], s[lv + 3] = cmd
        prev = s
        v0x, v0y, v0z = s[3], s[4], s[5]
        if self._ideal_actuator:
            s = self._step(self._f, t, s, cmd, ext, self.dt_s)
        else:
            s = self._lagged_step(t, s, cmd, ext)
        if self._quaternion:
            qw, qx, qy, qz = s[6], s[7], s[8], s[9]
            n = 1.0 / math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
            s[6], s[7], s[8], s[9] = qw * n, qx * n, qy * n, qz * n
        if self.ground and (s[2] <= 0.0 or self._on_ground):
            self._apply_ground(s, prev)
        self._state = s
        self.steps += 1
        if self.disturbances.origin_s is None and not self._on_ground and s[2] > 0.0:
            self.disturbances.start_clock(self.steps * self.dt_s)
        inv = self.rate_hz
        self._accel = ((s[3] - v0x) * inv, (s[4] - v0y) * inv, (s[5] - v0z) * inv)

    def _fused_step(self) -> None:
        """The same step compiled (:func:`sim.kernels.plant_step`): one kernel call, with the
        turbulence's velocity (and the stage inputs of sources the kernel does not know) from here."""
        t = self.steps * self.dt_s
        dist = self.disturbances
        has_ext = self._ext is not None
        stages = self._kstages
        u = self._ku
        if has_ext:
            if dist.turbulence:
                dist.advance(t)
                u[3], u[4], u[5] = dist._turbulence_velocity()  # U_TURB
                u[2] = 1.0  # U_HAS_TURB
            if not self._ktable_known:
                h = self.dt_s
                # The last stage of the step before was at this step's start when t_prev + h == t to
                # the bit and the disturbances' clock has not moved (turbulence moves at every
                # advance()): its inputs are this one's first.
                if self._kstage_key == (t, dist.origin_s) and not dist.turbulence:
                    stages[0] = stages[2]
                else:
                    dist.stage_inputs(t, stages[0])
                dist.stage_inputs(t + 0.5 * h, stages[1])
                dist.stage_inputs(t + h, stages[2])
                self._kstage_key = (t + h, dist.origin_s)
        self.steps += 1
        u[0] = t  # U_T
        u[1] = self.steps * self.dt_s  # U_T_NEXT
        u[6], u[7], u[8], u[9] = self.command  # U_CMD
        aux = self._kaux
        sim_kernels.plant_step(self._quaternion, self._kp, self._kg, self._kx, u, self._ktable, stages, self._kwk,
                               aux, self._ktruth)  # fmt: skip
        self._truth_cache = None
        if aux[sim_kernels.A_STARTED]:
            dist.start_clock(float(aux[sim_kernels.A_ORIGIN]))

    def _lagged_step(self, t0: float, s: list, cmd, ext) -> list:
        """One step with the rotor lag solved exactly: with the command held, each level is
        ``a(t) = c + (a0 − c) e^(−(t − t0)/τ)``, and every integrator stage reads the levels at
        its own time from that. Stable and exact for any τ > 0 at any rate (an explicit RK4 step
        of the lag itself diverges for τ < dt/2.8, and the old plant refused τ < 2 dt)."""
        lv = self._levels
        a0 = s[lv : lv + 4]
        inv_tau = 1.0 / self._tau
        exp = math.exp
        f = self._f
        c0, c1, c2, c3 = cmd
        d0, d1, d2, d3 = a0[0] - c0, a0[1] - c1, a0[2] - c2, a0[3] - c3

        def f_lag(t, x, cmd_, ext_):
            x = list(x)
            k = exp(-(t - t0) * inv_tau)
            x[lv], x[lv + 1], x[lv + 2], x[lv + 3] = c0 + d0 * k, c1 + d1 * k, c2 + d2 * k, c3 + d3 * k
            d = f(t, x, cmd_, ext_)
            d[lv] = d[lv + 1] = d[lv + 2] = d[lv + 3] = 0.0
            return d

        out = self._step(f_lag, t0, s, cmd, ext, self.dt_s)
        k = exp(-self.dt_s * inv_tau)
        out[lv], out[lv + 1], out[lv + 2], out[lv + 3] = c0 + d0 * k, c1 + d1 * k, c2 + d2 * k, c3 + d3 * k
        return out

    def _apply_ground(self, s: list, prev: list) -> None:
        if s[2] > 0.0 and not (self._on_ground and self.ground_model.kind == "holding"):
            self._on_ground = False
            return
        s[2] = 0.0
        if s[5] < 0.0:
            s[5] = 0.0
        lv = self._levels
        g1 = self.rotors.outputs(s[lv : lv + 4])[0]
        up = self._body_z_up(s)
        fz_ext = self.disturbances.last_wrench[2] if not self.disturbances.empty else 0.0
        lift = g1 * up + fz_ext - self.vehicle.weight_n
        gm = self.ground_model
        if gm.kind == "holding" and lift > 0.0 and self._on_ground:
            self._held_speed += lift / self.vehicle.mass_kg * self.dt_s
            self._held_s += self.dt_s
            if self._held_speed < gm.release_speed_m_s and self._held_s < gm.max_hold_s:
                lift = 0.0  # still stuck
            else:
                release = self._held_speed
                self._held_speed = self._held_s = 0.0
                self._on_ground = False
                s[0], s[1] = prev[0], prev[1]
                s[3] = s[4] = 0.0
                s[5] = release
                s[2] = release * self.dt_s
                self._hold_attitude(s, prev)
                return
        elif lift <= 0.0:
            self._held_speed = self._held_s = 0.0
        if lift <= 0.0:
            # Resting on the legs: the ground carries what the rotors do not, and the
            # legs and friction hold the pose (position and attitude of the step's start).
            self._on_ground = True
            s[0], s[1] = prev[0], prev[1]
            s[3] = s[4] = s[5] = 0.0
            self._hold_attitude(s, prev)
        else:
            self._on_ground = False

    def _hold_attitude(self, s: list, prev: list) -> None:
        """The legs hold the attitude of the step's start, with no rotation."""
        if self.model == "paper":
            s[6:9] = prev[6:9]
            s[9:12] = [0.0, 0.0, 0.0]
        else:
            s[6:10] = prev[6:10]
            s[10:13] = [0.0, 0.0, 0.0]

    def _body_z_up(self, s) -> float:
        if self.model == "paper":
            return math.cos(s[6]) * math.cos(s[7])
        return 1.0 - 2.0 * (s[7] * s[7] + s[8] * s[8])

    # -- output ------------------------------------------------------------------------
    def truth(self) -> TruthState:
        if self._fast:
            tc = self._truth_cache
            if tc is None:
                v = self._ktruth.tolist()
                tc = TruthState(self.steps * self.dt_s, (v[0], v[1], v[2]), (v[3], v[4], v[5]), (v[6], v[7], v[8]),
                                (v[9], v[10], v[11], v[12]), (v[13], v[14], v[15]), (v[16], v[17], v[18]),
                                (v[19], v[20], v[21], v[22]), v[23], (v[24], v[25], v[26]), v[27] != 0.0)  # fmt: skip
                self._truth_cache = tc
            return tc
        s = self.state
        lv = self._levels
        levels = tuple(s[lv : lv + 4])
        g1, g2, g3, g4, _ = self.rotors.outputs(levels)
        if self.model == "paper":
            euler = (s[6], s[7], s[8])
            quat = quaternion_from_euler(*euler)
            rates = body_rates_from_euler_rates(euler, (s[9], s[10], s[11]))
        else:
            quat = (s[6], s[7], s[8], s[9])
            euler = euler_from_quaternion(quat)
            rates = (s[10], s[11], s[12])
        return TruthState(
            time_s=self.time_s,
            position_m=(s[0], s[1], s[2]),
            velocity_m_s=(s[3], s[4], s[5]),
            accel_m_s2=self._accel,
            quaternion_wxyz=quat,
            euler_rad=euler,
            body_rate_rad_s=rates,
            actuator_levels=levels,  # type: ignore[arg-type]
            thrust_n=g1,
            moments_nm=(g2, g3, g4),
            on_ground=self._on_ground,
        )
