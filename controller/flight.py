"""The flight core: one flight's logic, apart from any transport.

What a flight *is* — the estimator, the flight phases (:class:`controller.phases.FlightDirector`),
the cascade, every failsafe and the rule that says which of them failed the flight — in one
object that no socket, clock or board reaches. The companion's MAVLink loop
(:mod:`firmware_link.companion`), the in-process runner (:mod:`hil.runner`: ``simulate``,
``compare``, campaigns, tuning) and the tests drive the same core, so a flight in a campaign gets
the verdict a flight on the board would get. Like PX4's split: the commander's state machine and
failsafes here, the control laws in the cascade, the board's dialect in a board profile
(:mod:`firmware_link.boards`).

::

    samples ──► fuse / gps_fix ──► estimator ─┐
    IMU sample ──► step(t, armed) ──► failsafes ──► director ──► cascade ──► Cycle (setpoint)
    runner ──► feed_deadline(late) / note / fail / commands (land, hold, resume, return, kill, …)

Failsafes (each an entry of :attr:`FlightCore.events`, and a failure unless it is a notice):

* ``estimate_not_ready`` — no usable estimate ``estimate_timeout_s`` after the first sample, on
  the ground: the core halts without arming.
* ``estimator_diverged`` — a NaN or an exploded covariance, armed or arming: one level hold and
  the core halts (no state to land on: the board's own failsafe has the vehicle).
* ``gps_timeout`` — armed, an estimator that needs the GPS, no 3D fix for ``gps_timeout_s`` of
  sample time (no motion-capture fix for ``mocap_timeout_s``): land where the estimate is (it
  dead-reckons on the IMU).
* ``position_watchdog`` — in the mission, farther than ``watchdog_position_m`` from its reference
  for ``watchdog_hold_s``: land where it is (a gust it cannot hold, a takeover, a fly-away).
* ``deadline_watchdog`` — fed a per-cycle late flag by a real-time runner: more than
  ``deadline_watchdog_fraction`` of the last second's cycles late, in take-off, mission or
  recovery: land where it is (a machine that cannot keep the rate).
* ``operator_stop`` — :meth:`FlightCore.operator_stop`: land where it is.
* the director's own — ``geofence`` and ``geofence_cut``, the upset recovery and its cut,
  ``never_took_off``, ``landing_timeout``, ``kill``.
* the runner's — what only a transport sees (``imu_timeout``, ``board_lost``, ``mode_taken``,
  ``arm_denied``, …), recorded with :meth:`FlightCore.note` so that one rule judges them all.

Between two controlled samples more than a period apart (lost on a lossy link, superseded in a
late read) the cascade takes the missed periods first, on states interpolated between the two
(:meth:`FlightCore._catch_up`), up to ``CATCH_UP_MAX_S``; a longer gap restarts its differences.

Pure: the time is the samples', every input an argument; no I/O.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, replace
from typing import Protocol

from controller.airframe import PreflightReport
from controller.cascade import ControlOutput, StateEstimate
from controller.config import RecoveryConfig
from controller.estimator import EstimatorHealth
from controller.hover_thrust import HoverThrustEstimator
from controller.phase_types import Phase, PhaseCommand
from controller.phases import FlightDirector
from controller.reference import ReferenceSample
from controller.signals import StateInterpolation

#: Events recorded beside the failsafes that are not failures of the flight.
NOTICES = ("rate_adopted", "imu_recovered", "companion_stalled", "imu_gap", "position_fix_gap")
#: s. A silence of the position source this long (a motion-capture occlusion, a lost GPS fix) that
#: the flight rode through on dead reckoning is noted when the fixes come back (``position_fix_gap``).
POSITION_FIX_GAP_S = 0.25
#: s. The longest gap between two controlled samples that the cascade steps through. Over a gap
#: this short the board still applied the last setpoint, so stepping the laws through it describes
#: what the vehicle got; over a longer one (a stall of the companion, a burst of loss) the board held
#: or levelled the vehicle itself (the bundled board levels it after 0.1 s), and integrating the laws
#: through it is windup: measured, a 0.2 s SIGSTOP whose backlog was stepped through (and answered)
#: drove a motor to zero and the vehicle to 33-44 deg of tilt after the resume.
CATCH_UP_MAX_S = 0.05
#: The phases the deadline watchdog lands from.
DEADLINE_PHASES = (Phase.TAKEOFF, Phase.MISSION, Phase.RECOVER)
_MISSION = Phase.MISSION  # (read each period: a global, not the Enum class's attribute — controller.phases)


class Estimator(Protocol):
    """What the core asks of a state estimator (:mod:`controller.estimator`, :mod:`controller.eskf`,
    :mod:`controller.autopilot_state`, :class:`TruthState`)."""

    health: EstimatorHealth
    q: tuple[float, float, float, float]  # attitude, body FLU → world NWU (w, x, y, z)
    defer_covariance: bool  # True: the work off the latency path waits for finish_cycle()
    uses_gps: bool  # its estimate hangs on the board's GPS fixes (the GPS timeout watches them)
    takes_autopilot_state: bool  # it is fed a flight stack's own estimate (attitude, local position)
    cfg: object  # its settings (controller.estimator.EstimatorConfig; None: none of its own)

    @property
    def home(self) -> tuple[float, float, float, float, float] | None: ...  # local_home(), None: no origin yet

    def update(self, sample) -> bool: ...

    def state(self) -> StateEstimate: ...

    def ready(self) -> bool: ...

    def finish_cycle(self) -> None: ...

    def position_sigma_m(self) -> tuple[float, float, float]: ...

    def set_origin(self, lat_deg: float, lon_deg: float, alt_m: float) -> None: ...


class Cascade(Protocol):
    """What the core asks of the control law (:class:`controller.cascade.CascadeController`)."""

    dt_s: float
    landed: bool
    faults: int

    def step(self, state: StateEstimate, ref: ReferenceSample) -> ControlOutput: ...

    def hold(self, thrust_n: float, ref: ReferenceSample) -> ControlOutput: ...

    def recover(self, state: StateEstimate, cfg: RecoveryConfig | None = None) -> ControlOutput: ...

    def resume(self) -> None: ...

    def retune(self, gains) -> None: ...

    @property
    def applied_thrust_n(self) -> float: ...

    def set_hover_thrust(self, thrust_n: float) -> None: ...


class TruthState:
    """The true state as the estimate (the paper's conditions, ``estimator = "truth"``): what the
    runner hands :meth:`update` is what :meth:`state` returns. No GPS, always ready."""

    uses_gps = False
    takes_autopilot_state = False
    defer_covariance = False
    home = None
    cfg = None

    def __init__(self) -> None:
        self.health = EstimatorHealth(imu_fresh=True, gps_fresh=True, baro_fresh=True, attitude_initialised=True)
        self.q = (1.0, 0.0, 0.0, 0.0)
        self._state: StateEstimate | None = None

    def update(self, sample: StateEstimate) -> bool:
        self._state = sample
        return True

    def state(self) -> StateEstimate:
        return self._state

    def ready(self) -> bool:
        return self._state is not None

    def finish_cycle(self) -> None:
        pass

    def position_sigma_m(self) -> tuple[float, float, float]:
        return (0.0, 0.0, 0.0)

    def set_origin(self, lat_deg: float, lon_deg: float, alt_m: float) -> None:
        pass


@dataclass(frozen=True)
class FailsafeConfig:
    """The failsafes' settings (each a ``FS_`` parameter, :mod:`firmware_link.params`). The
    first, second and fifth are the transport's (wall clock, :mod:`firmware_link.companion`)."""

    imu_timeout_s: float = 0.05  # real time: no IMU sample this long → hold level until one comes
    # An IMU silence that ends before this is a gap the flight rode through (``imu_gap``, a notice; a
    # loaded machine stalls both processes for tens of ms now and then); one that reaches it fails.
    imu_gap_fail_s: float = 0.25
    gps_timeout_s: float = 1.0
    # Flying on motion capture: an occlusion of a second is dead-reckoned through (the IMU holds the
    # position within millimetres over it), not a landing.
    mocap_timeout_s: float = 1.5
    estimate_timeout_s: float = 60.0
    peer_lost_s: float = 2.0
    watchdog_position_m: float = 2.0  # 0: off
    watchdog_hold_s: float = 1.0
    deadline_watchdog_fraction: float = 0.2  # 0: off


@dataclass(slots=True)
class Cycle:
    """One control period: the estimate it flew on, the phases' command and the cascade's output
    (``hold``: the core has halted, the output is the level hold to leave the vehicle with)."""

    t_s: float
    state: StateEstimate
    command: PhaseCommand | None
    output: ControlOutput | None
    hold: bool = False


class FlightCore:
    """One flight (module docstring). ``rate_hz``: the control rate the cascade was built for;
    ``wait_for_start``: on the ground, the estimate ready, until :meth:`start` (a ground station's
    arm) or :meth:`takeoff`; ``preflight``: the check that let it fly, for the reports."""

    def __init__(self, estimator: Estimator, cascade: Cascade, director: FlightDirector, *, rate_hz: float,
                 failsafes: FailsafeConfig | None = None, wait_for_start: bool = False,
                 preflight: PreflightReport | None = None,
                 hover_thrust: HoverThrustEstimator | None = None) -> None:  # fmt: skip
        self.est = estimator
        # The collective that holds the vehicle up, learned in flight and given to the cascade each
        # period (controller.hover_thrust; None: the file's mass).
        self.hover_thrust = hover_thrust
        self.preflight = preflight  # the pre-flight check it was built after (controller.airframe)
        self.cascade = cascade
        self.director = director
        self.rate_hz = float(rate_hz)
        self.failsafes = failsafes or FailsafeConfig()
        self.wait_for_start = wait_for_start
        self.start_requested = False
        self.events: list[dict] = []  # {"reason", "at_s", "detail"?}: failsafes and notices, in order
        self.halted: str | None = None  # why the core commands no more (the board's failsafe has the vehicle)
        self.first_t: float | None = None
        self.armed_at_s: float | None = None  # when the phases armed (the runner's arm confirmed)
        self.catch_up_steps = 0  # cascade steps for periods that brought no sample
        self.long_gaps = 0  # gaps too long to step through (CATCH_UP_MAX_S)
        self.last: Cycle | None = None
        self._control_t = -math.inf  # the stamp of the last sample the cascade answered
        self._control_state: StateEstimate | None = None
        self._last_gps_t: float | None = None
        self._fix_timeout_s = self.failsafes.gps_timeout_s  # the position source's (gps_fix)
        self._gps_failed = False
        self._away_since: float | None = None
        self._mirrored: set[str] = set()  # the director's failures already among the events
        self._director_failures = 0
        self._new_window()

    # -- what the runner tells it --------------------------------------------------------
    def fuse(self, sample) -> None:
        """A sample for the estimator (GPS, barometer, a stack's own estimate, or an IMU sample the
        runner fuses itself before :meth:`step`)."""
        self.est.update(sample)

    def gps_fix(self, t_s: float, mocap: bool = False) -> None:
        """A position fix valid at ``t_s`` arrived (whether the estimator's gate takes it or not): a
        3D GPS fix, or a motion-capture fix (``mocap``: the timeout is ``mocap_timeout_s``). A gap
        of POSITION_FIX_GAP_S or more since the last one is noted."""
        last = self._last_gps_t
        if last is not None and self.armed_at_s is not None and t_s - last >= POSITION_FIX_GAP_S and \
                not self._gps_failed:  # (a gap that ended in the timeout is that failure's)
            self.note("position_fix_gap", t_s, f"{t_s - last:.2f} s without a position fix (dead-reckoned)")
        self._last_gps_t = t_s
        self._fix_timeout_s = self.failsafes.mocap_timeout_s if mocap else self.failsafes.gps_timeout_s

    def observe(self, imu) -> None:
        """An IMU sample no setpoint will answer (a newer one was read with it): the estimator only."""
        self.est.update(imu)
        self.est.finish_cycle()

    def note(self, reason: str, t: float | None = None, detail: str | None = None) -> None:
        """An event: a failsafe of the runner's, or a notice (:data:`NOTICES`); it changes nothing."""
        self.events.append({"reason": reason, "at_s": t, **({"detail": detail} if detail else {})})

    def fail(self, reason: str, t: float, detail: str | None = None, state: StateEstimate | None = None) -> None:
        """A failsafe that lands the vehicle where it is (``state``: default the estimate's)."""
        self.note(reason, t, detail)
        self._mirrored.add(reason)
        self.director.fail(t, reason, state if state is not None else self.est.state())

    def halt(self, reason: str, t: float | None, detail: str | None = None) -> None:
        """The core commands no more: the vehicle is the board's (a failed flight)."""
        self.note(reason, t, detail)
        self.halted = self.halted or reason

    def feed_deadline(self, t: float, late: bool) -> None:
        """One cycle's deadline (a real-time runner's: lockstep and in-process flights have none):
        more than ``deadline_watchdog_fraction`` of the last second's cycles late while flying →
        ``deadline_watchdog``, land where it is."""
        frac = self.failsafes.deadline_watchdog_fraction
        if frac <= 0.0 or self.armed_at_s is None:
            return
        window = self._window
        if len(window) == window.maxlen:
            self._late -= window[0]
        window.append(1 if late else 0)
        self._late += 1 if late else 0
        if (not self._deadline_tripped and len(window) == window.maxlen and self._late > frac * window.maxlen
                and self.director.phase in DEADLINE_PHASES):  # fmt: skip
            self._deadline_tripped = True
            self.fail("deadline_watchdog", t, f"{self._late} of the last {window.maxlen} cycles late")

    def disarmed(self, t: float) -> None:
        """The board confirmed the disarm (never before it: a refused disarm is not ``disarmed``)."""
        self.director.disarmed(t)

    def reconfigure(self, cascade: Cascade, director: FlightDirector, hover_thrust: HoverThrustEstimator | None = None,
                    rate_hz: float | None = None) -> None:  # fmt: skip
        """Another cascade and phases for the same flight, on the ground (a board streaming at another
        rate, a ground station's parameters), with the hover-thrust estimator built for them (None:
        none): the estimator, the events and a commanded take-off stay."""
        director.takeoff_altitude_m = self.director.takeoff_altitude_m
        self.cascade, self.director, self.hover_thrust = cascade, director, hover_thrust
        self._director_failures = len(director.failures)
        if rate_hz is not None:
            self.rate_hz = float(rate_hz)
            self._new_window()

    def set_failsafes(self, failsafes: FailsafeConfig) -> None:
        self.failsafes = failsafes

    # -- what it asks of the runner ---------------------------------------------------------
    @property
    def wants_armed(self) -> bool:
        """The phases wait for the board's arm (and any start a ground station has to give)."""
        return (self.halted is None and self.director.phase == Phase.ARMING
                and (not self.wait_for_start or self.start_requested))  # fmt: skip

    @property
    def over(self) -> bool:
        """On the ground and done (landed, disarmed, or refused before arming)."""
        return self.director.over

    @property
    def force_disarm(self) -> bool:
        """The disarm must stop the motors wherever the vehicle is (a cut: upset, fence, kill)."""
        return self.director.cut

    @property
    def mission_completed(self) -> bool:
        return any(why == "mission complete" for _, _, why in self.director.transitions)

    def failures(self, final: bool = False) -> list[str]:
        """What failed the flight, in order: every failsafe event that is not a notice, then the
        director's failures and its upsets after arming; ``final`` (the flight's report: it is over,
        however it ended) also ``mission_incomplete`` if it never completed its mission (a landing
        commanded or forced short of it, a board lost). The one rule every runner reports."""
        full = {f.split(":")[0]: f for f in self.director.failures}  # an event of the director's, in its words
        out: list[str] = []
        for e in self.events:
            reason = full.get(e["reason"], e["reason"])
            if e["reason"] not in NOTICES and reason not in out:
                out.append(reason)
        for f in self.director.failures + self.director.upset_failures():
            if f not in out:
                out.append(f)
        if final and not self.mission_completed:
            out.append("mission_incomplete")
        return out

    # -- commands (a ground station's, an operator's): None if taken, else why not ---------------
    def start(self) -> str | None:
        """Arm and fly (``wait_for_start``): once, on the ground."""
        if not self.wait_for_start:
            return "the companion arms itself once its estimate is ready (fly it with --wait-for-start)"
        if self.start_requested or self.armed_at_s is not None:
            return None
        self.start_requested = True
        return None

    def takeoff(self, altitude_m: float) -> str | None:
        """Take off to ``altitude_m`` above the ground and hold there (the mission on :meth:`resume`)."""
        if not self.wait_for_start:
            return "the companion takes off on its own (fly it with --wait-for-start to command it)"
        if self.start_requested or self.armed_at_s is not None:
            return "not on the ground, waiting"
        if not (math.isfinite(altitude_m) and 0.5 <= altitude_m <= 50.0):
            return f"altitude {altitude_m:g} m: 0.5 to 50 m above the ground"
        self.director.takeoff_altitude_m = float(altitude_m)
        self.start_requested = True
        return None

    def land(self, t: float, reason: str = "commanded") -> str | None:
        return self.director.command_land(t, self._state_now(), reason)

    def hold(self, t: float, reason: str = "commanded") -> str | None:
        return self.director.command_hold(t, self._state_now(), reason)

    def resume(self, t: float, reason: str = "commanded") -> str | None:
        return self.director.command_resume(t, self._state_now(), reason)

    def return_home(self, t: float, reason: str = "commanded") -> str | None:
        return self.director.command_return(t, self._state_now(), reason)

    def kill(self, t: float, reason: str = "commanded") -> None:
        self.director.command_kill(t, reason)
        self._sync_director(t)

    def operator_stop(self, t: float) -> None:
        """SIGINT/SIGTERM: land where it is (``operator_stop``, a failed flight)."""
        self.fail("operator_stop", t)

    def retune(self, law: str, gains) -> None:
        """The ``law``'s gains from the next period (:meth:`controller.cascade.CascadeController.retune`);
        a ValueError, nothing changed, for gains the law cannot take."""
        self.cascade.retune(gains)
        self.director.cfg = replace(self.director.cfg, **{law: gains})

    def _state_now(self) -> StateEstimate:
        return self.last.state if self.last is not None else self.est.state()

    # -- the period ----------------------------------------------------------------------
    def step(self, t: float, *, armed: bool, imu=None) -> Cycle:
        """One control period at ``t`` (s, the samples' clock): ``imu`` (if given) to the estimator,
        the failsafes, the phases and the cascade. ``armed``: the board is armed."""
        if self.first_t is None:
            self.first_t = t
        if imu is not None:
            self.est.update(imu)
        state = self.est.state()
        d, fs = self.director, self.failsafes
        if self.halted is not None:
            return self._record(Cycle(t, state, None, None, hold=True))
        flown = self.armed_at_s is not None  # the phases have armed (the board's arm confirmed)
        if self.est.health.diverged and (flown or d.phase == Phase.ARMING):
            self.halt("estimator_diverged", t)
            return self._record(Cycle(t, state, None, None, hold=True))
        ready = self.est.ready()
        if not flown and d.phase == Phase.WAIT_ESTIMATE and t - self.first_t > fs.estimate_timeout_s and not ready:
            self.halt("estimate_not_ready", t, f"no usable estimate {fs.estimate_timeout_s:g} s after the first sample")
        if flown and self.est.uses_gps:
            self._watch_gps(t, state)
        if flown and t - self._control_t > 1.5 / self.rate_hz:  # (-inf before the first: no gap)
            if math.isfinite(self._control_t):
                self._catch_up(self._control_t, t, state)
        self._control_t, self._control_state = t, state
        cmd = d.step(t, state, estimate_ok=ready, armed=armed, landed=self.cascade.landed)
        if not flown and armed and d.phase not in (Phase.WAIT_ESTIMATE, Phase.ARMING):
            self.armed_at_s = t
        if cmd.phase is _MISSION:
            self._watch_position(t, state, cmd.reference)
        self._sync_director(t)
        if self.hover_thrust is not None:
            self._learn_hover_thrust(state, cmd)
        return self._record(Cycle(t, state, cmd, d.run(self.cascade, cmd, state)))

    def _learn_hover_thrust(self, state: StateEstimate, cmd: PhaseCommand) -> None:
        """The hover-thrust estimate from the period that ends now, then the cascade's mass for this
        one: in free flight only (the laws flying, not the landing's descent to the ground)."""
        c, h = self.cascade, self.hover_thrust
        free = cmd.fly and not cmd.recover and cmd.phase is not Phase.LANDING and not c.landed
        if h.step(state, c.applied_thrust_n, free):
            c.set_hover_thrust(h.hover_thrust_n)

    def _record(self, cycle: Cycle) -> Cycle:
        self.last = cycle
        return cycle

    def _sync_director(self, t: float) -> None:
        """The director's own failures (fence, upsets, take-off, landing) and its cuts as events."""
        d = self.director
        if len(d.failures) == self._director_failures and not (d.cut and d.cut_reason not in self._mirrored):
            return  # (nothing new: every period but the few where something failed)
        self._director_failures = len(d.failures)
        why = d.transitions[-1][2] if d.transitions else None
        for f in d.failures:
            if f not in self._mirrored:
                self._mirrored.add(f)
                self.note(f.split(":")[0], t, why)
        if d.cut and d.cut_reason and d.cut_reason not in self._mirrored:
            self._mirrored.add(d.cut_reason)
            self.note(d.cut_reason, t, why)

    def _watch_gps(self, t: float, state: StateEstimate) -> None:
        """No 3D fix for ``gps_timeout_s`` since the later of the last fix and arming → land."""
        if self._gps_failed:
            return
        last = self._last_gps_t
        if last is None or last < self.armed_at_s:
            self._last_gps_t = last = self.armed_at_s if last is None else max(last, self.armed_at_s)
        if t - last <= self._fix_timeout_s:
            return
        if self.director.phase not in (Phase.LANDING, Phase.LANDED, Phase.DISARMED):
            self._gps_failed = True
            self.fail("gps_timeout", t, state=state)

    def _watch_position(self, t: float, state: StateEstimate, ref: ReferenceSample) -> None:
        """Farther than ``watchdog_position_m`` from the mission's reference for ``watchdog_hold_s``
        → land where it is. An upset is the recovery's, not this."""
        fs = self.failsafes
        if fs.watchdog_position_m <= 0.0:
            return
        away = math.dist(state.position_m, ref.position_m)
        if away <= fs.watchdog_position_m:
            self._away_since = None
        elif self._away_since is None:
            self._away_since = t
        elif t - self._away_since >= fs.watchdog_hold_s:
            held = t - self._away_since
            self._away_since = None
            self.fail("position_watchdog", t, f"{away:.1f} m from the reference for {held:.1f} s", state)

    def _catch_up(self, prev_t: float, t: float, state: StateEstimate) -> None:
        """Periods that brought the cascade no sample since its last: the cascade is a fixed-step
        discrete system (its fractional memories, the attitude reference filter, its differences
        all assume one period a step), so it takes the missed periods first, their outputs unused —
        the board held the last setpoint over them — on states interpolated between the last one it
        answered and the newest (:class:`controller.cascade.StateInterpolation`: on the newest alone,
        a 49 ms gap at 1 kHz put one rotor at 0 and the others near the top). Without this, 20 % of
        the samples lost in real time at 250 Hz took the square's tracking from 9-10 mm to 21-23 mm
        (measured). A gap longer than ``CATCH_UP_MAX_S`` is not stepped through (``long_gaps``): the
        laws go on from their memory, their backward differences started afresh."""
        period = 1.0 / self.rate_hz
        missed = int(round((t - prev_t) / period)) - 1
        if missed <= 0:
            return
        if (t - prev_t) > CATCH_UP_MAX_S + 0.5 * period:
            self.long_gaps += 1
            self.cascade.resume()
            return
        d = self.director
        between = None if self._control_state is None else StateInterpolation(self._control_state, state)
        for k in range(missed, 0, -1):
            t_k = t - k * period
            s_k = state if between is None else between.at(1.0 - k / (missed + 1))
            cmd = d.step(t_k, s_k, estimate_ok=self.est.ready(), armed=True, landed=self.cascade.landed)
            d.run(self.cascade, cmd, s_k)
            self.catch_up_steps += 1

    def _new_window(self) -> None:
        self._window: deque = deque(maxlen=max(int(self.rate_hz), 1))  # late cycles over the last second
        self._late = 0
        self._deadline_tripped = False
