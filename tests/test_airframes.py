"""Any airframe from its file: the vehicle's limits, the pre-flight check, the automatic choices,
and generated airframes from the class (0.3–10 kg, thrust-to-weight 1.5–6, lag up to 80 ms) flown
as users' vehicle files (issue 30)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from controller.airframe import ATTITUDE_RESERVE, MISSION_SHARE, authority, fit_to_vehicle, predicted_tracking_rmse_m
from controller.config import ControllerConfig
from controller.laws import FtfosmcGains
from controller.mixer import Mixer
from controller.model import vehicle_model_from_sim
from hil.airframe_trials import checked, fly_airframe, scenario_for
from hil.build import PreflightRefused, make_controller, resolve_controller_config
from hil.runner import run_flight
from hil.scenario_file import load_scenario
from sim.airframes import airframe_table, airframe_tables, generate_airframes, thrust_to_weight
from sim.vehicle import load_vehicle, parse_vehicle


def _table(**over) -> dict:
    t = airframe_table(np.random.default_rng(7), "made")
    act = dict(t["actuator"], **{k: v for k, v in over.items() if k in t["actuator"]})
    return dict(t, **{k: v for k, v in over.items() if k not in act}, actuator=act)


def test_the_paper_vehicle_keeps_table_2_and_every_default():
    sc = load_scenario("paper-2")
    cfg = resolve_controller_config(sc)
    model = vehicle_model_from_sim(sc.plant.vehicle)
    assert fit_to_vehicle(cfg, model) is cfg  # nothing lowered: tilt 35°, the governor's limits as given
    c = make_controller(sc, config=cfg)
    assert (c.position_scale, c.attitude_speedup) == (1.0, 3.0)
    assert c.position_gains == FtfosmcGains()  # Table 2 exactly
    report, share = checked(sc)
    assert report.ok and share == 1.0
    for name in ("paper", "paper-linear", "compact", "jmavsim-quad", "arducopter-quad"):
        m = vehicle_model_from_sim(load_vehicle(name))
        assert fit_to_vehicle(ControllerConfig(), m) == ControllerConfig(), name


def test_the_tilt_and_the_demands_follow_the_thrust_margin():
    """A 1.5 thrust-to-weight vehicle: the collective the position loop may use is (1 − ρ) 1.5 weights,
    so θ = acos(1 / 1.125) = 27.3°, and the governor gets half of g tan θ sideways and half of the
    margin g (1.125 − 1) upwards."""
    v = parse_vehicle(_table(max_thrust_per_rotor_n=1.5 * 2.0 * 9.80665 / 4.0, mass_kg=2.0))
    m = vehicle_model_from_sim(v)
    assert thrust_to_weight(v) == pytest.approx(1.5)
    a = authority(m)
    usable = (1.0 - ATTITUDE_RESERVE) * 1.5
    assert a.tilt_max_deg == pytest.approx(math.degrees(math.acos(1.0 / usable)))
    cfg = fit_to_vehicle(ControllerConfig(), m)
    assert cfg.max_tilt_deg == pytest.approx(27.27, abs=0.01)
    g = m.gravity_m_s2
    assert cfg.limits.vertical_accel_m_s2 == pytest.approx(MISSION_SHARE * g * (usable - 1.0))
    assert cfg.limits.horizontal_accel_m_s2 == pytest.approx(2.0)  # 0.5 g tan 27° = 2.5: the default stays
    assert fit_to_vehicle(replace(ControllerConfig(), vehicle_limits="fixed"), m) == ControllerConfig(
        vehicle_limits="fixed")


def test_the_tracking_prediction_is_the_closed_form_of_a_sinusoid():
    """A sinusoid of amplitude A at ω through 1/(s² + 2 w s + w²): the steady amplitude
    A / |w² − ω² + 2 j w ω|, its RMS that over √2 (over 600 s, the start-up transient's share 0.5 %)."""
    step, w, omega, amp = 0.002, 2.0, 10.0, 2.0
    t = np.arange(0.0, 600.0, step)
    series = np.zeros((len(t), 3))
    series[:, 0] = amp * np.sin(omega * t)
    rms = predicted_tracking_rmse_m(series, step, w)
    expected = amp / abs(complex(w * w - omega * omega, 2.0 * w * omega)) / math.sqrt(2.0)
    assert rms == pytest.approx(expected, rel=0.01)


def test_yaw_yields_to_the_collective_and_roll_pitch_to_nothing():
    """A yaw demand far past the authority at hover: the collective and the roll moment are what was
    asked, the yaw what fits (a rotor at its bound), where yaw used to shift the collective."""
    m = vehicle_model_from_sim(load_vehicle("compact"))
    mix = Mixer(m)
    w = m.weight_n
    out = mix.mix(w, (0.05, 0.0, 5.0))
    assert out.saturated
    assert out.achieved[0] == pytest.approx(w)
    assert out.achieved[1] == pytest.approx(0.05)
    assert 0.0 < out.achieved[3] < 5.0
    assert min(out.thrusts_n) == pytest.approx(mix.t_min, abs=1e-12) or max(out.thrusts_n) == pytest.approx(mix.t_max)
    # Within the authority nothing is cut.
    small = mix.mix(w, (0.05, -0.02, 0.01))
    assert not small.saturated and np.allclose(small.achieved, (w, 0.05, -0.02, 0.01))


def test_a_combination_that_cannot_fly_is_refused_with_its_reason_and_fails_when_forced(tmp_path):
    """Table 2's attitude loop at its full speed-up (``bandwidth = "fixed"``) on rotors that lag 66 ms:
    36 rad/s against an actuator of 15. Refused, naming the attitude bandwidth; flown with force under
    the paper's disturbance it fails (measured: tilted 52° at 2 s, cut) — the check was not merely
    cautious. (A truth-fed hover in still air never leaves level: nothing excites the loop.)"""
    sc = scenario_for(_table(time_constant_s=0.066), "paper-2", 250.0, duration_s=20.0, folder=tmp_path)
    cfg = replace(resolve_controller_config(sc), bandwidth="fixed", position_scale=1.0)
    with pytest.raises(PreflightRefused, match="attitude bandwidth"):
        run_flight(sc, controller_config=cfg)
    m = run_flight(sc, controller_config=cfg, force=True).metrics()
    assert not m["flight_ok"]


GENERATED = airframe_tables(12, seed=2)


@pytest.mark.flight
def test_generated_airframes_the_check_accepts_fly_the_paper_square_truth_and_eskf_fed():
    """Twelve airframes drawn from the class (seed 2), each through the pre-flight check and then the
    paper's square under Eqs. 13–14 (the share the check accepts, stated), at 250 Hz through every
    phase: flight_ok truth- and ESKF-fed, the ESKF-fed RMSE within 3× the truth-fed one, the largest
    tilt under the vehicle's limit. Measured (tools/airframe_set.py --count 12 --seed 2): every one
    accepted, shares 0.17–1, 28–73 mm truth-fed, ESKF/truth 0.80–1.04."""
    from concurrent.futures import ProcessPoolExecutor

    jobs = [(t, e) for t in GENERATED for e in ("truth", "eskf")]
    with ProcessPoolExecutor(2) as pool:
        rows = list(pool.map(fly_airframe, [t for t, _ in jobs], [e for _, e in jobs]))
    by = {}
    for r in rows:
        by.setdefault(r["name"], {})[r["estimator"]] = r
    accepted = 0
    for name, rr in by.items():
        truth, eskf = rr["truth"], rr["eskf"]
        if not truth["accepted"]:
            continue
        accepted += 1
        assert 0.0 < truth["share"] <= 1.0
        for r in (truth, eskf):
            assert r["flight_ok"], (name, r["estimator"], r["reason"], r["share"])
            assert r["tilt_max_deg"] < r["tilt_limit_deg"], (name, r["estimator"], r["tilt_max_deg"])
        assert eskf["rmse_m"] < 3.0 * truth["rmse_m"], (name, eskf["rmse_m"], truth["rmse_m"])
    assert accepted >= 10  # the check refuses little of the class


def test_the_generator_draws_the_class():
    vs = generate_airframes(200, seed=5)
    masses = np.array([v.mass_kg for v in vs])
    tw = np.array([thrust_to_weight(v) for v in vs])
    lag = np.array([v.actuator.time_constant_s for v in vs])
    assert 0.3 <= masses.min() and masses.max() <= 10.0 and np.ptp(np.log(masses)) > 3.0
    assert 1.5 <= tw.min() and tw.max() <= 6.0
    assert lag.max() <= 0.08 and lag.min() < 0.01
    for v in vs:
        ix, iy, iz = v.inertia_kg_m2
        assert ix <= iy <= 1.4 * ix and 1.6 * ix <= iz <= 2.1 * ix


@pytest.mark.flight
def test_a_generated_airframe_flies_the_square_in_lockstep_sitl_at_250_hz(tmp_path):
    """The plant process given the generated vehicle file too (``--vehicle FILE``), the paper's square
    under its whole disturbance (the check accepts all of it for this 0.75 kg, 15 ms airframe):
    flight_ok over the wire, the tilt under the limit, the ESKF-fed tracking within 3× the in-process
    truth-fed flight's."""
    from hil.airframe_trials import fly_airframe_sitl

    table = GENERATED[0]
    sc = scenario_for(table, "paper-2", 250.0, folder=tmp_path)
    report, share = checked(sc)
    assert report.ok and share == 1.0
    truth = fly_airframe(table, "truth")
    r = fly_airframe_sitl(table, 250.0, tmp_path / "sitl")
    assert r["flight_ok"], r["reason"]
    assert r["share"] == 1.0 and r["tilt_max_deg"] < r["tilt_limit_deg"]
    assert r["rmse_m"] < 3.0 * truth["rmse_m"], (r["rmse_m"], truth["rmse_m"])
