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
  law held in reset until the estimate says airborne (on the ground the legs hold the attitude:
  a law there only winds up against them, docs/flight.md). If the reference starts above the
  ground, a climb to it at ``climb_speed_m_s`` follows (laws active) before the mission. A
  lift-off with the ramp past ``release_thrust_fraction`` of the weight was a release (a ground
  that held the vehicle and let go): its clock is not back-dated, and a climb to the reference's
  start is led from its motion, the mission starting once it is still there.
* ``mission`` — the reference, time-shifted to start at this phase, through the governor
  (started at the vehicle's state). Its clock is what the metrics use.
* ``landing`` — after the mission's duration: brake from the governed reference's motion to rest
  (:class:`controller.moves.Landing`: a mission that ends at speed decelerates within the
  governor's acceleration limit before it descends), then descend there (minimum-jerk, peak
  ``land_speed_m_s``); after a failsafe or a command the same from the vehicle's own state. Its
  timeout (``landing_timeout_s``) is a failure; with the vehicle still up the landing goes on (the
  motors stopped there would drop it) up to twice the timeout.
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
* ``disarmed`` — the board has said it is disarmed (its acknowledgement or its HEARTBEAT; a
  refused disarm never reaches this phase).

Every transition is logged in :attr:`FlightDirector.transitions` as ``(t, phase, reason)``, every
failure in :attr:`FlightDirector.failures` (a geofence that becomes a cut is one failure,
``geofence_cut``). Pure: ``step`` takes the time, the estimate and two booleans from the runner;
the failsafes that need more (timeouts, watchdogs) are :mod:`controller.flight`'s.
"""

from __future__ import annotations

import math

from controller.config import ControllerConfig
from controller.geofence import Geofence
from controller.governor import ReferenceGovernor
from controller.moves import Landing, MinJerkMove
from controller.phase_types import FLYING_PHASES, GROUND_PHASES, Phase, PhaseCommand, Upset
from controller.reference import ReferenceSample

# The members :meth:`FlightDirector.step` reads each period, as module globals: a member read
# through its Enum class costs ~100 ns in CPython 3.11 (a global ~20), and a period read a dozen
# (tools/bench_compare.py: part of a 6 % longer cycle than the plain strings they replaced).
_TAKEOFF, _MISSION, _HOLD, _RETURN, _LANDING, _RECOVER = (Phase.TAKEOFF, Phase.MISSION, Phase.HOLD, Phase.RETURN,
                                                          Phase.LANDING, Phase.RECOVER)  # fmt: skip

#: s. The longest the mission's clock is back-dated to the ramp passing the weight.
LIFTOFF_BACKDATE_S = 0.3
#: After a landing's timeout with the vehicle still up, the landing goes on until this many timeouts.
LANDING_OVERTIME_FACTOR = 2.0
#: After a release: the mission starts once the vehicle is this near the reference's start (m) and
#: this slow (m/s) for this long (s), or after the timeout (s).
SETTLE_BAND_M = 0.1
SETTLE_SPEED_M_S = 0.2
SETTLE_HOLD_S = 0.5
SETTLE_TIMEOUT_S = 8.0


class FlightDirector:
    def __init__(self, mission, mission_duration_s: float, config: ControllerConfig, weight_n: float,
                 dt_s: float, max_thrust_n: float) -> None:  # fmt: skip
        self.mission = mission
        self.duration = mission_duration_s
        self.cfg = config
        self.weight = weight_n
        self.max_thrust = max_thrust_n
        self.governor = ReferenceGovernor(config.limits, dt_s)
        self.phase = Phase.WAIT_ESTIMATE
        self.transitions: list[tuple[float, str, str]] = [(0.0, Phase.WAIT_ESTIMATE, "start")]
        self.failures: list[str] = []  # every failure of the flight, in order (``failure``: the first)
        self.cut = False  # an unrecovered upset, inverted or down: the motors are to be stopped (in the air too)
        self.mission_start_s: float | None = None
        self.liftoff_s: float | None = None
        self._t_phase = 0.0
        self._ground_z = 0.0
        self._thrust = 0.0
        self._climb: MinJerkMove | None = None
        self._settle_since: float | None = None  # released by a holding ground: settling before the mission
        self._settled_at: float | None = None
        self._descent: Landing | None = None
        self._overtime = False  # the landing's timeout passed with the vehicle still up
        self._last_ref: ReferenceSample | None = None
        self._t_weight: float | None = None  # when the take-off ramp passed the weight
        self.upsets: list[Upset] = []
        self._resume = ""  # the phase a recovery interrupted
        self._level_since: float | None = None
        self._yaw0: float | None = None  # the mission's yaw at its start (sampled once: 2 µs a step)
        self.cut_reason = ""  # why the motors are to be stopped: upset_cut, geofence_cut or kill
        self._fence = Geofence(mission, mission_duration_s)  # extended at arming
        self._hold: ReferenceSample | None = None  # where a hold holds
        self._hold_since: float | None = None  # when the mission's clock stopped
        self._home: tuple[float, float, float] | None = None  # where it armed
        self._return: MinJerkMove | None = None
        # A ground station's take-off (m above where it armed): climb there and hold, the mission
        # only on its command (command_resume). None: the mission from lift-off.
        self.takeoff_altitude_m: float | None = None

    # -- transitions --------------------------------------------------------------------
    def _go(self, t: float, phase: Phase, reason: str) -> None:
        phase = Phase(phase)  # (a member, whatever the caller passed: the period compares by identity)
        self.phase = phase
        self._t_phase = t
        self.transitions.append((t, phase, reason))

    @property
    def failure(self) -> str | None:
        """The flight's first failure (None: none so far)."""
        return self.failures[0] if self.failures else None

    def _add_failure(self, reason: str) -> None:
        if reason not in self.failures:
            self.failures.append(reason)

    def fail(self, t: float, reason: str, state=None) -> None:
        """A failsafe from the runner (GPS lost, a sensor timeout): land where the vehicle is."""
        self._add_failure(reason)
        if self.phase in (Phase.MISSION, Phase.TAKEOFF, Phase.HOLD, Phase.RETURN):
            self._land_here(t, state, reason)
        elif self.phase in (Phase.WAIT_ESTIMATE, Phase.ARMING, Phase.SPOOL_UP):
            self._go(t, Phase.LANDED, reason)

    def _land_here(self, t: float, state, reason: str, brake: bool = False) -> None:
        """Land where the vehicle is. A failsafe's landing (the fence, a watchdog, a lost GPS) holds
        the point where it tripped, its motion stopped as fast as the laws can: a vehicle carried off
        is where it should not be, and a reference that braked with it would carry it on for metres
        (a push past the tilt limit went from the fence to twice the fence so). ``brake``: a
        command's landing (a ground station's) slows from the vehicle's motion within the mission's
        limits first, as the mission's end does."""
        yaw = self._last_ref.yaw_rad if self._last_ref else 0.0
        if state is not None:
            v = tuple(state.velocity_m_s) if brake else (0.0, 0.0, 0.0)
            here = ReferenceSample(tuple(state.position_m), v, (0.0, 0.0, 0.0), yaw)
        else:
            here = self._last_ref or self.mission.sample(0.0)
        self._land_from(t, here, reason)

    def _land_from(self, t: float, start: ReferenceSample, reason: str) -> None:
        """The landing from ``start``: its motion braked within the mission's limits, then the descent."""
        lim = self.cfg.limits
        self._descent = Landing(start, t, self.cfg.land_speed_m_s, lim.horizontal_accel_m_s2, lim.jerk_m_s3)
        self._overtime = False
        self._go(t, Phase.LANDING, reason)

    # -- commands (a ground station's): each returns None if taken, else why not --------------------
    def command_land(self, t: float, state, reason: str = "commanded") -> str | None:
        """Land where the vehicle is (not a failure of the flight: the mission is just not complete)."""
        if self.phase in (Phase.LANDING, Phase.LANDED, Phase.DISARMED):
            return None if self.phase == Phase.LANDING else "on the ground"
        if self.phase in (Phase.MISSION, Phase.TAKEOFF, Phase.HOLD, Phase.RETURN):
            self._land_here(t, state, reason, brake=True)
            return None
        if self.phase in (Phase.WAIT_ESTIMATE, Phase.ARMING, Phase.SPOOL_UP):
            self._go(t, Phase.LANDED, reason)
            return None
        return f"not now: {self.phase}"

    def _airborne_takeoff(self) -> bool:
        """In take-off and off the ground (climbing to the mission's start, or settling after a release)."""
        return self.phase == Phase.TAKEOFF and (self._climb is not None or self._settle_since is not None)

    def command_hold(self, t: float, state, reason: str = "commanded") -> str | None:
        """Hold where the vehicle is; the mission's clock stops."""
        if self.phase == Phase.HOLD:
            return None
        if self.phase != Phase.MISSION and not self._airborne_takeoff():
            return f"not in flight: {self.phase}" if self.phase not in (Phase.RETURN, Phase.LANDING, Phase.RECOVER) \
                else f"not now: {self.phase}"  # fmt: skip
        p = state.position_m
        yaw = self._last_ref.yaw_rad if self._last_ref else state.euler_rad[2]
        self._hold = ReferenceSample((p[0], p[1], p[2]), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), yaw)
        if self.phase == Phase.MISSION:
            self._hold_since = t
        else:  # the climb: the mission starts after the hold
            self._climb = self._settle_since = None
            self.governor.start(state.position_m, state.velocity_m_s)
        self._go(t, Phase.HOLD, reason)
        return None

    def command_resume(self, t: float, state, reason: str = "commanded") -> str | None:
        """From a hold, the mission from where its clock stopped (or its start)."""
        if self.phase == Phase.MISSION:
            return None
        if self.phase != Phase.HOLD:
            return f"not holding: {self.phase}"
        if self.mission_start_s is None:
            self._start_mission(t, state, reason)
        else:
            self.mission_start_s += t - self._hold_since
            self._hold_since = None
            self._go(t, Phase.MISSION, reason)
        return None

    def command_return(self, t: float, state, reason: str = "commanded") -> str | None:
        """Fly back above where it armed, at the altitude it has, and land there."""
        if self._home is None or self.phase not in (Phase.MISSION, Phase.HOLD, Phase.TAKEOFF):
            return f"not in flight: {self.phase}"
        if self.phase == Phase.TAKEOFF and not self._airborne_takeoff():
            return "not airborne yet"
        p = state.position_m
        yaw = self._last_ref.yaw_rad if self._last_ref else state.euler_rad[2]
        target = (self._home[0], self._home[1], max(p[2], self._home[2] + 1.0))
        dist = math.hypot(target[0] - p[0], target[1] - p[1])
        # Horizontally the move takes at least what the horizontal speed limit allows (its peak 1.875× the mean).
        self._return = MinJerkMove(p, target, yaw, t, self.cfg.limits.climb_speed_m_s).at_least(
            1.875 * dist / self.cfg.limits.horizontal_speed_m_s)
        self._climb = self._settle_since = None
        self._go(t, Phase.RETURN, reason)
        return None

    def command_kill(self, t: float, reason: str = "commanded") -> None:
        """Stop the motors wherever the vehicle is (a forced disarm: the runner disarms with force)."""
        self.cut = True
        self.cut_reason = "kill"
        self._add_failure("kill")
        self._go(t, Phase.LANDED, f"kill ({reason}): motors cut")

    def disarmed(self, t: float) -> None:
        """The board said it is disarmed (its acknowledgement, or its HEARTBEAT): the last phase."""
        if self.phase != Phase.DISARMED:
            self._go(t, Phase.DISARMED, "disarmed")

    @property
    def over(self) -> bool:
        return self.phase in (Phase.LANDED, Phase.DISARMED)

    # -- the period ---------------------------------------------------------------------
    def step(self, t: float, state, estimate_ok: bool = True, armed: bool = True,
             landed: bool = False) -> PhaseCommand:  # fmt: skip
        """``landed``: the cascade's land detector at the last period."""
        tilt = _tilt_deg(state.euler_rad)
        phase = self.phase
        airborne_phase = phase in FLYING_PHASES or (phase is _TAKEOFF and self._airborne_takeoff())
        if airborne_phase or phase is _RECOVER:
            fenced = self._watch_fence(t, state)
            if fenced is not None:
                return fenced
        if airborne_phase and tilt > self.cfg.max_tilt_deg + self.cfg.recovery.enter_margin_deg:
            self._begin_recovery(t, tilt, at_arming=False)
        phase = self.phase  # (the fence or an upset may have changed it)
        if phase is _RECOVER:
            return self._recovering(t, state, tilt)
        if phase in GROUND_PHASES:
            cmd = self._on_the_ground(t, state, tilt, estimate_ok, armed)
            if cmd is not None:
                return cmd
            phase = self.phase
        if phase is _TAKEOFF:
            cmd = self._takeoff(t, state, estimate_ok, armed, landed)
            if cmd is not None:
                return cmd
            phase = self.phase
        if phase is _MISSION:
            tm = t - self.mission_start_s
            if tm < self.duration:
                raw = self.mission.sample(tm)
                ref = self.governor.sample(raw)
                self._last_ref = ref
                return PhaseCommand(_MISSION, ref, True, mission_time_s=tm, mission_reference=raw)
            # From the governed reference's own motion: a mission that ends at speed brakes first.
            self._land_from(t, self.governor.sample(self.mission.sample(self.duration)), "mission complete")
            phase = self.phase
        if phase is _HOLD:
            ref = self.governor.sample(self._hold)
            self._last_ref = ref
            return PhaseCommand(_HOLD, ref, True)
        if phase is _RETURN:
            ref = self._return.sample(t)
            self._last_ref = ref
            if t < self._return.t_end:
                return PhaseCommand(_RETURN, ref, True)
            self._land_from(t, ref, "returned above the take-off point")
            phase = self.phase
        if phase is _LANDING:
            return self._landing(t, state, landed)
        return PhaseCommand(self.phase, self._ground(state), False, 0.0)

    def _on_the_ground(self, t: float, state, tilt: float, estimate_ok: bool, armed: bool) -> PhaseCommand | None:
        """Waiting for the estimate, for the arm, spooling up (None: on to the take-off)."""
        cfg, to = self.cfg, self.cfg.takeoff
        if self.phase == Phase.WAIT_ESTIMATE:
            if not estimate_ok:
                return PhaseCommand(Phase.WAIT_ESTIMATE, self._ground(state), False, 0.0)
            self._go(t, Phase.ARMING, "estimate ready")
        if self.phase == Phase.ARMING:
            if not armed:
                return PhaseCommand(Phase.ARMING, self._ground(state), False, 0.0)
            p = state.position_m
            self._ground_z = p[2]
            self._home = tuple(p)
            self._fence.include(p)
            if p[2] > 0.5:  # armed in the air (a release, a hand launch): level first, then the mission
                if tilt > cfg.max_tilt_deg + cfg.recovery.enter_margin_deg:
                    self._begin_recovery(t, tilt, at_arming=True)
                    return self._recovering(t, state, tilt)
                self._start_mission(t, state, "armed in the air")
                return None
            self._go(t, Phase.SPOOL_UP, "armed")
        if self.phase == Phase.SPOOL_UP:
            if t - self._t_phase < to.spool_up_s:
                self._thrust = to.idle_thrust_fraction * self.weight
                return PhaseCommand(Phase.SPOOL_UP, self._ground(state), False, self._thrust)
            self._go(t, Phase.TAKEOFF, "spooled up")
        return None

    def _takeoff(self, t: float, state, estimate_ok: bool, armed: bool, landed: bool) -> PhaseCommand | None:
        """The ramp to lift-off, then the climb to the mission's start (or the settling after a
        ground let the vehicle go); None: the mission (or a hold) has begun."""
        to = self.cfg.takeoff
        pz, vz = state.position_m[2], state.velocity_m_s[2]
        if self._climb is None and self._settle_since is None:
            up = vz > to.liftoff_speed_m_s or pz - self._ground_z > to.liftoff_height_m
            if not (up and self._thrust > to.liftoff_thrust_fraction * self.weight):
                if t - self._t_phase > to.timeout_s:
                    self._add_failure("never_took_off")
                    self._go(t, Phase.LANDED, "never_took_off")
                    return PhaseCommand(Phase.LANDED, self._ground(state), False, 0.0)
                cap = min(to.max_thrust_fraction * self.weight, self.max_thrust)
                self._thrust = min(self._thrust + to.thrust_ramp_per_s * self.weight * self.governor.dt, cap)
                if self._t_weight is None and self._thrust > self.weight:
                    self._t_weight = t
                return PhaseCommand(Phase.TAKEOFF, self._ground(state), False, self._thrust)
            self._lift_off(t, state)
            if self.phase != Phase.TAKEOFF:
                return None
        if self._settle_since is not None:
            return self._settle(t, state)
        ref = self._climb.sample(t)
        if t >= self._climb.t_end and self.takeoff_altitude_m is not None:
            self._hold = self._climb.sample(self._climb.t_end)
            self._climb = None
            self.governor.start(state.position_m, state.velocity_m_s)
            self._go(t, Phase.HOLD, f"at the take-off altitude ({self.takeoff_altitude_m:g} m)")
            return self.step(t, state, estimate_ok, armed, landed)
        if t >= self._climb.t_end:
            self._start_mission(t, state, "at the reference's start")
            return None
        self._last_ref = ref
        return PhaseCommand(Phase.TAKEOFF, ref, True)

    def _lift_off(self, t: float, state) -> None:
        """Airborne: the mission, a climb to its start, or (released by a holding ground, the ramp
        far past the weight) a settle at its start first."""
        to = self.cfg.takeoff
        # On flat ground it left when the ramp passed its weight, a few periods before the estimate
        # could tell: the mission's clock starts there (the plant starts the paper's disturbance then).
        cross = self._t_weight
        self.liftoff_s = cross if cross is not None and t - cross < LIFTOFF_BACKDATE_S else t
        start = self.mission.sample(0.0)
        if self.takeoff_altitude_m is not None:  # a ground station's take-off: climb, then hold
            p = state.position_m
            start = ReferenceSample((p[0], p[1], self._ground_z + self.takeoff_altitude_m),
                                    (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), start.yaw_rad)  # fmt: skip
        climb = start.position_m[2] > state.position_m[2] + to.liftoff_height_m
        if self._thrust > to.release_thrust_fraction * self.weight:
            # The ground held the vehicle while the ramp rose: it left now, with that thrust and the
            # upward speed it bought, not from rest when the ramp passed the weight. Its clock is
            # not back-dated; a climb to the reference's start is led from its motion (the governor)
            # and the mission waits until it is still there.
            self.liftoff_s = t
            how = f"released by the ground at {self._thrust / self.weight:.2f}× the weight"
            if climb and self.takeoff_altitude_m is None:
                self._settle_since = t
                self.governor.start(state.position_m, state.velocity_m_s)
                self.transitions.append((t, Phase.TAKEOFF, f"{how}; settling at the reference's start"))
            else:
                self._start_mission(t, state, how)
        elif climb:
            self._climb = MinJerkMove(state.position_m, start.position_m, start.yaw_rad, t, to.climb_speed_m_s)
            self.transitions.append((t, Phase.TAKEOFF, "lift-off; climbing to the reference's start"))
        else:
            self._start_mission(t, state, "lift-off", clock_s=self.liftoff_s)

    def _settle(self, t: float, state) -> PhaseCommand | None:
        """After a release: the governor leads the vehicle to the mission's start; within
        SETTLE_BAND_M of it and slower than SETTLE_SPEED_M_S for SETTLE_HOLD_S (or after
        SETTLE_TIMEOUT_S), the mission starts from there."""
        start = self.mission.sample(0.0)
        still = ReferenceSample(start.position_m, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), start.yaw_rad)
        ref = self.governor.sample(still)
        self._last_ref = ref
        p, v = state.position_m, state.velocity_m_s
        near = math.dist(p, start.position_m) < SETTLE_BAND_M and math.hypot(*v) < SETTLE_SPEED_M_S
        self._settled_at = (self._settled_at or t) if near else None
        timeout = t - self._settle_since > SETTLE_TIMEOUT_S
        if (self._settled_at is not None and t - self._settled_at >= SETTLE_HOLD_S) or timeout:
            self._settle_since = self._settled_at = None
            self._start_mission(t, state, "settled after the release" if not timeout else
                                f"not settled {SETTLE_TIMEOUT_S:g} s after the release")  # fmt: skip
            return None
        return PhaseCommand(Phase.TAKEOFF, ref, True)

    def _landing(self, t: float, state, landed: bool) -> PhaseCommand:
        cfg = self.cfg
        ref = self._descent.sample(t)
        self._last_ref = ref
        if landed and t > self._descent.t0:
            self._go(t, Phase.LANDED, "touchdown")
            return PhaseCommand(Phase.LANDED, ref, False, 0.0)
        late = t - self._descent.t0
        if late > cfg.landing_timeout_s:
            self._add_failure("landing_timeout")
            height = state.position_m[2] - self._ground_z
            if height < CRASHED_HEIGHT_M or late > LANDING_OVERTIME_FACTOR * cfg.landing_timeout_s:
                self._go(t, Phase.LANDED, "landing_timeout")
                return PhaseCommand(Phase.LANDED, ref, False, 0.0)
            if not self._overtime:  # still up: cutting the motors there would drop it; the landing goes on
                self._overtime = True
                self.transitions.append((t, Phase.LANDING, f"landing_timeout: still {height:.1f} m up, landing on"))
        return PhaseCommand(Phase.LANDING, ref, True)

    def _ground(self, state) -> ReferenceSample:
        """Where the vehicle is, with the mission's first yaw: the reference of a phase on the ground."""
        if self._yaw0 is None:
            self._yaw0 = self.mission.sample(0.0).yaw_rad
        p = state.position_m
        return ReferenceSample((p[0], p[1], p[2]), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), self._yaw0)

    # -- upsets --------------------------------------------------------------------------
    def _begin_recovery(self, t: float, tilt: float, at_arming: bool) -> None:
        self._resume = Phase.MISSION if at_arming else self.phase
        self.upsets.append(Upset(t, tilt, at_arming))
        self._level_since = None
        self._go(t, Phase.RECOVER, f"upset: tilt {tilt:.0f} deg")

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
        if t - upset.start_s > rc.timeout_s and not self.failures:
            self._add_failure(f"upset_not_recovered: still {tilt:.0f} deg after {rc.timeout_s:g} s")
        on_ground = (state.position_m[2] - self._ground_z < CRASHED_HEIGHT_M
                     and abs(state.velocity_m_s[2]) < CRASHED_SPEED_M_S)  # fmt: skip
        p = state.position_m
        here = ReferenceSample((p[0], p[1], p[2]), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), state.euler_rad[2])
        if t - upset.start_s > rc.timeout_s and (tilt > rc.cut_tilt_deg or on_ground):
            # Inverted, or down on the ground tilted, after the whole recovery time: the rotors push
            # it down or spin it where it lies (a stall storm left one at 46° on the ground, motors
            # running, for 230 s); what is left is to stop them (the companion force-disarms).
            self.cut = True
            self.cut_reason = "upset_cut"
            where = "inverted" if tilt > rc.cut_tilt_deg else "on the ground"
            self._go(t, Phase.LANDED, f"upset_not_recovered: {tilt:.0f} deg {where} after "
                                      f"{t - upset.start_s:.1f} s, motors cut")  # fmt: skip
            return PhaseCommand(Phase.LANDED, here, False, 0.0)
        if level and t - self._level_since >= rc.exit_hold_s:
            upset.end_s = t
            upset.resumed = self._resume
            self._resume_after_recovery(t, state)
            return self.step(t, state)
        return PhaseCommand(Phase.RECOVER, here, True, recover=True)

    def _resume_after_recovery(self, t: float, state) -> None:
        """Back to the interrupted phase from where the vehicle is now."""
        phase = self._resume
        if phase == Phase.MISSION and self.mission_start_s is None:
            self._start_mission(t, state, "level after the upset")
        elif phase in (Phase.MISSION, Phase.HOLD):
            self.governor.start(state.position_m, state.velocity_m_s)
            self._go(t, phase, "level after the upset")
        elif phase == Phase.TAKEOFF:
            start = self.mission.sample(0.0)
            self._settle_since = None
            self._climb = MinJerkMove(state.position_m, start.position_m, start.yaw_rad, t,
                                      self.cfg.takeoff.climb_speed_m_s)  # fmt: skip
            self._go(t, Phase.TAKEOFF, "level after the upset")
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
        """More than ``fence_margin_m`` outside the fence (:mod:`controller.geofence`) in take-off or
        the mission → land where it is (``geofence``, a failure); more than twice that in any airborne
        phase → the motors are cut (``geofence_cut``, in place of ``geofence`` among the failures):
        the landing or the recovery is not bringing it back, and a vehicle that climbs away is worse
        than one that falls (a limit cycle in an hour's soak took one from 1 m to 3 km in 33 s)."""
        margin = self.cfg.recovery.fence_margin_m
        p = state.position_m
        out = self._fence.outside_m(p)
        if out <= margin:
            return None
        detail = f"{out:.1f} m outside the mission's box"
        if out > 2.0 * margin:
            if "geofence" in self.failures:
                self.failures[self.failures.index("geofence")] = "geofence_cut"
            self._add_failure("geofence_cut")
            self.cut = True
            self.cut_reason = "geofence_cut"
            self._go(t, Phase.LANDED, f"geofence_cut: {detail} in {self.phase}, motors cut")
            here = ReferenceSample((p[0], p[1], p[2]), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), state.euler_rad[2])
            return PhaseCommand(Phase.LANDED, here, False, 0.0)
        if self.phase in (Phase.MISSION, Phase.TAKEOFF, Phase.HOLD, Phase.RETURN):
            self._add_failure("geofence")
            self._land_here(t, state, f"geofence: {detail}")
        return None

    def _start_mission(self, t: float, state, reason: str, clock_s: float | None = None) -> None:
        """The mission from now, its clock from ``clock_s`` (default now), the governor started at
        the vehicle's state: its acceleration builds from zero at the jerk limit (the reference's
        own, a step into the attitude filter, saturated the attitude law: docs/flight.md)."""
        self.mission_start_s = t if clock_s is None else clock_s
        self.governor.start(state.position_m, state.velocity_m_s)
        self._go(t, Phase.MISSION, reason)


#: An upset vehicle this close to where it armed and this still (m, m/s) is down, not flying.
CRASHED_HEIGHT_M = 0.3
CRASHED_SPEED_M_S = 0.2


def _tilt_deg(euler) -> float:
    """The angle between body z and world z (deg), from ZYX Euler angles (rad)."""
    c = math.cos(euler[0]) * math.cos(euler[1])
    return math.degrees(math.acos(min(max(c, -1.0), 1.0)))
