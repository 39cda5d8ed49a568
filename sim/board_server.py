"""The plant as a flight board on a MAVLink link: ``ftfosmc plant --listen URL``.

One flight per run: the plant waits for the companion's first HEARTBEAT, streams its
sensors, flies whatever setpoints come back, and exits when the vehicle is disarmed
after a flight (by command, or by a failsafe that landed it), writing its report.

Profiles (what goes on the wire each plant step, in this order — the IMU message last,
because the companion runs its loop on it and should have fused the rest first):

* ``board`` — HEARTBEAT at 1 Hz (MAV_TYPE_QUADROTOR, the armed bit), SCALED_PRESSURE and
  HIL_GPS when the sensors have a new sample, HIL_STATE_QUATERNION at ``truth_hz`` if
  asked for, HIGHRES_IMU every step. In: HEARTBEAT, COMMAND_LONG (ARM_DISARM; DO_SET_RELAY and
  DO_SET_SERVO for a bench's fan; each answered by COMMAND_ACK), SET_ATTITUDE_TARGET (rates) or
  HIL_ACTUATOR_CONTROLS (motors).
* ``px4-sim`` — what PX4's simulators speak on TCP 4560: HEARTBEAT, HIL_GPS and
  HIL_SENSOR (the barometer group flagged when fresh) out; HIL_ACTUATOR_CONTROLS in, its
  mode's armed bit arming the vehicle (no COMMAND_LONG).

Timing (the scenario's ``[plant] timing``): ``ideal`` — each sensor message carries this
step's state and its answer acts on this step; ``px4`` — as PX4's simulators do, the message
carries the previous step's state and the answer acts one step later (two steps from state
to effect).

Heartbeats (ours, and the liveness of the companion's) are on the wall clock in both clocks.

Clocks:

* ``lockstep`` — the plant steps only when the answer to this step's IMU message has
  arrived: a setpoint whose timestamp is this step's (SET_ATTITUDE_TARGET.time_boot_ms,
  HIL_ACTUATOR_CONTROLS.time_usec); in the px4-sim profile, any new actuator message, as
  PX4's simulators do. Deterministic: the same seed gives the same flight. If no answer
  comes within ``lockstep_timeout_s`` (3 s) of wall time — this process's own stalls not
  counted — the setpoint stream is declared lost,
  the failsafe fires and the plant runs on by itself (there is nobody left to wait for).
* ``realtime`` — one step per period of the wall clock; setpoints that arrived by the
  end of a period act from the next step on, as on a real board's control tick.

Counted and visible in the report: the link's statistics, setpoints applied, late
(answering an earlier step), duplicated and rejected (with the message and field), and
the round trip from this step's IMU message to its answer (``rtt_us``).

The board's messages are encoded by the wire contract's codec
(:mod:`firmware_link.codec`), the one both sides implement; the plant never imports
``controller/``.
"""

from __future__ import annotations

import gc
import json
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from firmware_link import realtime
from firmware_link.codec import Codec, RejectedMessage, q_ned_frd_from_nwu_flu
from firmware_link.link import Impairment, Link
from firmware_link.rowlog import RowLog
from firmware_link.signing import Signer
from sim.board import FORCE_DISARM_MAGIC, Board, BoardConfig
from sim.scenario import PlantScenario
from sim.sensors import BaroSample, GpsSample, ImuSample, MocapSample

PROFILES = ("board", "px4-sim")
#: s. A wait for an answer that returns this much later than asked was this process's own stall.
SELF_STALL_MARGIN_S = 0.05
#: µs. A setpoint may carry a stamp up to this past the newest sensor sample (SET_ATTITUDE_TARGET's
#: time_boot_ms rounds to 1 ms); later than that it answers nothing that was sent.
FUTURE_ECHO_US = 1000
TRUTH_MSG_ID = mavlink2.MAVLINK_MSG_ID_HIL_STATE_QUATERNION  # for MAV_CMD_SET_MESSAGE_INTERVAL
CLOCKS = ("lockstep", "realtime")
#: s. The board's HEARTBEAT period (its failsafe state rides in it: a companion back from a stall
#: learns of it within half a second, and loss tolerance matches the companion's 2 Hz beat).
HEARTBEAT_PERIOD_S = 0.5
#: Under SCHED_FIFO the plant busy-polls at most this long before it sleeps in select(): a FIFO task
#: that spins through whole periods uses up its real-time budget and the kernel stops it for 50 ms
#: (firmware_link.companion); a short spin still catches the companion's answer without a wake-up.
FIFO_SPIN_S = 0.0002


#: The GPS messages the board profile can send (:attr:`ServeOptions.gps_message`).
GPS_MESSAGES = ("hil_gps", "gps_raw_int")


@dataclass(frozen=True)
class ServeOptions:
    listen: str
    profile: str = "board"
    clock: str = "lockstep"
    truth_hz: float = 0.0
    wait_s: float = 30.0  # for the companion's first HEARTBEAT
    # Wall time for an answer before the stream counts as lost: as long as the companion waits
    # for a silent plant (3 s), so that a companion stalled by a loaded machine is not "lost".
    lockstep_timeout_s: float = 3.0
    resend_s: float = 0.1  # lockstep: no answer this long (wall) → send the step's IMU message again
    extra_time_s: float = 60.0  # the flight may run this long past the scenario's duration
    baud: int = 921600
    tlog: str | None = None
    gps_off_after_s: float | None = None  # a GPS failure from this time on (bench and failsafe tests)
    # The board profile's GPS message: "hil_gps" (north, east and down velocity) or "gps_raw_int" (what
    # a flight stack's own GPS sends — ArduPilot's: ground speed and course, no vertical velocity).
    gps_message: str = "hil_gps"
    spin_s: float = 0.002  # busy-poll this long before sleeping in select() (a sleeping core wakes slow)
    key: bytes | None = field(default=None, repr=False)  # MAVLink 2 signing key (never in a repr or a log)
    impairment: Impairment | None = None  # faults put on what the plant receives (tests, rehearsal)
    journal: str | None = None  # write the truth rows and a status here as the flight goes (SIGKILL-safe)
    # Real time only: SCHED_FIFO at this priority (0: off). The plant stands for the flight board, a
    # processor of its own; in a SITL flight on one machine it takes the companion's priority, so
    # that load on the machine (the hog test) is the companion computer's, not the board's too.
    rt_priority: int = 0

    def __post_init__(self) -> None:
        if self.profile not in PROFILES:
            raise ValueError(f"profile: {self.profile!r}; expected one of {', '.join(PROFILES)}")
        if self.clock not in CLOCKS:
            raise ValueError(f"clock: {self.clock!r}; expected one of {', '.join(CLOCKS)}")
        if self.gps_message not in GPS_MESSAGES:
            raise ValueError(f"gps_message: {self.gps_message!r}; expected one of {', '.join(GPS_MESSAGES)}")


def _percentiles_us(values) -> dict:
    if not len(values):
        return {"p50": None, "p99": None, "max": None}
    a = np.asarray(values) * 1e6
    return {"p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99)), "max": float(a.max())}


def _record_row(truth, wrench, airborne: bool) -> tuple:
    """One step of the truth record (the column order of ``BoardServer.run``'s ``names``)."""
    return (truth.time_s, *truth.position_m, *truth.velocity_m_s, *truth.quaternion_wxyz, *truth.euler_rad,
            *truth.body_rate_rad_s, *truth.actuator_levels, *wrench, 1.0 if airborne else 0.0)  # fmt: skip


class BoardServer:
    """The loop of one flight. ``run()`` returns the report and fills :attr:`record`."""

    def __init__(self, scenario: PlantScenario, options: ServeOptions, board_config: BoardConfig | None = None,
                 on_ready=None) -> None:  # fmt: skip
        self.scenario = scenario
        self.opts = options
        self.plant = scenario.build_plant()
        self.suite = scenario.build_sensors()
        self.dt_s = 1.0 / scenario.rate_hz
        # HIL_STATE_QUATERNION's period: truth_hz, or as a peer asks (it may ask before the first step).
        self._truth_period = 1.0 / options.truth_hz if options.truth_hz > 0 else None
        self._next_truth = 0.0
        self.board = Board(scenario.vehicle, board_config, self.dt_s)
        self.signer = Signer(options.key) if options.key is not None else None
        self.link = Link(options.listen, system_id=1, component_id=1, baud=options.baud, tlog=options.tlog,
                         spin_s=options.spin_s, signer=self.signer, impairment=options.impairment)  # fmt: skip
        self.codec: Codec = self.link.codec
        self.on_ready = on_ready
        self.setpoints = {"applied": 0, "late": 0, "duplicate": 0, "future": 0, "disarm_refused": 0}
        self.ignored: dict[str, int] = {}
        self._last_echo = -1
        self._answered = False
        self._step_echo = 0
        self.rtt_s = RowLog(1)  # lockstep: IMU sent → its answer read, s of wall time
        self.resends = 0
        self.realtime: dict = {"scheduler": "SCHED_OTHER"}  # what the flight's loop ran under
        self._last_baro = None
        self.record: dict[str, np.ndarray] = {}
        self.outcome = "running"

    # -- messages in --------------------------------------------------------------------
    def _handle(self, msg, t: float) -> None:
        kind = msg.get_type()
        board = self.board
        if kind == "HEARTBEAT":
            board.heartbeat(t, time.perf_counter())
            return
        if kind == "COMMAND_LONG":
            if msg.command == mavlink2.MAV_CMD_COMPONENT_ARM_DISARM and self.opts.profile == "board":
                if not math.isfinite(msg.param1):
                    self.link.reject("COMMAND_LONG.param1")
                    return
                ok = board.arm(msg.param1 > 0.5, t, force=msg.param2 == FORCE_DISARM_MAGIC)
                result = mavlink2.MAV_RESULT_ACCEPTED if ok else mavlink2.MAV_RESULT_DENIED
            elif msg.command == mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL and round(msg.param1) == TRUTH_MSG_ID:
                # As jMAVSim does: the truth stream on request (interval in µs; −1 stops it).
                interval_us = msg.param2
                if not math.isfinite(interval_us) or (interval_us <= 0 and interval_us != -1):
                    self.link.reject("COMMAND_LONG.param2")
                    result = mavlink2.MAV_RESULT_DENIED
                else:
                    self._truth_period = None if interval_us == -1 else max(interval_us * 1e-6, self.dt_s)
                    self._next_truth = t
                    result = mavlink2.MAV_RESULT_ACCEPTED
            elif msg.command in (mavlink2.MAV_CMD_DO_SET_RELAY, mavlink2.MAV_CMD_DO_SET_SERVO):
                result = self._switch_fan(msg, t)
            else:
                result = mavlink2.MAV_RESULT_UNSUPPORTED
            self.link.send(self.codec.ack(msg.command, result, msg.get_srcSystem(), msg.get_srcComponent()))
            return
        if kind in ("SET_ATTITUDE_TARGET", "HIL_ACTUATOR_CONTROLS"):
            try:
                sp = Codec.decode(msg)
            except RejectedMessage as exc:
                self.link.reject(f"{exc.message}.{exc.field}")
                return
            echo = msg.time_boot_ms * 1000 if kind == "SET_ATTITUDE_TARGET" else msg.time_usec
            if echo == self._last_echo:
                self.setpoints["duplicate"] += 1
                return
            if echo < self._last_echo:
                self.setpoints["late"] += 1
                return
            if echo > self._step_echo + FUTURE_ECHO_US:
                # Stamped past the newest sensor sample sent: no companion answered it. Adopted, it
                # would make every real answer after it "late".
                self.setpoints["future"] += 1
                return
            self._last_echo = echo
            if kind == "SET_ATTITUDE_TARGET":
                board.setpoint_rates(sp.rates_frd_rad_s, sp.thrust, t)
            else:
                if self.opts.profile == "px4-sim" and sp.armed != board.armed:
                    if not board.arm(sp.armed, t) and not sp.armed:
                        self.setpoints["disarm_refused"] += 1
                        return  # an unarmed frame in the air (refused, counted): not applied either
                board.setpoint_motors(sp.controls, t)
            self.setpoints["applied"] += 1
            # time_boot_ms has 1 ms resolution: an answer is the setpoint stamped with this step's time.
            if self.opts.profile == "px4-sim" or echo >= self._step_echo - 500:
                self._answered = True
            return
        self.ignored[kind] = self.ignored.get(kind, 0) + 1

    def _drain(self, t: float, timeout_s: float = 0.0) -> None:
        for msg in self.link.receive(timeout_s):
            self._handle(msg, t)

    # -- messages out -------------------------------------------------------------------
    def _send_sensors(self, t: float, truth, samples, send_truth: bool) -> ImuSample | None:
        imu = baro = gps = mocap = None
        for s in samples:
            if isinstance(s, ImuSample):
                imu = s
            elif isinstance(s, BaroSample):
                baro = s
            elif isinstance(s, GpsSample):
                off = self.opts.gps_off_after_s
                gps = s if off is None or t < off else None
            elif isinstance(s, MocapSample):
                mocap = s
        c, send = self.codec, self.link.send
        if mocap is not None:  # a motion-capture system's fix, on the same link as a lab's bridge sends it
            send(c.mocap(mocap))
        if self.opts.profile == "board":
            if baro is not None:
                send(c.baro(baro))
            if gps is not None:
                send(c.gps_raw_int(gps) if self.opts.gps_message == "gps_raw_int" else c.gps(gps))
            if send_truth:
                send(self._truth_message(truth))
            if imu is not None:
                self._send_imu(imu)
        else:
            if gps is not None:
                send(c.gps(gps))
            if send_truth:
                send(self._truth_message(truth))
            if imu is not None:
                self._last_baro = baro
                self._send_imu(imu)
        return imu

    def _send_imu(self, imu) -> None:
        c = self.codec
        if self.opts.profile == "board":
            self.link.send(c.imu(imu))
        else:
            self.link.send(c.hil_sensor(imu, self._last_baro))

    def _truth_message(self, truth):
        gps = self.suite.gps
        home = self.suite.home
        n, w, u = truth.position_m
        lat = home.lat_deg + math.degrees(n / gps.meridian_radius_m)
        lon = home.lon_deg + math.degrees(-w / (gps.normal_radius_m * math.cos(math.radians(home.lat_deg))))
        p, q, r = truth.body_rate_rad_s
        vx, vy, vz = truth.velocity_m_s
        ax, ay, az = truth.accel_m_s2
        return self.codec.truth(truth.time_s, q_ned_frd_from_nwu_flu(truth.quaternion_wxyz), (p, -q, -r),
                                lat, lon, home.alt_m + u, (vx, -vy, -vz), (ax, -ay, -az))  # fmt: skip

    def _heartbeat(self) -> None:
        status = mavlink2.MAV_STATE_CRITICAL if self.board.failsafe else mavlink2.MAV_STATE_ACTIVE
        self.link.send(self.codec.heartbeat(mavlink2.MAV_TYPE_QUADROTOR, self.board.armed,
                                            mavlink2.MAV_AUTOPILOT_GENERIC, status))  # fmt: skip

    # -- the loop -----------------------------------------------------------------------
    def _wait_for_companion(self) -> bool:
        deadline = time.monotonic() + self.opts.wait_s
        while time.monotonic() < deadline:
            for msg in self.link.receive(0.05):
                if msg.get_type() == "HEARTBEAT":
                    self.link.peer_system = msg.get_srcSystem()
                    self.board.heartbeat(0.0, time.perf_counter())
                    return True
        return False

    def run(self) -> dict:
        """One flight; the garbage collector runs once a second (at the heartbeat), not mid-step."""
        gc.collect()
        gc.freeze()
        gc.disable()
        try:
            return self._run()
        finally:
            if self.opts.rt_priority:
                realtime.release()
            gc.unfreeze()
            gc.enable()

    def _run(self) -> dict:
        opts = self.opts
        if self.on_ready:
            self.on_ready(self.link.peer_url)
        wall0 = time.perf_counter()
        if not self._wait_for_companion():
            self.outcome = "no_companion"
            self._keep_record(np.empty((0, RECORD_WIDTH)))
            return self._report(0.0, time.perf_counter() - wall0)
        # The flight's wall clock starts with the companion: its start-up (a cold numba cache
        # compiles for seconds) is not the plant's time.
        if opts.clock == "realtime" and opts.rt_priority:
            self.realtime = realtime.apply(opts.rt_priority)
            if self.realtime["scheduler"].startswith("SCHED_FIFO"):
                self.link.spin_s = min(self.link.spin_s, FIFO_SPIN_S)  # never a whole period: RT throttling
        wall0 = time.perf_counter()
        plant, board, dt = self.plant, self.board, self.dt_s
        lockstep = opts.clock == "lockstep"
        limit_s = self.scenario.duration_s + opts.extra_time_s
        next_heartbeat_wall = time.perf_counter()
        px4_timing = self.scenario.timing == "px4"
        held_samples = None  # px4 timing: the samples of the previous step, sent at this one
        held_levels = [board.mixer.command_min] * 4  # px4 timing: the answer applied one step late
        journal = _Journal(opts.journal) if opts.journal else None
        # On disk as the flight goes (bounded memory; the journal's own file when there is one).
        rows = RowLog(RECORD_WIDTH, file=journal.rows_file if journal else None)
        next_journal_wall = time.perf_counter()
        rate = self.scenario.rate_hz
        start = time.perf_counter()
        sent_wall = start
        k = 0
        while True:
            t = plant.time_s
            truth = plant.truth()
            samples = self.suite.update(truth)
            if px4_timing:  # the message carries the previous step's state (none at the first step)
                samples, held_samples = (held_samples if held_samples is not None else []), samples
            if not lockstep:
                deadline = start + k * dt
                while True:
                    now = time.perf_counter()
                    if now >= deadline:
                        break
                    self._drain_rt(t, deadline - now, sent_wall)
            self._drain(t)
            wall_now = time.perf_counter()
            board.check(t, wall_now)
            if wall_now >= next_heartbeat_wall:  # 2 Hz of the wall clock, whatever the lockstep's speed
                self._heartbeat()
                next_heartbeat_wall = wall_now + HEARTBEAT_PERIOD_S
                gc.collect(1)
            send_truth = self._truth_period is not None and t + 1e-9 >= self._next_truth
            if send_truth:
                self._next_truth += self._truth_period
            self._answered = False
            imu_t = next((x.time_s for x in samples if isinstance(x, ImuSample)), t)
            self._step_echo = int(round(imu_t * 1e6))
            imu = self._send_sensors(t, truth, samples, send_truth)
            sent_wall = time.perf_counter()
            if lockstep and imu is not None:
                waited = 0.0
                resent = last = sent_wall
                paused = 0.0  # wall time this process itself did not run (SIGSTOP, a loaded machine)
                while not self._answered:
                    self._drain(t, opts.resend_s)
                    now = time.perf_counter()
                    # A drain returns within resend_s: a longer gap is this process's own stall, not
                    # the companion's silence (a SIGSTOP of 1.5 s used to trip setpoint_lost).
                    paused += max(0.0, now - last - opts.resend_s - SELF_STALL_MARGIN_S)
                    last = now
                    waited = now - sent_wall - paused
                    if not self._answered and now - resent >= opts.resend_s and imu is not None:
                        # A frame can be lost (a corrupted byte on a serial line): send the step's IMU again.
                        self._send_imu(imu)
                        self.resends += 1
                        resent = now
                    if waited > opts.lockstep_timeout_s:
                        board.trip("setpoint_lost", t)
                        lockstep = False
                        start = time.perf_counter() - (k + 1) * dt
                        break
                if self._answered:
                    self.rtt_s.append((time.perf_counter() - sent_wall,))
            levels = board.command(truth, imu.gyro_frd_rad_s if imu else (0.0, 0.0, 0.0), t)
            if px4_timing:  # the answer acts one step later
                levels, held_levels = held_levels, levels
            dist = plant.disturbances
            plant.step(levels)
            rows.append(_record_row(truth, dist.last_wrench, not truth.on_ground))
            k += 1
            if journal is not None and time.perf_counter() >= next_journal_wall:
                journal.write(rows, self._status(plant.time_s, time.perf_counter() - wall0))
                next_journal_wall = time.perf_counter() + JOURNAL_FLUSH_S
            if board.flight_over:
                self.outcome = "failsafe_landed" if board.failsafe else "disarmed"
                self._settle(rows)
                break
            if t > limit_s:
                self.outcome = "time_limit"
                break
            if not board.ever_armed and k > opts.wait_s * rate:
                self.outcome = "never_armed"
                break
        wall = time.perf_counter() - wall0
        if journal is not None:
            journal.write(rows, self._status(plant.time_s, wall))
        a = rows.array()
        rows.close()
        if journal is not None:
            journal.close()
        self._heartbeat()
        self._drain(plant.time_s, 0.05)
        self._keep_record(a)
        return self._report(plant.time_s, wall)

    def _keep_record(self, a: np.ndarray) -> None:
        """The truth record's columns from its rows (none for a flight that never started)."""
        col = 0
        for name, width in _RECORD_COLUMNS:
            self.record[name] = a[:, col] if width == 1 else a[:, col : col + width]
            col += width
        self.record["airborne"] = self.record["airborne"] > 0.5

    def _settle(self, rows: RowLog) -> None:
        """After the disarm, the motors are off: let the vehicle come to rest (at most 2 s)."""
        plant = self.plant
        idle = [self.board.mixer.command_min] * 4
        for _ in range(int(2.0 * self.scenario.rate_hz)):
            truth = plant.truth()
            if truth.on_ground:
                break
            plant.step(idle)
            rows.append(_record_row(truth, plant.disturbances.last_wrench, True))
        truth = plant.truth()
        rows.append(_record_row(truth, plant.disturbances.last_wrench, not truth.on_ground))

    def _switch_fan(self, msg, t: float) -> int:
        """A relay or servo output: the bench's fan if it is on that one (switched at this step's
        time ``t``), else unsupported (no fan there); a non-finite or negative value is refused."""
        fan = self.plant.disturbances.switched
        for param in ("param1", "param2"):
            v = getattr(msg, param)
            if not math.isfinite(v) or v < 0:
                self.link.reject(f"COMMAND_LONG.{param}")
                return mavlink2.MAV_RESULT_DENIED
        if fan is None:
            return mavlink2.MAV_RESULT_UNSUPPORTED
        instance = int(round(msg.param1))
        if msg.command == mavlink2.MAV_CMD_DO_SET_RELAY:
            ok = fan.command_relay(t, instance, msg.param2 >= 0.5)
        else:
            ok = fan.command_servo(t, instance, float(msg.param2))
        return mavlink2.MAV_RESULT_ACCEPTED if ok else mavlink2.MAV_RESULT_UNSUPPORTED

    def _drain_rt(self, t: float, timeout_s: float, sent_wall: float) -> None:
        for msg in self.link.receive(timeout_s):
            was = self._answered
            self._handle(msg, t)
            if self._answered and not was:
                self.rtt_s.append((time.perf_counter() - sent_wall,))

    def _status(self, sim_s: float, wall_s: float) -> dict:
        return {"outcome": self.outcome, "sim_time_s": sim_s, "wall_s": wall_s,
                "steps": self.plant.steps, "armed": self.board.armed, "failsafe": self.board.failsafe,
                "written_unix_s": time.time()}  # fmt: skip

    def _report(self, sim_s: float, wall_s: float) -> dict:
        st = self.link.stats
        bytes_per_s = st.bytes_sent / sim_s if sim_s > 0 else 0.0
        serial = not self.opts.listen.startswith(("udp", "tcp"))
        return {
            "outcome": self.outcome,
            "profile": self.opts.profile,
            "clock": self.opts.clock,
            "rate_hz": self.scenario.rate_hz,
            "steps": self.plant.steps,
            "sim_time_s": sim_s,
            "wall_s": wall_s,
            "realtime_factor": sim_s / wall_s if wall_s > 0 else None,
            "realtime": self.realtime,
            **({"fan": {"events": [{"t_s": e[0], "switch": e[1], "value": e[2], "speed_m_s": e[3]}
                                   for e in self.plant.disturbances.switched.events]}}
               if self.plant.disturbances.switched is not None else {}),  # fmt: skip
            **self.board.report(),
            "setpoint_handling": dict(self.setpoints),
            "ignored_messages": dict(self.ignored),
            "rtt_us": _percentiles_us(self.rtt_s.array()[:, 0]),
            "lockstep_resends": self.resends,
            "link": st.with_signing(self.signer),
            "bytes_per_s_sent": bytes_per_s,
            **({"serial_budget_used": bytes_per_s * 10.0 / self.opts.baud} if serial else {}),
            "plant_commands": {"accepted": self.plant.counters.accepted,
                               "rejected_non_finite": self.plant.counters.rejected_non_finite,
                               "clamped": self.plant.counters.clamped},  # fmt: skip
        }

    def close(self) -> None:
        self.link.close()


#: s of wall time: the journal (truth rows, status) is written at least this often.
JOURNAL_FLUSH_S = 0.1
_RECORD_COLUMNS = (("t", 1), ("position", 3), ("velocity", 3), ("quaternion", 4), ("euler", 3), ("body_rate", 3),
                   ("levels", 4), ("disturbance", 6), ("airborne", 1))  # fmt: skip
RECORD_WIDTH = sum(w for _, w in _RECORD_COLUMNS)


class _Journal:
    """The plant's flight as it goes, for a process that may be killed: the truth rows appended
    to ``PATH.rows`` (raw float64, the record's 28 columns: the flight's :class:`RowLog` writes
    to it) and a status written atomically to ``PATH.status.json``, every JOURNAL_FLUSH_S of wall
    time. :func:`read_journal` reads them."""

    def __init__(self, path: str) -> None:
        self.path = Path(path)
        self.rows_file = open(self.path.with_suffix(".rows"), "w+b")  # noqa: SIM115 - closed in close()

    def write(self, rows: RowLog, status: dict) -> None:
        rows.flush()
        tmp = self.path.with_suffix(".status.tmp")
        tmp.write_text(json.dumps({**status, "rows": len(rows)}))
        os.replace(tmp, self.path.with_suffix(".status.json"))

    def close(self) -> None:
        self.rows_file.close()


def read_journal(path: str | Path) -> tuple[dict, dict]:
    """A killed plant's journal (``--report PATH``'s): its last status and the truth record."""
    path = Path(path)
    status = json.loads(path.with_suffix(".status.json").read_text())
    width = RECORD_WIDTH
    a = np.fromfile(path.with_suffix(".rows"), dtype=np.float64)
    a = a[: len(a) // width * width].reshape(-1, width)
    # The rows as the last status saw them: the flight's RowLog writes a full block to the file
    # whenever it fills, so the file can be ahead of the status (a fast lockstep plant fills several
    # blocks in the 0.1 s between two status writes); the status and its rows are one snapshot.
    a = a[: status.get("rows", len(a))]
    record, col = {}, 0
    for name, w in _RECORD_COLUMNS:
        record[name] = a[:, col] if w == 1 else a[:, col : col + w]
        col += w
    return status, record


def remove_journal(path: str | Path) -> None:
    """The final report supersedes the journal."""
    path = Path(path)
    for suffix in (".rows", ".status.json"):
        path.with_suffix(suffix).unlink(missing_ok=True)


def write_report(report: dict, record: dict, path: str | Path) -> None:
    """The report as JSON at ``path`` and the truth record beside it (``.npz``)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(report, indent=2))
    np.savez(path.with_suffix(".npz"), **record)
