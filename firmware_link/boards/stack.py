"""What every real flight stack asks of the companion, apart from its own modes and numbers.

ArduCopter (:mod:`firmware_link.boards.ardupilot`) and PX4 (:mod:`firmware_link.boards.px4`)
differ in the mode their setpoints are obeyed in, how a mode is named in HEARTBEAT and in
MAV_CMD_DO_SET_MODE, the parameters a flight sets and the truth a simulator sends; the rest is one
protocol, :class:`StackProtocol`:

* **Streams** are asked for, one message at a time, with MAV_CMD_SET_MESSAGE_INTERVAL, again every
  RESEND_S until the message comes (an ACK does not say which stream it answers); the rate that
  arrives is in the report (``autopilot.streams``).
* **Parameters**: each one a flight changes is read first (PARAM_VALUE), set, confirmed by the
  stack's echo and put back at the end (:meth:`StackProtocol.restore`); parameters only read (a
  rate-loop gain, a timeout) are waited for before arming.
* **Mode**: asked for until the HEARTBEAT shows it; any change is recorded; a HEARTBEAT in flight
  with a mode other than the flight mode, that the companion did not ask for (the pilot's RC, the
  stack's failsafe, a ground station), is ``mode_taken`` at once.
* **Arming**: once the parameters and the mode are in place; a refusal's reasons are the stack's
  own STATUSTEXT lines.
* **Landing**: on the ground, a disarm asked for every 0.25 s; after LAND_FALLBACK_S the stack's
  own land mode is asked for too.
"""

from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import ardupilotmega as apm

from firmware_link.boards.base import Board

M = apm
#: s on the ground asking for a disarm before the stack's own land mode is asked for as well.
LAND_FALLBACK_S = 5.0
#: s between two asks of an unanswered stream request, mode change or parameter read/set.
RESEND_S = 1.0
#: s between two looks at what is unanswered (not every pass of a 200 Hz loop).
TICK_S = 0.1
#: A stream arriving below this share of the rate asked for is asked for again, STREAM_ASKS times at most.
STREAM_SHORT = 0.8
STREAM_ASKS = 5
#: The stack's STATUSTEXT lines kept (its pre-arm reasons are among the last).
STATUSTEXT_KEPT = 200


@dataclass
class StackConfig:
    rate_hz: float = 200.0  # the IMU and estimate streams (one cycle per IMU sample)
    gps_hz: float = 10.0
    baro_hz: float = 50.0
    truth_hz: float = 50.0  # a simulator's truth stream (a real board denies it)
    arm_retry_s: float = 30.0
    land_timeout_s: float = 30.0  # landed, no disarm taken within this: the flight fails (disarm_unacknowledged)
    streams: dict = field(default_factory=dict)  # message name → Hz, beyond the defaults
    parameters: dict = field(default_factory=dict)  # more to set for the flight (read first, put back after)


class StackProtocol:
    """The protocol common to the stacks (module docstring); a subclass names its modes, its truth
    message and its parameters. The companion calls :meth:`handle` with every message (True: taken
    here), :meth:`tick` once a cycle, :meth:`arm` / :meth:`land` for the phases' arm and disarm."""

    name = "stack"
    truth_message = ""  # a simulator's truth stream's message name ("" none)
    flight_mode: int = -1  # the mode our setpoints are obeyed in, as HEARTBEAT names it (see mode_of)
    land_mode: int = -1
    #: parameters only read (their values used by the board, e.g. rate-loop gains), waited for before arming
    read_only: tuple[str, ...] = ()
    #: parameters set for the flight (name → value, None: the subclass's ``_flight_value``)
    flight_parameters: dict[str, float | None] = {}

    def __init__(self, config: StackConfig | None = None, target_system: int = 1, target_component: int = 1):
        self.cfg = config or StackConfig()
        self.ts, self.tc = target_system, target_component
        self.mode: int | None = None
        # (IMU time s, severity, text) as the stack said it: its last STATUSTEXT_KEPT
        self.statustext: deque[tuple[float, int, str]] = deque(maxlen=STATUSTEXT_KEPT)
        self.streams = {name: {"requested_hz": hz, "received": 0} for name, hz in self.requested().items()}
        self._next_tick_wall = -math.inf
        self._asked_wall: dict[str, float] = {}
        self._asked_count: dict[str, int] = {}  # each stream's arrivals when it was last asked for
        self._wall = -math.inf  # the loop's wall clock at the last tick
        self.params: dict[str, float] = {}  # the stack's values as read (PARAM_VALUE)
        self.original: dict[str, float] = {}  # what was there before we set it: restored at the end
        self._want: dict[str, float | None] = {**self.flight_parameters, **self.cfg.parameters}
        self._param_asked: dict[str, float] = {}
        self.want_mode: int | None = None
        self._mode_asked_wall = -math.inf
        self.arm_requested_at: float | None = None
        self.land_requested = False
        self._land_first: float | None = None
        self.mode_changes: list[tuple[float, int]] = []
        self.origin: tuple[float, float, float] | None = None  # GPS_GLOBAL_ORIGIN: lat, lon deg, alt m AMSL
        self._origin_asked_wall = -math.inf
        self.t_first: float | None = None
        self.t_last: float | None = None

    # -- what a subclass names ---------------------------------------------------------------
    def requested(self) -> dict[str, float]:
        """The streams asked for: message name → Hz."""
        c = self.cfg
        out = {"HIGHRES_IMU": c.rate_hz, "ATTITUDE_QUATERNION": c.rate_hz, "LOCAL_POSITION_NED": c.rate_hz,
               "GPS_RAW_INT": c.gps_hz, "SCALED_PRESSURE": c.baro_hz}  # fmt: skip
        if self.truth_message:
            out[self.truth_message] = c.truth_hz
        return {**out, **c.streams}

    def mode_of(self, heartbeat) -> int:
        """The mode a HEARTBEAT names (ArduPilot: its custom mode)."""
        return int(heartbeat.custom_mode)

    def mode_name(self, mode: int | None) -> str:
        return str(mode)

    def set_mode_args(self, mode: int) -> tuple[float, float, float]:
        """MAV_CMD_DO_SET_MODE's first three parameters for ``mode``."""
        return float(M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(mode), 0.0

    def param_type(self, name: str) -> int:
        return M.MAV_PARAM_TYPE_REAL32

    def _flight_value(self, name: str, original: float) -> float:
        """What a flight parameter given as None is set to, from its original value."""
        raise NotImplementedError(name)

    def truth(self, msg, t: float, companion) -> None:
        """The simulator's truth message (evaluation only)."""

    # -- what the companion calls ---------------------------------------------------------
    def handle(self, msg, t: float, companion) -> bool:
        """``t``: the newest IMU sample's time (s, the stack's clock; -inf before the first)."""
        kind = msg.get_type()
        if kind in self.streams:
            self.streams[kind]["received"] += 1
            if math.isfinite(t):
                self.t_first = t if self.t_first is None else self.t_first
                self.t_last = t
        if kind == "HEARTBEAT":
            if msg.autopilot != M.MAV_AUTOPILOT_INVALID and msg.type != M.MAV_TYPE_ONBOARD_CONTROLLER:
                self._on_heartbeat(msg, t, companion)
            return False  # the companion's own heartbeat handling runs too
        if kind == "COMMAND_ACK" and msg.command in (M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAV_CMD_DO_SET_MODE,
                                                     M.MAV_CMD_REQUEST_MESSAGE):  # fmt: skip
            return True  # which stream it answers is not in the ACK: the arrivals say (report)
        if kind == "PARAM_VALUE":
            name = msg.param_id.rstrip("\x00") if isinstance(msg.param_id, str) else msg.param_id
            self.params[name] = float(msg.param_value)
            return True
        if kind == "STATUSTEXT":
            self.statustext.append((t, int(msg.severity), msg.text.rstrip("\x00")))
            return True
        if kind == "GPS_GLOBAL_ORIGIN":
            self.origin = (msg.latitude * 1e-7, msg.longitude * 1e-7, msg.altitude * 1e-3)
            companion.core.est.set_origin(*self.origin)
            return True
        if kind == self.truth_message:
            self.truth(msg, t, companion)
            return True
        return False

    def tick(self, wall: float, link, codec) -> None:
        """Each pass of the loop, at most every TICK_S of wall time: ask (again) for what is not
        yet answered (each ask repeats every RESEND_S)."""
        self._wall = wall
        if wall < self._next_tick_wall:
            return
        self._next_tick_wall = wall + TICK_S
        mav = codec.mav
        for name, s in self.streams.items():
            if self._stream_short(name, s, wall):
                msg_id = float(getattr(M, f"MAVLINK_MSG_ID_{name}"))
                link.send(mav.command_long_encode(self.ts, self.tc, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0, msg_id,
                                                  1e6 / s["requested_hz"], 0, 0, 0, 0, 0))  # fmt: skip
                self._asked_wall[name] = wall
                s["asks"] = s.get("asks", 0) + 1
                self._asked_count[name] = s["received"]
        for name in (*self._want, *self.read_only):
            if self._param_done(name) or wall - self._param_asked.get(name, -math.inf) < RESEND_S:
                continue
            self._param_asked[name] = wall
            value = self._target_value(name)
            if value is None:  # read it first
                link.send(mav.param_request_read_encode(self.ts, self.tc, name.encode(), -1))
            else:
                link.send(mav.param_set_encode(self.ts, self.tc, name.encode(), value, self.param_type(name)))
        if self.origin is None and self.streams["LOCAL_POSITION_NED"]["received"] and \
                wall - self._origin_asked_wall >= RESEND_S:  # where its local frame is (set with its first fix)
            link.send(mav.command_long_encode(self.ts, self.tc, M.MAV_CMD_REQUEST_MESSAGE, 0,
                                              M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN, 0, 0, 0, 0, 0, 0))  # fmt: skip
            self._origin_asked_wall = wall
        if self.want_mode is not None and self.mode != self.want_mode and wall - self._mode_asked_wall >= RESEND_S:
            link.send(mav.command_long_encode(self.ts, self.tc, M.MAV_CMD_DO_SET_MODE, 0,
                                              *self.set_mode_args(self.want_mode), 0, 0, 0, 0))  # fmt: skip
            self._mode_asked_wall = wall

    def _stream_short(self, name: str, s: dict, wall: float) -> bool:
        """Ask (again) for ``name``: never asked (a stack may already stream it at a default rate of
        its own: PX4's onboard link sends HIGHRES_IMU at 50 Hz unasked), not yet come, or come
        since the last ask below STREAM_SHORT of the rate asked for (up to STREAM_ASKS times)."""
        since = wall - self._asked_wall.get(name, -math.inf)
        if since < RESEND_S:
            return False
        asks = s.get("asks", 0)
        if asks == 0 or s["received"] == 0:
            return True
        got_hz = (s["received"] - self._asked_count.get(name, 0)) / since
        return asks < STREAM_ASKS and got_hz < STREAM_SHORT * s["requested_hz"]

    def stream_settled(self, name: str) -> bool:
        """``name`` asked for and, a RESEND_S after the last ask, arriving at the rate asked (or asked
        STREAM_ASKS times: what comes then is what the stack gives)."""
        s = self.streams[name]
        asks = s.get("asks", 0)
        if asks == 0 or self._wall - self._asked_wall.get(name, -math.inf) < RESEND_S:
            return False
        return asks >= STREAM_ASKS or not self._stream_short(name, s, self._wall)

    @property
    def configured(self) -> bool:
        """The parameters set (and read) as the flight needs them, and the IMU coming."""
        return (all(self._param_done(n) for n in (*self._want, *self.read_only))
                and self.streams["HIGHRES_IMU"]["received"] > 0)  # fmt: skip

    def arm(self, link, codec, t: float) -> str | None:
        """One step of arming: the parameters and the mode first, then the arm command (sent by the
        board). Returns "arm" when the arm command is to go now, None while waiting."""
        self.want_mode = self.flight_mode
        if self.arm_requested_at is None:
            self.arm_requested_at = t
        if self.mode != self.flight_mode or not self.configured:
            return None
        return "arm"

    def not_ready_to_arm(self) -> str:
        """What arming still waits for (said when it takes too long)."""
        waiting = [n for n in (*self._want, *self.read_only) if not self._param_done(n)]
        parts = [f"parameters not confirmed: {', '.join(waiting)}"] if waiting else []
        if self.mode != self.flight_mode:
            parts.append(f"mode {self.mode_name(self.mode)}, not {self.mode_name(self.flight_mode)}")
        return "; ".join(parts + self.pre_arm_reasons())

    def land(self) -> None:
        """On the ground (our phases say landed): the companion asks for a disarm, which the stack
        takes once its land detector agrees; if it has not after LAND_FALLBACK_S, its own land mode
        is asked for too."""
        now = time.monotonic()
        if self._land_first is None:
            self._land_first = now
        if now - self._land_first >= LAND_FALLBACK_S:
            self.land_requested = True
            self.want_mode = self.land_mode

    def restore(self, link, codec) -> None:
        """Put back the parameters this flight changed (once, at the end)."""
        for name, value in self.original.items():
            if self.params.get(name) != value:
                link.send(codec.mav.param_set_encode(self.ts, self.tc, name.encode(), value, self.param_type(name)))

    def pre_arm_reasons(self) -> list[str]:
        """The stack's own words on why it would not arm (its last few, each once)."""
        said = [text for _, _, text in self.statustext if "arm" in text.lower() or "fail" in text.lower()]
        return list(dict.fromkeys(reversed(said)))[:5]

    def report(self) -> dict:
        span = (self.t_last - self.t_first) if self.t_first is not None and self.t_last is not None else 0.0
        return {
            "stack": self.name,
            "mode": self.mode_name(self.mode),
            "origin": self.origin,
            "mode_changes": [{"t_s": t, "mode": self.mode_name(m)} for t, m in self.mode_changes],
            "streams": {n: {**s, "measured_hz": (s["received"] / span) if span > 0 else None}
                        for n, s in self.streams.items()},  # fmt: skip
            "parameters_set": {n: {"original": self.original.get(n), "flown": self.params.get(n)} for n in self._want},
            "parameters_read": {n: self.params.get(n) for n in self.read_only},
            "statustext": [{"t_s": t, "severity": sev, "text": text} for t, sev, text in list(self.statustext)[-50:]],
        }

    # -- internals ---------------------------------------------------------------------------
    def _target_value(self, name: str) -> float | None:
        """What ``name`` is to be set to; None until its original has been read (or: read only)."""
        if name not in self.original:
            if name not in self.params or name in self.read_only:
                return None
            self.original[name] = self.params[name]
        want = self._want[name]
        return float(self._flight_value(name, self.original[name]) if want is None else want)

    def _param_done(self, name: str) -> bool:
        """Set as wanted, as the stack echoed it (a REAL32: 0.01 comes back as 0.0099999998); a
        read-only one: read."""
        have = self.params.get(name)
        if name in self.read_only and name not in self._want:
            return have is not None
        want = self._target_value(name)
        return want is not None and have is not None and abs(have - want) <= 1e-6 * max(1.0, abs(want))

    def _on_heartbeat(self, msg, t: float, companion) -> None:
        mode = self.mode_of(msg)
        if mode != self.mode:
            self.mode_changes.append((t, mode))
        was = self.mode
        self.mode = mode
        if companion.flying and was == self.flight_mode and mode != self.flight_mode and not self.land_requested:
            companion.mode_taken(t, mode, self.mode_name(mode))


class StackBoard(Board):
    """A flight stack as the board: the companion's :class:`Board` calls through its
    :class:`StackProtocol` (``protocol``, the subclass's); the subclass sends the setpoints."""

    protocol: StackProtocol
    #: A disarm in the air may be forced (PX4 takes MAV_CMD_COMPONENT_ARM_DISARM's force); False:
    #: asked as a plain disarm, which the stack takes once its land detector agrees.
    forces_disarm = False

    @property
    def disarm_timeout_s(self) -> float:
        return self.protocol.cfg.land_timeout_s  # landed, no disarm taken within this: the flight fails

    def handle(self, msg, t: float, companion) -> bool:
        return self.protocol.handle(msg, t, companion)

    def housekeeping(self, wall_s: float, companion) -> None:
        self.protocol.tick(wall_s, self.link, self.codec)

    def streams_settled(self) -> bool:
        return self.protocol.stream_settled("HIGHRES_IMU")

    def ready_to_arm(self) -> bool:
        """What the board itself waits for before the arm, beyond the protocol's (True: nothing)."""
        return True

    def arm(self, t: float) -> str | None:
        """The parameters and the mode first, then the arm (None while the stack is configured)."""
        if self.protocol.arm(self.link, self.codec, t) != "arm" or not self.ready_to_arm():
            return None
        self.link.send(self.codec.arm(True, self.opts.target_system, self.opts.target_component, False))
        return "sent"

    def arm_again(self, t: float) -> str | None:
        ap = self.protocol
        if ap.arm_requested_at is not None and t - ap.arm_requested_at > ap.cfg.arm_retry_s:
            return ap.not_ready_to_arm() or "no answer"
        self.arm(t)
        return None

    def arm_refused(self) -> bool:
        return False  # its pre-arm checks (said in STATUSTEXT): asked again each second up to arm_retry_s

    def disarm(self, force: bool) -> None:
        """A disarm (its own land mode after a while, :meth:`StackProtocol.land`)."""
        self.protocol.land()
        self.link.send(self.codec.arm(False, self.opts.target_system, self.opts.target_component,
                                      force and self.forces_disarm))  # fmt: skip

    def restore(self) -> None:
        try:
            self.protocol.restore(self.link, self.codec)  # the stack's parameters as they were
        except OSError:
            pass  # the link is gone: the report says how

    def report(self) -> dict:
        return self.protocol.report()
