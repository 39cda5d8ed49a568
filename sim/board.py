"""What a flight board does with a companion's setpoints: arming, the body-rate loop, the
mixer, and the failsafes. Pure logic (no sockets, no clock): :mod:`sim.board_server` puts
it behind MAVLink.

Setpoints (wire frames, :mod:`firmware_link.codec`'s types):

* rates — body rates FRD (rad/s) and a collective thrust 0..1. The board runs its own
  body-rate loop like PX4's ``MC_*RATE_*`` PID, here in angular-acceleration units so the
  gains do not depend on the vehicle: ``Γ = I (P e + I ∫e − D ω̇)`` with
  ``e = ω_cmd − ω_gyro`` per FRD axis (the derivative on the measurement, as PX4 does),
  then the mixer. Thrust 0..1 maps linearly onto ``0 … 4 T_max`` (T_max: one rotor's
  maximum thrust).
* motors — four commands 0..1 in PX4 quad-X order, mapped linearly onto the rotor
  command: ``ω = u ω_max`` for a speed-commanded rotor, ``u`` itself for a linear one
  (what PX4's simulators do with actuator outputs).

Mixer (rates mode): the quad-X allocation inverted exactly, per-rotor thrusts shifted as
one (collective yields to attitude, like PX4's mixer without airmode) and then clipped.

Failsafes, like PX4's offboard-loss ones (``COM_OF_LOSS_T = 1 s``): fewer than 2 setpoints
in the last ``setpoint_timeout_s`` (so: stream lost for 1 s, or below 2 Hz), or no
companion HEARTBEAT for ``heartbeat_timeout_s`` (3 missed beats) while armed → the
configured action: ``land`` (level, descend at ``land_speed_m_s``, disarm on the ground)
or ``cut`` (motors off and disarm at once). **[choice]** The land action uses the plant's
true attitude and vertical velocity as the board's own estimate: a real board has its own
EKF for this, and emulating a second estimator buys the test nothing.

A gap in the setpoints shorter than the timeout: for ``setpoint_hold_s`` (0.1 s) the last
setpoint stands; past that the board holds the vehicle level at zero climb with its own rate
loop (``setpoint_gaps`` in the report) until setpoints return — or the timeout's failsafe.
Measured before: a companion stopped for 1 s in motors mode left its last four motor commands
standing open-loop for the whole second, and the vehicle fell from 1 m to the ground before the
failsafe began (a 2 s SIGSTOP in ``tests/test_sitl.py``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from sim.dynamics import RotorModel
from sim.vehicle import LinearActuator, Vehicle

FAILSAFE_ACTIONS = ("land", "cut")


@dataclass(frozen=True)
class RateLoopGains:
    """The board's body-rate PID, per FRD axis, in angular-acceleration units."""

    p: tuple[float, float, float] = (20.0, 20.0, 20.0)  # (rad/s²)/(rad/s)
    i: tuple[float, float, float] = (0.0, 0.0, 0.0)  # (rad/s²)/rad
    d: tuple[float, float, float] = (0.0, 0.0, 0.0)  # (rad/s²)/(rad/s²)
    i_limit_rad_s2: float = 50.0


@dataclass(frozen=True)
class BoardConfig:
    rate_gains: RateLoopGains = field(default_factory=RateLoopGains)
    failsafe_action: str = "land"
    setpoint_timeout_s: float = 1.0
    setpoint_hold_s: float = 0.1  # a gap this long: the board holds level (below the timeout's failsafe)
    heartbeat_timeout_s: float = 3.0
    land_speed_m_s: float = 0.5

    def __post_init__(self) -> None:
        if self.failsafe_action not in FAILSAFE_ACTIONS:
            choices = ", ".join(FAILSAFE_ACTIONS)
            raise ValueError(f"failsafe_action: {self.failsafe_action!r}; expected one of {choices}")


class Mixer:
    """(Γ1 N, Γ2..Γ4 N·m FLU) → rotor commands, by the inverse of the plant's own allocation."""

    def __init__(self, vehicle: Vehicle) -> None:
        rm = RotorModel(vehicle)
        k_yaw = rm.cq / rm.ct
        self.alloc = np.array([[1.0] * 4, rm.ys, [-x for x in rm.xs], [-s * k_yaw for s in rm.spin]])
        self.inverse = np.linalg.inv(self.alloc)
        act = vehicle.actuator
        self.linear = isinstance(act, LinearActuator)
        self.ct = rm.ct
        self.t_min = act.thrust_n(act.command_min)
        self.t_max = act.max_thrust_n()
        self.command_min, self.command_max = act.command_min, act.command_max

    def mix(self, thrust_n: float, moments_flu_nm) -> list[float]:
        t = self.inverse @ np.array([thrust_n, *moments_flu_nm])
        lo, hi = float(t.min()), float(t.max())
        if hi - lo <= self.t_max - self.t_min:  # room for the moments: move the collective into range
            if hi > self.t_max:
                t -= hi - self.t_max
            elif lo < self.t_min:
                t += self.t_min - lo
        t = np.clip(t, self.t_min, self.t_max)
        if self.linear:
            return (t / self.ct).tolist()
        return np.sqrt(t / self.ct).tolist()


#: MAV_CMD_COMPONENT_ARM_DISARM param2 that forces a disarm in the air (PX4's and ArduPilot's value).
FORCE_DISARM_MAGIC = 21196.0
#: m. Below this a disarm is taken as a landing's (a companion's land detector calls the vehicle
#: down at 3 cm, a step or two before the plant's contact does): a drop from here is harmless.
DISARM_MAX_HEIGHT_M = 0.1


class Board:
    """Arming, setpoints, the rate loop and the failsafes. Times are the plant's clock (s)."""

    def __init__(self, vehicle: Vehicle, config: BoardConfig | None = None, dt_s: float = 1e-3) -> None:
        self.vehicle = vehicle
        self.config = config or BoardConfig()
        self.dt_s = dt_s
        self.mixer = Mixer(vehicle)
        self.inertia = vehicle.inertia_kg_m2
        self.armed = False
        self.ever_armed = False
        self.flight_over = False
        self.armed_at_s: float | None = None
        self.disarmed_at_s: float | None = None
        self.failsafe: dict | None = None
        self.mode: str | None = None  # "rates" or "motors", from the last setpoint
        self._rates = (0.0, 0.0, 0.0)
        self._thrust = 0.0
        self._motors = (0.0, 0.0, 0.0, 0.0)
        self._setpoint_times: list[float] = []
        self._last_heartbeat_s: float | None = None
        self._last_heartbeat_wall: float | None = None
        self._integral = [0.0, 0.0, 0.0]
        self._prev_gyro = None
        self.counts = {"rates": 0, "motors": 0, "ignored_disarmed": 0}
        self.height_m = 0.0  # the plant's height at the last step (the board's own estimate)
        self.disarms = {"refused_in_air": 0, "forced_in_air": 0}
        self.gaps = {"episodes": 0, "held_steps": 0}  # setpoint gaps the board held level over
        self._in_gap = False

    # -- inputs -------------------------------------------------------------------------
    def heartbeat(self, now_s: float, wall_s: float | None = None) -> None:
        """A companion HEARTBEAT. Liveness is judged on ``wall_s`` when given (a lockstep plant
        at 10× real time hears a 1 Hz wall-clock heartbeat every 10 s of plant time), else on
        the plant clock."""
        self._last_heartbeat_s = now_s
        self._last_heartbeat_wall = wall_s

    def arm(self, armed: bool, now_s: float, force: bool = False) -> bool:
        """ARM/DISARM command; False if refused: arming during a failsafe or after the flight, or
        a disarm while airborne unless ``force`` (MAV_CMD_COMPONENT_ARM_DISARM's param2 = 21196,
        as PX4 and ArduPilot take it) — one forged disarm would otherwise drop the vehicle."""
        if armed:
            if self.failsafe is not None or self.flight_over:
                return False
            if not self.armed:
                self.armed, self.ever_armed, self.armed_at_s = True, True, now_s
                self._integral = [0.0, 0.0, 0.0]
                self._setpoint_times = [now_s]
                self._last_heartbeat_s = now_s if self._last_heartbeat_s is None else self._last_heartbeat_s
            return True
        if self.armed and self.height_m > DISARM_MAX_HEIGHT_M:
            if not force:
                self.disarms["refused_in_air"] += 1
                return False
            self.disarms["forced_in_air"] += 1
        self._disarm(now_s)
        return True

    def _disarm(self, now_s: float) -> None:
        if self.armed:
            self.armed = False
            self.disarmed_at_s = now_s
            if self.ever_armed:
                self.flight_over = True

    def setpoint_rates(self, rates_frd_rad_s, thrust: float, now_s: float) -> None:
        self._rates, self._thrust = tuple(rates_frd_rad_s), float(thrust)
        self._accept("rates", now_s)

    def setpoint_motors(self, controls, now_s: float) -> None:
        self._motors = tuple(controls)
        self._accept("motors", now_s)

    def _accept(self, mode: str, now_s: float) -> None:
        self.mode = mode
        self.counts[mode] += 1
        if not self.armed:
            self.counts["ignored_disarmed"] += 1
        times = self._setpoint_times
        times.append(now_s)
        if len(times) > 2:
            del times[0]

    # -- failsafes ----------------------------------------------------------------------
    def check(self, now_s: float, wall_s: float | None = None) -> None:
        """Trip the failsafe if the setpoint stream or the companion's heartbeat is lost."""
        if not self.armed or self.failsafe is not None:
            return
        cfg = self.config
        reason = None
        if now_s - self._setpoint_times[0] > cfg.setpoint_timeout_s:  # fewer than 2 in the last timeout
            reason = "setpoint_lost"
        if reason is None and self._last_heartbeat_s is not None:
            if wall_s is not None and self._last_heartbeat_wall is not None:
                silent = wall_s - self._last_heartbeat_wall
            else:
                silent = now_s - self._last_heartbeat_s
            if silent > cfg.heartbeat_timeout_s:
                reason = "heartbeat_lost"
        if reason is not None:
            self.trip(reason, now_s)

    def trip(self, reason: str, now_s: float) -> None:
        """Enter the failsafe. Disarmed, there is nothing to save: a lost stream before arming
        (a companion still starting) must not refuse every arming after it."""
        if self.failsafe is not None or not self.armed:
            return
        self.failsafe = {"reason": reason, "at_s": now_s, "action": self.config.failsafe_action}
        if self.config.failsafe_action == "cut":
            self._disarm(now_s)

    # -- output -------------------------------------------------------------------------
    def command(self, truth, gyro_frd_rad_s, now_s: float) -> list[float]:
        """The rotor commands for this step (the actuator's unit)."""
        mx = self.mixer
        self.height_m = truth.position_m[2]
        if not self.armed:
            return [mx.command_min] * 4
        if self.failsafe is not None:
            if truth.on_ground and now_s - self.failsafe["at_s"] > 0.5:
                self._disarm(now_s)
                return [mx.command_min] * 4
            rates, thrust_n = self._land(truth)
            return self._rate_loop(rates, thrust_n, gyro_frd_rad_s)
        if self._setpoint_times and now_s - self._setpoint_times[-1] > self.config.setpoint_hold_s:
            if not self._in_gap:
                self._in_gap = True
                self.gaps["episodes"] += 1
            self.gaps["held_steps"] += 1
            rates, thrust_n = self._land(truth, descent_m_s=0.0)
            return self._rate_loop(rates, thrust_n, gyro_frd_rad_s)
        self._in_gap = False
        if self.mode == "motors":
            return [mx.command_min + u * (mx.command_max - mx.command_min) for u in self._motors]
        if self.mode == "rates":
            return self._rate_loop(self._rates, self._thrust * 4.0 * mx.t_max, gyro_frd_rad_s)
        return [mx.command_min] * 4

    def _rate_loop(self, rates_cmd, thrust_n: float, gyro) -> list[float]:
        g = self.config.rate_gains
        dt = self.dt_s
        prev = self._prev_gyro or gyro
        self._prev_gyro = gyro
        moments = []
        lim = g.i_limit_rad_s2
        for k in range(3):
            e = rates_cmd[k] - gyro[k]
            if g.i[k]:
                self._integral[k] = min(max(self._integral[k] + g.i[k] * e * dt, -lim), lim)
            acc = g.p[k] * e + self._integral[k] - g.d[k] * (gyro[k] - prev[k]) / dt
            moments.append(self.inertia[k] * acc)
        return self.mixer.mix(thrust_n, (moments[0], -moments[1], -moments[2]))  # FRD → FLU

    def _land(self, truth, descent_m_s: float | None = None) -> tuple[tuple[float, float, float], float]:
        """Level the vehicle and descend at ``descent_m_s`` (default the land speed; 0: hold the
        height) — FRD rates, total thrust N."""
        roll, pitch, _ = truth.euler_rad  # FLU/NWU: roll same sign in FRD, pitch opposite
        v = self.vehicle
        climb = truth.velocity_m_s[2]
        tilt = max(math.cos(roll) * math.cos(pitch), 0.5)
        descent = self.config.land_speed_m_s if descent_m_s is None else descent_m_s
        thrust = v.mass_kg * (v.gravity_m_s2 + 3.0 * (-descent - climb)) / tilt
        return (-6.0 * roll, 6.0 * pitch, 0.0), max(thrust, 0.0)

    def report(self) -> dict:
        return {
            "armed_at_s": self.armed_at_s,
            "disarmed_at_s": self.disarmed_at_s,
            "failsafe": self.failsafe,
            "disarms": dict(self.disarms),
            "setpoint_gaps": dict(self.gaps),
            "setpoints": dict(self.counts),
            "mode": self.mode,
        }
