"""The companion computer's real-time loop: ``ftfosmc fly --connect URL --mode rates|motors``.

On every IMU message: the estimator takes the sample (GPS and barometer samples are
fused as they arrive), the cascade computes Γ1..Γ4 from the estimate and the reference,
and one setpoint goes back, stamped with the IMU sample's time (the board's lockstep
uses the stamp to know which step it answers).

Setpoints:

* ``motors`` — HIL_ACTUATOR_CONTROLS: the cascade's rotor commands scaled to 0..1
  (``(level − min)/(max − min)``, the board's map inverted).
* ``rates`` — SET_ATTITUDE_TARGET (type_mask 0x80): the board runs the body-rate loop
  ``Γ = I P (ω_cmd − ω)`` (:mod:`sim.board`; PX4's works the same way in normalised
  units), so the companion sends the rate at which that loop produces the moment its
  attitude law asked for: ``ω_cmd = ω̂ + Γ/(I P)``, with ``P`` the board's rate gain
  (a parameter, ``board_rate_p``). Thrust: ``Γ1 / (4 T_max)``.

Flight: HEARTBEAT (MAV_TYPE_ONBOARD_CONTROLLER, component 191) at 1 Hz of the wall clock
(a lockstep simulator at 0.5× real time must still hear from us every second: jMAVSim drops a
peer silent for 3 s). The flight phases are :class:`controller.phases.FlightDirector`'s, the
same as the in-process runner's: idle setpoints (disarmed) until the estimator is usable
(``estimator.ready()``: a 3D fix fused, the position settled), then ARM (COMMAND_LONG, or the
armed bit of the actuator message in the px4-sim profile), spool-up, take-off on a thrust ramp
with the laws in reset, the mission (the reference from lift-off) for ``duration_s``, landing,
and DISARM once landed; done when the board acknowledges it.

The loop rate: the controller is discretised for ``rate_hz``. The IMU's arrival rate is
measured over the first 20 samples, before arming; a board that streams at another rate is
adopted (the controller and phases rebuilt for it, counted as ``rate_adopted``) when the
companion was given a ``rebuild`` function, else the flight is refused (``imu_rate_mismatch``).
A rate change after arming lands the vehicle.

Failsafes (the companion's own, each recorded in the report's ``failsafes``):

* real time: no IMU sample for ``imu_timeout_s`` (50 ms of wall clock): ``imu_timeout`` — a
  level hold setpoint (zero rates, 90 % hover thrust; or hover motor levels) at 20 Hz, and the
  flight resumes if samples return; after ``peer_lost_s`` without any: ``board_lost``, and the
  companion stops with its report (the board's own failsafe has the vehicle).
* lockstep: no sample time passes while the plant is stalled (a loaded machine, a debugger), so
  silence is no sensor timeout and no hold is sent (the plant steps on nothing); the plant is
  lost only when nothing at all (IMU, HEARTBEAT, any frame) has come for
  ``lockstep_peer_lost_s`` (3 s) of wall time: ``board_lost``. An IMU sample the plant sends
  again (our answer was lost or late) is answered again with the same setpoint (counted in
  the loop's ``lockstep_reanswers``). The 0.5 s wall-clock timeout this replaces failed the
  main job under CPU load with spurious ``imu_timeout``s.
* no GPS fix for ``gps_timeout_s`` (1 s of sample time) in flight: ``gps_timeout`` — land
  where the estimate is (vertical descent; the estimator dead-reckons on the IMU).
* no usable estimate ``estimate_timeout_s`` after the first sample: ``estimate_not_ready``,
  and the companion stops without arming.
* farther than ``watchdog_position_m`` (2 m) from the mission's reference for
  ``watchdog_hold_s`` (1 s): ``position_watchdog`` — land where it is (a gust it cannot hold, a
  takeover, a fly-away); a failed flight.
* the estimator diverged in flight (a NaN or an exploded covariance): ``estimator_diverged`` —
  one level hold setpoint and the companion stops: with no state there is nothing to land on,
  and the board's setpoint-loss failsafe lands the vehicle on its own estimate.
* real time, in flight: more than ``deadline_watchdog_fraction`` (20 %) of the last second's
  cycles later than one period: ``deadline_watchdog`` — land where it is; a failed flight.
* the board's HEARTBEAT says it is in failsafe (system state CRITICAL or EMERGENCY) while
  flying — this process stalled past the board's setpoint timeout (SIGSTOP, a loaded machine),
  or its frames were lost: ``board_failsafe`` — the companion stops and leaves the vehicle to the
  board's landing (by design: it does not fight the failsafe). A shorter stall resumes: the
  samples queued meanwhile are taken in order, the controller steps through the periods.

Measured per cycle (the ``loop`` report): ``cycle_us``, from the IMU message decoded to
the setpoint written (estimator + controller + encode); ``busy_us``, the whole cycle with
the work done after the setpoint is out (the estimator's covariance step); ``latency_us``,
from the bytes
read off the link to the setpoint written; a deadline miss is a latency over one
period; ``imu_interval_us`` the arrival intervals (their spread is the jitter).

Truth (HIL_STATE_QUATERNION) is counted and kept aside for evaluation; the estimator
and the controller never see it.
"""

from __future__ import annotations

import gc
import math
import signal
import threading
import time
from collections import deque
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from controller.cascade import CascadeController, StateInterpolation
from controller.estimator import quaternion_from_euler
from controller.phases import FlightDirector
from firmware_link import realtime
from firmware_link.codec import (
    ARM_DISARM,
    ARMED_FLAG,
    Codec,
    MotorSetpoint,
    RateSetpoint,
    RejectedMessage,
    q_ned_frd_from_nwu_flu,
)
from firmware_link.link import Link
from firmware_link.rowlog import RowLog

COMPANION_COMPONENT = mavlink2.MAV_COMP_ID_ONBOARD_COMPUTER  # 191
#: s. An IMU stamp may run ahead of the wall clock since the last accepted sample by this much (a
#: lockstep plant gains one period a cycle on the wall clock, far less than this).
IMU_JUMP_LIMIT_S = 0.5
MODES = ("rates", "motors")
#: The boards: the bundled one (sim.board), PX4's simulator protocol, ArduPilot (firmware_link.ardupilot).
PROFILES = ("board", "px4-sim", "ardupilot")


#: s. The companion's HEARTBEAT period: 2 Hz, so that the board's 3 s heartbeat timeout needs six
#: beats lost in a row (at 1 Hz, three: 20 % random loss tripped it in one real-time flight of two).
HEARTBEAT_PERIOD_S = 0.5
#: s. Two passes of the loop this much further apart than its receive timeout: this process did not run.
SELF_STALL_S = 0.1
#: A board HEARTBEAT with one of these system states while flying: the board's failsafe has the vehicle.
BOARD_FAILSAFE_STATES = (mavlink2.MAV_STATE_CRITICAL, mavlink2.MAV_STATE_EMERGENCY)
#: s of wall time: a disarm is sent again this often until the board acknowledges it (or its
#: HEARTBEAT says disarmed), and given up on after DISARM_ACK_TIMEOUT_S.
DISARM_RESEND_S = 0.25
DISARM_ACK_TIMEOUT_S = 2.0
#: s. The longest gap between two controlled samples that the controller steps through (``_catch_up``).
#: Over a gap this short the board still applied the last setpoint, so stepping the laws through it
#: describes what the vehicle got; over a longer one (a stall of this process, a burst of loss) the
#: board held or levelled the vehicle itself (this board levels it after 0.1 s), and integrating the
#: laws through it is windup: measured, a 0.2 s SIGSTOP whose backlog was stepped through (and
#: answered) drove a motor to zero and the vehicle to 33-44 deg of tilt after the resume.
CATCH_UP_MAX_S = 0.05
#: The per-cycle record's columns (name, width): :attr:`Companion.record`.
RECORD_COLUMNS = (("t", 1), ("position_ref", 3), ("attitude_ref", 3), ("inputs", 4), ("levels", 4), ("sliding", 6),
                  ("est_position", 3), ("est_velocity", 3), ("est_euler", 3), ("est_quaternion", 4))  # fmt: skip
RECORD_WIDTH = sum(w for _, w in RECORD_COLUMNS)
#: The IMU messages: one of them is a cycle.
IMU_KINDS = ("HIGHRES_IMU", "HIL_SENSOR")
#: SET_ATTITUDE_TARGET type_mask: the three body rates ignored (attitude + thrust).
RATES_IGNORE = 0x07
#: The most reads of a backlog after a stall (each up to 64 datagrams).
BACKLOG_READS_MAX = 200


@dataclass(frozen=True)
class CompanionConfig:
    mode: str = "motors"
    profile: str = "board"
    duration_s: float = 60.0
    rate_hz: float = 1000.0  # the IMU rate: one period is the deadline
    board_rate_p: tuple[float, float, float] = (20.0, 20.0, 20.0)  # the board's rate-loop P, (rad/s²)/(rad/s)
    imu_timeout_s: float = 0.05  # no IMU sample this long (wall time, real time): hold level until one comes
    # An IMU silence that ends before this is a gap the flight rode through (``imu_gap``, a notice with
    # its length: a loaded or paused machine stalls both processes for tens of ms now and then —
    # measured, 4 gaps of 50-83 ms in an hour's soak); one that reaches it is ``imu_timeout``, a failure.
    imu_gap_fail_s: float = 0.25
    # Lockstep (the plant waits for each answer): no sample time passes while the plant stalls,
    # so a stall is no sensor timeout; the plant is lost after this much wall time of silence.
    lockstep: bool = False
    lockstep_peer_lost_s: float = 3.0
    gps_timeout_s: float = 1.0
    estimate_timeout_s: float = 60.0
    peer_lost_s: float = 2.0
    connect_timeout_s: float = 30.0
    target_system: int = 1
    target_component: int = 1
    # px4-sim: ask the simulator for HIL_STATE_QUATERNION at this rate (MAV_CMD_SET_MESSAGE_INTERVAL,
    # as jMAVSim takes it), so that the verdict is judged on its truth (0: don't ask).
    truth_request_hz: float = 50.0
    # The position watchdog (in the mission): this far from the reference this long → land (0: off).
    watchdog_position_m: float = 2.0
    watchdog_hold_s: float = 1.0
    # The deadline watchdog (real time, in flight): more than this share of the last second's cycles
    # later than one period → land (0: off).
    deadline_watchdog_fraction: float = 0.2
    # Real-time scheduling of the loop (firmware_link.realtime), real-time flights only: SCHED_FIFO
    # at this priority (0: off), pinned to rt_cpu if given, memory locked if asked (off by default:
    # measured, mlockall made a real-time hover miss 485 deadlines instead of 46 and fail).
    rt_priority: int = 50
    rt_cpu: int | None = None
    rt_lock_memory: bool = False
    # The tlog's timestamps in lockstep: "flight", the flight's clock from the first IMU sample on (a log
    # reviewer's tools — mavflighttime, a plot against time — see the flight as flown, not the 20× of a
    # lockstep run); "wall", the wall clock's. Real time: the wall clock either way.
    tlog_clock: str = "flight"
    # Wait on the ground, the estimate ready, for a ground station's arm or take-off (``start_requested``)
    # before arming (``fly --wait-for-start``); False: arm as soon as the estimate is ready.
    wait_for_start: bool = False

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"mode: {self.mode!r}; expected one of {', '.join(MODES)}")
        if self.tlog_clock not in ("flight", "wall"):
            raise ValueError(f"tlog_clock: {self.tlog_clock!r}; expected flight or wall")
        if not 0 <= self.rt_priority <= 99:
            raise ValueError(f"rt_priority: {self.rt_priority}; expected 1..99 (SCHED_FIFO) or 0 (off)")
        if self.profile == "px4-sim" and self.mode != "motors":
            raise ValueError("mode: the px4-sim profile takes motor setpoints only (HIL_ACTUATOR_CONTROLS)")
        if self.profile == "ardupilot" and self.mode != "rates":
            raise ValueError("mode: ArduPilot takes SET_ATTITUDE_TARGET, not motor setpoints: --mode rates")
        if self.profile not in PROFILES:
            raise ValueError(f"profile: {self.profile!r}; expected one of {', '.join(PROFILES)}")


class LoopStats:
    """The loop's timing, on disk as it goes (:class:`RowLog`: bounded memory over any flight):
    the wall time each IMU sample was read, and per answered cycle its time (read → setpoint
    out), latency (read → setpoint out, from the datagram's read) and busy time (the whole cycle,
    deferred estimator work included), in seconds; deadline misses counted as they happen."""

    def __init__(self) -> None:
        self.arrival = RowLog(1)
        self.timing = RowLog(3)  # cycle_s, latency_s, busy_s
        self.deadline_misses = 0

    def close(self) -> None:
        self.arrival.close()
        self.timing.close()

    def as_dict(self, period_s: float) -> dict:
        tm = self.timing.array() * 1e6
        cyc, lat, busy = tm[:, 0], tm[:, 1], tm[:, 2]
        arrival = self.arrival.array()[:, 0]
        gaps = np.diff(arrival) * 1e6 if len(arrival) > 1 else np.zeros(0)

        def pct(a, q):
            return float(np.percentile(a, q)) if len(a) else None

        return {
            "cycles": int(len(cyc)),
            "deadline_us": period_s * 1e6,
            "deadline_misses": int(np.sum(lat > period_s * 1e6)),
            "cycle_us_p50": pct(cyc, 50),
            "cycle_us_p99": pct(cyc, 99),
            "cycle_us_max": float(cyc.max()) if len(cyc) else None,
            "busy_us_p50": pct(busy, 50),
            "busy_us_p99": pct(busy, 99),
            "latency_us_p50": pct(lat, 50),
            "latency_us_p99": pct(lat, 99),
            "latency_us_max": float(lat.max()) if len(lat) else None,
            "imu_interval_us_p50": pct(gaps, 50),
            "imu_interval_us_p99": pct(gaps, 99),
            "imu_interval_us_max": float(gaps.max()) if len(gaps) else None,
            "jitter_us_std": float(np.std(gaps)) if len(gaps) else None,
        }


class Companion:
    """One flight over ``link``. ``run()`` returns the report; :attr:`record` the per-cycle data."""

    def __init__(self, link: Link, controller: CascadeController, estimator, director: FlightDirector,
                 config: CompanionConfig | None = None, rebuild=None) -> None:  # fmt: skip
        """``rebuild(rate_hz) -> (controller, director)``: the flight for another loop rate, used
        when the board's IMU arrives at a rate other than ``config.rate_hz`` (None: refuse)."""
        self.link = link
        self.codec: Codec = link.codec
        self.controller = controller
        self.model = controller.model
        self.est = estimator
        self.director = director
        self.rebuild = rebuild
        self.cfg = config or CompanionConfig()
        self.rate_hz = self.cfg.rate_hz
        self.phase = "connecting"
        self.failsafes: list[dict] = []
        self.loop = LoopStats()
        self.rows = RowLog(RECORD_WIDTH)  # per cycle, the columns of RECORD_COLUMNS (on disk: see RowLog)
        self.truth_rows = RowLog(8)  # HIL_STATE_QUATERNION (t, lat, lon, alt, q), for evaluation only
        self.truth_samples = 0
        self.realtime: dict | None = None  # what the scheduler gave the loop (set by run)
        # Observers (telemetry): called after each cycle's setpoint is out, and once a second.
        self.on_cycle = None  # f(t, reference, control output, state estimate, cycle_s, latency_s)
        self.on_health = None  # f(t, companion)
        # Tasks that act on the flight (a bench's fan schedule), each called after every cycle's
        # setpoint: f(t, companion, state estimate). They may send commands and fail the flight.
        self.tasks: list = []
        self.command_acks: list[tuple[float, int, int]] = []  # (IMU time s, command, result) beyond arming
        # What a ground station is told (firmware_link.gcs): the last cycle's output and busy time, the
        # last GPS message as it came (and how many), and how to rebuild the flight for another
        # controller configuration before arming (``reconfigure(config) -> (controller, director)``).
        self.last_output = None
        self.last_busy_s = 0.0
        self.last_gps_msg = None
        self.gps_fixes = 0
        self.reconfigure = None
        self.ground_station = None  # a firmware_link.gcs.GroundStation, when one is attached
        self.start_requested = False  # a ground station asked to arm or take off (cfg.wait_for_start)
        self.ignored: dict[str, int] = {}
        self.armed_at_s: float | None = None
        self.disarmed_at_s: float | None = None
        self.board_armed = False
        self._t_arm = 0.0
        self._last_imu_t = -math.inf
        self._last_gps_t: float | None = None
        self._last_imu_wall = None
        self._last_frame_wall: float | None = None  # any frame from the board (lockstep liveness)
        self._answer: tuple | None = None  # the last setpoint (hot message name, values): sent again if asked
        self.lockstep_reanswers = 0
        self.catch_up_steps = 0  # controller steps for IMU periods that brought no sample
        self.superseded_samples = 0  # IMU samples read with a newer one behind them: estimator only
        self.long_gaps = 0  # gaps between controlled samples too long to step through (CATCH_UP_MAX_S)
        self._last_control_t = -math.inf  # the stamp of the last sample the controller answered
        self._last_control_state = None  # the state it answered with (the catch-up interpolates from it)
        self._reading_backlog = False  # handling what queued up while this process was stalled
        self.stop_requests = 0  # SIGINT/SIGTERM received (request_stop)
        self._away_since: float | None = None  # the position watchdog's clock
        self._stop_handled = False
        self._next_heartbeat_wall = 0.0
        self._first_imu_t: float | None = None
        # Seconds from this process's start (imports, kernels warmed, link opened) to the first IMU
        # message and to the first setpoint written (None where the OS does not say).
        self.startup = {"first_imu_s": None, "first_setpoint_s": None}
        self._periods: list[float] = []
        if hasattr(estimator, "defer_covariance"):
            estimator.defer_covariance = True
        self._imu_timed_out = False  # holding: no IMU sample for imu_timeout_s
        self._imu_failed = False  # ... and for imu_gap_fail_s: imu_timeout reported
        self._imu_gap_wall = 0.0  # the wall time of the last sample before the silence
        self._stall_credit_s = 0.0  # s this process did not run, not yet matched by a sample's jump
        self._miss_window = deque(maxlen=max(int(self.rate_hz), 1))  # late cycles over the last second
        self._miss_count = 0
        self._deadline_tripped = False
        self._arm_sent_t = None
        self._disarm_sent_wall = None
        self._rate_checked = False
        m = self.model
        self._span = m.command_max - m.command_min
        self._thrust_full = 4.0 * m.thrust_max_n
        self._hover_levels = controller.mixer.hover_levels()
        self.autopilot = None  # the stack's protocol (firmware_link.ardupilot), for profile "ardupilot"
        if self.cfg.profile == "ardupilot":
            from firmware_link.ardupilot import ArduPilotConfig, ArduPilotProtocol

            self.autopilot = ArduPilotProtocol(ArduPilotConfig(rate_hz=self.cfg.rate_hz), self.cfg.target_system,
                                               self.cfg.target_component)  # fmt: skip

    # -- sending ------------------------------------------------------------------------
    def _heartbeat(self) -> None:
        armed = self.phase in ("arming", "flying") and self.cfg.profile == "px4-sim"
        self.link.send(self.codec.mav.heartbeat_encode(mavlink2.MAV_TYPE_ONBOARD_CONTROLLER,
                                                       mavlink2.MAV_AUTOPILOT_INVALID,
                                                       ARMED_FLAG if armed else 0, 0,
                                                       mavlink2.MAV_STATE_ACTIVE))  # fmt: skip

    def _request_truth(self) -> None:
        cfg = self.cfg
        if cfg.profile == "px4-sim" and cfg.truth_request_hz > 0 and self.truth_samples == 0:
            msg_id = float(mavlink2.MAVLINK_MSG_ID_HIL_STATE_QUATERNION)
            self.link.send(self.codec.mav.command_long_encode(
                cfg.target_system, cfg.target_component, mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                msg_id, 1e6 / cfg.truth_request_hz, 0.0, 0.0, 0.0, 0.0, 0.0))  # fmt: skip

    def _arm(self, armed: bool) -> None:
        if self.autopilot is not None:  # the parameters and the mode first, then the arm
            if not armed:  # on the ground: a disarm it takes once its land detector agrees (LAND after 5 s)
                self.autopilot.land()
                self.link.send(self.codec.arm(False, self.cfg.target_system, self.cfg.target_component, False))
            elif self.autopilot.arm(self.link, self.codec, self._last_imu_t) == "arm":
                self.link.send(self.codec.arm(True, self.cfg.target_system, self.cfg.target_component, False))
            return
        if self.cfg.profile == "board":
            force = not armed and self.director.cut  # an unrecovered upset, the fence: stop the motors in the air
            self.link.send(self.codec.arm(armed, self.cfg.target_system, self.cfg.target_component, force))

    def _controls(self, levels) -> tuple:
        """Rotor commands (the actuator's unit) → HIL_ACTUATOR_CONTROLS 0..1, the board's map inverted."""
        lo, span = self.model.command_min, self._span
        return tuple(min(max((v - lo) / span, 0.0), 1.0) for v in levels)

    def _send_setpoint(self, t: float, out, rates_flu) -> None:
        cfg = self.cfg
        if self.startup["first_setpoint_s"] is None:
            self.startup["first_setpoint_s"] = realtime.process_age_s()
        if cfg.mode == "motors":
            armed = self.phase in ("arming", "flying")
            sp = MotorSetpoint(t, self._controls(out.levels.tolist()), armed, True)
            self._answer = ("HIL_ACTUATOR_CONTROLS", Codec.motors_flat(sp))
        elif self.autopilot is not None:
            # The stack's own attitude loop takes the position loop's attitude target and thrust
            # (SET_ATTITUDE_TARGET, quaternion + thrust, rates ignored): firmware_link.ardupilot says why.
            thrust = min(max(out.thrust_n / self._thrust_full, 0.0), 1.0)
            euler = out.attitude_ref_rad.tolist()
            if self.phase == "disarming":  # on the ground: nothing its land detector could take for flight
                thrust, euler = 0.0, [0.0, 0.0, euler[2]]
            q = q_ned_frd_from_nwu_flu(quaternion_from_euler(*euler))
            self._answer = None
            self.link.send(self.codec.mav.set_attitude_target_encode(
                int(round(t * 1e3)) & 0xFFFFFFFF, cfg.target_system, cfg.target_component, RATES_IGNORE, q,
                0.0, 0.0, 0.0, thrust))  # fmt: skip
            return
        else:
            inertia, kp = self.model.inertia_kg_m2, cfg.board_rate_p
            m = out.moments_nm
            w = [rates_flu[k] + m[k] / (inertia[k] * kp[k]) for k in range(3)]
            thrust = min(max(out.thrust_n / self._thrust_full, 0.0), 1.0)
            sp = RateSetpoint(t, (w[0], -w[1], -w[2]), thrust)
            self._answer = ("SET_ATTITUDE_TARGET", Codec.rates_flat(sp, cfg.target_system, cfg.target_component))
        self.link.send_hot(*self._answer)

    def _send_hold(self) -> None:
        t = self._last_imu_t if math.isfinite(self._last_imu_t) else 0.0
        if self.cfg.mode == "motors":
            controls = self._controls(self._hover_levels.tolist())
            self.link.send(self.codec.motors(MotorSetpoint(t, controls, self.phase == "flying", True)))
        else:
            thrust = 0.9 * self.model.weight_n / self._thrust_full
            self.link.send(self.codec.rates(RateSetpoint(t, (0.0, 0.0, 0.0), thrust), self.cfg.target_system,
                                            self.cfg.target_component))  # fmt: skip

    # -- receiving ----------------------------------------------------------------------
    def _decode(self, msg):
        try:
            return Codec.decode(msg)
        except RejectedMessage as exc:
            self.link.reject(f"{exc.message}.{exc.field}")
            return None

    def _handle(self, msg, read_wall: float, answer: bool = True) -> None:
        """``answer``: an IMU sample gets a cycle (False: a newer one was read behind it — it
        only goes to the estimator)."""
        self._last_frame_wall = read_wall
        if self.autopilot is not None and self.autopilot.handle(msg, self._last_imu_t, self):
            return
        kind = msg.get_type()
        if kind == "HEARTBEAT":
            if msg.type != mavlink2.MAV_TYPE_ONBOARD_CONTROLLER:
                self.board_armed = bool(msg.base_mode & ARMED_FLAG)
                if self.phase == "connecting":
                    self.phase = "ready"
                elif self.phase == "disarming" and not self.board_armed:
                    self.phase = "done"  # the board says it is disarmed: the ACK was lost
                elif self.phase == "flying" and msg.system_status in BOARD_FAILSAFE_STATES:
                    # The board has taken over (its setpoint- or heartbeat-loss failsafe: this process
                    # stalled, or its frames were lost). It lands on its own estimate; commanding on
                    # would fight it. A failed flight: the companion stops.
                    self._fail("board_failsafe", self._last_imu_t if math.isfinite(self._last_imu_t) else None)
                    self.phase = "done"
            return
        if kind == "COMMAND_ACK":
            if msg.command == ARM_DISARM:
                self._on_arm_ack(msg.result == mavlink2.MAV_RESULT_ACCEPTED)
            else:
                self.command_acks.append((self._last_imu_t, int(msg.command), int(msg.result)))
            return
        if kind in ("HIL_GPS", "SCALED_PRESSURE"):
            sample = self._decode(msg)
            if sample is None:
                return
            if kind == "HIL_GPS":
                self.last_gps_msg = msg
                self.gps_fixes += 1
                if sample.fix_type >= 3:
                    self._last_gps_t = sample.time_s  # a fix arrived (whether the estimator's gate takes it or not)
            self.est.update(sample)
            return
        if kind in ("HIGHRES_IMU", "HIL_SENSOR"):
            sample = self._decode(msg)
            if sample is None:
                return
            if kind == "HIL_SENSOR":
                sample, baro = sample
                if baro is not None and sample.time_s > self._last_imu_t:
                    self.est.update(baro)
                if self.phase == "connecting":
                    self.phase = "ready"
            self._cycle(sample, read_wall, answer)
            return
        if kind in ("ATTITUDE_QUATERNION", "LOCAL_POSITION_NED") and getattr(self.est, "TAKES_AUTOPILOT_STATE", False):
            sample = self._decode(msg)
            if sample is not None:
                self.est.update(sample)
            return
        if kind == "GPS_RAW_INT" and self.autopilot is not None:
            self.last_gps_msg = msg
            self.gps_fixes += 1
            if msg.fix_type >= 3:
                self._last_gps_t = msg.time_usec * 1e-6  # the stack's boot clock, as its IMU's
            return
        if kind == "HIL_STATE_QUATERNION":
            self.truth_samples += 1  # evaluation only: never reaches the estimator
            q = tuple(msg.attitude_quaternion)
            if all(math.isfinite(v) for v in q):
                self.truth_rows.append((msg.time_usec * 1e-6, msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3, *q))
            return
        self.ignored[kind] = self.ignored.get(kind, 0) + 1

    def _on_arm_ack(self, accepted: bool) -> None:
        if self.phase == "arming":
            if accepted:
                self.phase = "flying"
            elif self.autopilot is None:
                self._fail("arm_denied", self._last_imu_t)
                self.phase = "done"  # refused on the ground: nothing is armed, the flight ends here
            # A stack's refusal (its pre-arm checks, said in STATUSTEXT) is asked again each second;
            # the cycle ends the flight after arm_retry_s, with the stack's words.
        elif self.phase == "disarming" and (accepted or self.autopilot is None):
            self.phase = "done"  # (a stack refuses a disarm until its land detector agrees: asked again)

    def mode_taken(self, t: float, mode: int) -> None:
        """The stack left the mode our setpoints fly in (its pilot, its failsafe): stop commanding
        now (the loop ends before the next cycle) and leave the vehicle to it. A failed flight."""
        self._fail("mode_taken", t, detail=f"the autopilot switched to custom mode {mode}")
        self.phase = "done"

    def truth_from_sim_state(self, msg) -> None:
        """A simulator's SIM_STATE as truth (evaluation only), stamped with the newest IMU time."""
        q = (msg.q1, msg.q2, msg.q3, msg.q4)
        t = self._last_imu_t
        if math.isfinite(t) and all(math.isfinite(v) for v in q):
            self.truth_samples += 1
            lat = msg.lat_int * 1e-7 if msg.lat_int else msg.lat
            lon = msg.lon_int * 1e-7 if msg.lon_int else msg.lon
            self.truth_rows.append((t, lat, lon, msg.alt, *q))

    #: Events recorded beside the failsafes that are not failures of the flight.
    NOTICES = ("rate_adopted", "imu_recovered", "companion_stalled", "imu_gap")

    def _fail(self, reason: str, t: float | None = None, detail: str | None = None) -> None:
        self.failsafes.append({"reason": reason, "at_s": t, **({"detail": detail} if detail else {})})

    @property
    def failures(self) -> list[str]:
        """The failsafes that make the flight a failure (not the notices)."""
        return [f["reason"] for f in self.failsafes if f["reason"] not in self.NOTICES]

    # -- the cycle ----------------------------------------------------------------------
    def _check_rate(self, t: float) -> bool:
        """Measure the IMU rate over the first 20 intervals; adopt another one before arming (when
        a ``rebuild`` is given), land on one after. False: this sample is not to be flown on."""
        if self._rate_checked or not math.isfinite(self._last_imu_t):
            return True
        self._periods.append(t - self._last_imu_t)
        if len(self._periods) < 20:
            return True
        self._rate_checked = True
        # The mean period, not the median: a stack that streams at 250 Hz from a 400 Hz loop sends on
        # its loop's ticks, 2.5 and 5 ms apart by turns — the median said 200 Hz (ArduCopter's SITL).
        # But the mean without the gaps of lost samples (over 1.5 medians): with 20 % lost, a mean
        # over all of them says 200 Hz for 250.
        median = sorted(self._periods)[len(self._periods) // 2]
        kept = [p for p in self._periods if p <= 1.5 * median]
        measured = len(kept) / sum(kept)
        if abs(measured / self.rate_hz - 1.0) <= 0.1:
            return True
        if self.phase in ("connecting", "ready") and self.rebuild is not None:
            rate = round(measured)
            self.controller, self.director = self.rebuild(rate)
            self._fail("rate_adopted", t, detail=f"{self.rate_hz:g} Hz configured, the board streams {rate} Hz")
            self.rate_hz = float(rate)
            self._miss_window = deque(maxlen=max(rate, 1))
            return True
        self._fail("imu_rate_mismatch", t, detail=f"{self.rate_hz:g} Hz configured, the board streams "
                                                  f"{measured:.0f} Hz")  # fmt: skip
        self.director.fail(t, "imu_rate_mismatch", self.est.state())
        return True

    def _time_jumped(self, t: float, wall: float) -> bool:
        """True if this sample's stamp runs ahead of the wall clock since the last accepted one by
        more than IMU_JUMP_LIMIT_S: a forged or corrupt stamp, which adopted would make every real
        sample after it "not increasing". Never adopted, not even as a steady stream: without
        signing such a stream cannot be told from the board's, and following it would hand the
        clock to its sender; a board whose clock really jumps is lost (imu_timeout, board_lost)."""
        ahead = t - self._last_imu_t - (wall - self._last_imu_wall)
        if ahead <= IMU_JUMP_LIMIT_S:
            return False
        if ahead <= IMU_JUMP_LIMIT_S + self._stall_credit_s:  # the time this process itself did not run
            self._stall_credit_s = 0.0
            return False
        return True

    def _watch_deadlines(self, t: float, latency_s: float, state) -> None:
        """The deadline watchdog: more than ``deadline_watchdog_fraction`` of the last second's
        samples answered later than one period, or never (superseded by a newer one read with it)
        — a machine that cannot keep this rate: load, a slow core, a thermal throttle → land where
        it is (``deadline_watchdog``, a failed flight), while the loop still runs well enough to
        land; the board's failsafe is the next line. ``state`` None: the estimator's, if it trips."""
        window = self._miss_window
        if len(window) == window.maxlen:
            self._miss_count -= window[0]
        miss = 1 if latency_s > 1.0 / self.rate_hz else 0
        window.append(miss)
        self._miss_count += miss
        if (not self._deadline_tripped and len(window) == window.maxlen
                and self._miss_count > self.cfg.deadline_watchdog_fraction * window.maxlen
                and self.director.phase in ("takeoff", "mission", "recover")):  # fmt: skip
            self._deadline_tripped = True
            self._fail("deadline_watchdog", t, detail=f"{self._miss_count} of the last {window.maxlen} cycles late")
            self.director.fail(t, "deadline_watchdog", state if state is not None else self.est.state())

    def _watch_position(self, t: float, state, ref) -> None:
        """The position watchdog: farther than ``watchdog_position_m`` from the mission's reference
        for ``watchdog_hold_s`` (a gust the vehicle cannot hold, a takeover, a fly-away) → land
        where it is (``position_watchdog``, a failed flight). An upset is the recovery's, not this."""
        cfg = self.cfg
        if cfg.watchdog_position_m <= 0.0:
            return
        p, r = state.position_m, ref.position_m
        away = math.sqrt((p[0] - r[0]) ** 2 + (p[1] - r[1]) ** 2 + (p[2] - r[2]) ** 2)
        if away <= cfg.watchdog_position_m:
            self._away_since = None
        elif self._away_since is None:
            self._away_since = t
        elif t - self._away_since >= cfg.watchdog_hold_s:
            held = t - self._away_since
            self._fail("position_watchdog", t, detail=f"{away:.1f} m from the reference for {held:.1f} s")
            self.director.fail(t, "position_watchdog", state)
            self._away_since = None

    def _catch_up(self, prev_t: float, t: float, state) -> None:
        """IMU periods that brought the controller no sample since its last (lost on a lossy link,
        or superseded in a late read): the controller is a fixed-step discrete system (its
        fractional memories, the attitude reference filter, its differences all assume one period
        a step), so it takes the missed periods first, their outputs unused — the board held the
        last setpoint over them — on states interpolated between the last one it answered and the
        newest (``controller.cascade.StateInterpolation``: on the newest alone, a 49 ms gap at 1 kHz
        put one rotor at 0 and the others near the top). Without this, 20 % of the samples lost in real
        time at 250 Hz took the square's tracking from 9-10 mm to 21-23 mm (measured). A gap longer
        than ``CATCH_UP_MAX_S`` is not stepped through (counted in ``loop.long_gaps``): the board
        did not hold the last setpoint over it, and the laws go on from their memory, their
        backward differences started afresh."""
        period = 1.0 / self.rate_hz
        missed = int(round((t - prev_t) / period)) - 1
        if missed <= 0:
            return
        if (t - prev_t) > CATCH_UP_MAX_S + 0.5 * period:
            self.long_gaps += 1
            self.controller.resume()  # no difference across the gap (CascadeController.resume)
            return
        director = self.director
        between = None if self._last_control_state is None else StateInterpolation(self._last_control_state, state)
        for k in range(missed, 0, -1):
            t_k = t - k * period
            s_k = state if between is None else between.at(1.0 - k / (missed + 1))
            cmd = director.step(t_k, s_k, estimate_ok=self.est.ready(), armed=True, landed=self.controller.landed)
            director.run(self.controller, cmd, s_k)
            self.catch_up_steps += 1

    def _cycle(self, imu, read_wall: float, answer: bool = True) -> None:
        start = time.perf_counter()
        t = imu.time_s
        if t <= self._last_imu_t:
            self.link.reject("IMU.time_not_increasing")
            if t == self._last_imu_t and self.cfg.lockstep and self._answer is not None:
                self.link.send_hot(*self._answer)  # asked again: the answer was lost or late
                self.lockstep_reanswers += 1
            return
        if self._last_imu_wall is not None and self._time_jumped(t, read_wall):
            self.link.reject("IMU.time_jump")
            return
        self._check_rate(t)
        self._last_imu_t = t
        self._last_imu_wall = read_wall
        if self._first_imu_t is None:
            self._first_imu_t = t
            self.startup["first_imu_s"] = realtime.process_age_s()
            tlog = getattr(self.link, "tlog", None)
            if self.cfg.lockstep and self.cfg.tlog_clock == "flight" and tlog is not None:
                origin = time.time() - t  # the flight's clock from here, on the wall clock's epoch
                tlog.clock = lambda: origin + self._last_imu_t
        if self._imu_timed_out:
            self._imu_timed_out = False
            if self._imu_failed:
                self._imu_failed = False
                self._fail("imu_recovered", t)
            else:
                self._fail("imu_gap", t, detail=f"{1e3 * (read_wall - self._imu_gap_wall):.0f} ms without an IMU "
                                                f"sample, held level")  # fmt: skip
        self.loop.arrival.append((read_wall,))
        self.est.update(imu)
        if not answer:  # a newer sample is already read: answering this one would be out of date
            self.est.finish_cycle()
            self.superseded_samples += 1
            if (not self._reading_backlog and not self.cfg.lockstep and self.cfg.deadline_watchdog_fraction > 0.0
                    and self.phase == "flying" and self.autopilot is None):  # fmt: skip
                # A sample never answered missed its deadline — but not a stall's backlog: the stall
                # is its own notice (companion_stalled), one event, not a machine that cannot keep up.
                # Nor a flight stack's bunched streams: ArduCopter sends its messages in its
                # scheduler's slots, and over TCP a quarter of its IMU samples came two in one read
                # with this loop idle 90 % of the time (measured); its own rate loop holds the last
                # setpoint between ours. Its answered cycles' latencies still count.
                self._watch_deadlines(t, math.inf, None)
            return
        prev_t = self._last_control_t
        self._last_control_t = t
        cfg = self.cfg
        if start >= self._next_heartbeat_wall:
            self._heartbeat()
            self._request_truth()  # until the first truth sample comes (a request may be lost)
            self._next_heartbeat_wall = start + HEARTBEAT_PERIOD_S
            if self.on_health is not None:
                self.on_health(t, self)
            gc.collect(1)
        state = self.est.state()
        director = self.director
        if self.est.health.diverged and self.phase in ("arming", "flying"):
            # No state to fly on, and none to land on: a level hold, then the board's own failsafe
            # (setpoint loss: it lands on its estimate) has the vehicle. A failed flight.
            self._fail("estimator_diverged", t)
            self._send_hold()
            self.phase = "done"
            return
        if self.phase == "ready":
            if director.phase == "arming" and cfg.wait_for_start and not self.start_requested:
                pass  # on the ground, ready, until a ground station arms it or commands a take-off
            elif director.phase == "arming":
                self._arm(True)
                self.armed_at_s = self._arm_sent_t = t
                self.phase = "arming" if cfg.profile in ("board", "ardupilot") else "flying"
            elif t - self._first_imu_t > cfg.estimate_timeout_s and not self.est.ready():
                self._fail("estimate_not_ready", t)
                self.phase = "done"
            elif director.over:  # refused before arming (a rate it cannot fly)
                self.phase = "done"
        elif self.phase == "arming" and t - self._arm_sent_t > 1.0:
            ap = self.autopilot
            if ap is not None and ap.arm_requested_at is not None and t - ap.arm_requested_at > ap.cfg.arm_retry_s:
                self._fail("arm_denied", t, detail=ap.not_ready_to_arm() or "no answer")
                self.phase = "done"  # never armed: the flight ends on the ground
                return
            self._arm(True)  # no answer: ask again
            self._arm_sent_t = t
        if self.phase == "flying":
            if self._last_gps_t is None or self._last_gps_t < self.armed_at_s:
                self._last_gps_t = max(self._last_gps_t or t, self.armed_at_s)
            if t - self._last_gps_t > cfg.gps_timeout_s and director.phase not in ("landing", "landed", "disarmed"):
                self._fail("gps_timeout", t)
                director.fail(t, "gps_timeout", state)
        if self.stop_requests and not self._stop_handled:
            self._stop_handled = True
            self._fail("operator_stop", t)
            director.fail(t, "operator_stop", state)
        if self.phase == "flying" and math.isfinite(prev_t):
            self._catch_up(prev_t, t, state)
        self._last_control_state = state
        cmd = director.step(t, state, estimate_ok=self.est.ready(), armed=self.phase == "flying",
                            landed=self.controller.landed)  # fmt: skip
        ref = cmd.reference
        if director.failure == "geofence" and "geofence" not in self.failures:  # the director's own failsafe
            self._fail("geofence", t, detail=director.transitions[-1][2])
        if cmd.phase == "mission":
            self._watch_position(t, state, ref)
        out = director.run(self.controller, cmd, state)
        if self.phase == "flying" and director.phase == "landed":
            if director.failure == "landing_timeout":
                self._fail("landing_timeout", t)
            if director.cut:
                self._fail(director.cut_reason, t, detail=director.transitions[-1][2])
            self.phase = "disarming"
            self.disarmed_at_s = t
            self._disarm_sent_wall = self._disarm_last_sent_wall = time.perf_counter()
            self._arm(False)
            director.disarmed(t)
            if cfg.profile == "px4-sim":
                self.phase = "done"
        self._send_setpoint(t, out, state.body_rate_rad_s)
        end = time.perf_counter()
        if end - read_wall > 1.0 / self.rate_hz:
            self.loop.deadline_misses += 1
        if not cfg.lockstep and cfg.deadline_watchdog_fraction > 0.0 and self.phase == "flying":
            self._watch_deadlines(t, end - read_wall, state)
        self.rows.append((t, *ref.position_m, *out.attitude_ref_rad.tolist(), out.thrust_n, *out.moments_nm.tolist(),
                          *out.levels.tolist(), *out.sliding.tolist(), *state.position_m, *state.velocity_m_s,
                          *state.euler_rad, *self.est.q))  # fmt: skip
        # Off the latency path: the estimator's covariance step (bit-for-bit the same estimate).
        # Not the GPS fusion: fusing a fix after the setpoint instead of before it doubled the
        # tracking error at 250 Hz (9.8/10.9/13.7 → 18.7/18.9/21.9 mm, in-process; no change at
        # 1 kHz), so a GPS cycle keeps its ~0.6 ms of fusion on the latency path.
        self.est.finish_cycle()
        busy = time.perf_counter() - start
        self.loop.timing.append((end - start, end - read_wall, busy))
        self.last_busy_s = busy
        self.last_output = out
        if self.on_cycle is not None:
            self.on_cycle(t, ref, out, state, end - start, end - read_wall)
        for task in self.tasks:
            task(t, self, state)

    # -- the loop -----------------------------------------------------------------------
    def run(self) -> dict:
        """Fly until done (or a failsafe ends it). The garbage collector is off during the flight
        and collects the young generations once a second at the heartbeat instead: a full
        collection in the middle of a cycle was the largest single cause of deadline misses
        (measured, 20 s at 1 kHz real time: 707 misses with it on, 331 off)."""
        cfg = self.cfg
        if cfg.lockstep:
            self.realtime = {"scheduler": "SCHED_OTHER", "why": "lockstep: the board waits for each answer"}
        else:
            self.realtime = realtime.apply(cfg.rt_priority, cfg.rt_cpu, cfg.rt_lock_memory)
        spin = getattr(self.link, "spin_s", 0.0)
        if self.realtime.get("scheduler", "").startswith("SCHED_FIFO") and spin:
            # No busy-polling under SCHED_FIFO: a spinning real-time task uses its whole RT budget
            # and the kernel's throttling (kernel.sched_rt_runtime_us, 950 ms a second) then stops it
            # for 50 ms — measured, a 52 ms cycle and a crash; a FIFO task wakes from select() at once.
            self.link.spin_s = 0.0
            self.realtime["busy_poll"] = "off (SCHED_FIFO)"
        gc.collect()
        gc.freeze()
        was_enabled = gc.isenabled()
        gc.disable()
        handlers = self._catch_stop_signals()
        try:
            return self._run()
        finally:
            if self.autopilot is not None:
                try:
                    self.autopilot.restore(self.link, self.codec)  # the stack's parameters as they were
                except OSError:
                    pass  # the link is gone: the report says how (link_lost)
            for sig, old in handlers.items():
                signal.signal(sig, old)
            if not cfg.lockstep:
                realtime.release()
            if spin:
                self.link.spin_s = spin
            gc.unfreeze()
            if was_enabled:
                gc.enable()

    def request_stop(self, *_args) -> None:
        """SIGINT/SIGTERM in flight: the first lands the vehicle where it is (``operator_stop``,
        a failed flight, the reports written after the touchdown as ever), a second stops the
        companion at once (``operator_abort``; the board's own failsafe then has the vehicle)."""
        self.stop_requests += 1

    def _catch_stop_signals(self) -> dict:
        if threading.current_thread() is not threading.main_thread():
            return {}
        return {sig: signal.signal(sig, self.request_stop) for sig in (signal.SIGINT, signal.SIGTERM)}

    def _run(self) -> dict:
        cfg = self.cfg
        link = self.link
        wall0 = time.perf_counter()
        last_beat_wall = -1.0
        last_hold = 0.0
        prev_now = wall0
        while self.phase != "done":
            try:
                msgs = link.receive(cfg.imu_timeout_s)
            except OSError as exc:  # the peer closed or reset the connection (TCP), a device vanished
                self._fail("link_lost", self._last_imu_t if math.isfinite(self._last_imu_t) else None,
                           detail=f"{type(exc).__name__}: {exc}")  # fmt: skip
                break
            now = time.perf_counter()
            stalled = now - prev_now - cfg.imu_timeout_s
            prev_now = now
            if stalled > SELF_STALL_S:
                # This process did not run (SIGSTOP, a loaded machine) somewhere since the last pass
                # (a receive returns within its timeout): the samples stamped over that time are the
                # board's, not a forged jump (``_time_jumped`` allows for it), and the silence was ours,
                # not the board's (the IMU timeout does not count it).
                self._stall_credit_s += stalled
                if self._last_imu_wall is not None:
                    self._last_imu_wall += stalled
                self._fail("companion_stalled", self._last_imu_t if math.isfinite(self._last_imu_t) else None,
                           detail=f"{stalled:.2f} s")  # fmt: skip
                msgs = msgs + self._read_backlog()  # the whole backlog, so that only its newest sample is answered
                self._reading_backlog = True
            if self.stop_requests >= 2:
                self._fail("operator_abort", self._last_imu_t if math.isfinite(self._last_imu_t) else None)
                break
            newest = -1 if cfg.lockstep else self._newest_imu(msgs)
            for i, msg in enumerate(msgs):
                self._handle(msg, now, answer=i >= newest)
                if self.phase == "done":
                    break
            self._reading_backlog = False
            if self.autopilot is not None:
                self.autopilot.tick(now, link, self.codec)
            if self.phase in ("connecting", "ready") and not math.isfinite(self._last_imu_t):
                if now - last_beat_wall >= HEARTBEAT_PERIOD_S:
                    self._heartbeat()
                    last_beat_wall = now
                if now - wall0 > cfg.connect_timeout_s:
                    self._fail("no_board")
                    break
                continue
            if self.phase == "disarming":
                timeout = self.autopilot.cfg.land_timeout_s if self.autopilot is not None else DISARM_ACK_TIMEOUT_S
                if now - self._disarm_sent_wall > timeout:
                    self._fail("disarm_unacknowledged", self._last_imu_t)
                    break
                if now - self._disarm_last_sent_wall > DISARM_RESEND_S:  # the command or its ACK lost
                    self._arm(False)
                    self._disarm_last_sent_wall = now
            if cfg.lockstep:
                # A stalled plant stops the sample clock too: only a plant silent on the wall clock
                # for lockstep_peer_lost_s is lost (module docstring).
                heard = self._last_frame_wall if self._last_frame_wall is not None else wall0
                if now - heard > cfg.lockstep_peer_lost_s and self.phase in ("ready", "arming", "flying"):
                    self._fail("board_lost", self._last_imu_t, detail=f"nothing for {now - heard:.1f} s (lockstep)")
                    break
                continue
            silent = now - self._last_imu_wall if self._last_imu_wall is not None else 0.0
            if silent > cfg.imu_timeout_s and self.phase in ("arming", "flying"):
                if not self._imu_timed_out:
                    self._imu_timed_out = True
                    self._imu_gap_wall = self._last_imu_wall
                if silent > cfg.imu_gap_fail_s and not self._imu_failed:
                    self._imu_failed = True
                    self._fail("imu_timeout", self._last_imu_t, detail=f"no IMU sample for {silent:.2f} s")
                if now - last_hold >= 0.05:
                    self._send_hold()
                    last_hold = now
                if silent > cfg.peer_lost_s:
                    self._fail("board_lost", self._last_imu_t)
                    break
        return self.report(time.perf_counter() - wall0)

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
        or a stall's backlog — which answered in full replayed the laws through periods whose outputs
        the board never applied). Lockstep answers every sample: the board waits for each."""
        for i in range(len(msgs) - 1, -1, -1):
            if msgs[i].get_type() in IMU_KINDS:
                return i
        return -1

    def report(self, wall_s: float) -> dict:
        h = self.est.health
        d = self.director
        return {
            "outcome": self.phase,
            "rate_hz": self.rate_hz,
            "phases": {"mission_start_s": d.mission_start_s, "failure": d.failure,
                       "transitions": [{"t_s": t, "phase": p, "why": w} for t, p, w in d.transitions],
                       "upsets": [u.summary() for u in d.upsets]},
            "failures": self.failures + [f for f in [d.failure, *d.upset_failures()] if f and f not in self.failures],
            "mode": self.cfg.mode,
            "profile": self.cfg.profile,
            "armed_at_s": self.armed_at_s,
            "disarmed_at_s": self.disarmed_at_s,
            "failsafes": self.failsafes,
            "wall_s": wall_s,
            "truth_messages_seen": self.truth_samples,
            "ignored_messages": dict(self.ignored),
            "link": self.link.stats.with_signing(getattr(self.link, "signer", None)),
            "loop": {**self.loop.as_dict(1.0 / self.cfg.rate_hz), "lockstep_reanswers": self.lockstep_reanswers,
                     "catch_up_steps": self.catch_up_steps, "superseded_samples": self.superseded_samples,
                     "long_gaps": self.long_gaps},
            "estimator_health": {"rejected": dict(h.rejected), "gated": dict(h.gated), "fused": dict(h.fused),
                                 "clipped": h.clipped, "diverged": h.diverged},  # fmt: skip
            "controller_faults": self.controller.faults,
            "realtime": self.realtime,
            "startup": dict(self.startup),
            **({"ground_station": self.ground_station.report()} if self.ground_station is not None else {}),
            **({"autopilot": self.autopilot.report()} if self.autopilot is not None else {}),
        }

    def record(self) -> dict:
        a = self.rows.array()
        out, col = {}, 0
        for name, width in RECORD_COLUMNS:
            out[name] = a[:, col] if width == 1 else a[:, col : col + width]
            col += width
        return out

    def close(self) -> None:
        """The record's and timing's files (temporary) closed: read the record and report first."""
        self.rows.close()
        self.truth_rows.close()
        self.loop.close()
