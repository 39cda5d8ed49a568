"""A one-line status on the terminal for a command that runs longer than a second.

The loop being watched only keeps its state where it always does (the plant's clock, the flight
phase); a background thread reads it every ``period_s`` and redraws the line. Nothing is added to
the loop's step. Off when stderr is not a terminal (a log file gets no carriage returns), unless
``FTFOSMC_PROGRESS=1``; ``FTFOSMC_PROGRESS=0`` turns it off on a terminal.
"""

from __future__ import annotations

import os
import sys
import threading
import time
from collections.abc import Callable


def enabled(stream=None) -> bool:
    forced = os.environ.get("FTFOSMC_PROGRESS")
    if forced in ("0", "1"):
        return forced == "1"
    stream = stream or sys.stderr
    return bool(getattr(stream, "isatty", lambda: False)())


class Progress:
    """``with Progress(status):`` redraws ``status()`` (a short string) on stderr every ``period_s``
    seconds of wall time from a daemon thread, and clears it at the end. ``status`` must only read."""

    def __init__(self, status: Callable[[], str], period_s: float = 0.5, stream=None, on: bool | None = None) -> None:
        self.status = status
        self.period_s = period_s
        self.stream = stream or sys.stderr
        self.on = enabled(self.stream) if on is None else on
        self.t0 = time.monotonic()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._width = 0
        self.lines = 0  # lines drawn (for the tests)

    def elapsed_s(self) -> float:
        return time.monotonic() - self.t0

    def _draw(self) -> None:
        try:
            text = self.status()
        except Exception as exc:  # a status read mid-update: skip this frame, never the flight
            text = f"({type(exc).__name__})"
        pad = max(self._width - len(text), 0)
        self.stream.write("\r" + text + " " * pad)
        self.stream.flush()
        self._width = len(text)
        self.lines += 1

    def _run(self) -> None:
        while not self._stop.wait(self.period_s):
            self._draw()

    def __enter__(self) -> Progress:
        self.t0 = time.monotonic()
        if self.on:
            self._thread = threading.Thread(target=self._run, name="progress", daemon=True)
            self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self.stream.write("\r" + " " * self._width + "\r")
            self.stream.flush()


def flight_status(label: str, sim_s: Callable[[], float], phase: Callable[[], str], total_s: float | None,
                  elapsed_s: Callable[[], float]) -> Callable[[], str]:  # fmt: skip
    """``label · phase · t 12.3/60 s · 4.1× real time``."""

    def status() -> str:
        t = sim_s()
        wall = elapsed_s()
        of = f"/{total_s:.0f}" if total_s else ""
        rtf = f" · {t / wall:.1f}× real time" if wall > 0.5 and t > 0 else ""
        return f"{label} · {phase()} · t {t:.1f}{of} s{rtf}"

    return status


def companion_status(label: str, companion, url: str, total_s: float | None) -> Callable[[], str]:
    """What a companion is doing: waiting for the board (and for how long it will), or its flight
    phase, the board's clock and the real-time factor."""
    start = time.monotonic()

    def status() -> str:
        wall = time.monotonic() - start
        if companion.phase == "connecting":
            return (f"{label} · waiting for the board at {url}: no IMU sample yet ({wall:.0f} s of "
                    f"{companion.cfg.connect_timeout_s:.0f})")  # fmt: skip
        t = companion.last_imu_t
        t = t if t == t and t > float("-inf") else 0.0
        of = f"/{total_s:.0f}" if total_s else ""
        phase = companion.core.director.phase
        return f"{label} · {phase} · t {t:.1f}{of} s · {t / wall if wall > 0 else 0:.1f}× real time"

    return status
