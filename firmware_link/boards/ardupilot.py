"""ArduPilot (ArduCopter) as the board: ``ftfosmc fly --profile ardupilot --connect URL``.

What differs from the bundled board (:mod:`sim.board`), as ArduCopter's SITL was measured to do
(see docs/ardupilot.md):

* **Streams** are asked for, one message at a time, with MAV_CMD_SET_MESSAGE_INTERVAL; the
  stack answers each with a COMMAND_ACK (a rate above what it can send is DENIED: at its default
  400 Hz loop, 250 Hz per message at most), which does not say which message it answers: the
  rate that then arrives is in the report (``autopilot.streams``). Asked again every second
  until the message comes.
* **Mode**: setpoints are obeyed only in GUIDED_NOGPS (custom mode 20); GUID_OPTIONS bit 3 (8)
  makes SET_ATTITUDE_TARGET's thrust a thrust rather than a climb rate. The original is read
  and put back when the flight ends.
* **Setpoints**: SET_ATTITUDE_TARGET with the position loop's attitude target (quaternion) and
  thrust, its body rates ignored: ArduCopter's own attitude loop flies it. Body rates were tried
  first and fail against this stack (docs/ardupilot.md): it integrates body-rate commands into an
  attitude target of its own, closes its angle loop on that, and drops the rates' feed-forward
  once that target is 30° from the vehicle, so a rate command that stands for a moment (the
  bundled board's ``ω̂ + Γ/(I·P)``) leaves it holding the vehicle still while the target runs away.
* **Arming**: MAV_CMD_COMPONENT_ARM_DISARM after the mode is confirmed by the HEARTBEAT;
  a refusal (its pre-arm checks, said in STATUSTEXT) is asked again every second up to
  ``arm_retry_s``, then the flight is refused with the stack's own words.
* **Landing**: when the flight phases say landed, the companion sends zero thrust and a level
  target and asks for a disarm every 0.25 s, which the stack refuses until its own land
  detector agrees; after LAND_FALLBACK_S it asks for LAND (custom mode 9) as well. Measured: LAND
  on the ground never disarmed it (its detector saw a large angle request, its position loop
  leaning into the ground). The flight is done on the accepted disarm or a disarmed HEARTBEAT,
  failed after ``land_timeout_s``.
* **Taken away**: a HEARTBEAT in flight with a mode other than GUIDED_NOGPS that the companion
  did not ask for (the pilot's RC, the stack's failsafe) — the companion stops commanding at
  once (``mode_taken``, a failed flight) and leaves the vehicle to the stack.
* **Truth** (a simulator's, evaluation only): SIM_STATE, kept as the bundled board's
  HIL_STATE_QUATERNION is.

:class:`ArduPilotProtocol` is the stack's protocol, :class:`ArduPilotBoard` the board profile the
companion's loop (:class:`firmware_link.companion.Companion`) flies it through: it sends the
attitude target (``--mode attitude``, the only one it takes), ArduCopter's SITL quadrotor
(``sim/vehicles/arducopter-quad.toml``) and a 200 Hz loop are its defaults."""

from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import ardupilotmega as apm

from controller.frames import quaternion_from_euler
from firmware_link.boards.base import RATES_IGNORE, Board, ProfileDefaults
from firmware_link.codec import q_ned_frd_from_nwu_flu

M = apm
GUIDED_NOGPS = 20
LAND = 9
#: GUID_OPTIONS bit 3: SET_ATTITUDE_TARGET's thrust is a thrust (0..1 of full), not a climb rate.
GUID_OPTIONS_THRUST = 8
#: s on the ground asking for a disarm before the stack's LAND is asked for as well.
LAND_FALLBACK_S = 5.0
#: s between two asks of an unanswered stream request, mode change or parameter read/set.
RESEND_S = 1.0
#: s between two looks at what is unanswered (not every pass of a 200 Hz loop).
TICK_S = 0.1
#: The stack's STATUSTEXT lines kept (its pre-arm reasons are among the last).
STATUSTEXT_KEPT = 200


@dataclass
class ArduPilotConfig:
    # The IMU and estimate streams (one cycle per IMU sample): 200 Hz, half ArduCopter's 400 Hz loop,
    # so that samples come evenly (250 Hz, its most, comes 2.5 and 5 ms apart by turns).
    rate_hz: float = 200.0
    gps_hz: float = 10.0
    baro_hz: float = 50.0
    truth_hz: float = 50.0  # SIM_STATE (a simulator only; a real board denies it)
    arm_retry_s: float = 30.0
    land_timeout_s: float = 30.0  # landed, no disarm taken within this: the flight fails (disarm_unacknowledged)
    streams: dict = field(default_factory=dict)  # message name → Hz, beyond the defaults above
    parameters: dict = field(default_factory=dict)  # more to set for the flight (read first, put back after)

    def requested(self) -> dict[str, float]:
        rate = self.rate_hz
        return {"HIGHRES_IMU": rate, "ATTITUDE_QUATERNION": rate, "LOCAL_POSITION_NED": rate,
                "GPS_RAW_INT": self.gps_hz, "SCALED_PRESSURE": self.baro_hz, "SIM_STATE": self.truth_hz,
                **self.streams}  # fmt: skip


def _param_type(name: str) -> int:
    return M.MAV_PARAM_TYPE_INT32 if name == "GUID_OPTIONS" else M.MAV_PARAM_TYPE_REAL32


class ArduPilotProtocol:
    """The stack-specific side of a flight (module docstring). The companion calls
    :meth:`handle` with every message (True: taken here), :meth:`tick` once a cycle,
    :meth:`arm` / :meth:`land` for the phases' arm and disarm."""

    def __init__(self, config: ArduPilotConfig | None = None, target_system: int = 1, target_component: int = 1):
        self.cfg = config or ArduPilotConfig()
        self.ts, self.tc = target_system, target_component
        self.mode: int | None = None
        # (IMU time s, severity, text) as the stack said it: its last STATUSTEXT_KEPT
        self.statustext: deque[tuple[float, int, str]] = deque(maxlen=STATUSTEXT_KEPT)
        self.streams = {name: {"requested_hz": hz, "received": 0} for name, hz in self.cfg.requested().items()}
        self._next_tick_wall = -math.inf
        self._asked_wall: dict[str, float] = {}
        self.params: dict[str, float] = {}  # the stack's values as read (PARAM_VALUE)
        self.original: dict[str, float] = {}  # what was there before we set it: restored at the end
        self._want: dict[str, float | None] = {"GUID_OPTIONS": None, **self.cfg.parameters}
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
        if kind == "COMMAND_ACK" and msg.command == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            return True  # which stream it answers is not in the ACK: the arrivals say (report)
        if kind == "COMMAND_ACK" and msg.command == M.MAV_CMD_DO_SET_MODE:
            return True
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
        if kind == "SIM_STATE":
            companion.truth.sim_state(msg, t)
            return True
        return False

    def tick(self, wall: float, link, codec) -> None:
        """Each pass of the loop, at most every TICK_S of wall time: ask (again) for what is not
        yet answered (each ask repeats every RESEND_S)."""
        if wall < self._next_tick_wall:
            return
        self._next_tick_wall = wall + TICK_S
        mav = codec.mav
        for name, s in self.streams.items():
            if s["received"] == 0 and wall - self._asked_wall.get(name, -math.inf) >= RESEND_S:
                msg_id = float(getattr(M, f"MAVLINK_MSG_ID_{name}"))
                link.send(mav.command_long_encode(self.ts, self.tc, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0, msg_id,
                                                  1e6 / s["requested_hz"], 0, 0, 0, 0, 0))  # fmt: skip
                self._asked_wall[name] = wall
        for name in list(self._want):
            if self._param_done(name):
                continue
            if wall - self._param_asked.get(name, -math.inf) < RESEND_S:
                continue
            self._param_asked[name] = wall
            value = self._target_value(name)
            if value is None:  # read it first
                link.send(mav.param_request_read_encode(self.ts, self.tc, name.encode(), -1))
            else:
                link.send(mav.param_set_encode(self.ts, self.tc, name.encode(), value, _param_type(name)))
        if self.origin is None and self.streams["LOCAL_POSITION_NED"]["received"] and \
                wall - self._origin_asked_wall >= RESEND_S:  # where its local frame is (set with its first fix)
            link.send(mav.command_long_encode(self.ts, self.tc, M.MAV_CMD_REQUEST_MESSAGE, 0,
                                              M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN, 0, 0, 0, 0, 0, 0))  # fmt: skip
            self._origin_asked_wall = wall
        if self.want_mode is not None and self.mode != self.want_mode and wall - self._mode_asked_wall >= RESEND_S:
            link.send(mav.command_long_encode(self.ts, self.tc, M.MAV_CMD_DO_SET_MODE, 0,
                                              M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, self.want_mode, 0, 0, 0, 0, 0))
            self._mode_asked_wall = wall

    @property
    def configured(self) -> bool:
        """The parameters set as the flight needs them, and the streams coming."""
        return all(self._param_done(n) for n in self._want) and self.streams["HIGHRES_IMU"]["received"] > 0

    def arm(self, link, codec, t: float) -> str | None:
        """One step of arming: the parameters and the mode first, then the arm command (sent by the
        companion). Returns "arm" when the arm command is to go now, None while waiting."""
        self.want_mode = GUIDED_NOGPS
        if self.arm_requested_at is None:
            self.arm_requested_at = t
        if self.mode != GUIDED_NOGPS or not self.configured:
            return None
        return "arm"

    def not_ready_to_arm(self) -> str:
        """What arming still waits for (said when it takes too long)."""
        waiting = [n for n in self._want if not self._param_done(n)]
        parts = [f"parameters not confirmed: {', '.join(waiting)}"] if waiting else []
        if self.mode != GUIDED_NOGPS:
            parts.append(f"mode {self.mode}, not GUIDED_NOGPS ({GUIDED_NOGPS})")
        return "; ".join(parts + self.pre_arm_reasons())

    def land(self) -> None:
        """On the ground (our phases say landed): the companion asks for a disarm, which the stack
        takes once its land detector agrees — with our thrust at zero and a level target, about
        a second. If it has not after LAND_FALLBACK_S, its own LAND is asked for too."""
        now = time.monotonic()
        if self._land_first is None:
            self._land_first = now
        if now - self._land_first >= LAND_FALLBACK_S:
            self.land_requested = True
            self.want_mode = LAND

    def restore(self, link, codec) -> None:
        """Put back the parameters this flight changed (once, at the end)."""
        for name, value in self.original.items():
            if self.params.get(name) != value:
                link.send(codec.mav.param_set_encode(self.ts, self.tc, name.encode(), value, _param_type(name)))

    def pre_arm_reasons(self) -> list[str]:
        """The stack's own words on why it would not arm (its last few, each once)."""
        said = [text for _, _, text in self.statustext if "arm" in text.lower()]
        return list(dict.fromkeys(reversed(said)))[:5]

    def report(self) -> dict:
        span = (self.t_last - self.t_first) if self.t_first is not None and self.t_last is not None else 0.0
        return {
            "mode": self.mode,
            "origin": self.origin,
            "mode_changes": [{"t_s": t, "mode": m} for t, m in self.mode_changes],
            "streams": {n: {**s, "measured_hz": (s["received"] / span) if span > 0 else None}
                        for n, s in self.streams.items()},  # fmt: skip
            "parameters_set": {n: {"original": self.original.get(n), "flown": self.params.get(n)} for n in self._want},
            "statustext": [{"t_s": t, "severity": sev, "text": text} for t, sev, text in list(self.statustext)[-50:]],
        }

    # -- internals ---------------------------------------------------------------------------
    def _target_value(self, name: str) -> float | None:
        """What ``name`` is to be set to; None until its original has been read."""
        if name not in self.original:
            if name not in self.params:
                return None
            self.original[name] = self.params[name]
        if name == "GUID_OPTIONS":
            return float(int(self.original[name]) | GUID_OPTIONS_THRUST)
        return float(self._want[name])

    def _param_done(self, name: str) -> bool:
        """Set as wanted, as the stack echoed it (a REAL32: 0.01 comes back as 0.0099999998)."""
        want, have = self._target_value(name), self.params.get(name)
        return want is not None and have is not None and abs(have - want) <= 1e-6 * max(1.0, abs(want))

    def _on_heartbeat(self, msg, t: float, companion) -> None:
        mode = int(msg.custom_mode)
        if mode != self.mode:
            self.mode_changes.append((t, mode))
        was = self.mode
        self.mode = mode
        if companion.flying and was == GUIDED_NOGPS and mode != GUIDED_NOGPS and not self.land_requested:
            companion.mode_taken(t, mode)


class ArduPilotBoard(Board):
    """ArduCopter through :class:`ArduPilotProtocol` (module docstring)."""

    name = "ardupilot"
    modes = ("attitude",)
    # ArduCopter's EKF gives LOCAL_POSITION_NED only once it uses GPS (~43 s after its start in SITL).
    defaults = ProfileDefaults(mode="attitude", vehicle="arducopter-quad", rate_hz=200.0, transport="tcp",
                               estimate_timeout_s=180.0)  # fmt: skip
    # Its scheduler sends a quarter of the IMU samples two to a TCP read with this loop idle
    # (measured): a superseded sample there is no deadline miss, its rate loop holds the setpoint.
    bunches_samples = True

    @classmethod
    def mode_hint(cls) -> str:
        return (": ArduCopter takes the position loop's attitude target and thrust (SET_ATTITUDE_TARGET); body "
                "rates it integrates into an attitude target of its own, which did not fly (docs/ardupilot.md)")

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        o = self.opts
        self.protocol = ArduPilotProtocol(ArduPilotConfig(rate_hz=o.rate_hz), o.target_system, o.target_component)
        self.disarm_timeout_s = self.protocol.cfg.land_timeout_s

    def handle(self, msg, t: float, companion) -> bool:
        if self.protocol.handle(msg, t, companion):
            return True
        if msg.get_type() == "GPS_RAW_INT":  # the stack's own GPS: its fixes keep the GPS timeout fed
            companion.gps_message(msg, msg.time_usec * 1e-6, msg.fix_type >= 3)
            return True
        return False

    def housekeeping(self, wall_s: float, companion) -> None:
        self.protocol.tick(wall_s, self.link, self.codec)

    def arm(self, t: float) -> str | None:
        """The parameters and the mode first, then the arm (None while the stack is configured)."""
        if self.protocol.arm(self.link, self.codec, t) != "arm":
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
        """On the ground: a disarm it takes once its land detector agrees (LAND after a while)."""
        self.protocol.land()
        self.link.send(self.codec.arm(False, self.opts.target_system, self.opts.target_component, False))

    def setpoint(self, t: float, out, rates_flu, armed: bool, grounded: bool) -> None:
        """The position loop's attitude target and thrust (quaternion, rates ignored): the stack's
        own attitude loop flies it. On the ground, disarming: zero thrust and level, nothing its land
        detector could take for flight."""
        thrust = min(max(out.thrust_n / self._thrust_full, 0.0), 1.0)
        euler = out.attitude_ref_rad.tolist()
        if grounded:
            thrust, euler = 0.0, [0.0, 0.0, euler[2]]
        q = q_ned_frd_from_nwu_flu(quaternion_from_euler(*euler))
        self._answer = None
        self.link.send(self.codec.mav.set_attitude_target_encode(
            int(round(t * 1e3)) & 0xFFFFFFFF, self.opts.target_system, self.opts.target_component, RATES_IGNORE, q,
            0.0, 0.0, 0.0, thrust))  # fmt: skip

    def restore(self) -> None:
        try:
            self.protocol.restore(self.link, self.codec)  # the stack's parameters as they were
        except OSError:
            pass  # the link is gone: the report says how

    def report(self) -> dict:
        return self.protocol.report()
