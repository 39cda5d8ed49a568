"""The board's IMU stream as the companion sees it: its stamps, its rate and its silences.

The IMU sample paces the loop (one cycle each) and its stamp is the flight's clock, so the stamp is
checked before anything is made of it:

* **increasing** — a stamp not after the last accepted one is refused (``IMU.time_not_increasing``);
  the same stamp again from a lockstep board is its repeat (our answer lost or late).
* **no jump** — a stamp ahead of the wall clock since the last accepted sample by more than
  ``IMU_JUMP_LIMIT_S`` (plus the time this process itself did not run, :meth:`ImuStream.stalled`)
  is refused (``IMU.time_jump``): a forged or corrupt stamp, never adopted, not even as a steady
  stream — without signing it cannot be told from the board's, and following it would hand the
  clock to its sender; a board whose clock really jumps is lost (imu_timeout, board_lost).
* **the rate** — measured over the first ``RATE_SAMPLES`` intervals by the mean period without the
  gaps of lost samples (over 1.5 medians): a stack streaming at 250 Hz from a 400 Hz loop sends
  2.5 and 5 ms apart by turns, and the median said 200 Hz; with 20 % lost, the plain mean did.
* **silences** (real time) — no sample for ``imu_timeout_s``: holding; one that ends before
  ``imu_gap_fail_s`` is a gap ridden through (``imu_gap``, a notice with its length: a loaded machine
  stalls both processes for tens of ms now and then — measured, 4 gaps of 50-83 ms in an hour's
  soak); one that reaches it is ``imu_timeout``, then ``imu_recovered`` if samples return.
"""

from __future__ import annotations

import math

#: s. An IMU stamp may run ahead of the wall clock since the last accepted sample by this much (a
#: lockstep plant gains one period a cycle on the wall clock, far less than this).
IMU_JUMP_LIMIT_S = 0.5
#: The IMU intervals measured before the rate is judged.
RATE_SAMPLES = 20
#: A measured rate within this share of the configured one is the configured one.
RATE_TOLERANCE = 0.1


class ImuStream:
    """One flight's IMU stream (module docstring). Times: ``t`` the samples' (s), ``wall`` the
    companion's perf_counter (s)."""

    def __init__(self) -> None:
        self.last_t = -math.inf
        self.last_wall: float | None = None
        self.first_t: float | None = None
        self._stall_credit_s = 0.0
        self._periods: list[float] = []
        self._measured = False
        self._timed_out = self._failed = False
        self._gap_from_wall = 0.0
        self.rate: float | None = None  # set by take(): the board's rate, once, if it is another
        self.ended: tuple[str, str | None] | None = None  # set by take(): a silence's end

    def take(self, t: float, wall: float, rate_hz: float) -> str:
        """A sample stamped ``t``, read at ``wall``: ``"ok"`` (the newest sample now), ``"repeat"``
        (the last stamp again), ``"old"`` or ``"jump"`` (refused). An accepted one may leave
        :attr:`rate` (the rate the board streams at, once, if it is not ``rate_hz``) and
        :attr:`ended` (the end of a silence: a ``(notice, detail)`` pair) for the caller."""
        last = self.last_t
        if t <= last:
            return "repeat" if t == last else "old"
        if self.last_wall is not None:
            ahead = t - last - (wall - self.last_wall)
            if ahead > IMU_JUMP_LIMIT_S:
                if ahead > IMU_JUMP_LIMIT_S + self._stall_credit_s:
                    return "jump"
                self._stall_credit_s = 0.0  # the time this process itself did not run
        self.rate = self._measure(t, rate_hz) if not self._measured and self.first_t is not None else None
        self.last_t, self.last_wall = t, wall
        if self.first_t is None:
            self.first_t = t
        self.ended = self._end_of_silence(wall) if self._timed_out else None
        return "ok"

    def remeasure(self) -> None:
        """Measure the rate again from the next samples (the board was still settling its streams)."""
        self._periods, self._measured = [], False

    def _measure(self, t: float, rate_hz: float) -> float | None:
        self._periods.append(t - self.last_t)
        if len(self._periods) < RATE_SAMPLES:
            return None
        self._measured = True
        median = sorted(self._periods)[len(self._periods) // 2]
        kept = [p for p in self._periods if p <= 1.5 * median]
        measured = len(kept) / sum(kept)
        return None if abs(measured / rate_hz - 1.0) <= RATE_TOLERANCE else measured

    def _end_of_silence(self, wall: float) -> tuple[str, str | None]:
        self._timed_out = False
        if self._failed:
            self._failed = False
            return "imu_recovered", None
        return "imu_gap", f"{1e3 * (wall - self._gap_from_wall):.0f} ms without an IMU sample, held level"

    def stalled(self, seconds: float) -> None:
        """This process did not run for ``seconds``: the board's samples over that time are not a
        forged jump, and the silence was ours, not the board's."""
        self._stall_credit_s += seconds
        if self.last_wall is not None:
            self.last_wall += seconds

    def silence(self, now: float, timeout_s: float, fail_s: float) -> tuple[float, bool]:
        """(s without a sample, True the first time it passes ``fail_s``); 0 before the first."""
        silent = now - self.last_wall if self.last_wall is not None else 0.0
        if silent <= timeout_s:
            return silent, False
        if not self._timed_out:
            self._timed_out, self._gap_from_wall = True, self.last_wall
        if silent > fail_s and not self._failed:
            self._failed = True
            return silent, True
        return silent, False
