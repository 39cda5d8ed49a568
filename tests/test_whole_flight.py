"""A flight judged whole: take-off, mission and landing each reported and judged, on the bundled
plant in-process and over MAVLink (jMAVSim's in tests/test_jmavsim.py)."""

from __future__ import annotations

import pytest

from hil.runner import run_flight
from hil.scenario_file import load_scenario
from hil.sitl import run_sitl

pytestmark = pytest.mark.flight


def _landing(m) -> dict:
    phases = m["verdict"]["phases"]
    assert set(phases) == {"takeoff", "mission", "recovery", "landing"} and phases["recovery"] is None
    return phases["landing"]


def test_a_mission_that_ends_at_2_m_s_lands_level_in_process():
    """``circle-fast``: 2 m/s round a 2 m circle when the mission ends. The landing brakes from that
    motion before it descends: its largest tilt 11.5° (measured) where the old stop from 2 m/s to
    rest reached 36.8° and swung 0.38 m from its reference — and the verdict had called it good."""
    m = run_flight(load_scenario("circle-fast"), estimator="eskf").metrics()
    landing = _landing(m)
    assert m["flight_ok"], m["verdict"]["reasons"]
    assert landing["tilt_max_deg"] <= 20.0 and landing["error_max_m"] < 0.1, landing
    assert landing["duration_s"] > 1.5  # the brake, then the descent from 1.5 m


def test_a_mission_that_ends_at_2_m_s_lands_level_over_mavlink():
    sc = load_scenario("circle-fast")
    sc.plant.rate_hz = 250.0
    m, _ = run_sitl(sc, "circle-fast", rate=250.0)
    landing = _landing(m)
    assert m["flight_ok"], m["verdict"]["reasons"]
    assert landing["tilt_max_deg"] <= 20.0 and landing["error_max_m"] < 0.15, landing
    assert m["verdict"]["phases"]["takeoff"]["tilt_max_deg"] < 10.0
