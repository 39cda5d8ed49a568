"""The companion's real-time loop: one flight core (:mod:`controller.flight`) on one MAVLink link,
through one board profile (:mod:`firmware_link.boards`).

What is the transport's, and so here: receiving (a stall of this process and its backlog, the
newest of a bunched read answered, the others to the estimator only), the time-jump guard on the
IMU's stamps, liveness (the board heard, its silence, its HEARTBEAT's failsafe states, a closed
TCP peer), the IMU rate check, the loop's statistics and the report. What the flight is — phases,
failsafes, the verdict's rule — is the core's; what the board speaks is its profile's.

Per IMU message: the estimator takes the sample, the core steps (failsafes, phases, cascade), the
board's setpoint goes out stamped with the sample's time (a lockstep board knows by it which step
it answers); then, off the latency path, the estimator's deferred work, the record, the observers
(telemetry), the tasks (a ground station, a bench's fan) and the housekeeping (the HEARTBEAT at
2 Hz of the wall clock, a stack's requests).

The link's phases — connecting, ready, arming, flying, disarming, done — are
:class:`firmware_link.link_phases.LinkPhases`' state machine (the arm and the disarm as the board
confirms them), each transition logged.

The transport's own failsafes, each an event of the core's (one rule judges the flight): in real
time a level hold at 20 Hz from ``imu_timeout_s`` of IMU silence, ``imu_gap`` (a notice) or
``imu_timeout``, ``board_lost`` after ``peer_lost_s`` (:mod:`firmware_link.imu_stream`); in lockstep
no sample time passes while the plant is stalled, so only ``lockstep_peer_lost_s`` of wall-clock
silence is ``board_lost`` (a repeated sample is answered again); a closed TCP peer or a vanished
device at once (``board_lost``, ``link_lost``, said once); the board's HEARTBEAT in failsafe in
flight (``board_failsafe``: the companion leaves the vehicle to the board's landing, by design);
a stack's mode taken away (``mode_taken``).

Timing (the ``loop`` report): ``cycle_us`` from the IMU message decoded to the setpoint written;
``busy_us`` the whole cycle with the work after the setpoint; ``latency_us`` from the bytes read
off the link to the setpoint written (over one period: a deadline miss); ``imu_interval_us``.
The loop's real-time conditions (scheduler, garbage collector, signals) are
:func:`firmware_link.realtime.flight_loop`'s.
"""

from __future__ import annotations

import gc
import math
import time
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink2

from controller.flight import FlightCore
from firmware_link import realtime
from firmware_link.boards import Board
from firmware_link.codec import ARM_DISARM, ARMED_FLAG, Codec, RejectedMessage
from firmware_link.imu_stream import ImuStream
from firmware_link.link import Link
from firmware_link.link_phases import LinkPhase, LinkPhases
from firmware_link.loop_record import CycleRecord, LoopStats, TruthLog

COMPANION_COMPONENT = mavlink2.MAV_COMP_ID_ONBOARD_COMPUTER  # 191
#: s. The companion's HEARTBEAT period: 2 Hz, so that the board's 3 s heartbeat timeout needs six
#: beats lost in a row (at 1 Hz, three: 20 % random loss tripped it in one real-time flight of two).
HEARTBEAT_PERIOD_S = 0.5
#: s. Two passes of the loop this much further apart than its receive timeout: this process did not run.
SELF_STALL_S = 0.1
#: A board HEARTBEAT with one of these system states in flight: the board's failsafe has the vehicle.
BOARD_FAILSAFE_STATES = (mavlink2.MAV_STATE_CRITICAL, mavlink2.MAV_STATE_EMERGENCY)
#: s of wall time between two level holds while the IMU is silent.
HOLD_PERIOD_S = 0.05
_FLYING, _ARMING, _DISARMING = LinkPhase.FLYING, LinkPhase.ARMING, LinkPhase.DISARMING  # (globals: link_phases)
#: The IMU messages: one of them is a cycle.
IMU_KINDS = ("HIGHRES_IMU", "HIL_SENSOR")
#: The most reads of a backlog after a stall (each up to 64 datagrams).
BACKLOG_READS_MAX = 200


@dataclass(frozen=True)
class CompanionConfig:
    rate_hz: float = 1000.0  # the IMU rate: one period is the deadline
    lockstep: bool = False  # the board waits for each answer (a simulator)
    lockstep_peer_lost_s: float = 3.0
    connect_timeout_s: float = 30.0
    # Real-time scheduling of the loop (firmware_link.realtime), real-time flights only: SCHED_FIFO at
    # this priority (0: off), pinned to rt_cpu if given, memory locked if asked (off by default:
    # measured, mlockall made a real-time hover miss 485 deadlines instead of 46 and fail).
    rt_priority: int = 50
    rt_cpu: int | None = None
    rt_lock_memory: bool = False
    # The tlog's timestamps in lockstep: "flight", the flight's clock from the first IMU sample on (a
    # log reviewer's tools see the flight as flown, not the 20× of a lockstep run); "wall".
    tlog_clock: str = "flight"

    def __post_init__(self) -> None:
        if self.tlog_clock not in ("flight", "wall"):
            raise ValueError(f"tlog_clock: {self.tlog_clock!r}; expected flight or wall")
        if not 0 <= self.rt_priority <= 99:
            raise ValueError(f"rt_priority: {self.rt_priority}; expected 1..99 (SCHED_FIFO) or 0 (off)")


class Companion:
    """One flight over ``link``: ``run()`` returns the report, :meth:`record` the per-cycle data.
    ``rebuild(rate_hz) -> (cascade, director)``: the flight for another loop rate, when the board's
    IMU comes at another rate than ``config.rate_hz`` (None: refuse, ``imu_rate_mismatch``)."""

    def __init__(self, link: Link, core: FlightCore, board: Board, config: CompanionConfig | None = None,
                 rebuild=None, controller_config=None) -> None:  # fmt: skip
        self.link, self.core, self.board = link, core, board
        self.cfg = config or CompanionConfig()
        self.rebuild = rebuild
        self.controller_config = controller_config  # what the cascade was built from (the parameters)
        self.rate_hz = self.cfg.rate_hz
        self.phases = LinkPhases(board, core)
        self.loop, self.rows = LoopStats(), CycleRecord()
        self.truth = TruthLog()  # a simulator's truth, for evaluation only
        self.ignored: dict[str, int] = {}
        self.command_acks: list[tuple[float, int, int]] = []  # (IMU time s, command, result) beyond arming
        self.on_cycle = None  # observer f(t, reference, output, state, cycle_s, latency_s): telemetry
        self.on_health = None  # observer f(t, companion), once a second
        self.before_cycle: list = []  # f(t, companion) before each answered cycle's step (fault injection)
        self.tasks: list = []  # f(t, companion, state) after each cycle's setpoint (a ground station, a fan)
        self.ground_station = None
        self.last_output = self.last_gps_msg = None
        self.last_busy_s, self.gps_fixes = 0.0, 0
        self.realtime: dict | None = None
        self.startup = {"first_imu_s": None, "first_setpoint_s": None}  # s from this process's start
        self.lockstep_reanswers = self.superseded_samples = self.stop_requests = 0
        self.imu = ImuStream()
        self._last_frame_wall = None
        self._wall0 = time.perf_counter()
        self._next_beat_wall = self._last_hold_wall = 0.0
        self._reading_backlog = self._stop_handled = False
        core.est.defer_covariance = True  # its covariance step after the setpoint (finish_cycle)

    # -- state -----------------------------------------------------------------------------
    @property
    def phase(self) -> LinkPhase:
        return self.phases.phase

    @property
    def flying(self) -> bool:
        return self.phases.flying

    @property
    def armed_or_arming(self) -> bool:
        return self.phases.armed_or_arming

    @property
    def last_imu_t(self) -> float:
        """The newest accepted IMU sample's time (s, the board's clock; -inf before the first)."""
        return self.imu.last_t

    def _t(self) -> float | None:
        return self.imu.last_t if math.isfinite(self.imu.last_t) else None

    def _lose(self, reason: str, detail: str | None = None) -> None:
        """The board lost (or an abort): the loop stops (the board's own failsafe has the vehicle)."""
        self.phases.lose(reason, self._t(), detail)

    # -- what the board's protocol calls ----------------------------------------------------
    def mode_taken(self, t: float, mode: int, name: str | None = None) -> None:
        """The stack left the mode our setpoints fly in (its pilot, its failsafe): stop commanding now."""
        said = f"{name} (custom mode {mode})" if name and name != str(mode) else f"custom mode {mode}"
        self.phases.end("mode_taken", self._t(), f"the autopilot switched to {said}")

    def gps_message(self, msg, t: float, fix_3d: bool) -> None:
        """A GPS message as it came (for a ground station's streams); a 3D fix feeds the GPS timeout."""
        self.last_gps_msg = msg
        self.gps_fixes += 1
        if fix_3d:
            self.core.gps_fix(t)

    # -- the loop ------------------------------------------------------------------------
    def run(self) -> dict:
        """Fly until done (or a failsafe ends it); the report. The board's changed settings are put
        back after, whatever ended the flight."""
        cfg = self.cfg
        try:
            with realtime.flight_loop(self.link, lockstep=cfg.lockstep, priority=cfg.rt_priority, cpu=cfg.rt_cpu,
                                      lock_memory=cfg.rt_lock_memory, on_stop=self.request_stop) as got:
                self.realtime = got
                return self._run()
        finally:
            self.board.restore()

    def request_stop(self, *_args) -> None:
        """SIGINT/SIGTERM in flight: the first lands the vehicle where it is (``operator_stop``), a
        second stops the companion at once (``operator_abort``; the board's failsafe has the vehicle)."""
        self.stop_requests += 1

    def _run(self) -> dict:
        cfg, link = self.cfg, self.link
        self._wall0 = self.phases.start_wall = prev = time.perf_counter()
        while not self.phases.done:
            try:
                msgs = link.receive(self.core.failsafes.imu_timeout_s)
            except ConnectionError as exc:  # the peer closed or reset its TCP connection
                self._lose("board_lost", f"the board closed the link ({exc})")
                break
            except OSError as exc:  # a device that vanished
                self._lose("link_lost", f"{type(exc).__name__}: {exc}")
                break
            now = time.perf_counter()
            stalled = now - prev - self.core.failsafes.imu_timeout_s
            prev = now
            if stalled > SELF_STALL_S:
                # This process did not run (SIGSTOP, a loaded machine): the samples stamped over that
                # time are the board's, not a forged jump, and the silence was ours, not the board's.
                self.imu.stalled(stalled)
                self.core.note("companion_stalled", self._t(), f"{stalled:.2f} s")
                msgs = msgs + self._read_backlog()  # the whole backlog: only its newest sample is answered
                self._reading_backlog = True
            if self.stop_requests >= 2:
                self._lose("operator_abort")
                break
            newest = -1 if cfg.lockstep else self._newest_imu(msgs)
            for i, msg in enumerate(msgs):
                self.handle(msg, now, answer=i >= newest)
                if self.phases.done:
                    break
            self._reading_backlog = False
            self._housekeeping(now)
            self._watch_link(now)
        return self.report(time.perf_counter() - self._wall0)

    def _housekeeping(self, now: float) -> None:
        """Off the latency path, each pass: the HEARTBEAT and the once-a-second work, the board's requests."""
        if now >= self._next_beat_wall:
            self._next_beat_wall = now + HEARTBEAT_PERIOD_S
            self.board.heartbeat(self.armed_or_arming)
            if self.on_health is not None and math.isfinite(self.imu.last_t):
                self.on_health(self.imu.last_t, self)
            gc.collect(1)
        self.board.housekeeping(now, self)

    def _watch_link(self, now: float) -> None:
        """The board's liveness, the disarm's resends and its timeout (wall clock)."""
        cfg, fs = self.cfg, self.core.failsafes
        if self.phase in (LinkPhase.CONNECTING, LinkPhase.READY) and not math.isfinite(self.imu.last_t):
            if now - self._wall0 > cfg.connect_timeout_s:
                self._lose("no_board")
            return
        self.phases.tick(now, self._t())
        if self.phases.done:
            return
        if cfg.lockstep:
            # A stalled plant stops the sample clock too: only a plant silent on the wall clock for
            # lockstep_peer_lost_s is lost.
            heard = self._last_frame_wall if self._last_frame_wall is not None else self._wall0
            watched = (LinkPhase.READY, LinkPhase.ARMING, LinkPhase.FLYING)
            if now - heard > cfg.lockstep_peer_lost_s and self.phase in watched:
                self._lose("board_lost", f"nothing for {now - heard:.1f} s (lockstep)")
            return
        if not self.armed_or_arming:
            return
        silent, failed = self.imu.silence(now, fs.imu_timeout_s, fs.imu_gap_fail_s)
        if failed:
            self.core.note("imu_timeout", self._t(), f"no IMU sample for {silent:.2f} s")
        if silent > fs.imu_timeout_s:
            if now - self._last_hold_wall >= HOLD_PERIOD_S:
                self.board.hold(self._t() or 0.0, self.flying)
                self._last_hold_wall = now
            if silent > fs.peer_lost_s:
                self._lose("board_lost", f"no IMU sample for {silent:.1f} s")

    def _read_backlog(self) -> list:
        """Everything waiting on the link now (after a stall: what the board sent meanwhile)."""
        out: list = []
        for _ in range(BACKLOG_READS_MAX):
            more = self.link.receive(0.0)
            if not more:
                break
            out.extend(more)
        return out

    @staticmethod
    def _newest_imu(msgs) -> int:
        """The index of the last IMU message in ``msgs`` (-1: none). In real time only that one is
        answered: an older sample's setpoint would be superseded before the board used it (read late,
        or a stall's backlog). Lockstep answers every sample: the board waits for each."""
        for i in range(len(msgs) - 1, -1, -1):
            if msgs[i].get_type() in IMU_KINDS:
                return i
        return -1

    # -- receiving -----------------------------------------------------------------------
    def _decode(self, msg):
        try:
            return Codec.decode(msg)
        except RejectedMessage as exc:
            self.link.reject(f"{exc.message}.{exc.field}")
            return None

    def handle(self, msg, read_wall: float, answer: bool = True) -> None:
        """One message off the link (``answer``: an IMU sample gets a cycle; False: a newer one was
        read behind it, it only goes to the estimator)."""
        self._last_frame_wall = read_wall
        if self.board.handle(msg, self.imu.last_t, self):
            return
        kind = msg.get_type()
        if kind in IMU_KINDS:
            sample = self._decode(msg)
            if sample is None:
                return
            if kind == "HIL_SENSOR":
                sample, baro = sample
                if baro is not None and sample.time_s > self.imu.last_t:
                    self.core.fuse(baro)
                self.phases.heard("the board's first sensor step")
            self._cycle(sample, read_wall, answer)
        elif kind == "HEARTBEAT":
            if msg.type != mavlink2.MAV_TYPE_ONBOARD_CONTROLLER:
                self.phases.heartbeat(bool(msg.base_mode & ARMED_FLAG), msg.system_status in BOARD_FAILSAFE_STATES,
                                      self.imu.last_t)  # fmt: skip
        elif kind == "COMMAND_ACK":
            if msg.command == ARM_DISARM:
                self.phases.ack(msg.result == mavlink2.MAV_RESULT_ACCEPTED, self.imu.last_t)
            else:
                self.command_acks.append((self.imu.last_t, int(msg.command), int(msg.result)))
        elif kind in ("HIL_GPS", "GPS_RAW_INT", "SCALED_PRESSURE", "ATT_POS_MOCAP", "VISION_POSITION_ESTIMATE") or (
                kind in ("ATTITUDE_QUATERNION", "LOCAL_POSITION_NED") and self.core.est.takes_autopilot_state):
            sample = self._decode(msg)
            if sample is not None:
                if kind in ("HIL_GPS", "GPS_RAW_INT"):
                    self.gps_message(msg, sample.time_s, sample.fix_type >= 3)
                elif kind in ("ATT_POS_MOCAP", "VISION_POSITION_ESTIMATE"):  # a position fix (the timeout's)
                    self.core.gps_fix(sample.time_s, mocap=True)
                self.core.fuse(sample)
        elif kind == "HIL_STATE_QUATERNION":
            self.truth.hil_state(msg)  # evaluation only: never reaches the estimator
        else:
            self.ignored[kind] = self.ignored.get(kind, 0) + 1

    # -- the cycle ----------------------------------------------------------------------
    def _cycle(self, imu, read_wall: float, answer: bool = True) -> None:
        start = time.perf_counter()
        t = imu.time_s
        imu_stream = self.imu
        first = imu_stream.first_t is None
        verdict = imu_stream.take(t, read_wall, self.rate_hz)
        if verdict != "ok":
            self.link.reject("IMU.time_jump" if verdict == "jump" else "IMU.time_not_increasing")
            if verdict == "repeat" and self.cfg.lockstep and self.board.reanswer():
                self.lockstep_reanswers += 1  # asked again: our answer was lost or late
            return
        if imu_stream.rate is not None:
            self._rate_differs(t, imu_stream.rate)
        if first:
            self._first_sample(t)
        if imu_stream.ended is not None:
            self.core.note(imu_stream.ended[0], t, imu_stream.ended[1])
        self.loop.arrival.append((read_wall,))
        core = self.core
        if not answer:  # a newer sample is already read: answering this one would be out of date
            core.observe(imu)
            self.superseded_samples += 1
            if not (self._reading_backlog or self.cfg.lockstep or self.board.bunches_samples) and self.flying:
                core.feed_deadline(t, True)  # never answered: a missed deadline (not a stall's backlog)
            return
        core.fuse(imu)
        for hook in self.before_cycle:
            hook(t, self)
        if self.stop_requests and not self._stop_handled:
            self._stop_handled = True
            core.operator_stop(t)
        phases = self.phases
        phases.before_step(t)
        cyc = core.step(t, armed=phases.phase is _FLYING)
        if core.halted is not None:
            if core.halted == "estimator_diverged":  # no state to land on: level, and the board's failsafe
                self.board.hold(t, phases.flying)
            phases.go(LinkPhase.DONE, core.halted)
            return
        phases.after_step(t)
        out, state, phase = cyc.output, cyc.state, phases.phase
        self.board.setpoint(t, out, state.body_rate_rad_s, phase is _FLYING or phase is _ARMING,
                            phase is _DISARMING)  # fmt: skip
        end = time.perf_counter()
        late = end - read_wall > 1.0 / self.rate_hz
        if late:
            self.loop.deadline_misses += 1
        if not self.cfg.lockstep and phase is _FLYING:
            core.feed_deadline(t, late)
        self.rows.append(t, cyc.command, out, state, core.est.q)
        core.est.finish_cycle()  # off the latency path: the covariance step (the same estimate)
        busy = time.perf_counter() - start
        self.loop.timing.append((end - start, end - read_wall, busy))
        self.last_busy_s, self.last_output = busy, out
        if self.startup["first_setpoint_s"] is None:
            self.startup["first_setpoint_s"] = realtime.process_age_s()
        if self.on_cycle is not None:
            self.on_cycle(t, cyc.command.reference, out, state, end - start, end - read_wall)
        for task in self.tasks:
            task(t, self, state)

    def _first_sample(self, t: float) -> None:
        self.startup["first_imu_s"] = realtime.process_age_s()
        tlog = self.link.tlog
        if self.cfg.lockstep and self.cfg.tlog_clock == "flight" and tlog is not None:
            origin = time.time() - t  # the flight's clock from here, on the wall clock's epoch
            tlog.clock = lambda: origin + self.imu.last_t

    def _rate_differs(self, t: float, measured: float) -> None:
        """The board streams at ``measured`` Hz: adopted on the ground, else a failure (again once it settles)."""
        if not self.board.streams_settled():
            return self.imu.remeasure()
        if self.phase in (LinkPhase.CONNECTING, LinkPhase.READY) and self.rebuild is not None:
            rate = round(measured)
            self.core.reconfigure(*self.rebuild(rate), rate_hz=rate)
            self.core.note("rate_adopted", t, f"{self.rate_hz:g} Hz configured, the board streams {rate} Hz")
            self.rate_hz = float(rate)
            return
        self.core.fail("imu_rate_mismatch", t, f"{self.rate_hz:g} Hz configured, the board streams {measured:.0f} Hz")

    # -- after the flight ------------------------------------------------------------------
    def report(self, wall_s: float) -> dict:
        core, d = self.core, self.core.director
        h, board = core.est.health, self.board.report()
        return {
            "outcome": self.phase.value,
            "rate_hz": self.rate_hz,
            "phases": {"mission_start_s": d.mission_start_s, "failure": d.failure,
                       "transitions": [{"t_s": t, "phase": str(p), "why": w} for t, p, w in d.transitions],
                       "upsets": [u.summary() for u in d.upsets]},  # fmt: skip
            "link_phases": self.phases.report(),
            "failures": core.failures(final=True),
            "mode": self.board.mode,
            "profile": self.board.name,
            "armed_at_s": self.phases.armed_at_s,
            "disarmed_at_s": self.phases.disarmed_at_s,
            "failsafes": list(core.events),
            "wall_s": wall_s,
            "truth_messages_seen": self.truth.samples,
            "ignored_messages": dict(self.ignored),
            "link": self.link.stats.with_signing(self.link.signer),
            "loop": {**self.loop.as_dict(1.0 / self.rate_hz), "lockstep_reanswers": self.lockstep_reanswers,
                     "catch_up_steps": core.catch_up_steps, "superseded_samples": self.superseded_samples,
                     "long_gaps": core.long_gaps},  # fmt: skip
            "estimator_health": {"rejected": dict(h.rejected), "gated": dict(h.gated), "fused": dict(h.fused),
                                 "clipped": h.clipped, "diverged": h.diverged},  # fmt: skip
            "controller_faults": core.cascade.faults,
            "realtime": self.realtime,
            "startup": dict(self.startup),
            **({"ground_station": self.ground_station.report()} if self.ground_station is not None else {}),
            **({"autopilot": board} if board is not None else {}),
        }

    def record(self) -> dict:
        return self.rows.columns()

    def close(self) -> None:
        """The record's and timing's files (temporary) closed: read the record and report first."""
        self.rows.close()
        self.truth.close()
        self.loop.close()
