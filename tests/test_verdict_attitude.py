"""The verdict's attitude criteria (hil/verdict.py): a limit cycle inside the tilt limit and the
tracking bound is a failure, named with its frequency; a flight that tracks its attitude is not."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controller.phase_types import PHASES
from hil.results import FlightRecord
from hil.verdict import VerdictConfig, attitude_figures, judge


def _record(roll_err_deg, pitch_ref_deg=None, rate_hz: float = 250.0, duration_s: float = 40.0,
            phase: str = "mission") -> FlightRecord:  # fmt: skip
    """A hover at 1 m whose roll is off its reference by ``roll_err_deg(t)`` (deg), the pitch
    reference ``pitch_ref_deg(t)`` flown exactly."""
    t = np.arange(0.0, duration_s, 1.0 / rate_hz)
    n = len(t)
    ref = np.zeros((n, 3))
    if pitch_ref_deg is not None:
        ref[:, 1] = np.radians(pitch_ref_deg(t))
    euler = ref.copy()
    euler[:, 0] += np.radians(roll_err_deg(t))
    pos = np.tile([0.0, 0.0, 1.0], (n, 1))
    z4 = np.zeros((n, 4))
    return FlightRecord(t=t, position=pos, position_ref=pos.copy(), euler=euler, attitude_ref=ref, inputs=z4,
                        levels=z4, sliding=np.zeros((n, 6)), disturbance=np.zeros((n, 6)),
                        airborne=np.ones(n, dtype=bool), phase=np.full(n, PHASES.index(phase)))  # fmt: skip


def _judge(rec: FlightRecord, max_tilt_deg: float = 35.0) -> dict:
    return judge(rec.t, rec.position, rec.position_ref, rec.euler, rec.airborne, max_tilt_deg=max_tilt_deg,
                 reached_mission=True, failures=[], full=rec)  # fmt: skip


def test_a_sinusoidal_attitude_error_is_found_with_its_amplitude_and_frequency():
    """A ±12° roll error at 1.2 Hz (ArduCopter's limit cycle, smaller): the spectrum's largest
    component is 12° at 1.2 Hz (within a bin and the Hann window's scalloping), the RMS 12/√2;
    the flight fails, naming the oscillation, though its position is perfect."""
    rec = _record(lambda t: 12.0 * np.sin(2 * math.pi * 1.2 * t))
    f = attitude_figures(rec, 35.0)
    assert f["oscillation_axis"] == "roll"
    assert f["oscillation_hz"] == pytest.approx(1.2, abs=1.0 / 40.0)
    assert f["oscillation_deg"] == pytest.approx(12.0, rel=0.05)
    assert f["error_rms_deg"] == pytest.approx(12.0 / math.sqrt(2.0), rel=0.01)
    v = _judge(rec)
    assert not v["flight_ok"]
    assert any(r.startswith("attitude_oscillation: ±12") and "1.20 Hz" in r for r in v["reasons"]), v["reasons"]
    assert v["attitude"]["oscillation_hz"] == pytest.approx(1.2, abs=0.03)


def test_a_tracked_attitude_swinging_against_a_disturbance_passes():
    """The paper's disturbance makes the vehicle swing ±17° at 1.9 Hz (its tilt RMS 16°, measured):
    an attitude that follows its command is no limit cycle — a 2° error at that frequency and
    white noise of 0.5° pass every attitude criterion."""
    rng = np.random.default_rng(0)
    rec = _record(lambda t: 2.0 * np.sin(2 * math.pi * 1.9 * t) + 0.5 * rng.standard_normal(len(t)),
                  pitch_ref_deg=lambda t: 17.0 * np.sin(2 * math.pi * 1.9 * t))  # fmt: skip
    v = _judge(rec)
    assert v["flight_ok"], v["reasons"]
    assert v["attitude"]["error_rms_deg"] == pytest.approx(math.sqrt(2.0**2 / 2 + 0.5**2), rel=0.05)
    assert v["attitude"]["tilt_at_limit_share"] == 0.0


def test_the_tilt_command_held_at_its_limit_is_a_failure_with_its_share():
    """The pitch command at the 35° limit for a quarter of every second (a saturated position loop):
    the share is 1/4 to within a period, and the flight fails on it alone."""
    rec = _record(lambda t: 0.0 * t, pitch_ref_deg=lambda t: np.where((t % 1.0) < 0.25, 35.0, 0.0))
    v = _judge(rec)
    assert v["attitude"]["tilt_at_limit_share"] == pytest.approx(0.25, abs=0.01)
    assert v["reasons"] == ["tilt_command_at_limit: 25 % of the flight > 5 %"]


def test_the_bounds_are_the_scenarios_and_a_recovery_is_not_judged_here():
    """Looser bounds from the scenario's ``[verdict]`` pass the same oscillation; periods in the
    recovery phase (levelling on its own law) are left to the upsets."""
    rec = _record(lambda t: 12.0 * np.sin(2 * math.pi * 1.2 * t))
    loose = VerdictConfig(attitude_error_rms_deg=20.0, attitude_oscillation_deg=20.0)
    v = judge(rec.t, rec.position, rec.position_ref, rec.euler, rec.airborne, max_tilt_deg=35.0,
              reached_mission=True, failures=[], full=rec, cfg=loose)  # fmt: skip
    assert v["flight_ok"], v["reasons"]
    assert attitude_figures(_record(lambda t: 12.0 * np.sin(t), phase="recover"), 35.0) is None
