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

from pymavlink.dialects.v20 import ardupilotmega as apm

from controller.frames import quaternion_from_euler
from firmware_link.boards.base import RATES_IGNORE, ProfileDefaults
from firmware_link.boards.stack import StackBoard, StackConfig, StackProtocol
from firmware_link.codec import q_ned_frd_from_nwu_flu

M = apm
GUIDED_NOGPS = 20
LAND = 9
#: GUID_OPTIONS bit 3: SET_ATTITUDE_TARGET's thrust is a thrust (0..1 of full), not a climb rate.
GUID_OPTIONS_THRUST = 8
#: ArduCopter's flight modes by number (its custom_mode), for the report and ``mode_taken``.
MODE_NAMES = {0: "STABILIZE", 2: "ALT_HOLD", 3: "AUTO", 4: "GUIDED", 5: "LOITER", 6: "RTL", 9: "LAND",
              16: "POSHOLD", 17: "BRAKE", 20: "GUIDED_NOGPS", 21: "SMART_RTL"}  # fmt: skip

#: The IMU and estimate streams at 200 Hz, half ArduCopter's 400 Hz loop, so that samples come
#: evenly (250 Hz, its most, comes 2.5 and 5 ms apart by turns); SIM_STATE: a simulator only.
ArduPilotConfig = StackConfig


#: ArduPilot SITL's home (CMAC, Canberra, as hil.ardupilot_sitl starts it) and the field there (WMM,
#: about 11.7° east of north, 66° up): our estimator's magnetometer reference (its heading) when it
#: flies SITL. With the scenario's default (Zurich's, 4° east) `--state own` headed 8° off: the
#: magnetometer gated half the time and the hover limit-cycled (±22°, measured). A real vehicle
#: elsewhere: set the scenario's [home] mag_field_ned_gauss.
SITL_HOME = (-35.363261, 149.165230, 584.0, (0.230, 0.0477, -0.519))
class ArduPilotProtocol(StackProtocol):
    """ArduCopter's side of a flight (module docstring): GUIDED_NOGPS, GUID_OPTIONS, SIM_STATE."""

    name = "ardupilot"
    truth_message = "SIM_STATE"
    flight_mode = GUIDED_NOGPS
    land_mode = LAND
    flight_parameters = {"GUID_OPTIONS": None}

    def mode_name(self, mode: int | None) -> str:
        return "none" if mode is None else MODE_NAMES.get(mode, str(mode))

    def param_type(self, name: str) -> int:
        return M.MAV_PARAM_TYPE_INT32 if name == "GUID_OPTIONS" else M.MAV_PARAM_TYPE_REAL32

    def _flight_value(self, name: str, original: float) -> float:
        return float(int(original) | GUID_OPTIONS_THRUST)  # GUID_OPTIONS: its other bits kept

    def truth(self, msg, t: float, companion) -> None:
        companion.truth.sim_state(msg, t)


class ArduPilotBoard(StackBoard):
    """ArduCopter through :class:`ArduPilotProtocol` (module docstring)."""

    name = "ardupilot"
    modes = ("attitude",)
    # ArduCopter's EKF gives LOCAL_POSITION_NED only once it uses GPS (~43 s after its start in SITL).
    defaults = ProfileDefaults(mode="attitude", vehicle="arducopter-quad", rate_hz=200.0, transport="tcp",
                               estimate_timeout_s=180.0, origin="first_fix", home=SITL_HOME)  # fmt: skip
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
