"""Flight phases: one state machine, apart from the control laws, for every runner.

Like PX4's commander and flight tasks: this decides *what* the vehicle should do (which
phase, which reference, whether the laws run), the cascade decides *how*. The same
implementation runs in the in-process runner and in the companion's real-time loop.

::

    wait_estimate → arming → spool_up → takeoff → mission → landing → landed → disarmed
                                            ↘ (never lifts off) ↘ failed: landed with a reason

* ``wait_estimate`` — on the ground, rotors off, until the estimator says it is usable (a 3D
  fix fused and the position covariance below a bound: the runner decides and passes
  ``estimate_ok``). A board's GPS can take seconds to its first fix (jMAVSim's: 9.5 s).
* ``arming`` — until the runner says the board is armed.
* ``spool_up`` — ``spool_up_s`` at idle thrust, laws held in reset.
* ``takeoff`` — thrust ramps from idle at ``thrust_ramp_per_s`` with zero moments and every
  law held in reset until the estimate says airborne (climb rate or height above the arming
  point). On the ground the legs hold the attitude, so an attitude law there only winds up
  against them (measured: sliding variables of 50–115 and 82° of pitch at lift-off on a
  ground that holds the vehicle for ~1 s; 0.5–0.9 N·m asked from a 2 mrad estimate error on
  ``compact``). If the reference starts above the ground, a climb to it at ``climb_speed_m_s``
  follows (laws active) before the mission.
* ``mission`` — the reference, time-shifted to start at this phase, through the governor
  (started at the vehicle's state). Its clock is what the metrics use.
* ``landing`` — after the mission's duration: descend where the mission ended (minimum-jerk,
  peak ``land_speed_m_s``), or where the vehicle is after a failsafe.
* ``hold`` — on a ground station's command (:meth:`FlightDirector.command_hold`), from the
  mission or take-off's climb: hold where the vehicle was, through the governor; the mission's
  clock stops and runs on from where it stopped at :meth:`FlightDirector.command_resume`. After a
  ground station's take-off (``takeoff_altitude_m``) the climb ends in a hold at that altitude,
  and the mission starts at the command.
* ``return`` — on command (:meth:`FlightDirector.command_return`): a minimum-jerk move at the
  altitude it has to above where it armed, then the landing there.
* ``recover`` — from take-off's climb, the mission or landing (or straight after arming in
  the air) when the tilt passes the limit plus ``recovery.enter_margin_deg``: the cascade
  levels the vehicle and stops its vertical speed (:meth:`CascadeController.recover`), then
  the interrupted phase resumes from the vehicle's state (the mission's clock runs on; a
  vehicle released in the air starts its mission here). Every upset is in :attr:`upsets`; one
  after the start is a failure of the flight (it recovered, but something upset it).
* ``landed`` — the cascade's land detector says so with the reference on the ground.
* ``disarmed`` — the runner has disarmed.

Every transition is logged in :attr:`FlightDirector.transitions` as ``(t, phase, reason)``.
Pure: ``step`` takes the time, the estimate and two booleans from the runner.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from controller.config import ControllerConfig
from controller.governor import ReferenceGovernor
from controller.reference import ReferenceSample, min_jerk

#: The longest the mission's clock is back-dated to the ramp passing the weight (a holding ground
#: that lets go later gets its own lift-off time).
LIFTOFF_BACKDATE_S = 0.3

PHASES = ("wait_estimate", "arming", "spool_up", "takeoff", "mission", "hold", "return", "landing", "landed",
          "disarmed", "recover")
#: The phases in which the vehicle flies a reference in the air (the fence and the upset watch them).
FLYING_PHASES = ("mission", "hold", "return", "landing")


@dataclass(frozen=True)
class PhaseCommand:
    """What the cascade is to do this period."""

    phase: str
    reference: ReferenceSample
    fly: bool  # run the laws on ``reference``; False: ``thrust_n`` with zero moments, laws reset
    thrust_n: float = 0.0
    mission_time_s: float | None = None
    recover: bool = False  # level the vehicle first (the cascade's recovery), ``reference`` unused


@dataclass
class Upset:
    """One recovery: when it began and ended (s, the director's clock), the tilt then (deg), and
    whether it was the vehicle's state at arming (a release: expected, not a failure)."""

    start_s: float
    tilt_deg: float
    at_arming: bool
    end_s: float | None = None
    resumed: str = ""

    def summary(self) -> dict:
        return {"start_s": self.start_s, "end_s": self.end_s, "tilt_deg": self.tilt_deg, "at_arming": self.at_arming,
                "duration_s": None if self.end_s is None else self.end_s - self.start_s, "resumed": self.resumed}


class MinJerkMove:
    """From ``p0`` to ``p1`` (m) from ``t0``: a minimum-jerk move on every axis whose vertical peak
    speed is ``speed_m_s`` (at least 0.5 s), yaw held. The take-off's climb to the reference's
    start and every descent to land."""

    def __init__(self, p0, p1, yaw_rad: float, t0: float, speed_m_s: float) -> None:
        self.p0, self.p1, self.yaw, self.t0 = tuple(p0), tuple(p1), yaw_rad, t0
        self.duration = max(1.875 * abs(self.p1[2] - self.p0[2]) / speed_m_s, 0.5)
        self.t_end = t0 + self.duration

    @classmethod
    def descent(cls, start: ReferenceSample, t0: float, speed_m_s: float) -> MinJerkMove:
        """Hold x, y and yaw of ``start`` and bring z to the ground."""
        x, y, z = start.position_m
        return cls((x, y, max(z, 0.0)), (x, y, 0.0), start.yaw_rad, t0, speed_m_s)

    def sample(self, t: float) -> ReferenceSample:
        pos, vel, acc = [], [], []
        for k in range(3):
            p, v, a = min_jerk(t, self.t0, self.duration, self.p0[k], self.p1[k])
            pos.append(p)
            vel.append(v)
            acc.append(a)
        return ReferenceSample(tuple(pos), tuple(vel), tuple(acc), self.yaw)


class FlightDirector:
    def __init__(self, mission, mission_duration_s: float, config: ControllerConfig, weight_n: float,
                 dt_s: float, max_thrust_n: float) -> None:  # fmt: skip
        self.mission = mission
        self.duration = mission_duration_s
        self.cfg = config
        self.weight = weight_n
        self.max_thrust = max_thrust_n
        self.governor = ReferenceGovernor(config.limits, dt_s)
        self.phase = "wait_estimate"
        self.transitions: list[tuple[float, str, str]] = [(0.0, "wait_estimate", "start")]
        self.failure: str | None = None
        self.cut = False  # an unrecovered upset, inverted or down: the motors are to be stopped (in the air too)
        self.mission_start_s: float | None = None
        self.liftoff_s: float | None = None
        self._t_phase = 0.0
        self._ground_z = 0.0
        self._thrust = 0.0
        self._climb: MinJerkMove | None = None
        self._descent: MinJerkMove | None = None
        self._last_ref: ReferenceSample | None = None
        self._t_weight: float | None = None  # when the take-off ramp passed the weight
        self.upsets: list[Upset] = []
        self._resume = ""  # the phase a recovery interrupted
        self._level_since: float | None = None
        self._yaw0: float | None = None  # the mission's yaw at its start (sampled once: 2 µs a step)
        self.cut_reason = ""  # why the motors are to be stopped: upset_cut or geofence_cut
        self._fence = mission_box(mission, mission_duration_s)  # (lo xyz, hi xyz), extended at arming
        self._hold: ReferenceSample | None = None  # where a hold holds
        self._hold_since: float | None = None  # when the mission's clock stopped
        self._home: tuple[float, float, float] | None = None  # where it armed
        self._return: MinJerkMove | None = None
        # A ground station's take-off (m above where it armed): climb there and hold, the mission
        # only on its command (command_resume). None: the mission from lift-off.
        self.takeoff_altitude_m: float | None = None

    # -- transitions --------------------------------------------------------------------
    def _go(self, t: float, phase: str, reason: str) -> None:
        self.phase = phase
        self._t_phase = t
        self.transitions.append((t, phase, reason))

    def fail(self, t: float, reason: str, state=None) -> None:
        """A failsafe from the runner (GPS lost, a sensor timeout): land where the vehicle is."""
        if self.failure is None:
            self.failure = reason
        if self.phase in ("mission", "takeoff", "hold", "return"):
            self._land_here(t, state, reason)
        elif self.phase in ("wait_estimate", "arming", "spool_up"):
            self._go(t, "landed", reason)

    def _land_here(self, t: float, state, reason: str) -> None:
        yaw = self._last_ref.yaw_rad if self._last_ref else 0.0
        if state is not None:
            p = state.position_m
            here = ReferenceSample((p[0], p[1], p[2]), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), yaw)
        else:
            here = self._last_ref or self.mission.sample(0.0)
        self._descent = MinJerkMove.descent(here, t, self.cfg.land_speed_m_s)
        self._go(t, "landing", reason)

    # -- commands (a ground station's): each returns None if taken, else why not --------------------
    def command_land(self, t: float, state, reason: str = "commanded") -> str | None:
        """Land where the vehicle is (not a failure of the flight: the mission is just not complete)."""
        if self.phase in ("landing", "landed", "disarmed"):
            return None if self.phase == "landing" else "on the ground"
        if self.phase in ("mission", "takeoff", "hold", "return"):
            self._land_here(t, state, reason)
            return None
        if self.phase in ("wait_estimate", "arming", "spool_up"):
            self._go(t, "landed", reason)
            return None
        return f"not now: {self.phase}"

    def command_hold(self, t: float, state, reason: str = "commanded") -> str | None:
        """Hold where the vehicle is; the mission's clock stops."""
        if self.phase == "hold":
            return None
        if self.phase != "mission" and not (self.phase == "takeoff" and self._climb is not None):
            return f"not in flight: {self.phase}" if self.phase not in ("return", "landing", "recover") \
                else f"not now: {self.phase}"  # fmt: skip
        p = state.position_m
        yaw = self._last_ref.yaw_rad if self._last_ref else state.euler_rad[2]
        self._hold = ReferenceSample((p[0], p[1], p[2]), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), yaw)
        if self.phase == "mission":
            self._hold_since = t
        else:  # the climb: the mission starts after the hold
            self._climb = None
            self.governor.start(state.position_m, state.velocity_m_s)
        self._go(t, "hold", reason)
        return None

    def command_resume(self, t: float, state, reason: str = "commanded") -> str | None:
        """From a hold, the mission from where its clock stopped (or its start)."""
        if self.phase == "mission":
            return None
        if self.phase != "hold":
            return f"not holding: {self.phase}"
        if self.mission_start_s is None:
            self._start_mission(t, state, reason)
        else:
            self.mission_start_s += t - self._hold_since
            self._hold_since = None
            self._go(t, "mission", reason)
        return None

    def command_return(self, t: float, state, reason: str = "commanded") -> str | None:
        """Fly back above where it armed, at the altitude it has, and land there."""
        if self._home is None or self.phase not in ("mission", "hold", "takeoff"):
            return f"not in flight: {self.phase}"
        if self.phase == "takeoff" and self._climb is None:
            return "not airborne yet"
        p = state.position_m
        yaw = self._last_ref.yaw_rad if self._last_ref else state.euler_rad[2]
        target = (self._home[0], self._home[1], max(p[2], self._home[2] + 1.0))
        self._return = MinJerkMove(p, target, yaw, t, self.cfg.limits.climb_speed_m_s)
        dist = math.hypot(target[0] - p[0], target[1] - p[1])
        # Horizontally the move takes at least what the horizontal speed limit allows (its peak 1.875× the mean).
        need = 1.875 * dist / self.cfg.limits.horizontal_speed_m_s
        if need > self._return.duration:
            self._return.duration = need
            self._return.t_end = t + need
        self._climb = None
        self._go(t, "return", reason)
        return None

    def command_kill(self, t: float, reason: str = "commanded") -> None:
        """Stop the motors wherever the vehicle is (a forced disarm: the runner disarms with force)."""
        self.cut = True
        self.cut_reason = "kill"
        self.failure = self.failure or "kill"
        self._go(t, "landed", f"kill ({reason}): motors cut")

    def disarmed(self, t: float) -> None:
        if self.phase != "disarmed":
            self._go(t, "disarmed", "disarmed")

    @property
    def over(self) -> bool:
        return self.phase in ("landed", "disarmed")

    # -- the period ---------------------------------------------------------------------
    def step(self, t: float, state, estimate_ok: bool = True, armed: bool = True,
             landed: bool = False) -> PhaseCommand:  # fmt: skip
        """``landed``: the cascade's land detector at the last period."""
        cfg = self.cfg
        to = cfg.takeoff
        pz, vz = state.position_m[2], state.velocity_m_s[2]
        rc = cfg.recovery
        tilt = _tilt_deg(state.euler_rad)
        airborne_phase = self.phase in FLYING_PHASES or (self.phase == "takeoff" and self._climb is not None)
        if airborne_phase or self.phase == "recover":
            fenced = self._watch_fence(t, state)
            if fenced is not None:
                return fenced
        if airborne_phase and tilt > cfg.max_tilt_deg + rc.enter_margin_deg:
            self._begin_recovery(t, tilt, at_arming=False)
        if self.phase == "recover":
            return self._recovering(t, state, tilt)
        if self.phase == "wait_estimate":
            if estimate_ok:
                self._go(t, "arming", "estimate ready")
            else:
                return PhaseCommand("wait_estimate", self._ground(state), False, 0.0)
        if self.phase == "arming":
            if not armed:
                return PhaseCommand("arming", self._ground(state), False, 0.0)
            self._ground_z = pz
            self._home = tuple(state.position_m)
            lo, hi = self._fence
            p = state.position_m
            self._fence = ([min(a, b) for a, b in zip(lo, p)], [max(a, b) for a, b in zip(hi, p)])
            if pz > 0.5:  # armed in the air (a release, a hand launch): level first, then the mission
                if tilt > cfg.max_tilt_deg + rc.enter_margin_deg:
                    self._begin_recovery(t, tilt, at_arming=True)
                    return self._recovering(t, state, tilt)
                self._start_mission(t, state, "armed in the air")
            else:
                self._go(t, "spool_up", "armed")
        if self.phase == "spool_up":
            if t - self._t_phase < to.spool_up_s:
                self._thrust = to.idle_thrust_fraction * self.weight
                return PhaseCommand("spool_up", self._ground(state), False, self._thrust)
            self._go(t, "takeoff", "spooled up")
        if self.phase == "takeoff":
            if self._climb is None:
                up = vz > to.liftoff_speed_m_s or pz - self._ground_z > to.liftoff_height_m
                if up and self._thrust > to.liftoff_thrust_fraction * self.weight:
                    # On flat ground the vehicle left when the ramp passed its weight, a few periods
                    # before the estimate could tell: the mission's clock starts there, so that it
                    # keeps step with anything timed from the physical lift-off (the plant starts the
                    # paper's disturbance then).
                    cross = self._t_weight
                    self.liftoff_s = cross if cross is not None and t - cross < LIFTOFF_BACKDATE_S else t
                    start = self.mission.sample(0.0)
                    if self.takeoff_altitude_m is not None:  # a ground station's take-off: climb, then hold
                        p = state.position_m
                        start = ReferenceSample((p[0], p[1], self._ground_z + self.takeoff_altitude_m),
                                                (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), start.yaw_rad)  # fmt: skip
                    if start.position_m[2] > pz + to.liftoff_height_m:
                        self._climb = MinJerkMove(state.position_m, start.position_m, start.yaw_rad, t,
                                                  to.climb_speed_m_s)  # fmt: skip
                        self.transitions.append((t, "takeoff", "lift-off; climbing to the reference's start"))
                    else:
                        self._start_mission(t, state, "lift-off", clock_s=self.liftoff_s)
                else:
                    if t - self._t_phase > to.timeout_s:
                        self.failure = self.failure or "never_took_off"
                        self._go(t, "landed", "never_took_off")
                        return PhaseCommand("landed", self._ground(state), False, 0.0)
                    cap = min(to.max_thrust_fraction * self.weight, self.max_thrust)
                    self._thrust = min(self._thrust + to.thrust_ramp_per_s * self.weight * self.governor.dt, cap)
                    if self._t_weight is None and self._thrust > self.weight:
                        self._t_weight = t
                    return PhaseCommand("takeoff", self._ground(state), False, self._thrust)
            if self._climb is not None and self.phase == "takeoff":
                ref = self._climb.sample(t)
                if t >= self._climb.t_end and self.takeoff_altitude_m is not None:
                    self._hold = self._climb.sample(self._climb.t_end)
                    self._climb = None
                    self.governor.start(state.position_m, state.velocity_m_s)
                    self._go(t, "hold", f"at the take-off altitude ({self.takeoff_altitude_m:g} m)")
                    return self.step(t, state, estimate_ok, armed, landed)
                if t >= self._climb.t_end:
                    self._start_mission(t, state, "at the reference's start")
                else:
                    self._last_ref = ref
                    return PhaseCommand("takeoff", ref, True)
        if self.phase == "mission":
            tm = t - self.mission_start_s
            if tm >= self.duration:
                end = self.governor.sample(self.mission.sample(self.duration))
                self._descent = MinJerkMove.descent(end, t, cfg.land_speed_m_s)
                self._go(t, "landing", "mission complete")
            else:
                ref = self.governor.sample(self.mission.sample(tm))
                self._last_ref = ref
                return PhaseCommand("mission", ref, True, mission_time_s=tm)
        if self.phase == "hold":
            ref = self.governor.sample(self._hold)
            self._last_ref = ref
            return PhaseCommand("hold", ref, True)
        if self.phase == "return":
            ref = self._return.sample(t)
            self._last_ref = ref
            if t >= self._return.t_end:
                self._descent = MinJerkMove.descent(ref, t, cfg.land_speed_m_s)
                self._go(t, "landing", "returned above the take-off point")
            else:
                return PhaseCommand("return", ref, True)
        if self.phase == "landing":
            ref = self._descent.sample(t)
            self._last_ref = ref
            if landed and t > self._descent.t0:
                self._go(t, "landed", "touchdown")
                return PhaseCommand("landed", ref, False, 0.0)
            if t - self._descent.t0 > cfg.landing_timeout_s:
                self.failure = self.failure or "landing_timeout"
                self._go(t, "landed", "landing_timeout")
                return PhaseCommand("landed", ref, False, 0.0)
            return PhaseCommand("landing", ref, True)
        return PhaseCommand(self.phase, self._ground(state), False, 0.0)

    def _ground(self, state) -> ReferenceSample:
        """Where the vehicle is, with the mission's first yaw: the reference of a phase on the ground."""
        if self._yaw0 is None:
            self._yaw0 = self.mission.sample(0.0).yaw_rad
        p = state.position_m
        return ReferenceSample((p[0], p[1], p[2]), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), self._yaw0)

    # -- upsets --------------------------------------------------------------------------
    def _begin_recovery(self, t: float, tilt: float, at_arming: bool) -> None:
        self._resume = "mission" if at_arming else self.phase
        self.upsets.append(Upset(t, tilt, at_arming))
        self._level_since = None
        self._go(t, "recover", f"upset: tilt {tilt:.0f} deg")

    def _recovering(self, t: float, state, tilt: float) -> PhaseCommand:
        rc = self.cfg.recovery
        upset = self.upsets[-1]
        upset.tilt_deg = max(upset.tilt_deg, tilt)
        level = (tilt < rc.exit_tilt_deg and max(abs(w) for w in state.body_rate_rad_s) < rc.exit_rate_rad_s
                 and abs(state.velocity_m_s[2]) < rc.exit_vertical_speed_m_s)  # fmt: skip
        if level:
            self._level_since = t if self._level_since is None else self._level_since
        else:
            self._level_since = None
        if t - upset.start_s > rc.timeout_s and self.failure is None:
            self.failure = f"upset_not_recovered: still {tilt:.0f} deg after {rc.timeout_s:g} s"
        on_ground = (state.position_m[2] - self._ground_z < CRASHED_HEIGHT_M
                     and abs(state.velocity_m_s[2]) < CRASHED_SPEED_M_S)  # fmt: skip
        if t - upset.start_s > rc.timeout_s and (tilt > rc.cut_tilt_deg or on_ground):
            # Inverted, or down on the ground tilted, after the whole recovery time: the rotors push
            # it down or spin it where it lies (a stall storm left one at 46° on the ground, motors
            # running, for 230 s); what is left is to stop them (the companion force-disarms).
            self.cut = True
            self.cut_reason = "upset_cut"
            where = "inverted" if tilt > rc.cut_tilt_deg else "on the ground"
            self._go(t, "landed", f"upset_not_recovered: {tilt:.0f} deg {where} after {t - upset.start_s:.1f} s, "
                                  "motors cut")  # fmt: skip
            p = state.position_m
            here = ReferenceSample((p[0], p[1], p[2]), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), state.euler_rad[2])
            return PhaseCommand("landed", here, False, 0.0)
        if level and t - self._level_since >= rc.exit_hold_s:
            upset.end_s = t
            upset.resumed = self._resume
            self._resume_after_recovery(t, state)
            return self.step(t, state)
        p = state.position_m
        here = ReferenceSample((p[0], p[1], p[2]), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), state.euler_rad[2])
        return PhaseCommand("recover", here, True, recover=True)

    def _resume_after_recovery(self, t: float, state) -> None:
        """Back to the interrupted phase from where the vehicle is now."""
        phase = self._resume
        if phase == "mission" and self.mission_start_s is None:
            self._start_mission(t, state, "level after the upset")
        elif phase == "mission":
            self.governor.start(state.position_m, state.velocity_m_s)
            self._go(t, "mission", "level after the upset")
        elif phase == "hold":
            self.governor.start(state.position_m, state.velocity_m_s)
            self._go(t, "hold", "level after the upset")
        elif phase == "takeoff":
            start = self.mission.sample(0.0)
            speed = self.cfg.takeoff.climb_speed_m_s
            self._climb = MinJerkMove(state.position_m, start.position_m, start.yaw_rad, t, speed)
            self._go(t, "takeoff", "level after the upset")
        else:
            self._land_here(t, state, "level after the upset")

    def upset_failures(self) -> list[str]:
        """An upset after arming is a failure of the flight, recovered or not."""
        out = []
        for u in self.upsets:
            if u.at_arming:
                continue
            how = f"recovered in {u.end_s - u.start_s:.2f} s" if u.end_s is not None else "not recovered"
            out.append(f"upset: tilt {u.tilt_deg:.0f} deg at t = {u.start_s:.1f} s, {how}")
        return out

    def run(self, controller, cmd: PhaseCommand, state):
        """The cascade's answer to this period's command: recover, fly the reference, or hold."""
        if cmd.recover:
            return controller.recover(state, self.cfg.recovery)
        if cmd.fly:
            return controller.step(state, cmd.reference)
        return controller.hold(cmd.thrust_n, cmd.reference)

    def _watch_fence(self, t: float, state) -> PhaseCommand | None:
        """The geofence, like PX4's ``GF_MAX_HOR_DIST``/``GF_MAX_VER_DIST`` around the mission: more
        than ``fence_margin_m`` outside the mission's box in take-off or the mission → land where it
        is (``geofence``, a failure); more than twice that in any airborne phase → the motors are cut
        (``geofence_cut``): the landing or the recovery is not bringing the vehicle back, and a
        vehicle that climbs away is worse than one that falls (a limit cycle in an hour's soak
        took one from 1 m to 3 km in 33 s, the landing that followed the position watchdog with it).
        Below the box is the ground's, not the fence's."""
        margin = self.cfg.recovery.fence_margin_m
        lo, hi = self._fence
        p = state.position_m
        out = max(lo[0] - p[0], p[0] - hi[0], lo[1] - p[1], p[1] - hi[1], p[2] - hi[2], 0.0)
        if out <= margin:
            return None
        detail = f"{out:.1f} m outside the mission's box"
        if out > 2.0 * margin:
            if self.failure is None or self.failure == "geofence":
                self.failure = "geofence_cut"
            self.cut = True
            self.cut_reason = "geofence_cut"
            self._go(t, "landed", f"geofence_cut: {detail} in {self.phase}, motors cut")
            here = ReferenceSample((p[0], p[1], p[2]), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), state.euler_rad[2])
            return PhaseCommand("landed", here, False, 0.0)
        if self.phase in ("mission", "takeoff", "hold", "return"):
            if self.failure is None:
                self.failure = "geofence"
            self._land_here(t, state, f"geofence: {detail}")
        return None

    def _start_mission(self, t: float, state, reason: str, clock_s: float | None = None) -> None:
        """The mission from now, its clock from ``clock_s`` (default now), the governor started at
        the vehicle's state: its acceleration then builds from zero at the jerk limit, where the
        reference's own (0.5 m/s² a few periods after a back-dated lift-off) would be a step into
        the attitude filter (measured: the rigid body's attitude law saturated at once and the
        vehicle shot 1 m up)."""
        self.mission_start_s = t if clock_s is None else clock_s
        self.governor.start(state.position_m, state.velocity_m_s)
        self._go(t, "mission", reason)


def mission_box(mission, duration_s: float, samples: int = 2000) -> tuple[list[float], list[float]]:
    """The smallest box (world frame, m) holding the mission's reference positions over its
    duration, sampled at ``samples`` points (and its start and end): the geofence's core."""
    n = max(int(samples), 2)
    pts = [mission.sample(duration_s * k / (n - 1)).position_m for k in range(n)]
    return [min(q[i] for q in pts) for i in range(3)], [max(q[i] for q in pts) for i in range(3)]


#: An upset vehicle this close to where it armed and this still (m, m/s) is down, not flying.
CRASHED_HEIGHT_M = 0.3
CRASHED_SPEED_M_S = 0.2


def _tilt_deg(euler) -> float:
    """The angle between body z and world z (deg), from ZYX Euler angles (rad)."""
    c = math.cos(euler[0]) * math.cos(euler[1])
    return math.degrees(math.acos(min(max(c, -1.0), 1.0)))
