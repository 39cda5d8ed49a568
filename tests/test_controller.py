"""The control laws, mixer, references and the cascade flying the paper's scenarios."""

import math

import numpy as np
import pytest

from controller.cascade import CascadeController, StateEstimate
from controller.laws import FtfosmcGains, FtfosmcLaw, sig
from controller.mixer import Mixer
from controller.model import vehicle_model_from_sim
from controller.reference import Circle, ReferenceSample, min_jerk, paper_square
from hil.fixed_time import settling_time
from hil.reports import hover_thrust_legs
from hil.runner import run_flight
from hil.scenario_file import load_scenario
from sim.vehicle import load_vehicle


def test_sig_is_defined_at_zero_and_odd():
    x = np.array([-2.0, -0.5, 0.0, 0.5, 2.0])
    np.testing.assert_allclose(sig(x, 0.69), np.sign(x) * np.abs(x) ** 0.69)
    assert sig(np.array([0.0]), 0.69)[0] == 0.0 and sig(np.array([0.0]), 4.52)[0] == 0.0


def test_table_2_settling_bounds():
    t1, t2 = FtfosmcGains().settling_bound_s()
    assert t1 == pytest.approx(21.68, abs=0.01) and t2 == pytest.approx(2.61, abs=0.01)


def test_ftfosmc_settles_under_the_fixed_time_bound_and_levels_off():
    bound = sum(FtfosmcGains().settling_bound_s())
    times = [settling_time("ftfosmc", e0, duration_s=12.0) for e0 in (0.01, 1.0, 10.0)]
    assert max(times) < bound
    assert max(times) < 3.0  # far under the (conservative) bound, and not growing with e0
    assert times[2] < 2 * times[1]


def test_time_scaled_gains_settle_k_times_faster():
    base = settling_time("ftfosmc", 1.0, duration_s=8.0)
    g = FtfosmcGains().time_scaled(2.0)
    law = FtfosmcLaw(1, 1e-3, g)
    q, v, t_out = 1.0, 0.0, 0.0
    for k in range(4000):
        u = float(law.step(np.array([q]), np.array([v]), np.zeros(1), np.zeros(1), np.ones(1), -np.inf, np.inf).u[0])
        q, v = q + 1e-3 * v + 0.5e-6 * u, v + 1e-3 * u
        if abs(q) > 0.02:
            t_out = (k + 1) * 1e-3
    assert t_out == pytest.approx(base / 2, rel=0.03)  # exact in continuous time; O(h) at 1 kHz
    # T1 (on the manifold) scales as 1/k; the paper's T2 is written for an integer-order reaching
    # law and does not follow the fractional time scaling.
    assert g.settling_bound_s()[0] == pytest.approx(FtfosmcGains().settling_bound_s()[0] / 2)


def test_sigma_spike_guard_keeps_the_discrete_loop_bounded():
    """A σ of 40 (what the paper's profile jump at 20 s produces) must not blow up the output."""
    guarded = FtfosmcLaw(1, 1e-3)
    unguarded = FtfosmcLaw(1, 1e-3, FtfosmcGains(sigma_clip=math.inf))
    assert FtfosmcGains().p3_clip() == pytest.approx(4.2, abs=0.01)
    args = (np.zeros(1), np.zeros(1), np.ones(1), -np.inf, np.inf)
    outs = []
    for law in (guarded, unguarded):
        u = [law.step(np.array([0.0]), np.array([0.0]), *args).u[0] for _ in range(5)]
        u.append(law.step(np.array([0.0]), np.array([400.0]), *args).u[0])  # a rate-error spike
        outs.append(abs(u[-1]))
    assert outs[0] < 1e4 < outs[1]


def test_switching_integral_stops_growing_into_saturation():
    law = FtfosmcLaw(1, 1e-3)
    args = (np.zeros(1), np.zeros(1), np.zeros(1), np.ones(1), np.array([-0.1]), np.array([0.1]))
    outs = [law.step(np.array([1.0]), np.zeros(1), *args[1:]) for _ in range(3000)]
    assert all(o.saturated[0] for o in outs[5:])
    # While saturated low, the I^(1-r) input is clipped at 0 from below: its state stays bounded.
    assert np.max(np.abs(law.bank._y[3])) < 10.0


def test_mixer_round_trip_and_attitude_first():
    model = vehicle_model_from_sim(load_vehicle("paper"))
    mixer = Mixer(model)
    want = np.array([7.5, 0.05, -0.03, 0.002])
    out = mixer.mix(want[0], want[1:])
    np.testing.assert_allclose(out.achieved, want, rtol=1e-9)
    assert not out.saturated
    # Ask for far more roll than a hovering vehicle can have: the tilt direction is kept, yaw goes first.
    out = mixer.mix(model.weight_n, (20.0, 10.0, 0.5))
    assert out.saturated
    ach = out.achieved
    assert ach[1] / ach[2] == pytest.approx(2.0, rel=1e-6)
    assert abs(ach[3]) < 1e-9
    assert (out.thrusts_n >= model.thrust_min_n - 1e-12).all() and (out.thrusts_n <= model.thrust_max_n + 1e-9).all()


def test_linear_actuator_mixer_gives_normalised_commands():
    model = vehicle_model_from_sim(load_vehicle("compact"))
    out = Mixer(model).mix(model.weight_n, (0.0, 0.0, 0.0))
    np.testing.assert_allclose(out.levels, model.weight_n / 4 / 4.0)


def test_references_have_consistent_rates():
    ref = paper_square()
    for t in (0.7, 10.9, 21.3, 50.5):
        for k in range(3):
            d = 1e-5
            p0, p1 = ref.sample(t - d).position_m[k], ref.sample(t + d).position_m[k]
            assert ref.sample(t).velocity_m_s[k] == pytest.approx((p1 - p0) / (2 * d), abs=1e-6)
    assert ref.sample(15.0).position_m == (0.3, 0.6, 0.6) and ref.sample(45.0).position_m == (0.6, 0.6, 0.6)
    assert ref.sample(25.0).yaw_rad == 0.5
    circ = Circle()
    for t in (1.0, 4.0, 8.0):
        d = 1e-5
        a0, a1 = circ.sample(t - d).velocity_m_s, circ.sample(t + d).velocity_m_s
        np.testing.assert_allclose(circ.sample(t).accel_m_s2, np.subtract(a1, a0) / (2 * d), atol=1e-5)
    assert min_jerk(0.5, 0.0, 1.0, 0.0, 1.0)[0] == pytest.approx(0.5)


def test_nan_state_reaches_no_output_and_is_counted():
    model = vehicle_model_from_sim(load_vehicle("paper"))
    good, bad = CascadeController(model), CascadeController(model)
    ref = ReferenceSample((0.0, 0.0, 1.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0)
    state = StateEstimate((0.0, 0.0, 0.9), (0.0, 0.0, 0.0), (0.01, -0.02, 0.0), (0.0, 0.0, 0.0))
    for _ in range(50):
        good.step(state, ref)
        bad.step(state, ref)
    nan_state = StateEstimate((0.0, math.nan, 0.9), (0.0, 0.0, 0.0), (0.01, -0.02, 0.0), (0.0, 0.0, 0.0))
    inf_ref = ReferenceSample((0.0, 0.0, math.inf), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0)
    for s, r in ((nan_state, ref), (state, inf_ref)):
        out = bad.step(s, r)
        assert not out.valid
        assert np.isfinite(out.levels).all() and np.isfinite(out.moments_nm).all()
        np.testing.assert_array_equal(out.moments_nm, 0.0)
    assert bad.faults == 2
    # The refused steps fed no memory: both controllers continue identically.
    for _ in range(20):
        np.testing.assert_array_equal(good.step(state, ref).levels, bad.step(state, ref).levels)


@pytest.mark.parametrize("kernel", ["python", "numba"])
def test_the_disturbance_observer_is_a_first_order_lag_of_the_unexplained_acceleration(kernel):
    """Level, on the reference, still, the accelerometer reading an external (dx, dy) m/s² and the
    collective's g: D̂ after n periods is d (1 − (1 − k)ⁿ), k = 1 − exp(−2π f dt) (closed form),
    and the x and y virtual accelerations are the observer-less cascade's minus D̂ exactly (D̂ enters
    the law's u, not σ). Without an accelerometer (truth-fed) D̂ stays 0; a landing resets it."""
    model = vehicle_model_from_sim(load_vehicle("paper"))
    dt, f_hz, d = 1e-3, 4.0, (0.3, -0.2)
    with_dob = CascadeController(model, "ftfosmc", dt, kernel=kernel, disturbance_observer_hz=f_hz)
    without = CascadeController(model, "ftfosmc", dt, kernel=kernel, disturbance_observer_hz=0.0)
    k = 1.0 - math.exp(-2.0 * math.pi * f_hz * dt)
    ref = ReferenceSample((0.0, 0.0, 1.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0)
    state = StateEstimate((0.0, 0.0, 1.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), accel_m_s2=(*d, 0.0))
    for n in range(1, 401):
        a, b = with_dob.step(state, ref), without.step(state, ref)
        want = [di * (1.0 - (1.0 - k) ** n) for di in d]
        np.testing.assert_allclose(with_dob.disturbance_estimate_m_s2, want, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(a.virtual_accel[:2], b.virtual_accel[:2] - np.array(want), rtol=1e-9, atol=1e-12)
        assert a.virtual_accel[2] == b.virtual_accel[2]
    assert without.disturbance_estimate_m_s2 == (0.0, 0.0)
    assert with_dob.disturbance_estimate_m_s2[0] == pytest.approx(0.3 * (1 - (1 - k) ** 400))  # 99.998 %
    ground = ReferenceSample((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0)
    with_dob.step(StateEstimate((0.0, 0.0, 0.01), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)), ground)
    assert with_dob.landed and with_dob.disturbance_estimate_m_s2 == (0.0, 0.0)
    truth_fed = StateEstimate((0.0, 0.0, 1.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    for _ in range(10):
        with_dob.step(truth_fed, ref)
    assert with_dob.disturbance_estimate_m_s2 == (0.0, 0.0)


def test_landed_latches_through_the_touchdown_and_ends_with_a_climb():
    """On the ground with the reference there: landed (idle), and it stays landed when the
    touchdown's impact moves the estimate; a reference that climbs un-lands."""
    model = vehicle_model_from_sim(load_vehicle("paper"))
    ctrl = CascadeController(model)
    ground = ReferenceSample((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0)
    at_rest = StateEstimate((0.0, 0.0, 0.01), (0.0, 0.0, -0.05), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    assert ctrl.step(at_rest, ground).levels.tolist() == [model.command_min] * 4 and ctrl.landed
    # The impact: the estimate says 6 cm up and climbing at 0.5 m/s.
    bounced = StateEstimate((0.0, 0.0, 0.06), (0.0, 0.0, 0.5), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    for _ in range(100):
        assert ctrl.step(bounced, ground).levels.tolist() == [model.command_min] * 4 and ctrl.landed
    # The same estimate before touchdown is not landed (the vehicle is not there yet).
    fresh = CascadeController(model)
    fresh.step(bounced, ground)
    assert not fresh.landed
    takeoff = ReferenceSample((0.0, 0.0, 0.001), (0.0, 0.0, 0.1), (0.0, 0.0, 0.5), 0.0)
    out = ctrl.step(at_rest, takeoff)
    assert not ctrl.landed and float(np.sum(out.levels)) > 4 * model.command_min


@pytest.fixture(scope="module")
def paper2_ftfosmc():
    scenario = load_scenario("paper-2", model="paper")
    return scenario, run_flight(scenario, "ftfosmc")


@pytest.mark.flight
def test_scenario_2_ftfosmc_settles_in_every_leg(paper2_ftfosmc):
    scenario, result = paper2_ftfosmc
    m = result.metrics()
    assert m["finite"] and result.controller_faults == 0
    for axis, legs in (("x", 3), ("y", 3), ("z", 2)):
        settling = m["axes"][axis]["settling_time_s"]
        assert len(settling) == legs and all(s is not None and s < 10.0 for s in settling), (axis, settling)
        assert m["axes"][axis]["rmse"] < 0.01


def test_scenario_2_hover_thrust_is_what_the_disturbance_requires(paper2_ftfosmc):
    scenario, result = paper2_ftfosmc
    v = scenario.plant.vehicle
    legs = hover_thrust_legs(result, v.mass_kg, v.gravity_m_s2, result.legs)
    assert len(legs) == 5
    for leg in legs:
        assert abs(leg["relative_to_required"]) < 0.025, leg
    # Without an oscillating disturbance the requirement is m g itself (first leg: sin t is slow).
    assert abs(legs[0]["relative_error"] - (legs[0]["required_thrust_n"] / (v.mass_kg * v.gravity_m_s2) - 1)) < 0.01


@pytest.mark.flight
def test_scenario_2_on_the_rigid_body_settles_in_every_leg():
    scenario = load_scenario("paper-2", model="rigid-body", duration_s=30.0)
    result = run_flight(scenario, "ftfosmc")
    m = result.metrics()
    assert m["finite"] and result.controller_faults == 0
    for axis in ("x", "y", "z"):
        assert all(s is not None for s in m["axes"][axis]["settling_time_s"]), m["axes"][axis]
        assert m["axes"][axis]["rmse"] < 0.01
    # Attitude tracks its reference but for the transient at the profile's jump at t = 20 s
    # (2 sin 10t -> 2 sin 12t: a 3.6 rad/s^2 and m/s^2 step), which must be over within 0.3 s.
    rec = result.record
    err = np.abs(rec.euler[:, :2] - rec.attitude_ref[:, :2]).max(axis=1)
    assert err[rec.t < 19.99].max() < 0.02
    assert err[rec.t > 20.3].max() < 0.1
    late = rec.t[err > 0.1]
    assert late.size == 0 or np.ptp(late) < 0.3


@pytest.mark.flight
def test_scenario_1_hover_thrust_settles_at_m_g_within_1_percent():
    scenario = load_scenario("paper-1", model="paper", duration_s=50.0)
    result = run_flight(scenario, "ftfosmc")
    v = scenario.plant.vehicle
    legs = hover_thrust_legs(result, v.mass_kg, v.gravity_m_s2, result.legs)
    assert len(legs) == 5
    for leg in legs:
        assert leg["mean_thrust_n"] == pytest.approx(7.2594, rel=0.01), leg


@pytest.mark.flight
@pytest.mark.parametrize("name", ["hover", "circle", "fan-gust"])
def test_bundled_scenarios_fly(name):
    scenario = load_scenario(name, duration_s=12.0 if name != "fan-gust" else None)
    result = run_flight(scenario, "ftfosmc")
    m = result.metrics()
    assert m["finite"] and result.controller_faults == 0
    rec = result.record
    late = rec.t > 4.0  # after the climb
    err = np.linalg.norm(rec.position[late] - rec.position_ref[late], axis=1)
    assert err.max() < 0.1, (name, err.max())
    if name == "fan-gust":
        # The fan pushes along -y with the drag the vehicle file documents; the loop holds position.
        assert rec.disturbance[:, 1].min() < -0.5 * 1.225 * 1.1 * 0.06 * 16 * 0.9
