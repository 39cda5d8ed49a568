"""The geofence, like PX4's ``GF_MAX_HOR_DIST``/``GF_MAX_VER_DIST`` around the mission: the smallest
box holding the mission's reference positions (and where the vehicle armed), and how far outside it
the vehicle is. Below the box is the ground's, not the fence's. What a breach does is the phases'
(:meth:`controller.phases.FlightDirector._watch_fence`)."""

from __future__ import annotations


def mission_box(mission, duration_s: float, samples: int = 2000) -> tuple[list[float], list[float]]:
    """The smallest box (world frame, m) holding the mission's reference positions over its
    duration, sampled at ``samples`` points (and its start and end): the geofence's core."""
    n = max(int(samples), 2)
    pts = [mission.sample(duration_s * k / (n - 1)).position_m for k in range(n)]
    return [min(q[i] for q in pts) for i in range(3)], [max(q[i] for q in pts) for i in range(3)]


class Geofence:
    """The mission's box (world frame, m), grown to hold ``include``-d points."""

    def __init__(self, mission, duration_s: float) -> None:
        self.lo, self.hi = mission_box(mission, duration_s)

    def include(self, p) -> None:
        self.lo = [min(a, b) for a, b in zip(self.lo, p)]
        self.hi = [max(a, b) for a, b in zip(self.hi, p)]

    def outside_m(self, p) -> float:
        """How far ``p`` is outside the box, horizontally or above it (0 inside)."""
        lo, hi = self.lo, self.hi
        return max(lo[0] - p[0], p[0] - hi[0], lo[1] - p[1], p[1] - hi[1], p[2] - hi[2], 0.0)
