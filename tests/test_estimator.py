"""State estimation against the plant's truth, with the plant's sensor models and seeds."""

import math
from dataclasses import replace

import numpy as np
import pytest

from controller.cascade import CascadeController, StateEstimate
from controller.eskf import EskfEstimator
from controller.estimator import EstimatorConfig, MahonyEstimator
from controller.model import vehicle_model_from_sim
from controller.reference import hover, paper_square
from hil.runner import load_scenario, run_flight
from sim.plant import Plant
from sim.sensors import BaroSample, GpsSample, Home, ImuSample, SensorSuite, isa_pressure_pa, load_sensor_profile
from sim.vehicle import load_vehicle

HOME = Home()


def _config(profile, **kw):
    return EstimatorConfig(home_lat_deg=HOME.lat_deg, home_lon_deg=HOME.lon_deg, home_alt_m=HOME.alt_m,
                           gps_pos_sigma_m=(profile.gps.horizontal_noise_m, profile.gps.vertical_noise_m),
                           gps_vel_sigma_m_s=profile.gps.velocity_noise_m_s, **kw)  # fmt: skip


def fly_open_loop(profile, reference, seconds, estimator_cls=EskfEstimator, config_kw=None, sample_filter=None):
    """Fly with the *true* state in the loop; the estimator only watches (so its errors don't feed back)."""
    vehicle = load_vehicle("paper")
    controller = CascadeController(vehicle_model_from_sim(vehicle))
    plant = Plant(vehicle, model="rigid-body")
    suite = SensorSuite(profile, vehicle.gravity_m_s2, HOME, seed=1)
    est = estimator_cls(_config(profile, **(config_kw or {})))
    log = {"att": [], "pos": [], "vel": [], "t": [], "bias": [], "yaw": []}
    for _ in range(int(seconds * 1000)):
        truth = plant.truth()
        for sample in suite.update(truth):
            if sample_filter is None or sample_filter(sample):
                est.update(sample)
        state = est.state()
        q = np.array(truth.quaternion_wxyz)
        log["att"].append(2 * math.degrees(math.acos(min(1.0, abs(float(q @ np.array(est.q)))))))
        log["pos"].append(np.subtract(state.position_m, truth.position_m))
        log["vel"].append(np.subtract(state.velocity_m_s, truth.velocity_m_s))
        log["yaw"].append((state.euler_rad[2] - truth.euler_rad[2] + math.pi) % (2 * math.pi) - math.pi)
        log["t"].append(truth.time_s)
        log["bias"].append(list(est.bias))
        out = controller.step(StateEstimate(truth.position_m, truth.velocity_m_s, truth.euler_rad,
                                            truth.body_rate_rad_s), reference.sample(truth.time_s))  # fmt: skip
        plant.step(out.levels.tolist())
    return est, {k: np.array(v) for k, v in log.items()}


def rmse(a):
    a = np.asarray(a)
    return float(np.sqrt(np.mean(a**2 if a.ndim == 1 else np.sum(a**2, axis=1))))


@pytest.mark.parametrize("reference", ["hover", "square"])
def test_rtk_accuracy_on_hover_and_the_square(reference):
    ref = hover((0.3, -0.2, 1.0), 0.5) if reference == "hover" else paper_square()
    est, log = fly_open_loop(load_sensor_profile("rtk"), ref, 40.0)
    settled = log["t"] > 1.0
    assert rmse(log["att"][settled]) <= 1.0
    assert rmse(log["pos"]) <= 0.05
    assert rmse(log["vel"]) <= 0.1
    assert est.health.fused["gps"] >= 390 and not est.health.diverged


def test_standard_gps_position_is_clearly_below_the_gps_noise():
    _, log = fly_open_loop(load_sensor_profile("standard"), paper_square(), 40.0)
    assert rmse(log["pos"][:, :2]) < 0.5 * 0.6  # horizontal, against 0.5 m per axis of GPS noise


def test_constant_gyro_bias_is_estimated_within_10_percent_in_30_s():
    prof = load_sensor_profile("rtk")
    bias_frd = (0.01, -0.02, 0.008)
    prof = replace(prof, imu=replace(prof.imu, gyro_bias_initial=bias_frd))
    _, log = fly_open_loop(prof, paper_square(), 30.0)
    want = np.array([bias_frd[0], -bias_frd[1], -bias_frd[2]])  # FLU
    np.testing.assert_array_less(np.abs(log["bias"][-1] - want), 0.1 * np.abs(want))


def test_gps_outage_of_5_s_stays_bounded_and_recovers():
    outage = (20.0, 25.0)
    keep = lambda s: not (isinstance(s, GpsSample) and outage[0] <= s.time_s < outage[1])  # noqa: E731
    _, log = fly_open_loop(load_sensor_profile("rtk"), hover((0.3, -0.2, 1.0), 0.5), 35.0, sample_filter=keep)
    t, err = log["t"], np.linalg.norm(log["pos"], axis=1)
    during = (t >= outage[0]) & (t < outage[1] + 0.2)
    assert err[during].max() < 1.0  # dead reckoning on the IMU for 5 s (measured: 0.11 m)
    assert err[(t > outage[1] + 3.0)].max() < 0.06  # back to RTK accuracy within 3 s


def test_a_20_m_barometer_spike_is_rejected_by_the_gate():
    prof = load_sensor_profile("rtk")
    est = EskfEstimator(_config(prof))
    vehicle = load_vehicle("paper")
    suite = SensorSuite(prof, vehicle.gravity_m_s2, HOME, seed=2)
    plant = Plant(vehicle)
    spiked = False
    for k in range(3000):
        plant.step((0.0,) * 4)
        for s in suite.update(plant.truth()):
            if isinstance(s, BaroSample) and k >= 2000 and not spiked:
                s = replace(s, pressure_pa=isa_pressure_pa(HOME.alt_m + 20.0))
                spiked = True
            est.update(s)
    assert spiked and est.health.gated["baro"] == 1
    assert abs(est.state().position_m[2]) < 0.05


def test_without_a_magnetometer_yaw_drifts_no_faster_than_the_gyro_bias_allows():
    prof = load_sensor_profile("rtk")
    bz = 0.004  # rad/s about FRD z
    prof = replace(prof, imu=replace(prof.imu, gyro_bias_initial=(0.0, 0.0, bz)))
    _, log = fly_open_loop(prof, hover((0.0, 0.0, 1.0), 0.0), 30.0, config_kw={"mag_field_ned_gauss": None})
    t = log["t"]
    # Yaw is dead-reckoned on the gyro when there is no heading source (its error state and the
    # yaw bias are inhibited): the drift is the bias's, b t, plus the angle random walk.
    assert np.all(np.abs(log["yaw"]) <= bz * t + 0.02)
    assert abs(log["yaw"][-1]) > 0.5 * bz * t[-1]  # it does drift: hover leaves yaw unobservable


@pytest.mark.parametrize("cls", [EskfEstimator, MahonyEstimator])
def test_bad_samples_are_rejected_counted_and_never_fused(cls):
    prof = load_sensor_profile("rtk")
    est = cls(_config(prof))
    good = ImuSample(1.0, (0.0, 0.0, -9.81), (0.0, 0.0, 0.0), (0.21, 0.015, 0.42))
    assert est.update(good)
    before = (est.state(), est.q)
    bad = [
        ImuSample(1.001, (math.nan, 0.0, -9.81), (0.0, 0.0, 0.0), (0.2, 0.0, 0.4)),
        ImuSample(1.002, (0.0, 0.0, -200.0), (0.0, 0.0, 0.0), (0.2, 0.0, 0.4)),
        ImuSample(1.003, (0.0, 0.0, -9.81), (math.inf, 0.0, 0.0), (0.2, 0.0, 0.4)),
        ImuSample(0.5, (0.0, 0.0, -9.81), (0.0, 0.0, 0.0), (0.2, 0.0, 0.4)),  # time going backwards
        GpsSample(1.0, HOME.lat_deg, HOME.lon_deg, HOME.alt_m, (0.0, 0.0, 0.0), 3, 0, 0.5, 0.5),  # no satellites
        GpsSample(1.1, HOME.lat_deg, HOME.lon_deg, HOME.alt_m, (0.0, 0.0, 0.0), 1, 9, 0.5, 0.5),  # no 3D fix
        GpsSample(1.2, math.nan, HOME.lon_deg, HOME.alt_m, (0.0, 0.0, 0.0), 3, 9, 0.5, 0.5),
        BaroSample(1.3, -5.0, 15.0, 0.0),
    ]
    for s in bad:
        assert not est.update(s)
    assert (est.state(), est.q) == before
    assert sum(est.health.rejected.values()) == len(bad)
    assert set(est.health.rejected) == {"non_finite", "accel_out_of_range", "imu_time_not_increasing",
                                        "gps_no_3d_fix", "baro_out_of_range"}  # fmt: skip


def test_closed_loop_on_the_estimator_flies_scenario_2():
    scenario = load_scenario("paper-2", model="rigid-body", duration_s=30.0)
    truth = run_flight(scenario, "ftfosmc", estimator="truth").metrics()
    est = run_flight(scenario, "ftfosmc", estimator="eskf", sensors="rtk").metrics()
    assert est["finite"] and est["controller_faults"] == 0
    e = est["estimation"]
    assert e["attitude_rmse_deg"] < 1.0 and e["position_rmse_m"] < 0.05 and e["velocity_rmse_m_s"] < 0.1
    for axis in ("x", "y", "z"):
        # Bounded by the estimate, not by the law: RTK's 2 cm noise against a 6 mm (2 %) band.
        assert est["axes"][axis]["rmse"] < 0.02
        assert est["axes"][axis]["rmse"] < 6 * truth["axes"][axis]["rmse"]
    assert sum(est["estimator_health"]["rejected"].values()) == 0


def test_deferred_covariance_step_gives_the_same_estimate_bit_for_bit():
    """The real-time loop runs the ESKF's covariance step after the setpoint is out."""
    from hil.runner import load_scenario, make_estimator
    from sim.plant import InitialState, Plant
    from sim.sensors import SensorSuite
    from sim.vehicle import load_vehicle

    sc = load_scenario("hover")
    v = load_vehicle("paper")
    h = v.hover_level()
    plant = Plant(v, initial=InitialState(position_m=(0, 0, 2.0), actuator_levels=(h,) * 4))
    suite = SensorSuite(sc.plant.sensors, v.gravity_m_s2, sc.plant.home, 3)
    now, later = make_estimator(sc, sc.plant.sensors), make_estimator(sc, sc.plant.sensors)
    later.defer_covariance = True
    deferred_steps = 0
    for k in range(3000):
        c = h + 3.0 * math.sin(k / 200.0)
        plant.step((c + 1.0, c - 1.0, c, c))
        for s in suite.update(plant.truth()):
            now.update(s)
            later.update(s)
            deferred_steps += later._covariance_due
        assert later.state() == now.state()  # what the controller reads, before the deferred work
        later.finish_cycle()
    assert deferred_steps > 400
    assert np.array_equal(later.P, now.P) and later.q == now.q
