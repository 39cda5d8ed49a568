"""The flight phases' words and what a phase tells the cascade each period (:mod:`controller.phases`
is the state machine that moves between them)."""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

from controller.reference import ReferenceSample


class Phase(StrEnum):
    """The flight phases, by the words the reports and STATUSTEXT use (a phase *is* its word:
    ``Phase.MISSION == "mission"``). Their order is the record's phase index."""

    WAIT_ESTIMATE = "wait_estimate"
    ARMING = "arming"
    SPOOL_UP = "spool_up"
    TAKEOFF = "takeoff"
    MISSION = "mission"
    HOLD = "hold"
    RETURN = "return"
    LANDING = "landing"
    LANDED = "landed"
    DISARMED = "disarmed"
    RECOVER = "recover"


PHASES = tuple(p.value for p in Phase)
#: The phases in which the vehicle flies a reference in the air (the fence and the upset watch them).
FLYING_PHASES = (Phase.MISSION, Phase.HOLD, Phase.RETURN, Phase.LANDING)
#: The phases before the take-off.
GROUND_PHASES = (Phase.WAIT_ESTIMATE, Phase.ARMING, Phase.SPOOL_UP)


@dataclass(slots=True)
class PhaseCommand:
    """What the cascade is to do this period (built each period, read, dropped: not frozen, which
    costs a microsecond more to build)."""

    phase: Phase
    reference: ReferenceSample
    fly: bool  # run the laws on ``reference``; False: ``thrust_n`` with zero moments, laws reset
    thrust_n: float = 0.0
    mission_time_s: float | None = None
    mission_reference: ReferenceSample | None = None  # in the mission: its own (raw) reference, before the governor
    recover: bool = False  # level the vehicle first (the cascade's recovery), ``reference`` unused


@dataclass
class Upset:
    """One recovery: its start and end (s), the largest tilt (deg), whether at arming (expected)."""

    start_s: float
    tilt_deg: float
    at_arming: bool
    end_s: float | None = None
    resumed: str = ""

    def summary(self) -> dict:
        return {"start_s": self.start_s, "end_s": self.end_s, "tilt_deg": self.tilt_deg, "at_arming": self.at_arming,
                "duration_s": None if self.end_s is None else self.end_s - self.start_s, "resumed": self.resumed}
