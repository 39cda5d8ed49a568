"""What the companion's loop keeps of a flight: its timing and its per-cycle record.

Both on disk as they grow (:class:`firmware_link.rowlog.RowLog`: bounded memory over any
flight), read once after it.

* :class:`LoopStats` — the wall time each IMU sample was read, and per answered cycle its time
  (read → setpoint out), latency (from the datagram's read) and busy time (the whole cycle, the
  work after the setpoint included), in seconds; deadline misses counted as they happen.
* :class:`TruthLog` — a simulator's truth, as it came (evaluation only).
* :class:`CycleRecord` — per answered cycle the columns of :data:`RECORD_COLUMNS`: the references
  (the governed one the laws flew, the mission's own), the cascade's output, the estimate, the
  phase (an index into :data:`controller.phases.PHASES`).
"""

from __future__ import annotations

import math

import numpy as np

from controller.phase_types import PHASES
from firmware_link.rowlog import RowLog

#: The per-cycle record's columns (name, width).
RECORD_COLUMNS = (("t", 1), ("position_ref", 3), ("mission_ref", 3), ("attitude_ref", 3), ("inputs", 4),
                  ("levels", 4), ("sliding", 6), ("est_position", 3), ("est_velocity", 3), ("est_euler", 3),
                  ("est_quaternion", 4), ("phase", 1))  # fmt: skip
RECORD_WIDTH = sum(w for _, w in RECORD_COLUMNS)
PHASE_INDEX = {p: float(i) for i, p in enumerate(PHASES)}


class LoopStats:
    """The loop's timing (module docstring)."""

    def __init__(self) -> None:
        self.arrival = RowLog(1)
        self.timing = RowLog(3)  # cycle_s, latency_s, busy_s
        self.deadline_misses = 0

    def close(self) -> None:
        self.arrival.close()
        self.timing.close()

    def as_dict(self, period_s: float) -> dict:
        tm = self.timing.array() * 1e6
        cyc, lat, busy = tm[:, 0], tm[:, 1], tm[:, 2]
        arrival = self.arrival.array()[:, 0]
        gaps = np.diff(arrival) * 1e6 if len(arrival) > 1 else np.zeros(0)

        def pct(a, q):
            return float(np.percentile(a, q)) if len(a) else None

        return {
            "cycles": int(len(cyc)),
            "deadline_us": period_s * 1e6,
            "deadline_misses": int(np.sum(lat > period_s * 1e6)),
            "cycle_us_p50": pct(cyc, 50),
            "cycle_us_p99": pct(cyc, 99),
            "cycle_us_max": float(cyc.max()) if len(cyc) else None,
            "busy_us_p50": pct(busy, 50),
            "busy_us_p99": pct(busy, 99),
            "latency_us_p50": pct(lat, 50),
            "latency_us_p99": pct(lat, 99),
            "latency_us_max": float(lat.max()) if len(lat) else None,
            "imu_interval_us_p50": pct(gaps, 50),
            "imu_interval_us_p99": pct(gaps, 99),
            "imu_interval_us_max": float(gaps.max()) if len(gaps) else None,
            "jitter_us_std": float(np.std(gaps)) if len(gaps) else None,
        }


class CycleRecord:
    """The per-cycle record (module docstring): :meth:`append` a cycle, :meth:`columns` after."""

    def __init__(self) -> None:
        self.rows = RowLog(RECORD_WIDTH)

    def __len__(self) -> int:
        return len(self.rows)

    def __getitem__(self, k):
        return self.rows[k]

    def append(self, t: float, cmd, out, state, q) -> None:
        """One cycle: the phases' command, the cascade's output, the estimate and its quaternion."""
        ref = cmd.reference.position_m
        mission = cmd.mission_reference.position_m if cmd.mission_reference is not None else ref
        self.rows.append((t, *ref, *mission, *out.attitude_ref_rad.tolist(), out.thrust_n, *out.moments_nm.tolist(),
                          *out.levels.tolist(), *out.sliding.tolist(), *state.position_m, *state.velocity_m_s,
                          *state.euler_rad, *q, PHASE_INDEX[cmd.phase]))  # fmt: skip

    def columns(self) -> dict:
        a = self.rows.array()
        out, col = {}, 0
        for name, width in RECORD_COLUMNS:
            out[name] = a[:, col] if width == 1 else a[:, col : col + width]
            col += width
        return out

    def close(self) -> None:
        self.rows.close()


class TruthLog:
    """A simulator's truth as the board sent it (evaluation only: never the estimator's), rows of
    ``(t s, lat deg, lon deg, alt m as the board's convention has it, q w x y z NED/FRD)``."""

    def __init__(self) -> None:
        self.rows = RowLog(8)
        self.samples = 0

    def hil_state(self, msg) -> None:
        """HIL_STATE_QUATERNION (the bundled board's, a PX4 simulator's)."""
        self.samples += 1
        q = tuple(msg.attitude_quaternion)
        if all(math.isfinite(v) for v in q):
            self.rows.append((msg.time_usec * 1e-6, msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3, *q))

    def sim_state(self, msg, t: float) -> None:
        """SIM_STATE (ArduPilot's SITL), stamped with the newest IMU time ``t``."""
        q = (msg.q1, msg.q2, msg.q3, msg.q4)
        if math.isfinite(t) and all(math.isfinite(v) for v in q):
            self.samples += 1
            lat = msg.lat_int * 1e-7 if msg.lat_int else msg.lat
            lon = msg.lon_int * 1e-7 if msg.lon_int else msg.lon
            self.rows.append((t, lat, lon, msg.alt, *q))

    def close(self) -> None:
        self.rows.close()
