"""The ESKF's compiled matrix work (controller.eskf_kernels) held to the numpy reference: each
kernel alone on random inputs (accepted, gated, inhibited), and both filters side by side on a
recorded flight's sensor stream with delayed GPS and clipped accelerometer samples."""

from dataclasses import replace

import numpy as np
import pytest

from controller.cascade import CascadeController, StateEstimate
from controller.eskf import N_ERROR, EskfEstimator
from controller.estimator import EstimatorConfig
from controller.model import vehicle_model_from_sim
from controller.reference import paper_square
from sim.plant import Plant
from sim.sensors import Home, ImuSample, SensorSuite, load_sensor_profile
from sim.vehicle import load_vehicle

HOME = Home()


def _random_spd(rng, n=N_ERROR):
    a = rng.normal(size=(n, n))
    return a @ a.T * 1e-2 + np.eye(n) * 1e-3


def _rotation(rng):
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    return q * np.sign(np.linalg.det(q))


def _pair(**kw):
    cfg = EstimatorConfig(home_lat_deg=HOME.lat_deg, home_lon_deg=HOME.lon_deg, home_alt_m=HOME.alt_m,
                          gps_pos_sigma_m=(0.02, 0.03), gps_vel_sigma_m_s=0.02, **kw)  # fmt: skip
    return EskfEstimator(cfg), EskfEstimator(cfg, kernel="numba")


def test_the_covariance_step_kernel_is_the_reference_up_to_rounding():
    rng = np.random.default_rng(4)
    ref, fast = _pair()
    worst = 0.0
    for _ in range(200):
        P = _random_spd(rng)
        acc = np.concatenate([rng.normal(size=3) * 0.05, rng.normal(size=3) * 0.01, [0.005]])
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        for f in (ref, fast):
            f.P, f._acc, f._acc_n, f.q_filter = P.copy(), acc.tolist(), 5, tuple(q)
        ref._propagate_covariance()
        fast._propagate_covariance()
        assert np.array_equal(ref._phi, fast._phi)  # Φ itself: the same operations
        assert np.array_equal(fast.P, fast.P.T)
        worst = max(worst, float(np.max(np.abs(ref.P - fast.P)) / np.max(np.abs(ref.P))))
    assert worst < 1e-14


@pytest.mark.parametrize("rows", [1, 3])
def test_the_update_kernel_accepts_gates_and_inhibits_as_the_reference(rows):
    rng = np.random.default_rng(5 + rows)
    ref, fast = _pair(mag_field_ned_gauss=None)  # no magnetometer: yaw and its gyro bias are inhibited
    assert ref._inhibited == [8, 11]
    accepted = gated = 0
    for i in range(300):
        P = _random_spd(rng)
        h = rng.normal(size=(rows, N_ERROR)) * (rng.random((rows, N_ERROR)) < 0.3)
        h[:, 0] += 1.0
        r = rng.random(rows) * 1e-2 + 1e-4
        scale = 10.0 if i % 3 == 0 else 0.05  # every third far outside the gate
        innovation = rng.normal(size=rows) * scale
        for f in (ref, fast):
            f.P, f.p, f.v, f.bias, f.q_filter = P.copy(), [0.0] * 3, [0.0] * 3, [0.0] * 3, (1.0, 0.0, 0.0, 0.0)
        ok_ref = ref._correct(None, innovation, r, "x", h_rows=h)
        ok_fast = fast._correct(None, innovation, r, "x", h_rows=h)
        assert ok_ref == ok_fast
        accepted += ok_ref
        gated += not ok_ref
        np.testing.assert_allclose(fast.P, ref.P, rtol=0, atol=1e-13 * np.max(np.abs(P)))
        np.testing.assert_allclose(fast.p + fast.v + fast.bias, ref.p + ref.v + ref.bias, rtol=0, atol=1e-12)
        assert fast.bias[2] == 0.0  # the inhibited yaw bias learns nothing
    assert accepted > 50 and gated > 50
    assert ref.health.gated["x"] == fast.health.gated["x"] == gated


def _stream(seconds, gps_delay_s, seed=3):
    vehicle = load_vehicle("paper")
    prof = load_sensor_profile("rtk")
    prof = replace(prof, gps=replace(prof.gps, delay_s=gps_delay_s))
    suite = SensorSuite(prof, vehicle.gravity_m_s2, HOME, seed=seed)
    plant = Plant(vehicle)
    ctrl = CascadeController(vehicle_model_from_sim(vehicle))
    ref = paper_square()
    out = []
    for _ in range(int(seconds * 1000)):
        truth = plant.truth()
        out.extend(suite.update(truth))
        cmd = ctrl.step(StateEstimate(truth.position_m, truth.velocity_m_s, truth.euler_rad, truth.body_rate_rad_s),
                        ref.sample(truth.time_s))  # fmt: skip
        plant.step(cmd.levels.tolist())
    return out


@pytest.mark.parametrize("gps_delay_s", [0.05, 0.2])
def test_the_compiled_filter_follows_the_reference_over_a_flight(gps_delay_s):
    """8 s of the square, GPS 50 or 200 ms late (4 fixes in flight at once, the fusion horizon
    behind them), every 500th IMU sample clipped (its covariance widening at the horizon): the
    same decisions and counts, every state within 1e-12, P within 1e-11 — and P stays positive
    definite in both (it did not with the Larsen-extrapolated fusion this replaced)."""
    stream = _stream(8.0, gps_delay_s)
    ref, fast = _pair(fusion_horizon_s=gps_delay_s + 0.01)
    worst_state = worst_p = 0.0
    least = np.inf
    n_imu = 0
    for s in stream:
        if isinstance(s, ImuSample):
            n_imu += 1
            if n_imu % 500 == 0:
                s = replace(s, accel_frd_m_s2=(500.0, 0.0, -9.8))
        ref.update(s)
        fast.update(s)
        a = np.array(ref.p + ref.v + list(ref.q) + list(ref.q_filter) + ref.bias + ref.p_out + ref.v_out
                     + [ref.baro_bias, ref.accel_bias_z])  # fmt: skip
        b = np.array(fast.p + fast.v + list(fast.q) + list(fast.q_filter) + fast.bias + fast.p_out + fast.v_out
                     + [fast.baro_bias, fast.accel_bias_z])  # fmt: skip
        worst_state = max(worst_state, float(np.max(np.abs(a - b))))
        worst_p = max(worst_p, float(np.max(np.abs(ref.P - fast.P)) / np.max(np.abs(ref.P))))
        if n_imu % 50 == 0:
            least = min(least, float(np.linalg.eigvalsh(ref.P).min()))
    assert ref.health.fused == fast.health.fused and ref.health.gated == fast.health.gated
    assert ref.health.rejected == fast.health.rejected
    assert ref.health.rejected.get("accel_out_of_range", 0) == 16
    assert ref.health.fused["gps"] > 70 and ref.health.fused["gps_late"] == 0
    assert worst_state < 1e-12 and worst_p < 1e-11
    assert least > 0.0
