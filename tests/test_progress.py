"""The status line: drawn from a thread while the flight runs, off when not asked for."""

from __future__ import annotations

import io

from hil.progress import Progress


def test_the_status_line_is_redrawn_while_the_flight_runs_and_cleared_after(monkeypatch):
    from hil.runner import run_flight
    from hil.scenario_file import load_scenario

    stream = io.StringIO()
    seen = []
    real = Progress.__init__

    def spy(self, status, period_s=0.5, stream=stream, on=None):
        real(self, status, period_s=0.02 if on is None else period_s, stream=stream, on=on)
        seen.append(self)

    monkeypatch.setattr(Progress, "__init__", spy)
    monkeypatch.setenv("FTFOSMC_PROGRESS", "1")  # a StringIO is not a terminal
    result = run_flight(load_scenario("hover", duration_s=3.0), estimator="truth", progress="simulate hover")
    assert result.verdict()["flight_ok"]
    text = stream.getvalue()
    assert seen[0].lines >= 3 and "simulate hover · " in text and "/3 s" in text
    assert "takeoff" in text or "mission" in text or "landing" in text  # the phase is shown
    assert text.endswith("\r")  # cleared at the end
    stream2 = io.StringIO()
    with Progress(lambda: "x", period_s=0.01, stream=stream2, on=False):
        pass
    assert stream2.getvalue() == ""  # off: nothing written
