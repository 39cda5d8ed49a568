"""What a board is to the companion: its dialect, its arming and disarming, its setpoints, and the
defaults it implies.

One class per board (:mod:`firmware_link.boards`): the bundled plant's board (:mod:`sim.board`),
PX4's simulator protocol as jMAVSim speaks it, ArduCopter. The companion's loop
(:class:`firmware_link.companion.Companion`) is the same for all of them; where a board differs it
asks the board:

* **receiving** — :meth:`Board.handle` sees every message first (a stack's parameters, its
  STATUSTEXT, its modes, a simulator's truth); :attr:`Board.bunches_samples`: its IMU samples may
  come two to a read with the loop idle (not deadline misses).
* **liveness** — :meth:`Board.heartbeat` (the companion's, 2 Hz of the wall clock) and
  :meth:`Board.housekeeping` (each pass of the loop: requests not yet answered).
* **arming** — :meth:`Board.arm` (``"sent"``: an acknowledgement will come; ``"armed"``: armed by
  the setpoints themselves; None: not yet, the board is being configured), :meth:`Board.arm_again`
  (each second without an answer; a reason to give up), :meth:`Board.arm_refused`.
* **disarming** — :meth:`Board.disarm` (``force``: stop the motors in the air), whether an
  acknowledgement confirms it (:attr:`Board.confirms_disarm`) and how long to wait for one.
* **setpoints** — :meth:`Board.setpoint` (the hot path: one frame per answered cycle),
  :meth:`Board.reanswer` (a lockstep board asked again), :meth:`Board.hold` (level, hover thrust).
* **after** — :meth:`Board.restore` (what the flight changed on the board), :meth:`Board.report`.
* **defaults** — :attr:`Board.defaults`: the airframe, sensors, timing, rate and clock the board
  implies, which a user's explicit choices override (``hil.session``).
"""

from __future__ import annotations

from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink2

from firmware_link.codec import Codec, MotorSetpoint, RateSetpoint

#: SET_ATTITUDE_TARGET type_mask: the three body rates ignored (attitude + thrust).
RATES_IGNORE = 0x07


@dataclass(frozen=True)
class ProfileDefaults:
    """What a board implies when the user names nothing else (None: the scenario's own)."""

    mode: str = "motors"  # the setpoints
    vehicle: str | None = None  # a bundled vehicle (sim/vehicles/) or a TOML path
    sensors: str | None = None  # a bundled sensor profile: what the estimator is tuned for
    timing: str | None = None  # "px4": two steps from state to effect (the loop delay the cascade is told)
    rate_hz: float | None = None
    lockstep: bool = False  # a lockstep simulator: a stall is not a sensor timeout
    transport: str = "udp"  # the bundled plant's endpoint when ``sitl`` flies this profile
    estimate_timeout_s: float | None = None  # the stack's estimate can take this long to be usable
    # What the board's truth (HIL_STATE_QUATERNION.alt) holds: "msl", mm above mean sea level (the
    # message's definition), or "local_ned", 1000 × the local NED z (jMAVSim's).
    truth_altitude: str = "msl"
    # Where our estimator's local frame starts: "scenario", the scenario's home (the bundled plant's
    # vehicle stands there); "first_fix", its first good GPS fix (a flight stack's vehicle stands
    # wherever it was powered up).
    origin: str = "scenario"
    # (lat deg, lon deg, alt m, magnetic field NED gauss) where the simulator puts its vehicle: the
    # magnetometer's reference (its declination is the estimator's heading), None: the scenario's.
    home: tuple | None = None


@dataclass(frozen=True)
class BoardOptions:
    mode: str = "motors"
    board_rate_p: tuple[float, float, float] = (20.0, 20.0, 20.0)  # the board's rate-loop P, (rad/s²)/(rad/s)
    target_system: int = 1
    target_component: int = 1
    truth_request_hz: float = 50.0  # a simulator's truth stream, asked for at this rate (0: not asked)
    rate_hz: float = 250.0  # the loop rate the companion asks a stack's streams at


class Board:
    """The bundled board's behaviour, which the others change where they differ (module docstring).

    ``model``: the vehicle as the controller knows it (its command range, thrust and inertia scale
    the setpoints); ``hover_levels``: the rotor commands that hold its weight (the level hold)."""

    name = "board"
    modes = ("motors", "rates")
    defaults = ProfileDefaults()
    bunches_samples = False
    confirms_disarm = True
    disarm_timeout_s = 2.0

    def __init__(self, link, model, hover_levels, options: BoardOptions | None = None) -> None:
        self.link = link
        self.codec: Codec = link.codec
        self.model = model
        self.opts = options or BoardOptions()
        if self.opts.mode not in self.modes:
            raise ValueError(f"mode: the {self.name} profile takes {' or '.join(self.modes)} setpoints, "
                             f"not {self.opts.mode!r}{self.mode_hint()}")  # fmt: skip
        self.mode = self.opts.mode
        self._lo, self._span = model.command_min, model.command_max - model.command_min
        self._thrust_full = 4.0 * model.thrust_max_n
        self._hover = [min(max((v - self._lo) / self._span, 0.0), 1.0) for v in hover_levels]
        self._ip = [i * p for i, p in zip(model.inertia_kg_m2, self.opts.board_rate_p)]
        self._answer: tuple | None = None  # the last setpoint (hot message name, values): sent again if asked

    @classmethod
    def mode_hint(cls) -> str:
        return ""

    # -- receiving -----------------------------------------------------------------------
    def handle(self, msg, t: float, companion) -> bool:
        """A message for the board's own protocol (True: taken here, the companion skips it)."""
        return False

    # -- liveness ------------------------------------------------------------------------
    def heartbeat(self, armed: bool) -> None:
        """The companion's HEARTBEAT (MAV_TYPE_ONBOARD_CONTROLLER)."""
        self.link.send(self.codec.mav.heartbeat_encode(mavlink2.MAV_TYPE_ONBOARD_CONTROLLER,
                                                       mavlink2.MAV_AUTOPILOT_INVALID, 0, 0,
                                                       mavlink2.MAV_STATE_ACTIVE))  # fmt: skip

    def housekeeping(self, wall_s: float, companion) -> None:
        """Each pass of the loop (requests not yet answered)."""

    def streams_settled(self) -> bool:
        """Its IMU stream at the rate it will keep (False: still asked for; its rate not yet judged)."""
        return True

    # -- arming --------------------------------------------------------------------------
    def arm(self, t: float) -> str | None:
        self.link.send(self.codec.arm(True, self.opts.target_system, self.opts.target_component))
        return "sent"

    def arm_again(self, t: float) -> str | None:
        """No answer for a second: ask again (a reason to give up instead: the flight ends)."""
        self.arm(t)
        return None

    def arm_refused(self) -> bool:
        """The board refused the arm: True if that is final (else it is asked again each second)."""
        return True

    def disarm(self, force: bool) -> None:
        """``force``: the motors stop wherever the vehicle is (an unrecovered upset, the fence, a kill)."""
        self.link.send(self.codec.arm(False, self.opts.target_system, self.opts.target_component, force))

    # -- setpoints -----------------------------------------------------------------------
    def setpoint(self, t: float, out, rates_flu, armed: bool, grounded: bool) -> None:
        """The cascade's output as the board takes it, stamped with the IMU sample's time ``t``.
        ``armed``: the companion holds the board armed; ``grounded``: landed, disarming."""
        if self.mode == "motors":
            lo, span = self._lo, self._span
            u = [(v - lo) / span for v in out.levels.tolist()]  # (NaN passes, as min/max would pass it)
            c = [0.0 if x < 0.0 else 1.0 if x > 1.0 else x for x in u]
            self._answer = ("HIL_ACTUATOR_CONTROLS", Codec.motors_flat(t, c, armed, True))
        else:
            # The board's rate loop Γ = I P (ω_cmd − ω): the rate at which it produces the moment the
            # attitude law asked for is ω̂ + Γ/(I P) (sim.board; PX4's works alike, normalised).
            m, ip = out.moments_nm, self._ip
            w = [rates_flu[i] + m[i] / ip[i] for i in range(3)]
            thrust = min(max(out.thrust_n / self._thrust_full, 0.0), 1.0)
            self._answer = ("SET_ATTITUDE_TARGET", Codec.rates_flat(t, (w[0], -w[1], -w[2]), thrust,
                                                                    self.opts.target_system,
                                                                    self.opts.target_component))  # fmt: skip
        self.link.send_hot(*self._answer)

    def reanswer(self) -> bool:
        """The last setpoint again (a lockstep board sent the same sample again: ours was lost or late)."""
        if self._answer is None:
            return False
        self.link.send_hot(*self._answer)
        return True

    def hold(self, t: float, armed: bool) -> None:
        """Level: zero rates at 90 % of the hover thrust, or the hover rotor commands."""
        if self.mode == "motors":
            self.link.send(self.codec.motors(MotorSetpoint(t, tuple(self._hover), armed, True)))
        else:
            thrust = 0.9 * self.model.weight_n / self._thrust_full
            self.link.send(self.codec.rates(RateSetpoint(t, (0.0, 0.0, 0.0), thrust), self.opts.target_system,
                                            self.opts.target_component))  # fmt: skip

    # -- after ---------------------------------------------------------------------------
    def restore(self) -> None:
        """Put back what the flight changed on the board (once, at the end)."""

    def report(self) -> dict | None:
        return None
