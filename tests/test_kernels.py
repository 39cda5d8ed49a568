"""Compiled kernels held to their pure-Python references (issue 12)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controller import kernels
from controller.fractional import FractionalIntegralBank

pytestmark = pytest.mark.skipif(not kernels.available(), reason="numba is not installed")


@pytest.mark.flight
def test_the_fractional_bank_kernel_follows_the_reference_over_a_long_run():
    """24 channels (the cascade's count) for 20 000 steps of mixed inputs — smooth, steps, noise,
    zeros long enough to reach the subnormal flush, and a partial reset midway: the modes stay
    bit for bit the reference's (same operations in the same order); the outputs differ by
    rounding only (the kernel sums each row in order, numpy's vecdot does not): within 1e-14 of
    the sum of the terms' magnitudes."""
    rng = np.random.default_rng(3)
    orders = np.concatenate([np.full(18, 0.68), np.full(6, 0.32)])
    ref = FractionalIntegralBank(orders, 1e-3)
    fast = FractionalIntegralBank(orders, 1e-3, kernel="numba")
    worst = 0.0
    for k in range(20000):
        if 5000 <= k < 5400:
            f = np.zeros(24)
        elif k % 1000 < 3:
            f = rng.normal(size=24) * 1e3
        else:
            f = np.sin(k * 1e-3 * np.arange(1, 25)) + 0.1 * rng.normal(size=24)
        if k == 12000:
            mask = np.arange(24) % 3 == 0
            ref.reset(mask)
            fast.reset(mask)
        terms = np.sum(np.abs(ref._y * ref._wa), axis=1)
        terms = terms + np.abs(ref.local_prev * ref._f_prev) + np.abs(ref.local_now * f) + 1e-300
        a, b = ref.step(f), fast.step(f)
        worst = max(worst, float(np.max(np.abs(a - b) / terms)))
        assert np.array_equal(ref._y, fast._y), k
    assert worst < 1e-14
    assert np.array_equal(ref._f_prev, fast._f_prev)


def test_the_kernel_refuses_an_input_of_the_wrong_size():
    bank = FractionalIntegralBank([0.5, 0.5], 1e-3, kernel="numba")
    bank.step([1.0, 2.0])
    with pytest.raises(ValueError, match="expected 2 values"):
        bank.step([1.0])
    with pytest.raises(ValueError, match="kernel"):
        FractionalIntegralBank([0.5], 1e-3, kernel="fortran")


def test_the_kernels_are_compiled_before_the_first_step():
    """A numba bank or cascade compiles (or loads) its kernels when it is built: the first step in
    flight costs what every other one does."""
    FractionalIntegralBank([0.5], 1e-3, kernel="numba")
    assert set(kernels._WARM) == {"bank_commit", "bank_predict", "bank_step"}
    assert kernels.warmup() == {}  # once a process
    _cascades()
    assert len(kernels.cascade_step.signatures) == 1  # built by the cascade's construction


def _cascades(vehicle="paper", dt_s=1e-3, measured_accel=False, law="ftfosmc"):
    from controller.cascade import CascadeController
    from controller.model import vehicle_model_from_sim
    from sim.vehicle import load_vehicle

    model = vehicle_model_from_sim(load_vehicle(vehicle))
    return [CascadeController(model, law, dt_s, kernel=k, measured_accel=measured_accel)
            for k in ("python", "numba")]  # fmt: skip


OUTPUTS = ("thrust_n", "moments_nm", "levels", "achieved", "attitude_ref_rad", "attitude_rate_ref_rad_s", "sliding",
           "errors", "virtual_accel", "valid")  # fmt: skip


@pytest.mark.parametrize("vehicle, measured_accel, law", [("paper", True, "ftfosmc"), ("compact", False, "ftfosmc"),
                                                          ("paper-linear", True, "ftfosmc"), ("paper", True, "fosmc"),
                                                          ("compact", False, "fosmc"), ("paper", True, "bsmc")])
@pytest.mark.flight
def test_the_fused_cascade_kernel_follows_the_reference_on_every_path(vehicle, measured_accel, law):
    """Random states and references, small and large (the tilt limit, moment and mixer saturation
    with its yaw bisection, FTFOSMC's conditional integration), with and without a measured
    acceleration, non-finite inputs and a pitch at 90° (refused and counted, nothing fed), the
    land detector, hold/recover and a resume after a gap between steps: every output within 1e-9 (relative above 1)
    of the Python cascade, faults and landed flags equal — for each of the three laws."""
    from controller.cascade import StateEstimate
    from controller.reference import ReferenceSample

    ref_c, fast_c = _cascades(vehicle, measured_accel=measured_accel, law=law)
    assert fast_c._fast and not ref_c._fast  # the fused kernel against the Python reference
    rng = np.random.default_rng(7)
    worst = 0.0
    for k in range(6000):
        big = 10.0 if k % 50 < 10 else 0.3
        pos = tuple(rng.normal(size=3) * big)
        r3 = rng.normal(size=(3, 3)) * [[0.5], [0.2], [0.2]]
        ref = ReferenceSample(tuple(r3[0]), tuple(r3[1]), tuple(r3[2]), float(rng.normal()), float(rng.normal() * 0.1))
        euler = tuple(rng.normal(size=3) * (0.6 if big > 1 else 0.05))
        state = StateEstimate(pos, tuple(rng.normal(size=3) * big * 0.3), euler, tuple(rng.normal(size=3) * big * 0.1),
                              accel_m_s2=tuple(rng.normal(size=3)) if k % 3 else None)  # fmt: skip
        if k % 97 == 5:
            state = StateEstimate((np.nan, 0.0, 1.0), state.velocity_m_s, euler, state.body_rate_rad_s)
        elif k % 97 == 6:
            state = StateEstimate(pos, state.velocity_m_s, (0.0, 0.5 * np.pi, 0.0), state.body_rate_rad_s)
        elif 300 <= k % 1000 < 330:  # on the ground with the reference there: landed, and latched
            ref = ReferenceSample((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0)
            state = StateEstimate((0.0, 0.0, 0.01 if k % 1000 < 310 else 0.2), (0.0, 0.0, 0.1), euler,
                                  state.body_rate_rad_s)  # fmt: skip
        if k % 211 == 100:  # a gap the laws were not stepped through: fresh differences
            for c in (ref_c, fast_c):
                c.resume()
        if k % 500 == 499:
            outs = [c.hold(3.0, ref) for c in (ref_c, fast_c)]
        elif k % 700 == 699:
            outs = [c.recover(state) for c in (ref_c, fast_c)]
        else:
            outs = [c.step(state, ref) for c in (ref_c, fast_c)]
        for name in OUTPUTS:
            a, b = np.asarray(getattr(outs[0], name), dtype=float), np.asarray(getattr(outs[1], name), dtype=float)
            assert a.shape == b.shape
            finite = np.isfinite(a)
            assert np.array_equal(finite, np.isfinite(b)), (k, name)
            d = float(np.max(np.abs(a[finite] - b[finite]) / np.maximum(1.0, np.abs(a[finite])), initial=0.0))
            worst = max(worst, d)
            assert d < 1e-9, (k, name, a, b)
        assert (ref_c.faults, ref_c.landed) == (fast_c.faults, fast_c.landed)
    assert ref_c.faults > 100 and worst < 1e-9


@pytest.mark.flight
@pytest.mark.parametrize("vehicle", ["paper", "compact", "paper-linear"])
def test_the_mixer_kernel_follows_the_reference_through_its_saturations(vehicle):
    """Collectives from nothing to past the ceiling and moments up to 3× one axis's limit: the
    roll/pitch spread cut, the yaw bisection and the collective shift all taken (counted), levels
    and achieved wrench equal to the Python mixer's."""
    from controller import kernels

    _, fast_c = _cascades(vehicle)
    mixer = fast_c.mixer
    lim = mixer.moment_limits()
    rng = np.random.default_rng(2)
    span = mixer.t_max - mixer.t_min
    paths = {"spread": 0, "yaw": 0, "none": 0}
    st, out = np.zeros(kernels.STATE_SIZE), np.zeros(kernels.OUT_SIZE)
    for _ in range(5000):
        thrust = float(rng.uniform(0.0, 1.3 * 4 * mixer.t_max))
        moments = rng.uniform(-1.0, 1.0, 3) * lim * rng.choice([0.3, 1.0, 3.0])
        ref = mixer.mix(thrust, moments)
        kernels._mix(fast_c._kp, thrust, moments, st, out)
        np.testing.assert_allclose(out[4:8], ref.levels, rtol=1e-14, atol=1e-14)
        np.testing.assert_allclose(out[8:12], ref.achieved, rtol=1e-13, atol=1e-13)
        rp = mixer.inverse[:, 1:3] @ moments[:2]
        both = rp + mixer.inverse[:, 3] * moments[2]
        paths["spread" if np.ptp(rp) > span else "yaw" if np.ptp(both) > span else "none"] += 1
    assert min(paths.values()) > 100, paths


@pytest.mark.parametrize("model, estimator, law", [("paper", "truth", "ftfosmc"), ("rigid-body", "eskf", "ftfosmc"),
                                                    ("paper", "truth", "fosmc"), ("rigid-body", "truth", "bsmc")])
@pytest.mark.flight
def test_a_whole_flight_on_the_fused_cascade_matches_the_reference(model, estimator, law):
    """Scenario 2 through every phase at 1 kHz on the compiled cascade against the Python one:
    positions within 1e-9 m and rotor thrusts within 1e-9 of their range at every step. Not bit
    for bit: the fractional memories' row sums run in another order than numpy's (1e-16), and the
    ESKF-fed loop carries that rounding to ~1e-7 rad/s of a 600 rad/s rotor command.
    ``tools/bench_kernels.py --verify`` flies the issue's full set (60 s, both models, both feeds)."""
    from dataclasses import replace

    from hil.build import resolve_controller_config
    from hil.runner import run_flight
    from hil.scenario_file import load_scenario

    runs = []
    for kernel in ("python", "numba"):
        sc = load_scenario("paper-2", duration_s=20.0 if law == "ftfosmc" else 10.0, model=model)
        cfg = replace(resolve_controller_config(sc, law), kernel=kernel)
        runs.append(run_flight(sc, estimator=estimator, controller_config=cfg).full_record)
    ref, fast = runs
    assert len(ref.t) == len(fast.t) > (20000 if law == "ftfosmc" else 10000)
    assert np.max(np.abs(ref.position - fast.position)) < 1e-9
    # In thrust (ω² for the paper's speed-commanded rotors): a rotor the mixer puts exactly at zero
    # thrust is there to a rounding (1e-17 N), which the square root makes 5e-6 rad/s.
    assert np.max(np.abs(ref.levels**2 - fast.levels**2)) < 1e-9 * np.max(ref.levels**2)


@pytest.mark.flight
@pytest.mark.parametrize("scenario", ["paper-2", "fan-gust"])
@pytest.mark.parametrize("model", ["paper", "rigid-body"])
@pytest.mark.parametrize("lag_s, ground", [(0.0, "flat"), (0.02, "holding")])
def test_the_compiled_plant_step_is_the_reference_bit_for_bit(scenario, model, lag_s, ground):
    """The plant's RK4 step compiled against sim.dynamics: 8 s of commands that lift the vehicle
    off the ground (flat, or holding it), fly it through the paper's disturbance or the fan bench
    (fans and Dryden turbulence: drag on the stage's own velocity and attitude), and set it down
    again, with a non-finite and an out-of-range command on the way: every state, every external
    wrench, air velocity, truth and counter bit for bit the same (same operations in the same order)."""
    from dataclasses import replace

    from hil.scenario_file import load_scenario
    from sim.plant import GroundModel

    runs = []
    for kernel in ("python", "numba"):
        sc = load_scenario(scenario, model=model)
        v = sc.plant.vehicle
        sc.plant.vehicle = replace(v, actuator=replace(v.actuator, time_constant_s=lag_s))
        sc.plant.ground = GroundModel(ground)
        plant = sc.plant.build_plant()
        plant.kernel = kernel
        plant.__post_init__()
        assert plant._fast == (kernel == "numba")
        hover = plant.vehicle.hover_level()
        states, wrenches, truths = [], [], []
        for k in range(8000):
            lift = 1.15 if k < 3000 else 0.999 if k < 6000 else 0.9
            cmd = [hover * lift * (1.0 + 0.02 * np.sin(0.013 * k + i)) for i in range(4)]
            if k == 4000:
                cmd[2] = float("nan")
            elif k == 4500:
                cmd[1] = 1e9
            plant.step(cmd)
            states.append(list(plant.state))
            wrenches.append((*plant.disturbances.last_wrench, *plant.disturbances.last_air_velocity))
            truths.append(plant.truth())
        runs.append((np.array(states), np.array(wrenches), plant.counters, truths, plant.disturbances.origin_s))
    (s_ref, w_ref, c_ref, t_ref, o_ref), (s_fast, w_fast, c_fast, t_fast, o_fast) = runs
    assert s_ref[:, 2].max() > 0.5 and s_ref[-1, 2] == 0.0  # it flew and came down
    assert np.array_equal(s_ref, s_fast) and np.array_equal(w_ref, w_fast)
    assert c_ref == c_fast and c_ref.rejected_non_finite == 1 and c_ref.clamped == 1
    assert t_ref == t_fast and o_ref == o_fast
    assert sum(t.on_ground for t in t_ref) > 1000 and np.ptp(w_ref[:, 0]) > 0  # it sat, and was pushed


class _OwnSource:
    """A disturbance source of the user's own class: the compiled plant takes its stage inputs
    from Python."""

    def acceleration(self, t):
        return (0.3 * math.sin(2.0 * t), -0.2, 0.1 * math.cos(t), 0.05, -0.04 * t, 0.02)


@pytest.mark.flight
@pytest.mark.parametrize("model", ["paper", "rigid-body"])
def test_every_disturbance_source_kind_on_the_compiled_plant_is_the_reference_bit_for_bit(model):
    """Knocks, the four air-profile shapes, the paper's profile on some axes with a phase, Dryden
    turbulence, a source of the user's own class and the lift-off clock, on the fused step against
    the reference: every state, wrench, air velocity and truth bit for bit."""
    from sim.disturbances import AirProfile, DisturbanceSet, DrydenTurbulence, Knock, PaperDisturbance
    from sim.plant import InitialState, Plant
    from sim.vehicle import load_vehicle

    v = load_vehicle("paper")
    hover = v.hover_level()

    def sources(own):
        direct = [PaperDisturbance(0.2, (True, False, True, False, True, True), phase_rad=0.9),
                  Knock(1.5, 0.3, (1.0, -2.0, 0.5, 3.0, -1.0, 0.2))] + ([_OwnSource()] if own else [])
        air = [AirProfile("step", (0.0, 1.0, 0.0), 2.0, 0.5, 1.0),
               AirProfile("ramp", (1.0, 0.0, 0.0), 3.0, 1.0, 1.0, 0.7),
               AirProfile("gust", (0.6, 0.8, 0.0), 4.0, 2.0, 1.2),
               AirProfile("sinusoid", (0.0, 0.0, 1.0), 0.5, 0.2, 0.0, amplitude_m_s=0.4, frequency_hz=1.3)]
        turb = [DrydenTurbulence(4.0, 2.0, 1.0, (1.0, 0.0, 0.0), 100.0, seed=3)]
        return DisturbanceSet(v, direct=direct, air=air, turbulence=turb, clock="liftoff")

    for own in (False, True):
        runs = []
        for kernel in ("python", "numba"):
            plant = Plant(v, model=model, disturbances=sources(own), kernel=kernel, initial=InitialState())
            assert plant._fast == (kernel == "numba") and (plant._kg[9] == (not own) if plant._fast else True)
            rows = []
            for k in range(4000):
                lift = 1.2 if k < 1500 else 0.98
                plant.step([hover * lift * (1.0 + 0.01 * np.cos(0.01 * k + i)) for i in range(4)])
                t = plant.truth()
                d = plant.disturbances
                rows.append((*plant.state, *d.last_wrench, *d.last_air_velocity, t.time_s, *t.position_m,
                             *t.velocity_m_s, *t.accel_m_s2, *t.quaternion_wxyz, *t.euler_rad, *t.body_rate_rad_s,
                             *t.actuator_levels, t.thrust_n, *t.moments_nm, t.on_ground))  # fmt: skip
            runs.append((np.array(rows), plant.disturbances.origin_s))
        (ref, o_ref), (fast, o_fast) = runs
        assert o_ref is not None and o_ref == o_fast  # the lift-off clock started, at the same step
        assert np.array_equal(ref, fast)
        n = len(plant.state)
        assert np.ptp(ref[:, n]) > 0.1 and np.ptp(ref[:, n + 6]) > 0.1  # pushed, and blown on



@pytest.mark.flight
def test_the_kernel_flag_selects_the_reference_for_the_controller_and_the_plant(tmp_path):
    """``ftfosmc simulate --kernel python`` flies the whole Python reference (cascade and plant),
    ``--kernel numba`` the compiled one; the flights agree and each says which it flew."""
    import json

    from hil.cli import main as cli

    out = {}
    for kernel in ("python", "numba"):
        path = tmp_path / f"{kernel}.json"
        assert cli(["simulate", "--no-figures", "--scenario", "hover", "--duration", "6", "--estimator", "truth",
                    "--kernel", kernel, "--json", str(path), "--no-rrd"]) == 0  # fmt: skip
        out[kernel] = json.loads(path.read_text())
    assert out["python"]["controller_config"]["kernel"] == "python"
    assert out["numba"]["controller_config"]["kernel"] == "numba"
    for axis in "xyz":
        a, b = out["python"]["axes"][axis]["rmse"], out["numba"]["axes"][axis]["rmse"]
        assert abs(a - b) < 1e-9
    assert out["python"]["axes"]["z"]["rmse"] > 0  # it flew (the take-off's climb)


@pytest.mark.parametrize("profile_name, noise", [("standard", True), ("rtk", True), ("rtk", False)])
def test_the_compiled_imu_gives_the_reference_samples_bit_for_bit(profile_name, noise):
    """The IMU's compiled sample against the Python one on a plant's flight (lift-off, a flight
    through the paper's disturbance, a hard touchdown whose spike clips the accelerometer) and on
    truths with non-finite and out-of-range fields: the same samples and biases, bit for bit."""
    from dataclasses import replace

    from sim.disturbances import DisturbanceSet, PaperDisturbance
    from sim.plant import InitialState, Plant
    from sim.sensors import SensorSuite, load_sensor_profile
    from sim.vehicle import load_vehicle

    v = load_vehicle("paper")
    hover = v.hover_level()
    plant = Plant(v, model="rigid-body", disturbances=DisturbanceSet(v, direct=[PaperDisturbance(0.5)]),
                  initial=InitialState(position_m=(0.0, 0.0, 0.3)))  # fmt: skip
    truths = []
    for k in range(3000):
        lift = 1.3 if k < 800 else 0.0  # up, then the motors cut: a fall onto the ground
        plant.step([hover * lift] * 4)
        truths.append(plant.truth())
    odd = truths[100]
    last = truths[-1].time_s
    truths += [replace(odd, time_s=last + 0.01 * (i + 1), accel_m_s2=a, body_rate_rad_s=w) for i, (a, w) in
               enumerate([((math.nan, 0.0, 1.0), (0.0, math.inf, 0.0)), ((1e6, -1e6, 0.0), (40.0, -40.0, 1e9)),
                          ((-math.inf, 0.0, 0.0), (math.nan, 0.0, 0.0))])]  # fmt: skip
    prof = load_sensor_profile(profile_name, noise=noise)
    runs = []
    for kernel in ("python", "numba"):
        suite = SensorSuite(prof, v.gravity_m_s2, seed=7, kernel=kernel)
        assert suite.imu._fast == (kernel == "numba")
        samples = [s for t in truths for s in [suite.imu.sample(t)] if s is not None]
        runs.append((samples, suite.imu.biases))
    (ref, b_ref), (fast, b_fast) = runs
    assert len(ref) == len(fast) > 2000
    a_ref = np.array([(*s.accel_frd_m_s2, *s.gyro_frd_rad_s, *s.mag_frd_gauss, s.time_s) for s in ref])
    a_fast = np.array([(*s.accel_frd_m_s2, *s.gyro_frd_rad_s, *s.mag_frd_gauss, s.time_s) for s in fast])
    assert np.array_equal(a_ref, a_fast, equal_nan=True) and b_ref == b_fast
    lim = prof.imu.accel_range_m_s2
    assert np.sum(np.abs(a_ref[:, :3]) == lim) >= 2 and np.isnan(a_ref).any()  # clipped, and NaN kept
    assert all(type(x) is float for x in fast[-1].accel_frd_m_s2)
