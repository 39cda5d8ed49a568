"""The ground-station link: the companion as a vehicle that QGroundControl, MAVProxy and MAVSDK
see, tune and command (``ftfosmc fly … --gcs URL``, ``ftfosmc sitl --gcs URL``).

A second MAVLink link, apart from the board's: any pymavlink connection string
(``udpout:127.0.0.1:14550`` as QGroundControl and MAVProxy listen, a serial radio
``/dev/ttyUSB0,57600``), signed when the board link is. On it the companion is the vehicle's
autopilot (system 1, component 1, ``MAV_TYPE_QUADROTOR``, ``MAV_AUTOPILOT_GENERIC``).

It runs as one of the companion's tasks: after each cycle's setpoint is out, never on the
latency path, with bounded work per cycle (at most :data:`MAX_IN_PER_CYCLE` messages taken from
the ground station, :data:`MAX_OUT_PER_CYCLE` stream frames sent). The streams are timed on the
flight's clock (the IMU's: lockstep flights give the same log every time). Without a link it
still writes its streams into the companion's tlog, so that a log reviewer's tools
(``mavsummarize``, ``mavtogpx``, ``mavflighttime``) find the vehicle's GPS, track and state there.

**Modes** (HEARTBEAT ``custom_mode``, ``MAV_MODE_FLAG_CUSTOM_MODE_ENABLED``; :data:`CUSTOM_MODES`):
0 idle (on the ground), 4 take-off, 3 mission, 5 hold, 6 return, 9 land, 30 failsafe (a landing or
an upset recovery a failsafe started). Set with ``MAV_CMD_DO_SET_MODE`` or ``SET_MODE``.

**Commands**, each answered with ``COMMAND_ACK``: ``NAV_LAND`` (21), ``NAV_LOITER_UNLIM`` (17,
hold), ``MISSION_START`` (300, from a hold), ``NAV_RETURN_TO_LAUNCH`` (20), ``DO_SET_MODE`` (176),
``COMPONENT_ARM_DISARM`` (400: a disarm in the air is refused unless forced, param2 = 21196 —
then the motors are cut; an arm starts a companion that waits for its start, ``--wait-for-start``,
which otherwise arms itself), ``NAV_TAKEOFF`` (22, param7 the altitude: with ``--wait-for-start``,
take off, climb and hold there), ``REQUEST_MESSAGE`` (512), ``SET_MESSAGE_INTERVAL``
(511), ``REQUEST_AUTOPILOT_CAPABILITIES`` (520 → AUTOPILOT_VERSION), ``PREFLIGHT_STORAGE`` (245:
param1 = 1 saves the parameters to the vehicle's parameter file), anything else UNSUPPORTED.

**Parameters**: the whole protocol (``PARAM_REQUEST_LIST`` paced at :data:`PARAM_LIST_HZ`,
``PARAM_REQUEST_READ`` by name or index, ``PARAM_SET`` → ``PARAM_VALUE`` with index and count) over
:class:`firmware_link.params.ParamTable`; a refused set echoes the old value and says why in a
STATUSTEXT. A set is applied here, between two cycles, whole.

**STATUSTEXT** for every phase change, failsafe and new class of rejected message, at most
:data:`STATUSTEXT_PER_S` a second (the rest counted, and said in the next one that goes).

A ground station that floods the link is rate-limited (:data:`IN_RATE_HZ`, a token bucket on
the wall clock): what is over is dropped and counted (``report()["rate_limited"]``).
"""

from __future__ import annotations

import math
import time
from collections import Counter, deque

from pymavlink.dialects.v20 import common as mavlink2

from controller.flight import NOTICES
from firmware_link.controller_file import config_summary
from firmware_link.files import dump_toml
from firmware_link.gcs_streams import (
    DEFAULT_RATES_HZ,
    MAX_RATE_HZ,
    MODE_NAMES,
    STREAMABLE,
    Streams,
    mode_of,
)
from firmware_link.link_phases import LinkPhase
from firmware_link.params import ParamError, ParamTable

M = mavlink2
GCS_COMPONENT = M.MAV_COMP_ID_AUTOPILOT1
#: The component of the tlog's copy of what the ground station is sent: neither the board's (1) nor
#: the companion's board-link identity (191), so that a replay or a count of either stays exact.
LOG_COMPONENT = M.MAV_COMP_ID_ONBOARD_COMPUTER2
PARAM_LIST_HZ = 40.0
STATUSTEXT_PER_S = 5
IN_RATE_HZ = 100.0  # messages a second from the ground station, a burst of IN_BURST
IN_BURST = 50
INBOX_MAX = 64  # messages admitted and waiting for a cycle
OUT_QUEUE_MAX = 4096  # bytes waiting for a stream link's line: 0.7 s of 57 600 baud
MAX_IN_PER_CYCLE = 2
FORCE_MAGIC = 21196.0
def _id(name: str) -> int:
    return getattr(M, f"MAVLINK_MSG_ID_{name}")


class GroundStation(Streams):
    """The ground-station side of one flight: ``link`` (a :class:`firmware_link.link.Link`, None:
    the streams into ``tlog`` only), the parameter table, where ``PREFLIGHT_STORAGE`` saves it
    (``params_path``, a controller file). Attach with :meth:`attach`; :meth:`report` after."""

    def __init__(self, link=None, *, tlog=None, params_path: str | None = None, rates_hz: dict | None = None,
                 version: str = "0") -> None:  # fmt: skip
        """``tlog``: a :class:`firmware_link.link.Tlog` that gets a copy of everything sent (the
        companion's, so that a log holds the vehicle's view; None: no copy)."""
        from firmware_link.codec import Codec

        self.link = link
        self.tlog = tlog
        self.mav = link.codec.mav if link is not None else Codec(1, GCS_COMPONENT).mav
        self._log_mav = Codec(1, LOG_COMPONENT).mav  # the tlog's copy (LOG_COMPONENT)
        self.params_path = params_path
        self.version = version
        self.rates_hz = dict(DEFAULT_RATES_HZ if rates_hz is None else rates_hz)
        self._next: dict[str, float] = {}
        self.table: ParamTable | None = None
        self._list_queue: list[int] = []
        self._next_param_t = -math.inf
        self._phase_seen = 0
        self._failsafe_seen = 0
        self._rejected_seen: Counter = Counter()
        self._text_window: list[float] = []
        self.texts_suppressed = 0
        self._text_id = 0
        self._texts_since = 0
        self._gps_seen = 0
        self._landed_sent: int | None = None
        self._mode_sent: str | None = None
        self._tokens = float(IN_BURST)
        self._tokens_wall = time.monotonic()
        self._inbox: deque = deque()
        self._outq = bytearray()  # a stream link's frames waiting for the line (OUT_QUEUE_MAX at most)
        self.dropped_out = 0  # frames the link could not take (its buffer full, no peer yet), counted
        if link is not None:
            self._open_writer()
        self._turn: dict[str, int] = {}  # the set of frames a message name takes in turn
        self.rate_limited = 0
        self.received: Counter = Counter()
        self.ignored: Counter = Counter()
        self.commands: list[dict] = []  # (t, command, result, why)
        self.param_sets: list[dict] = []  # every PARAM_SET: t (the cycle after which), name, old, new, result
        self.texts: list[tuple[float, int, str]] = []
        self.gcs_system: int | None = None
        self.sent: Counter = Counter()
        self.service_s: deque = deque(maxlen=100_000)  # s, each cycle's ground-station work (the latest)
        self.faults = 0  # exceptions caught in the task (first_fault: the first one's text)
        self.first_fault: str | None = None
        self._t = 0.0

    # -- wiring ------------------------------------------------------------------------------
    def attach(self, companion) -> GroundStation:
        """One of ``companion``'s tasks — unless it has neither a link nor a tlog to write to."""
        self.table = ParamTable(companion.controller_config, companion.core.failsafes, companion.core.est.cfg)
        if self.link is not None or self.tlog is not None:
            companion.tasks.append(self)
            companion.ground_station = self
        return self

    def close(self) -> None:
        if self.link is not None:
            self._flush()
            self.link.close()

    # -- the writer: never blocks --------------------------------------------------------------
    def _open_writer(self) -> None:
        """A serial or TCP link's descriptor non-blocking (a radio whose buffer is full, or whose
        flow control holds it, must not stall the control loop); a UDP one is already."""
        import fcntl
        import os

        link = self.link
        self._datagram = link.url.startswith("udp")
        self._fd = None if self._datagram else link.conn.fd
        if self._fd is not None:
            fcntl.fcntl(self._fd, fcntl.F_SETFL, fcntl.fcntl(self._fd, fcntl.F_GETFL) | os.O_NONBLOCK)

    def _write(self, frame: bytes) -> None:
        """A frame out without blocking: a UDP datagram now, or dropped (counted) if the socket's
        buffer is full or no ground station has been heard from yet (``udpin``); on a stream (a
        serial radio, TCP) queued behind what is waiting, up to OUT_QUEUE_MAX bytes (a whole frame
        or none: dropped, counted), written as far as the line takes it each cycle."""
        if self._datagram:
            conn = self.link.conn
            if conn.udp_server:  # udpin / udp: to the ground station it has heard from
                addr = self.link.peer_addr or getattr(conn, "last_address", None)
            else:
                addr = conn.destination_addr
            if addr is None:
                self.dropped_out += 1
                return
            try:
                conn.port.sendto(frame, addr)
                self.link.stats.bytes_sent += len(frame)
            except OSError:
                self.dropped_out += 1
            return
        if len(self._outq) + len(frame) > OUT_QUEUE_MAX:
            self.dropped_out += 1
            return
        self._outq += frame
        self._flush()

    def _flush(self) -> None:
        import os

        if self._datagram or not self._outq:
            return
        try:
            n = os.write(self._fd, self._outq)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            self.dropped_out += 1  # the device went away: what waited is lost, counted as one
            self._outq.clear()
            return
        self.link.stats.bytes_sent += n
        del self._outq[:n]

    def _send(self, msg) -> None:
        if self.link is not None:
            self._write(self.link.pack(msg))
        if self.tlog is not None:
            log = self._log_mav
            self.tlog.write(msg.pack(log))
            log.seq = (log.seq + 1) % 256
        self.sent[msg.get_type()] += 1

    # -- the task --------------------------------------------------------------------------
    def __call__(self, t: float, comp, state) -> None:
        """After a cycle. A fault here (a message it cannot build, a link that went away) is counted
        and reported, never the flight's: the ground station is not in the control loop."""
        self._t = t
        start = time.perf_counter()
        try:
            if self.link is not None:
                self._flush()
                self._receive(t, comp, state)
            self._announce(t, comp)
            self._stream(t, comp, state)
            self._param_list(t)
        except Exception as exc:  # noqa: BLE001 - the flight goes on; the fault is in the report
            self.faults += 1
            if self.first_fault is None:
                self.first_fault = f"{type(exc).__name__}: {exc}"
        self.service_s.append(time.perf_counter() - start)

    def _receive(self, t: float, comp, state) -> None:
        """What came is admitted while the token bucket has tokens and the inbox room (the rest is
        dropped, counted in ``rate_limited``); at most MAX_IN_PER_CYCLE of the inbox handled."""
        msgs = self.link.receive(0.0)
        if msgs:
            now = time.monotonic()
            self._tokens = min(float(IN_BURST), self._tokens + (now - self._tokens_wall) * IN_RATE_HZ)
            self._tokens_wall = now
            for msg in msgs:
                if self._tokens < 1.0 or len(self._inbox) >= INBOX_MAX:
                    self.rate_limited += 1
                    continue
                self._tokens -= 1.0
                self._inbox.append(msg)
        for _ in range(min(MAX_IN_PER_CYCLE, len(self._inbox))):
            self._handle(t, comp, state, self._inbox.popleft())

    def _handle(self, t: float, comp, state, msg) -> None:
        kind = msg.get_type()
        self.received[kind] += 1
        if kind == "HEARTBEAT":
            self.gcs_system = msg.get_srcSystem()
        elif kind == "PARAM_REQUEST_LIST":
            self._list_queue = list(range(len(self.table)))
        elif kind == "PARAM_REQUEST_READ":
            self._param_read(msg)
        elif kind == "PARAM_SET":
            self._param_set(t, comp, state, msg)
        elif kind == "COMMAND_LONG":
            self._command(t, comp, state, msg.command, [msg.param1, msg.param2, msg.param3, msg.param4,
                                                         msg.param5, msg.param6, msg.param7], msg)  # fmt: skip
        elif kind == "COMMAND_INT":
            self._command(t, comp, state, msg.command, [msg.param1, msg.param2, msg.param3, msg.param4,
                                                         msg.x, msg.y, msg.z], msg)  # fmt: skip
        elif kind == "SET_MODE":  # (no ACK in the protocol: a refusal is said)
            why = self._set_mode(t, comp, state, msg.custom_mode)
            if why:
                self.text(M.MAV_SEVERITY_WARNING, f"refused: {why}")
        elif kind == "MISSION_REQUEST_LIST":
            self._send(self.mav.mission_count_encode(msg.get_srcSystem(), msg.get_srcComponent(), 0,
                                                     getattr(msg, "mission_type", 0)))  # fmt: skip
        elif kind == "TIMESYNC":
            if msg.tc1 == 0:
                self._send(self.mav.timesync_encode(int(t * 1e9), msg.ts1))
        elif kind == "REQUEST_DATA_STREAM":
            pass  # the legacy request: the streams are SET_MESSAGE_INTERVAL's (counted as received)
        else:
            self.ignored[kind] += 1

    # -- parameters ------------------------------------------------------------------------
    def _param_value(self, index: int) -> None:
        p = self.table.params[index]
        self._send(self.mav.param_value_encode(p.name.encode(), self.table.value(p), M.MAV_PARAM_TYPE_REAL32,
                                               len(self.table), index))  # fmt: skip

    def _param_list(self, t: float) -> None:
        if self._list_queue and t >= self._next_param_t:
            self._param_value(self._list_queue.pop(0))
            self._next_param_t = t + 1.0 / PARAM_LIST_HZ

    @staticmethod
    def _name(raw) -> str:
        if isinstance(raw, bytes):
            raw = raw.decode("latin-1")
        return raw.split("\x00", 1)[0]

    def _param_read(self, msg) -> None:
        name = self._name(msg.param_id)
        if msg.param_index >= 0:
            if msg.param_index < len(self.table):
                self._param_value(msg.param_index)
            else:
                self.text(M.MAV_SEVERITY_WARNING, f"param index {msg.param_index}: no such parameter")
            return
        if name in self.table.by_name:
            self._param_value(self.table.index(name))
        else:
            self.text(M.MAV_SEVERITY_WARNING, f"{name}: no such parameter")

    def airborne(self, comp) -> bool:
        return comp.armed_or_arming and not comp.core.over

    def _param_set(self, t: float, comp, state, msg) -> None:
        name = self._name(msg.param_id)
        p = self.table.by_name.get(name)
        old = self.table.value(p) if p is not None else None
        entry = {"t_s": t, "name": name, "old": old, "new": float(msg.param_value), "result": "accepted"}
        try:
            controller, failsafe = self.table.with_value(name, float(msg.param_value), self.airborne(comp))
            self._apply(comp, controller, failsafe, p)
        except ParamError as exc:
            entry.update(result="refused", why=str(exc))
            self.text(M.MAV_SEVERITY_WARNING, f"refused: {exc}")
        self.param_sets.append(entry)
        if p is not None:
            self._param_value(self.table.index(name))  # the value now (the old one if refused)

    def _apply(self, comp, controller, failsafe, p) -> None:
        """Into the flight, between two cycles: a law's gains retuned in place; before arming the
        controller and phases rebuilt; failsafes into the companion's config."""
        if failsafe is not self.table.failsafe:
            comp.core.set_failsafes(failsafe)
        elif p.when == "flight" and comp.armed_or_arming:
            try:
                comp.core.retune(controller.law, controller.gains)
            except ValueError as exc:
                raise ParamError(f"{p.name}: {exc}") from None
        elif comp.phase in (LinkPhase.CONNECTING, LinkPhase.READY) and comp.reconfigure is not None:
            comp.core.reconfigure(*comp.reconfigure(controller))  # (a commanded take-off stays commanded)
            self._phase_seen = len(comp.core.director.transitions)
        comp.controller_config = controller
        self.table.controller, self.table.failsafe = controller, failsafe

    def save(self) -> str | None:
        """The parameters into the vehicle's parameter file (a complete controller file). None if
        saved, else why not."""
        if not self.params_path:
            return "no parameter file (fly with --params FILE)"
        try:
            with open(self.params_path, "w") as f:
                f.write(dump_toml(config_summary(self.table.controller),
                                  "the vehicle's parameters, saved by PREFLIGHT_STORAGE (a controller file: --gains)"))
        except OSError as exc:
            return f"{self.params_path}: {exc.strerror}"
        return None

    # -- commands --------------------------------------------------------------------------
    def _ack(self, t: float, command: int, result: int, msg, why: str = "") -> None:
        self._send(self.mav.command_ack_encode(command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()))
        self.commands.append({"t_s": t, "command": command, "result": result, **({"why": why} if why else {})})
        if why:
            self.text(M.MAV_SEVERITY_WARNING if result != M.MAV_RESULT_ACCEPTED else M.MAV_SEVERITY_INFO, why)

    def _mode_command(self, t: float, comp, state, mode: str) -> str | None:
        core = comp.core
        command = {"land": core.land, "hold": core.hold, "mission": core.resume, "return": core.return_home}.get(mode)
        if command is not None:
            return command(t, "ground station")
        if mode == mode_of(core.director):
            return None
        return f"mode {mode}: not a mode to command (the companion enters it itself)"

    def _set_mode(self, t: float, comp, state, custom: int) -> str | None:
        mode = MODE_NAMES.get(int(custom))
        if mode is None:
            return f"mode {custom}: no such mode"
        return self._mode_command(t, comp, state, mode)

    def _command(self, t: float, comp, state, command: int, p: list, msg) -> None:
        A, D, U, T = (M.MAV_RESULT_ACCEPTED, M.MAV_RESULT_DENIED, M.MAV_RESULT_UNSUPPORTED,
                      M.MAV_RESULT_TEMPORARILY_REJECTED)  # fmt: skip
        why = None
        if command == M.MAV_CMD_NAV_LAND:
            why = self._mode_command(t, comp, state, "land")
        elif command == M.MAV_CMD_NAV_LOITER_UNLIM:
            why = self._mode_command(t, comp, state, "hold")
        elif command == M.MAV_CMD_MISSION_START:
            why = self._mode_command(t, comp, state, "mission")
        elif command == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            why = self._mode_command(t, comp, state, "return")
        elif command == M.MAV_CMD_DO_SET_MODE:
            why = self._set_mode(t, comp, state, p[1])
        elif command == M.MAV_CMD_COMPONENT_ARM_DISARM:
            why = self._arm_disarm(t, comp, p)
            if why == "":
                return self._ack(t, command, A, msg, "kill: the motors are cut")
        elif command == M.MAV_CMD_NAV_TAKEOFF:
            why = self._takeoff(comp, p[6])
        elif command == M.MAV_CMD_REQUEST_MESSAGE:
            name = self._message_name(p[0])
            if name is None or name not in STREAMABLE:
                return self._ack(t, command, U, msg)
            self._send_named(name, t, comp, comp.core.est.state())
        elif command == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            name = self._message_name(p[0])
            if name is None or name not in DEFAULT_RATES_HZ:
                return self._ack(t, command, U, msg)
            us = p[1]
            if us < 0:
                self.rates_hz[name] = 0.0
            elif us == 0:
                self.rates_hz[name] = DEFAULT_RATES_HZ[name]
            else:
                self.rates_hz[name] = min(1e6 / us, MAX_RATE_HZ)
            self._next[name] = t
        elif command == M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            self._send_named("AUTOPILOT_VERSION", t, comp, None)
        elif command == M.MAV_CMD_PREFLIGHT_STORAGE:
            if int(p[0]) != 1:
                return self._ack(t, command, U, msg, "storage: only param1 = 1 (save) is supported")
            why = self.save()
            if why is None:
                return self._ack(t, command, A, msg, f"parameters saved to {self.params_path}")
            return self._ack(t, command, D, msg, f"not saved: {why}")
        else:
            return self._ack(t, command, U, msg)
        if why is None:
            self._ack(t, command, A, msg)
        else:
            self._ack(t, command, T if why.startswith("not now") else D, msg, f"refused: {why}")

    def _takeoff(self, comp, altitude_m: float) -> str | None:
        """A take-off to ``altitude_m`` above the ground (then a hold: MISSION_START flies the
        mission) — when the companion waits for its start (``fly --wait-for-start``)."""
        if comp.phase not in (LinkPhase.CONNECTING, LinkPhase.READY) and comp.core.wait_for_start:
            return "not on the ground, waiting"
        return comp.core.takeoff(altitude_m)

    def _arm_disarm(self, t: float, comp, p: list) -> str | None:
        """None: accepted; "": a forced kill, accepted; else why not."""
        core = comp.core
        if p[0] >= 0.5:
            if comp.armed_or_arming:
                return None
            return core.start()  # arm: take off and fly the mission (with --wait-for-start)
        if not self.airborne(comp):
            if comp.phase in (LinkPhase.CONNECTING, LinkPhase.READY) and core.director.phase in ("wait_estimate",
                                                                                                  "arming"):
                core.land(t, "disarmed by the ground station before arming")  # never arm
            return None
        if p[1] == FORCE_MAGIC:
            core.kill(t, "ground station")
            return ""
        return "disarm in the air: land first (or force it, param2 = 21196, to cut the motors)"

    @staticmethod
    def _message_name(msg_id: float) -> str | None:
        try:
            return M.mavlink_map[int(msg_id)].msgname
        except (KeyError, ValueError, OverflowError):
            return None

    # -- what it says ----------------------------------------------------------------------
    def text(self, severity: int, text: str) -> None:
        """A STATUSTEXT (at most STATUSTEXT_PER_S a second; the rest counted and said in the next)."""
        t = self._t
        self._text_window = [x for x in self._text_window if t - x < 1.0]
        if len(self._text_window) >= STATUSTEXT_PER_S:
            self.texts_suppressed += 1
            self._texts_since += 1
            return
        if self._texts_since:
            text = f"{text} (+{self._texts_since} not sent)"
            self._texts_since = 0
        self._text_window.append(t)
        self.texts.append((t, severity, text))
        raw = text.encode("utf-8", "replace")
        if len(raw) <= 50:
            self._send(self.mav.statustext_encode(severity, raw, 0, 0))
            return
        self._text_id = self._text_id % 65535 + 1  # a long text in chunks of 50 (MAVLink 2's id, chunk_seq)
        chunks = [raw[i : i + 50] for i in range(0, len(raw), 50)]
        if len(chunks[-1]) == 50:
            chunks.append(b"")  # the last chunk is the one shorter than 50
        for seq, chunk in enumerate(chunks):
            self._send(self.mav.statustext_encode(severity, chunk, self._text_id, seq))

    def _announce(self, t: float, comp) -> None:
        d = comp.core.director
        while self._phase_seen < len(d.transitions):
            _, phase, why = d.transitions[self._phase_seen]
            self._phase_seen += 1
            if self._phase_seen > 1:
                self.text(M.MAV_SEVERITY_INFO, f"{phase}: {why}")
        while self._failsafe_seen < len(comp.core.events):
            f = comp.core.events[self._failsafe_seen]
            self._failsafe_seen += 1
            sev = M.MAV_SEVERITY_NOTICE if f["reason"] in NOTICES else M.MAV_SEVERITY_CRITICAL
            self.text(sev, f"failsafe {f['reason']}" + (f": {f['detail']}" if f.get("detail") else ""))
        rejected = comp.link.stats.rejected
        if len(rejected) != len(self._rejected_seen):
            for what, n in rejected.items():
                if what not in self._rejected_seen:
                    self.text(M.MAV_SEVERITY_NOTICE, f"rejected {what} (x{n})")
                self._rejected_seen[what] = n

    # -- after the flight ------------------------------------------------------------------
    def report(self) -> dict:
        return {
            "url": None if self.link is None else self.link.url,
            "ground_station_system": self.gcs_system,
            "received": dict(sorted(self.received.items())),
            "ignored": dict(sorted(self.ignored.items())),
            "rate_limited": self.rate_limited,
            "sent": dict(sorted(self.sent.items())),
            "dropped_out": self.dropped_out,
            "link": None if self.link is None else self.link.stats.with_signing(self.link.signer),
            "commands": self.commands,
            "param_sets": self.param_sets,
            "statustexts": len(self.texts),
            "statustexts_suppressed": self.texts_suppressed,
            "rates_hz": self.rates_hz,
            "faults": self.faults,
            "first_fault": self.first_fault,
            "service_us": _percentiles(self.service_s),
        }


def _percentiles(xs) -> dict:
    if not xs:
        return {"p50": None, "p99": None, "max": None}
    a = sorted(xs)
    return {"p50": 1e6 * a[len(a) // 2], "p99": 1e6 * a[min(int(0.99 * len(a)), len(a) - 1)], "max": 1e6 * a[-1]}
