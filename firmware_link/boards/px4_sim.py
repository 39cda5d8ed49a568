"""PX4's simulator protocol, as jMAVSim speaks it (``--profile px4-sim``).

The simulator is the TCP server (port 4560); the companion takes the autopilot's place: it sends
HEARTBEAT, receives HIL_SENSOR (IMU and barometer in one message) and HIL_GPS, and answers each
sensor step with HIL_ACTUATOR_CONTROLS, whose mode's armed bit *is* the arm (no command, no
acknowledgement: the disarm is the first setpoint without it). In lockstep the simulator steps only
after the answer to the previous step. Its truth, HIL_STATE_QUATERNION, comes when asked for
(MAV_CMD_SET_MESSAGE_INTERVAL, as jMAVSim takes it): asked at every heartbeat until it comes.

What jMAVSim implies, and so what this profile brings unless the user names others
(:attr:`Px4SimBoard.defaults`): its default quadrotor (``sim/vehicles/jmavsim-quad.toml``, from its
``Simulator.buildMulticopter``), its sensors (``sim/sensor_profiles/jmavsim.toml``: a GPS 200 ms
late, stamped when sent, no fix for the first 9.5 s), PX4's two-step timing, 250 Hz, lockstep —
and its truth's altitude: ``alt`` is 1000 × its local NED z, not mm above mean sea level. Flown
with the README's defaults instead (the paper's vehicle, 1 kHz, ideal timing) it flipped within a
second of lift-off (63-96°, measured): the controller was told of another vehicle and loop.
"""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import common as mavlink2

from firmware_link.boards.base import Board, ProfileDefaults
from firmware_link.codec import ARMED_FLAG


class Px4SimBoard(Board):
    name = "px4-sim"
    modes = ("motors",)
    defaults = ProfileDefaults(mode="motors", vehicle="jmavsim-quad", sensors="jmavsim", timing="px4", rate_hz=250.0,
                               lockstep=True, transport="tcp", truth_altitude="local_ned")  # fmt: skip
    confirms_disarm = False
    #: s of wall time between two requests of the truth stream.
    TRUTH_ASK_S = 0.5

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self._next_ask_wall = 0.0

    @classmethod
    def mode_hint(cls) -> str:
        return " (PX4's simulator protocol carries HIL_ACTUATOR_CONTROLS)"

    def heartbeat(self, armed: bool) -> None:
        """With the armed bit while the companion holds it armed (jMAVSim drops a peer silent for 3 s)."""
        self.link.send(self.codec.mav.heartbeat_encode(mavlink2.MAV_TYPE_ONBOARD_CONTROLLER,
                                                       mavlink2.MAV_AUTOPILOT_INVALID, ARMED_FLAG if armed else 0, 0,
                                                       mavlink2.MAV_STATE_ACTIVE))  # fmt: skip

    def housekeeping(self, wall_s: float, companion) -> None:
        """The truth stream, asked for once the simulator steps (a lockstep one takes nothing before
        its first sensor step), again every TRUTH_ASK_S until it comes (a request may be lost)."""
        hz = self.opts.truth_request_hz
        stepping = math.isfinite(companion.last_imu_t)
        if hz > 0 and stepping and companion.truth.samples == 0 and wall_s >= self._next_ask_wall:
            self._next_ask_wall = wall_s + self.TRUTH_ASK_S
            msg_id = float(mavlink2.MAVLINK_MSG_ID_HIL_STATE_QUATERNION)
            self.link.send(self.codec.mav.command_long_encode(
                self.opts.target_system, self.opts.target_component, mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                msg_id, 1e6 / hz, 0.0, 0.0, 0.0, 0.0, 0.0))  # fmt: skip

    def arm(self, t: float) -> str | None:
        return "armed"  # the next setpoint carries the armed bit

    def disarm(self, force: bool) -> None:
        """Nothing to send: the next setpoint goes without the armed bit."""
