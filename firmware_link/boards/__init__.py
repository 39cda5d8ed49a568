"""The boards the companion flies (:mod:`firmware_link.boards.base` says what a board is to it).

* ``board`` — the bundled plant's board (:mod:`sim.board`): HIGHRES_IMU, HIL_GPS, SCALED_PRESSURE;
  rotor commands or body rates + thrust; arming by COMMAND_LONG.
* ``px4-sim`` — PX4's simulator protocol as jMAVSim speaks it (:mod:`firmware_link.boards.px4_sim`).
* ``ardupilot`` — ArduCopter in GUIDED_NOGPS (:mod:`firmware_link.boards.ardupilot`).
* ``px4`` — PX4 in OFFBOARD, its SIH or a real vehicle (:mod:`firmware_link.boards.px4`).

The two stacks share one protocol (:mod:`firmware_link.boards.stack`).
"""

from __future__ import annotations

from firmware_link.boards.ardupilot import ArduPilotBoard
from firmware_link.boards.base import Board, BoardOptions, ProfileDefaults
from firmware_link.boards.px4 import Px4Board
from firmware_link.boards.px4_sim import Px4SimBoard

BOARDS: dict[str, type[Board]] = {"board": Board, "px4-sim": Px4SimBoard, "ardupilot": ArduPilotBoard, "px4": Px4Board}
PROFILES = tuple(BOARDS)


def board_class(profile: str) -> type[Board]:
    """The board profile named ``profile`` (a ValueError naming the known ones otherwise)."""
    try:
        return BOARDS[profile]
    except KeyError:
        raise ValueError(f"profile: {profile!r}; expected one of {', '.join(PROFILES)}") from None


__all__ = ["BOARDS", "PROFILES", "Board", "BoardOptions", "ProfileDefaults", "board_class"]
