"""The companion's state machine with the board: heard, armed, disarmed — each as the board says it.

The flight's own phases are the core's (:mod:`controller.phases`); these are the link's, the
second state machine of a flight (docs/architecture.md), every transition logged with its reason::

    connecting → ready → arming → flying → disarming → done
                    ↘ (refused on the ground, estimate not ready)  ↘ (board lost, failsafe, mode taken)

* ``connecting`` → ``ready``: the board's first HEARTBEAT (or a simulator's first sensor step).
* ``ready`` → ``arming``: the core wants the arm (:attr:`controller.flight.FlightCore.wants_armed`)
  and the board was asked (:meth:`firmware_link.boards.Board.arm`); → ``flying`` at once for a
  board armed by the setpoints themselves (PX4's simulator protocol). Asked again each second; a
  board's refusal, or its reason to give up (a stack's pre-arm words after its retry time), ends
  the flight on the ground (``arm_denied``).
* ``arming`` → ``flying``: the board's acknowledgement.
* ``flying`` → ``disarming``: the core is landed (or cut); the disarm asked (with force for a cut),
  again every ``DISARM_RESEND_S`` of wall time.
* ``disarming`` → ``done``: the board acknowledged it, or its HEARTBEAT says disarmed — only then
  is the flight's last phase ``disarmed``. Refused or unanswered for the board's
  ``disarm_timeout_s``: ``disarm_refused`` / ``disarm_unacknowledged``, never ``disarmed``.

A flight the companion *ends* (an arm denied, the board's failsafe taken over, a stack's mode taken
away) goes to ``done``; a board *lost* (its silence, a closed connection, an abort) stops the loop
with the phase it was in — the report's outcome says where it was lost (``flying``, …).
"""

from __future__ import annotations

import time
from enum import StrEnum

#: s of wall time: a disarm is sent again this often until the board confirms it.
DISARM_RESEND_S = 0.25
#: s of the board's clock between two asks of an unanswered arm.
ARM_RESEND_S = 1.0


class LinkPhase(StrEnum):
    CONNECTING = "connecting"  # no board heard yet
    READY = "ready"  # the board heard; on the ground
    ARMING = "arming"  # the arm asked, not yet confirmed
    FLYING = "flying"  # armed: the setpoints fly the vehicle
    DISARMING = "disarming"  # landed: the disarm asked, not yet confirmed
    DONE = "done"


# Read each cycle, as module globals: a member read through its Enum class costs ~100 ns in
# CPython 3.11, a global ~20 (controller.phases says the same of the flight's phases).
_FLYING, _ARMING, _DISARMING = LinkPhase.FLYING, LinkPhase.ARMING, LinkPhase.DISARMING


class LinkPhases:
    """The link's phases for one flight of ``core`` through ``board`` (module docstring). Times:
    ``t`` the IMU's (s), the log's and the disarm's the wall clock's (``clock``, s)."""

    def __init__(self, board, core, clock=time.perf_counter) -> None:
        self.board, self.core, self.clock = board, core, clock
        self.phase = LinkPhase.CONNECTING
        self.log: list[tuple[float, str, str]] = []  # (wall s since start, phase, why)
        self.start_wall = clock()
        self.armed_at_s: float | None = None  # when the arm was first asked (IMU time)
        self.disarmed_at_s: float | None = None  # when the disarm was asked (IMU time)
        self.board_armed = False  # as the board's HEARTBEAT says
        self.disarm_refusals = 0
        self.lost: str | None = None  # why the loop stopped with the board gone (the phase stays as it was)
        self._arm_sent_t = 0.0
        self._disarm_sent_wall = self._disarm_last_wall = 0.0

    @property
    def flying(self) -> bool:
        return self.phase is LinkPhase.FLYING

    @property
    def armed_or_arming(self) -> bool:
        return self.phase in (LinkPhase.ARMING, LinkPhase.FLYING)

    @property
    def done(self) -> bool:
        """Nothing more to do on the link: the flight is over, or the board is lost."""
        return self.phase is LinkPhase.DONE or self.lost is not None

    def go(self, phase: LinkPhase, why: str) -> None:
        if phase is not self.phase:
            self.phase = phase
            self.log.append((self.clock() - self.start_wall, phase, why))

    def end(self, reason: str, t: float | None, detail: str | None = None) -> None:
        """A transport failsafe that ends the flight here (an event of the core's: one rule judges it)."""
        self.core.note(reason, t, detail)
        self.go(LinkPhase.DONE, reason)

    def lose(self, reason: str, t: float | None, detail: str | None = None) -> None:
        """The board is gone (its silence, a closed connection) or the companion aborts: the loop
        stops, the phase stays the one it was lost in."""
        self.core.note(reason, t, detail)
        if self.lost is None:
            self.lost = reason
            self.log.append((self.clock() - self.start_wall, self.phase, f"lost: {reason}"))

    # -- what the board says -----------------------------------------------------------------
    def heard(self, why: str) -> None:
        if self.phase is LinkPhase.CONNECTING:
            self.go(LinkPhase.READY, why)

    def heartbeat(self, armed: bool, failsafe: bool, t: float) -> None:
        """The board's HEARTBEAT: its armed bit, and whether its system state is a failsafe's."""
        self.board_armed = armed
        if self.phase is LinkPhase.CONNECTING:
            self.go(LinkPhase.READY, "the board's HEARTBEAT")
        elif self.phase is LinkPhase.DISARMING and not armed:
            self._disarmed(t, "the board's HEARTBEAT says disarmed")  # (its acknowledgement was lost)
        elif self.flying and failsafe:
            # The board has taken over (its setpoint- or heartbeat-loss failsafe): it lands on its own
            # estimate; commanding on would fight it (by design: a failed flight).
            self.end("board_failsafe", t)

    def ack(self, accepted: bool, t: float) -> None:
        """The board's COMMAND_ACK of an arm or a disarm."""
        if self.phase is LinkPhase.ARMING:
            if accepted:
                self.go(LinkPhase.FLYING, "the board armed")
            elif self.board.arm_refused():
                self.end("arm_denied", t, "the board refused the arm")  # on the ground: nothing is armed
        elif self.phase is LinkPhase.DISARMING:
            if accepted:
                self._disarmed(t, "the board acknowledged the disarm")
            else:
                self.disarm_refusals += 1  # (a stack refuses until its land detector agrees: asked again)

    # -- around the core's step ----------------------------------------------------------------
    def before_step(self, t: float) -> None:
        """Ask for the arm when the core wants it, again each second; end on the ground if refused."""
        if self.phase is _FLYING:
            return
        if self.phase is LinkPhase.READY:
            if self.core.wants_armed:
                status = self.board.arm(t)
                self.armed_at_s = t if self.armed_at_s is None else self.armed_at_s
                self._arm_sent_t = t
                if status == "armed":
                    self.go(LinkPhase.FLYING, "armed by the setpoints")
                elif status == "sent":
                    self.go(LinkPhase.ARMING, "the arm asked")
            elif self.core.over:
                self.go(LinkPhase.DONE, "refused on the ground")
        elif self.phase is LinkPhase.ARMING and t - self._arm_sent_t > ARM_RESEND_S:
            why = self.board.arm_again(t)
            self._arm_sent_t = t
            if why:
                self.end("arm_denied", t, why)  # never armed: the flight ends on the ground

    def after_step(self, t: float) -> None:
        """Landed (or cut): ask for the disarm."""
        if self.phase is not _FLYING or not self.core.over:
            return
        force = self.core.force_disarm
        self.disarmed_at_s = t
        self.go(LinkPhase.DISARMING, "landed: the disarm asked" + (" with force" if force else ""))
        self._disarm_sent_wall = self._disarm_last_wall = self.clock()
        self.board.disarm(force)
        if not self.board.confirms_disarm:
            self._disarmed(t, f"{self.board.name}: the disarm is the setpoint's (no acknowledgement)")

    def tick(self, now: float, t: float | None) -> None:
        """Each pass of the loop (wall clock ``now``): the disarm asked again, or given up on."""
        if self.phase is not LinkPhase.DISARMING:
            return
        if now - self._disarm_sent_wall > self.board.disarm_timeout_s:
            if self.disarm_refusals:
                self.lose("disarm_refused", t, f"refused {self.disarm_refusals} times")
            else:
                self.lose("disarm_unacknowledged", t)
        elif now - self._disarm_last_wall > DISARM_RESEND_S:  # the command or its answer lost
            self.board.disarm(self.core.force_disarm)
            self._disarm_last_wall = now

    def _disarmed(self, t: float, why: str) -> None:
        self.core.disarmed(t)
        self.go(LinkPhase.DONE, why)

    def report(self) -> list[dict]:
        return [{"wall_s": w, "phase": str(p), "why": why} for w, p, why in self.log]
