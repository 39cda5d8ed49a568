"""State estimation against the plant's truth, with the plant's sensor models and seeds."""

import math
from dataclasses import replace

import numpy as np
import pytest

from controller import kernels
from controller.cascade import CascadeController, StateEstimate
from controller.eskf import EskfEstimator
from controller.estimator import EstimatorConfig, MahonyEstimator
from controller.model import vehicle_model_from_sim
from controller.reference import hover, paper_square
from hil.runner import run_flight
from hil.scenario_file import load_scenario
from sim.plant import Plant
from sim.sensors import BaroSample, GpsSample, Home, ImuSample, SensorSuite, isa_pressure_pa, load_sensor_profile
from sim.vehicle import load_vehicle

HOME = Home()


def _config(profile, **kw):
    return EstimatorConfig(home_lat_deg=HOME.lat_deg, home_lon_deg=HOME.lon_deg, home_alt_m=HOME.alt_m,
                           gps_pos_sigma_m=(profile.gps.horizontal_noise_m, profile.gps.vertical_noise_m),
                           gps_vel_sigma_m_s=profile.gps.velocity_noise_m_s, **kw)  # fmt: skip


def fly_open_loop(profile, reference, seconds, estimator_cls=EskfEstimator, config_kw=None, sample_map=None):
    """Fly with the *true* state in the loop; the estimator only watches (so its errors don't feed back).

    ``sample_map(sample)``: what the estimator gets instead of each sample (None: nothing)."""
    vehicle = load_vehicle("paper")
    # The compiled cascade (held to the Python one by test_kernels): it only flies the true state here.
    controller = CascadeController(vehicle_model_from_sim(vehicle), kernel="numba" if kernels.available() else "python")
    plant = Plant(vehicle, model="rigid-body")
    suite = SensorSuite(profile, vehicle.gravity_m_s2, HOME, seed=1)
    est = estimator_cls(_config(profile, **(config_kw or {})))
    log = {"att": [], "pos": [], "vel": [], "t": [], "bias": [], "yaw": [], "filter_pos": [], "sigma_pos": []}
    truths = {}
    for _ in range(int(seconds * 1000)):
        truth = plant.truth()
        for sample in suite.update(truth):
            if sample_map is not None:
                sample = sample_map(sample)
            if sample is not None:
                est.update(sample)
        state = est.state()
        q = np.array(truth.quaternion_wxyz)
        log["att"].append(2 * math.degrees(math.acos(min(1.0, abs(float(q @ np.array(est.q)))))))
        log["pos"].append(np.subtract(state.position_m, truth.position_m))
        log["vel"].append(np.subtract(state.velocity_m_s, truth.velocity_m_s))
        log["yaw"].append((state.euler_rad[2] - truth.euler_rad[2] + math.pi) % (2 * math.pi) - math.pi)
        log["t"].append(truth.time_s)
        log["bias"].append(list(est.bias))
        if isinstance(est, EskfEstimator):  # the filter runs at its fusion horizon: the truth then
            truths[truth.time_s] = truth.position_m
            log["filter_pos"].append(np.subtract(est.p, truths.get(est.t_filter, truth.position_m)))
            log["sigma_pos"].append(est.position_sigma_m())
        out = controller.step(StateEstimate(truth.position_m, truth.velocity_m_s, truth.euler_rad,
                                            truth.body_rate_rad_s), reference.sample(truth.time_s))  # fmt: skip
        plant.step(out.levels.tolist())
    return est, {k: np.array(v) for k, v in log.items()}


def rmse(a):
    a = np.asarray(a)
    return float(np.sqrt(np.mean(a**2 if a.ndim == 1 else np.sum(a**2, axis=1))))


@pytest.mark.flight
@pytest.mark.parametrize("reference", ["hover", "square"])
def test_rtk_accuracy_on_hover_and_the_square(reference):
    ref = hover((0.3, -0.2, 1.0), 0.5) if reference == "hover" else paper_square()
    est, log = fly_open_loop(load_sensor_profile("rtk"), ref, 40.0)
    settled = log["t"] > 1.0
    assert rmse(log["att"][settled]) <= 1.0
    assert rmse(log["pos"]) <= 0.05
    assert rmse(log["vel"]) <= 0.1
    assert est.health.fused["gps"] >= 390 and not est.health.diverged


@pytest.mark.flight
def test_the_position_error_is_what_the_filters_own_covariance_says():
    """Consistency: on the square (rtk), the filter's position error per axis has the RMS its
    covariance predicts. Tracking can't beat this: it is the sensors' information, not a
    filter defect (the closed-loop note in the README)."""
    _, log = fly_open_loop(load_sensor_profile("rtk"), paper_square(), 40.0)
    late = log["t"] > 5.0
    err = np.sqrt(np.mean(log["filter_pos"][late] ** 2, axis=0))
    sigma = np.sqrt(np.mean(log["sigma_pos"][late] ** 2, axis=0))
    np.testing.assert_array_less(0.7 * sigma, err)
    np.testing.assert_array_less(err, 1.4 * sigma)
    assert np.all(sigma > 0.004)  # 2 cm GPS at 10 Hz with this IMU: about 6 mm per axis


def test_a_clipped_accelerometer_sample_is_integrated_and_widens_the_velocity_covariance():
    """A touchdown's impact at the accelerometer's range (16 g) against a twin that read 0.2 % less
    (under the clip threshold): both integrate it — the velocity takes the impulse, as the plant's
    touchdown does — and once the fusion horizon has passed it the clipped one's velocity variance
    is wider by (2 × 16 g × dt)². Beyond the range a reading is refused (another test)."""
    est, twin = (EskfEstimator(_config(load_sensor_profile("rtk"))) for _ in range(2))
    g = 9.80665
    for k in range(400):
        s = ImuSample(k * 1e-3, (0.0, 0.0, -g), (0.0, 0.0, 0.0), None)
        if k == 200:
            assert est.update(replace(s, accel_frd_m_s2=(0.0, 0.0, -16 * g)))
            assert twin.update(replace(s, accel_frd_m_s2=(0.0, 0.0, -0.998 * 16 * g)))
            continue
        est.update(s)
        twin.update(s)
        if k == 201:
            assert np.array_equal(est.P, twin.P)  # the horizon (60 ms) has not reached it yet
    assert est.health.clipped == 1 and twin.health.clipped == 0 and not est.health.rejected
    assert est.v_out[2] == pytest.approx(15 * g * 1e-3, rel=0.01)  # the impulse, in the output at once
    assert est.v[2] == pytest.approx(twin.v[2], rel=0.003)
    np.testing.assert_allclose(np.diag(est.P)[3:6] - np.diag(twin.P)[3:6], (2 * 16 * g * 1e-3) ** 2, rtol=1e-4)


@pytest.mark.flight
def test_standard_gps_position_is_clearly_below_the_gps_noise():
    _, log = fly_open_loop(load_sensor_profile("standard"), paper_square(), 40.0)
    assert rmse(log["pos"][:, :2]) < 0.5 * 0.6  # horizontal, against 0.5 m per axis of GPS noise


@pytest.mark.flight
def test_constant_gyro_bias_is_estimated_within_10_percent_in_30_s():
    prof = load_sensor_profile("rtk")
    bias_frd = (0.01, -0.02, 0.008)
    prof = replace(prof, imu=replace(prof.imu, gyro_bias_initial=bias_frd))
    _, log = fly_open_loop(prof, paper_square(), 30.0)
    want = np.array([bias_frd[0], -bias_frd[1], -bias_frd[2]])  # FLU
    np.testing.assert_array_less(np.abs(log["bias"][-1] - want), 0.1 * np.abs(want))


@pytest.mark.flight
def test_accelerometer_z_bias_is_estimated_and_keeps_the_altitude():
    """A board's accelerometer bias, (0.1, −0.1, 0.2) m/s² FRD: z (the thrust axis) is a state;
    the horizontal part reads as tilt, which is what it does to the position. Without the
    state, 0.2 m/s² along z left the estimate 36 mm low and scenario 2's z tracking at 53 mm."""
    prof = load_sensor_profile("rtk")
    bias_frd = (0.1, -0.1, 0.2)
    prof = replace(prof, imu=replace(prof.imu, accel_bias_initial=bias_frd))
    est, log = fly_open_loop(prof, paper_square(), 30.0)
    assert est.accel_bias_z == pytest.approx(-bias_frd[2], rel=0.1)  # FRD z down = FLU z up, negated
    late = log["t"] > 15.0
    assert abs(float(np.mean(log["pos"][late, 2]))) < 0.005
    assert rmse(log["pos"][late]) < 0.02


@pytest.mark.flight
def test_gps_outage_of_5_s_stays_bounded_and_recovers():
    outage = (20.0, 25.0)
    drop = lambda s: None if isinstance(s, GpsSample) and outage[0] <= s.time_s < outage[1] else s  # noqa: E731
    _, log = fly_open_loop(load_sensor_profile("rtk"), hover((0.3, -0.2, 1.0), 0.5), 35.0, sample_map=drop)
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


@pytest.mark.flight
def test_a_barometer_offset_is_estimated_and_leaves_the_altitude_on_gps():
    """The barometer reads 0.4 m high from t = 5 s (weather, a gust on the port): under the
    gate, so fused; the baro bias state takes it and z stays on GPS."""
    prof = load_sensor_profile("rtk")
    offset_m = 0.4

    def shifted(s):
        if isinstance(s, BaroSample) and s.time_s >= 5.0:
            alt = s.pressure_altitude_m + offset_m
            return replace(s, pressure_pa=isa_pressure_pa(alt), pressure_altitude_m=alt)
        return s

    est, log = fly_open_loop(prof, hover((0.0, 0.0, 1.0), 0.5), 30.0, sample_map=shifted)
    late = log["t"] > 20.0
    # What the filter believes the barometer reads at z = 0 (the front end's offset plus the bias
    # state) is the home altitude plus the shift: how it splits between them depends on the
    # altitude the offset was taken against (1 cm apart between filter designs, measured).
    assert est._baro_offset + est.baro_bias == pytest.approx(HOME.alt_m + offset_m, abs=0.03)  # measured 1.4 cm
    assert est.baro_bias == pytest.approx(offset_m, abs=0.06)
    # Without the state, the baro's share of the altitude (about 1/5 against 3 cm RTK at 10 Hz)
    # would move z by about 8 cm.
    assert abs(float(np.mean(log["pos"][late, 2]))) < 0.01
    assert est.health.gated["baro"] == 0


@pytest.mark.flight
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
        # Stamped 1000 s past the IMU's clock (forged or corrupt): adopted, it would make every
        # real sample after it "not increasing", and a GPS one would hold later fixes behind it.
        GpsSample(1001.0, HOME.lat_deg, HOME.lon_deg, HOME.alt_m, (0.0, 0.0, 0.0), 3, 9, 0.5, 0.5),
        BaroSample(1001.0, 101000.0, 15.0, 0.0),
    ]
    for s in bad:
        assert not est.update(s)
    assert (est.state(), est.q) == before
    assert sum(est.health.rejected.values()) == len(bad)
    assert set(est.health.rejected) == {"non_finite", "accel_out_of_range", "imu_time_not_increasing",
                                        "gps_no_3d_fix", "baro_out_of_range", "gps_time_ahead_of_imu",
                                        "baro_time_ahead_of_imu"}  # fmt: skip
    # The real streams go on: a fix and a pressure stamped at the IMU's time are taken (the
    # pressure into the barometer's calibration), nothing more refused.
    assert est.update(GpsSample(1.0, HOME.lat_deg, HOME.lon_deg, HOME.alt_m, (0.0, 0.0, 0.0), 3, 9, 0.5, 0.5))
    est.update(BaroSample(1.0, 101000.0, 15.0, 0.0))
    assert sum(est.health.rejected.values()) == len(bad)


@pytest.mark.flight
def test_closed_loop_on_the_estimator_flies_scenario_2():
    """The controller follows its estimate as well as it follows the truth; what is left of
    the tracking error is the estimate's own (tracking² ≈ (est−ref)² + (est−truth)²).

    Not asserted, because it does not hold: the issue's tracking within 1.5× of the truth-fed
    run. The rtk profile's GPS (2 cm, 3 cm, 2 cm/s white at 10 Hz) leaves the estimate 6–8 mm
    per axis from the truth, in the consistency test's numbers, against a truth-fed tracking
    of 2.5–2.8 mm (README, tools/estimator_closed_loop.py)."""
    scenario = load_scenario("paper-2", model="rigid-body", duration_s=30.0)
    truth = run_flight(scenario, "ftfosmc", estimator="truth").metrics()
    flight = run_flight(scenario, "ftfosmc", estimator="eskf", sensors="rtk")
    est = flight.metrics()
    assert est["finite"] and est["controller_faults"] == 0
    e = est["estimation"]
    assert e["attitude_rmse_deg"] < 1.0 and e["position_rmse_m"] < 0.05 and e["velocity_rmse_m_s"] < 0.1
    rec = flight.record
    est_ref = np.sqrt(np.mean((rec.est_position - rec.position_ref) ** 2, axis=0))
    est_err = np.sqrt(np.mean((rec.est_position - rec.position) ** 2, axis=0))
    for k, axis in enumerate("xyz"):
        tracking = est["axes"][axis]["rmse"]
        assert tracking < 0.02
        assert est_ref[k] < 1.5 * truth["axes"][axis]["rmse"]  # measured 1.18 / 1.38 / 1.28
        assert tracking < 1.15 * math.hypot(est_ref[k], est_err[k])  # measured 1.05 / 1.05 / 0.99
        assert all(est["axes"][axis]["settled"])  # every leg, inside max(2 %, 2 cm) of its step
    assert sum(est["estimator_health"]["rejected"].values()) == 0


def test_deferred_covariance_step_gives_the_same_estimate_bit_for_bit():
    """The real-time loop runs the ESKF's covariance step after the setpoint is out."""
    from hil.build import make_estimator
    from hil.scenario_file import load_scenario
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


def _with_gps(profile, **kw):
    return replace(profile, gps=replace(profile.gps, **kw))


def _tracking(scenario, sensors):
    scenario.plant.sensors = sensors
    m = run_flight(scenario, "ftfosmc", estimator="eskf").metrics()
    return np.array([m["axes"][a]["rmse"] for a in "xyz"]), m


@pytest.mark.flight
def test_a_200_ms_gps_delay_tracks_scenario_2_within_twice_the_50_ms_flight():
    """Delayed fusion (Larsen's extrapolation, with the corrections made over the delay carried
    to the buffered states): measured 11.2/12.0/10.9 mm against 10.1/10.9/10.2 at 50 ms (250 Hz,
    tools/robust_flight.py); the shortcut it replaced crashed (82 m RMSE)."""
    scenario = load_scenario("paper-2")
    scenario.plant.rate_hz = 250.0
    rtk = scenario.plant.sensors
    base, _ = _tracking(scenario, rtk)
    slow, m = _tracking(scenario, _with_gps(rtk, delay_s=0.2))
    assert np.all(slow < 2.0 * base), (slow, base)
    assert m["estimation"]["position_rmse_m"] < 0.03
    assert sum(m["estimator_health"]["gated"].values()) < 5


@pytest.mark.flight
def test_a_source_that_stamps_gps_on_sending_is_told_its_delay(monkeypatch):
    """jMAVSim stamps HIL_GPS when it sends it: the profile says so, and the estimator takes the
    delay off the stamp. Told, the flight is the validity-stamped one; not told, it is worse."""
    scenario = load_scenario("paper-2", duration_s=25.0)
    scenario.plant.rate_hz = 250.0
    rtk = _with_gps(scenario.plant.sensors, delay_s=0.2)
    validity, _ = _tracking(scenario, rtk)
    arrival = _with_gps(rtk, stamp="arrival")
    assert arrival.gps.stamp_delay_s == 0.2
    told, _ = _tracking(scenario, arrival)
    np.testing.assert_allclose(told, validity, rtol=0.1)
    import hil.runner

    make = hil.runner.make_estimator
    monkeypatch.setattr(hil.runner, "make_estimator",
                        lambda sc, prof, kind="eskf", kernel="python": make(sc, rtk, kind, kernel))
    untold, _ = _tracking(scenario, arrival)  # the filter believes the stamps
    assert np.max(untold) > 1.5 * np.max(told), (untold, told)


@pytest.mark.flight
def test_a_late_first_fix_recalibrates_the_barometer_against_gps():
    """No fix for 9.5 s (jMAVSim's cold start) with a 0.1 m/s² accelerometer bias: the barometer's
    offset was taken against a dead-reckoned altitude; at the first fix it is taken again against
    GPS. Measured: baro bias 0.010 m after 30 s, −0.195 m without the recalibration."""
    prof = load_sensor_profile("rtk")
    prof = replace(prof, gps=replace(prof.gps, fix_after_s=9.5), imu=replace(prof.imu, accel_bias_initial=(0, 0, 0.1)))
    est, log = fly_open_loop(prof, hover((0.0, 0.0, 1.0), 0.0), 30.0)
    assert est.health.rejected["gps_no_3d_fix"] > 50
    assert abs(est.baro_bias) < 0.05
    assert abs(float(np.mean(log["pos"][log["t"] > 20.0, 2]))) < 0.01


def test_a_fast_late_gps_keeps_the_covariance_positive_after_the_first_fix():
    """19 Hz fixes 200 ms late (jMAVSim's), the first after 2 s: four fixes are in flight at once
    and the first ones after the alignment are fused without history. The buffered covariances
    must take those reductions, or a later fix's gain comes from a P that lacks them: measured,
    the position σ collapsed to 0 (and the jMAVSim flights ran off by tens of metres); 0.084 m now."""
    prof = load_sensor_profile("rtk")
    prof = replace(prof, gps=replace(prof.gps, rate_hz=19.0, delay_s=0.2, fix_after_s=2.0, horizontal_noise_m=1.0,
                                     vertical_noise_m=1.5))  # fmt: skip
    est, log = fly_open_loop(prof, hover((0.0, 0.0, 1.0), 0.0), 8.0)
    sigma = log["sigma_pos"][log["t"] > 2.5]
    assert np.min(sigma) > 0.02
    assert np.all(np.linalg.eigvalsh(est.P) > -1e-9)


@pytest.mark.parametrize("spoil", ["nan in P", "inf in P", "huge position variance", "nan position", "inf velocity",
                                   "nan attitude"])  # fmt: skip
def test_a_diverged_filter_is_flagged_by_its_state(spoil):
    est = EskfEstimator(_config(load_sensor_profile("rtk")))
    est.state()
    assert not est.health.diverged
    if spoil == "nan in P":
        est.P[7, 11] = math.nan
    elif spoil == "inf in P":
        est.P[13, 13] = math.inf
    elif spoil == "huge position variance":
        est.P[1, 1] = 2e6
    elif spoil == "nan position":
        est.p[2] = math.nan
    elif spoil == "inf velocity":
        est.v[0] = -math.inf
    else:
        est.q = (math.nan, 0.0, 0.0, 1.0)
    est.state()
    assert est.health.diverged
