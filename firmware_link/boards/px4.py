"""PX4 as the board: ``ftfosmc fly --autopilot px4 --connect udpin:0.0.0.0:14540``.

The protocol common to the stacks (:mod:`firmware_link.boards.stack`: streams by
SET_MESSAGE_INTERVAL, parameters read, set and put back, the mode watched) with PX4's own:

* **Mode**: setpoints are obeyed only in OFFBOARD (HEARTBEAT custom_mode: main mode 6 in bits
  16–23). PX4 refuses OFFBOARD unless setpoints already stream (above 2 Hz, within
  ``COM_OF_LOSS_T``): the companion sends one every cycle from its first IMU sample, level at zero
  thrust on the ground, and asks for OFFBOARD (MAV_CMD_DO_SET_MODE, main mode 6) only then.
  ``COM_OF_LOSS_T`` is read and reported; the loop's deadline (one IMU period) is far inside it.
* **Setpoints**: SET_ATTITUDE_TARGET. ``--mode rates`` (the default): body rates + thrust, the
  attitude ignored (type_mask 128), so that the paper's attitude law is what flies and PX4's rate
  controller closes only the innermost loop. Its rate loop makes the normalised torque
  ``K (P e + I ∫e + D ė)`` per axis, which the control allocator turns into rotor commands; for a
  symmetric quad-X a unit roll/pitch torque moves each rotor by ±1/√2 of full and a unit yaw
  torque by ±1 (PX4's normalisation: roll and pitch columns to √(N/2) norm, yaw to 1), so a unit
  torque is ``2 a T_max`` N·m about x and y and ``4 k_yaw T_max`` about z (``a`` the arm, ``T_max``
  one rotor's full thrust, from the vehicle file). The attitude law's moment Γ is then sent as
  the rate ``ω̂ + Γ / (I P_eff)``, ``P_eff = K P · unit / I``, with K and P read from the stack
  (``MC_ROLLRATE_P/K`` …) before arming — the bundled board's interface, PX4's numbers.
  ``--mode attitude``: the position loop's attitude target + thrust, PX4's attitude loop flying it.
  Thrust: the collective over the vehicle's full (PX4 maps it linearly to the rotors, SIH's
  rotors are linear in their command).
* **Arming**: MAV_CMD_COMPONENT_ARM_DISARM once OFFBOARD is confirmed; a refusal (its preflight
  checks, said in STATUSTEXT) asked again each second up to ``arm_retry_s``.
* **Landing**: zero thrust, level; a disarm asked for until its land detector agrees, AUTO.LAND
  after a while. **Taken away**: any other mode in flight (its RC, its failsafe, a ground
  station) is ``mode_taken`` with the mode's name; the companion stops commanding at once.
* **Truth** (SIH, evaluation only): HIL_STATE_QUATERNION, asked for on the same link.
"""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import common as mavlink2

from controller.frames import quaternion_from_euler
from firmware_link.boards.base import RATES_IGNORE, ProfileDefaults
from firmware_link.boards.stack import StackBoard, StackConfig, StackProtocol
from firmware_link.codec import q_ned_frd_from_nwu_flu

M = mavlink2
#: SET_ATTITUDE_TARGET type_mask: the attitude ignored (body rates + thrust).
ATTITUDE_IGNORE = 0x80
MAIN_MODES = {1: "MANUAL", 2: "ALTCTL", 3: "POSCTL", 4: "AUTO", 5: "ACRO", 6: "OFFBOARD", 7: "STABILIZED",
              8: "RATTITUDE"}  # fmt: skip
AUTO_SUB_MODES = {1: "READY", 2: "TAKEOFF", 3: "LOITER", 4: "MISSION", 5: "RTL", 6: "LAND", 8: "FOLLOW_TARGET",
                  9: "PRECLAND"}  # fmt: skip


def custom_mode(main: int, sub: int = 0) -> int:
    """PX4's HEARTBEAT custom_mode for a main mode and sub mode."""
    return (main << 16) | (sub << 24)


OFFBOARD = custom_mode(6)
AUTO_LAND = custom_mode(4, 6)
RATE_INTEGRATORS = tuple(f"MC_{axis}RATE_I" for axis in ("ROLL", "PITCH", "YAW"))
RATE_GAINS = tuple(f"MC_{axis}RATE_{g}" for axis in ("ROLL", "PITCH", "YAW") for g in ("P", "K"))


class Px4Protocol(StackProtocol):
    """PX4's side of a flight (module docstring): OFFBOARD, its rate gains, SIH's truth."""

    name = "px4"
    truth_message = "HIL_STATE_QUATERNION"
    flight_mode = OFFBOARD
    land_mode = AUTO_LAND
    read_only = (*RATE_GAINS, "COM_OF_LOSS_T")

    def mode_of(self, heartbeat) -> int:
        return int(heartbeat.custom_mode) & 0xFFFF0000

    def mode_name(self, mode: int | None) -> str:
        if mode is None:
            return "none"
        main, sub = (mode >> 16) & 0xFF, (mode >> 24) & 0xFF
        name = MAIN_MODES.get(main, f"main {main}")
        if main == 4:
            name += "." + AUTO_SUB_MODES.get(sub, f"sub {sub}")
        return name

    def set_mode_args(self, mode: int) -> tuple[float, float, float]:
        return float(M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float((mode >> 16) & 0xFF), float((mode >> 24) & 0xFF)

    def truth(self, msg, t: float, companion) -> None:
        companion.truth.hil_state(msg)

    def rate_gain(self, axis: int) -> float | None:
        """K·P of the stack's rate loop about ``axis`` (0 roll, 1 pitch, 2 yaw), once read."""
        name = ("ROLL", "PITCH", "YAW")[axis]
        p, k = self.params.get(f"MC_{name}RATE_P"), self.params.get(f"MC_{name}RATE_K")
        return None if p is None or k is None else p * k


def unit_torque_nm(model) -> tuple[float, float, float]:
    """The moment (N·m) of a unit normalised torque of PX4's allocator on a symmetric quad-X
    (module docstring): ``2 a T_max`` about x and y, ``4 k_yaw T_max`` about z."""
    t_max, arm = model.thrust_max_n, model.arm_length_m
    return 2.0 * arm * t_max, 2.0 * arm * t_max, 4.0 * model.yaw_moment_per_thrust_m * t_max


class Px4Board(StackBoard):
    """PX4 through :class:`Px4Protocol` (module docstring)."""

    name = "px4"
    modes = ("rates", "attitude")
    forces_disarm = True
    # PX4's SIH quadrotor and sensors (sim/vehicles/px4-sih-quadx.toml, sim/sensor_profiles/px4-sih.toml);
    # its EKF2 gives a local position within seconds of its start in SIH; its IMU granted at 250 Hz.
    defaults = ProfileDefaults(mode="rates", vehicle="px4-sih-quadx", sensors="px4-sih", rate_hz=250.0,
                               transport="udp", estimate_timeout_s=60.0, origin="first_fix")  # fmt: skip

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        o = self.opts
        # rates: the rate loop's integrators off for the flight (put back after): the attitude law is the
        # whole attitude loop, PX4's rate loop only makes the moment it asks for (docs/px4.md measures both).
        flight = dict.fromkeys(RATE_INTEGRATORS, 0.0) if o.mode == "rates" else {}
        self.protocol = Px4Protocol(StackConfig(rate_hz=o.rate_hz, parameters=flight), o.target_system,
                                    o.target_component)  # fmt: skip
        self._unit = unit_torque_nm(self.model)
        self._ip_read = False

    def housekeeping(self, wall_s: float, companion) -> None:
        super().housekeeping(wall_s, companion)
        if not self._ip_read and self.protocol.configured:
            self._take_rate_gains()

    def _take_rate_gains(self) -> None:
        """I·P_eff per axis from the stack's K·P and the vehicle (module docstring): the moment one
        rad/s of rate error makes, N·m/(rad/s)."""
        kp = [self.protocol.rate_gain(i) for i in range(3)]
        if any(g is None or not math.isfinite(g) or g <= 0.0 for g in kp):
            return
        self._ip = [g * u for g, u in zip(kp, self._unit)]
        self._ip_read = True

    def ready_to_arm(self) -> bool:
        """The rate gains read (the rates interface's scale), OFFBOARD confirmed by the protocol."""
        return self._ip_read

    def setpoint(self, t: float, out, rates_flu, armed: bool, grounded: bool) -> None:
        """Body rates + thrust (``rates``) or the attitude target + thrust (``attitude``); before
        arming and on the ground, level at zero thrust (what keeps OFFBOARD available)."""
        thrust = min(max(out.thrust_n / self._thrust_full, 0.0), 1.0)
        ts, tc = self.opts.target_system, self.opts.target_component
        stamp = int(round(t * 1e3)) & 0xFFFFFFFF
        if grounded or not armed:
            self.link.send(self.codec.mav.set_attitude_target_encode(
                stamp, ts, tc, ATTITUDE_IGNORE, (1.0, 0.0, 0.0, 0.0), 0.0, 0.0, 0.0, 0.0))  # fmt: skip
            return
        if self.mode == "rates":
            m, ip = out.moments_nm, self._ip
            w = [rates_flu[i] + m[i] / ip[i] for i in range(3)]
            self.link.send(self.codec.mav.set_attitude_target_encode(
                stamp, ts, tc, ATTITUDE_IGNORE, (1.0, 0.0, 0.0, 0.0), w[0], -w[1], -w[2], thrust))  # fmt: skip
            return
        q = q_ned_frd_from_nwu_flu(quaternion_from_euler(*out.attitude_ref_rad.tolist()))
        self.link.send(self.codec.mav.set_attitude_target_encode(stamp, ts, tc, RATES_IGNORE, q, 0.0, 0.0, 0.0,
                                                                 thrust))  # fmt: skip

    def hold(self, t: float, armed: bool) -> None:
        """Level at 90 % of the hover thrust (zero rates)."""
        thrust = 0.9 * self.model.weight_n / self._thrust_full
        self.link.send(self.codec.mav.set_attitude_target_encode(
            int(round(t * 1e3)) & 0xFFFFFFFF, self.opts.target_system, self.opts.target_component, ATTITUDE_IGNORE,
            (1.0, 0.0, 0.0, 0.0), 0.0, 0.0, 0.0, thrust))  # fmt: skip

    def report(self) -> dict:
        rep = super().report()
        rep["rate_loop_moment_per_rad_s"] = list(self._ip) if self._ip_read else None
        return rep
