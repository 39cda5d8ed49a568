"""The hover-thrust estimator (controller/hover_thrust.py): the collective that holds the vehicle up,
learned in flight, and the airframes flown with a mass and rotors the file got wrong (issue 30)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controller.cascade import CascadeController
from controller.hover_thrust import HoverThrustEstimator, HoverThrustSettings
from controller.model import vehicle_model_from_sim
from controller.reference import ReferenceSample
from controller.state import StateEstimate
from sim.vehicle import load_vehicle

G = 9.80665


def _state(vz: float = 0.0, az: float | None = 0.0, roll: float = 0.0, z: float = 1.0) -> StateEstimate:
    return StateEstimate((0.0, 0.0, z), (0.0, 0.0, vz), (roll, 0.0, 0.0), (0.0, 0.0, 0.0),
                         None if az is None else (0.0, 0.0, az))  # fmt: skip


def _measure(h: HoverThrustEstimator, thrust_n: float, true_mass_kg: float, rng, n: int, sigma: float,
             roll: float = 0.0) -> None:  # fmt: skip
    """n periods at a constant collective, the accelerometer giving T cos φ / m − g plus white noise."""
    for _ in range(n):
        az = thrust_n * math.cos(roll) / true_mass_kg - G + sigma * rng.standard_normal()
        h.step(_state(az=az, roll=roll), thrust_n, True)


def test_from_lift_off_the_estimate_is_within_a_few_percent_in_a_tenth_of_a_second():
    """The prior's σ (half the file's 1/m) makes the first samples weigh the most: a vehicle 30 %
    heavier than its file, at σ = 2 m/s² of noise, after 25 samples at 250 Hz: unbiased, with the
    scatter of the mean of the 25 samples (the specific force is g: (2 / g) / √25 = 4.1 %), over
    200 seeded runs — the filter is as good as the average of what it saw since lift-off."""
    errors = []
    for seed in range(200):
        rng = np.random.default_rng(seed)
        h = HoverThrustEstimator(2.0, G, 1 / 250)
        _measure(h, 1.3 * 2.0 * G, 2.6, rng, 25, 2.0)
        errors.append(h.mass_kg / 2.6 - 1.0)
    errors = np.array(errors)
    assert abs(errors.mean()) < 0.005
    assert errors.std() == pytest.approx(2.0 / G / 5.0, rel=0.15)
    assert np.abs(errors).max() < 0.15


def test_at_steady_state_the_estimate_follows_a_change_with_its_time_constant():
    """Converged on a 2 kg vehicle (noise-free measurements), a 10 % heavier one (a payload picked
    up): the estimate's error decays as exp(−t/τ) with τ the configured time constant."""
    dt, tau = 1 / 500, 0.8
    h = HoverThrustEstimator(2.0, G, dt, settings=HoverThrustSettings(time_constant_s=tau))
    rng = np.random.default_rng(0)
    _measure(h, 2.0 * G, 2.0, rng, int(30 / dt), 0.0)  # long enough for the covariance's steady state
    assert h.mass_kg == pytest.approx(2.0, rel=1e-6)
    _measure(h, 2.0 * G, 2.2, rng, int(tau / dt), 0.0)
    # 1/m is what is estimated: its error has fallen to e^-1 after τ (within the discrete filter's 10 %).
    left = (1 / h.mass_kg - 1 / 2.2) / (1 / 2.0 - 1 / 2.2)
    assert left == pytest.approx(math.exp(-1.0), rel=0.1)


def test_its_spread_at_steady_state_is_the_filters_own_sigma():
    """Over many samples the estimate's scatter matches what the filter says of itself (the
    variance of a first-order low-pass of white noise: σ² dt / (2 τ) in the specific force)."""
    dt = 1 / 250
    h = HoverThrustEstimator(1.0, G, dt)
    rng = np.random.default_rng(3)
    _measure(h, G, 1.0, rng, 5000, 2.0)
    samples = []
    for _ in range(200):
        _measure(h, G, 1.0, rng, 250, 2.0)  # 1 s apart: nearly independent at τ = 1 s
        samples.append(h.mass_kg)
    spread = np.std(samples)
    predicted = 2.0 * math.sqrt(dt / (2 * 1.0)) / G  # of the mass, at m = 1 kg
    assert spread == pytest.approx(predicted, rel=0.35)
    assert h.sigma_fraction == pytest.approx(predicted, rel=0.5)


def test_in_a_closed_loop_truth_fed_it_removes_the_standing_vertical_error():
    """An independent integrator: a 1D vertical point mass 30 % heavier than its file, rotors lagging
    50 ms, held at 1 m by a PD on the estimated mass (no integrator): fed only the true velocity (the
    truth-fed path: its differences), the estimate converges to the true mass and the altitude to
    the set point; with the file's mass the PD leaves the closed-form error 0.3 g / kp."""
    dt, tau, m_file, m_true, kp, kd = 1 / 1000, 0.05, 1.0, 1.3, 4.0, 4.0

    def fly(learn: bool) -> tuple[float, float]:
        h = HoverThrustEstimator(m_file, G, dt, rotor_time_constant_s=tau)
        z, vz, thrust = 1.0, 0.0, m_file * G
        cmd = thrust
        for _ in range(int(20 / dt)):
            thrust += (1 - math.exp(-dt / tau)) * (cmd - thrust)
            vz += dt * (thrust / m_true - G)
            z += dt * vz
            if learn:
                h.step(_state(vz=vz, az=None, z=z), cmd, True)
            mass = h.mass_kg if learn else m_file
            cmd = mass * (G - kp * (z - 1.0) - kd * vz)
        return z, h.mass_kg

    z_learn, m_hat = fly(True)
    z_file, _ = fly(False)
    assert m_hat == pytest.approx(m_true, rel=0.01)
    assert abs(z_learn - 1.0) < 0.01
    assert z_file - 1.0 == pytest.approx(-(m_true - m_file) / m_file * G / kp, rel=0.01)  # m_file (g − kp e) = m_true g


def test_it_learns_only_in_free_flight_and_refuses_a_spike_counting_it():
    h = HoverThrustEstimator(1.0, G, 1 / 250)
    w0 = h.w
    assert not h.step(_state(az=5.0), G, False)  # on the ground, the ramp: nothing learned
    assert not h.step(_state(az=0.0, roll=math.radians(40)), G, True)  # tilted past 30°
    assert h.w == w0 and h.updates == 0
    rng = np.random.default_rng(1)
    _measure(h, G, 1.0, rng, 500, 0.5)
    before = h.mass_kg
    assert not h.step(_state(az=16 * G), G, True)  # a touchdown's 16 g spike
    assert h.rejected == 1 and h.mass_kg == before
    assert not h.step(_state(az=math.nan), G, True)
    h2 = HoverThrustEstimator(1.0, G, 1 / 250)
    _measure(h2, G, 5.0, rng, 2000, 0.0)  # a vehicle five times its file: held at the bound
    assert h2.mass_kg == pytest.approx(2.0)


@pytest.mark.parametrize("kernel", ["python", "numba"])
def test_the_cascade_computes_its_collective_for_the_estimated_mass(kernel):
    """Eq. 3 with the estimate's mass: at hover the collective is the hover thrust given, on the
    reference and on the compiled step alike, and the moment limits the room around it; a
    non-finite one is refused, nothing changed."""
    model = vehicle_model_from_sim(load_vehicle("paper"))
    c = CascadeController(model, "ftfosmc", 1e-3, kernel=kernel)
    state = StateEstimate((0.0, 0.0, 1.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    ref = ReferenceSample((0.0, 0.0, 1.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0)
    assert c.step(state, ref).thrust_n == pytest.approx(model.weight_n, rel=1e-9)
    lim_file = c.mixer.moment_limits()
    c.set_hover_thrust(1.3 * model.weight_n)
    assert c.step(state, ref).thrust_n == pytest.approx(1.3 * model.weight_n, rel=1e-6)
    # The moment limits are the rotors' room around the new hover collective: min(T/4 − T_min, T_max − T/4).
    t_lo, t_hi, w4 = c.mixer.t_min, c.mixer.t_max, model.weight_n / 4.0
    room = min(1.3 * w4 - t_lo, t_hi - 1.3 * w4) / min(w4 - t_lo, t_hi - w4)
    np.testing.assert_allclose(c._mom_hi, room * lim_file, rtol=1e-12)
    with pytest.raises(ValueError, match="hover thrust"):
        c.set_hover_thrust(math.nan)
    assert c.mass_kg == pytest.approx(1.3 * model.mass_kg)


MODEL_ERROR_AIRFRAMES = ("gen-3-1", "gen-3-5")  # 59 and 70 ms of rotor lag, 3.9 and 5.5 kg: the slowest loops


@pytest.mark.flight
def test_the_derived_gains_fly_the_model_error_set_within_3x_of_nominal():
    """Two generated airframes (seed 3) with the longest rotor lags, their files believed by the
    controller and the check while the plant is off by each of the model-error set's factors (±30 %
    mass, ±30 % inertia, rotors 20 % weaker, twice the lag): the paper's square at the share the
    check accepts, ESKF-fed at 250 Hz through every phase, flight_ok within 3× the nominal RMSE.
    Without the hover-thrust estimator the 30 % heavier one sits back on the ground after lift-off
    (measured: 0.83 m RMSE, tipped over on the ground at 45 s)."""
    from concurrent.futures import ProcessPoolExecutor

    from hil.airframe_trials import MODEL_ERRORS, fly_airframe
    from sim.airframes import airframe_tables

    tables = {t["name"]: t for t in airframe_tables(16, seed=3)}
    cases = [(name, err) for name in MODEL_ERROR_AIRFRAMES for err in (None, *MODEL_ERRORS)]
    with ProcessPoolExecutor(2) as pool:
        k = len(cases)
        rows = list(pool.map(fly_airframe, [tables[n] for n, _ in cases], ["eskf"] * k, ["paper-2"] * k, [250.0] * k,
                             [None] * k, [True] * k, [None] * k, [MODEL_ERRORS.get(e) for _, e in cases]))  # fmt: skip
    nominal = {n: r for (n, e), r in zip(cases, rows) if e is None}
    for (name, err), r in zip(cases, rows):
        assert r["flight_ok"], (name, err, r["reason"])
        assert r["rmse_m"] < 3.0 * nominal[name]["rmse_m"], (name, err, r["rmse_m"], nominal[name]["rmse_m"])
        assert r["tilt_max_deg"] < r["tilt_limit_deg"], (name, err, r["tilt_max_deg"])


def test_a_heavier_vehicle_than_its_file_fails_without_the_estimator():
    """The same 30 % heavier airframe truth-fed (the estimator on the velocity's differences), and
    with ``hover_thrust_estimator = "off"``: that one does not fly (the estimator is what makes the
    set above fly, not a cautious setting elsewhere); the estimate is the true mass."""
    from dataclasses import replace

    from hil.airframe_trials import checked, scenario_for, with_error
    from hil.build import resolve_controller_config
    from hil.runner import run_flight
    from sim.airframes import airframe_tables

    table = {t["name"]: t for t in airframe_tables(16, seed=3)}["gen-3-1"]
    sc = scenario_for(table, "paper-2", 250.0, duration_s=20.0)
    checked(sc)  # the share of the paper's disturbance the check accepts (0.25)
    believed = sc.plant.vehicle
    sc.plant.vehicle = scenario_for(with_error(table, mass=1.3), "paper-2", 250.0).plant.vehicle
    cfg = resolve_controller_config(sc)
    on = run_flight(sc, controller_config=cfg, controller_vehicle=believed, force=True).metrics()
    off = run_flight(sc, controller_config=replace(cfg, hover_thrust_estimator="off"), controller_vehicle=believed,
                     force=True).metrics()  # fmt: skip
    assert on["flight_ok"], on["verdict"]["reasons"]
    assert not off["flight_ok"]
    assert on["hover_thrust_estimate"]["mass_kg"] == pytest.approx(1.3 * table["mass_kg"], rel=0.05)
    assert off["hover_thrust_estimate"] is None
