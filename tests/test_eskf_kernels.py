"""The ESKF's compiled matrix work (controller.eskf_kernels) held to the numpy reference: each
kernel alone on random inputs (accepted, gated, inhibited), and both filters side by side on a
recorded flight's sensor stream with delayed GPS, clipped accelerometer samples and a ring that
has to grow."""

from dataclasses import replace

import numpy as np
import pytest

from controller import eskf_kernels as ek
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
            f.P, f._acc, f._acc_n, f.q = P.copy(), acc.tolist(), 5, tuple(q)
        ref._propagate_covariance()
        fast._propagate_covariance()
        assert np.array_equal(ref._phi, fast._phi)  # Φ itself: the same operations
        assert np.array_equal(fast.P, fast.P.T)
        worst = max(worst, float(np.max(np.abs(ref.P - fast.P)) / np.max(np.abs(ref.P))))
        # The present P is the newest buffered one in both (an accelerometer clip widens both).
        assert np.shares_memory(fast.P, fast._ring.P) and ref.P is ref._cov_history[-1][2]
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
            f.P, f.p, f.v, f.bias, f.q = P.copy(), [0.0] * 3, [0.0] * 3, [0.0] * 3, (1.0, 0.0, 0.0, 0.0)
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


@pytest.mark.parametrize("gps_delay_s, history_s, clip", [(0.05, 0.5, True), (0.2, 1.0, False)])
def test_the_compiled_filter_follows_the_reference_over_a_flight(gps_delay_s, history_s, clip):
    """8 s of the square, GPS 50 or 200 ms late (4 fixes in flight at once); at 50 ms every
    500th IMU sample clipped (the accelerometer-clip widening of the present P, which is the
    newest buffered one); at 1 s of history the ring of 128 covariance steps has to grow to 200.
    (Not clipped at 200 ms: there the reference's P loses definiteness after a clip — a defect
    of the delayed fusion recorded in docs/hot-path.md — and amplifies rounding 10⁶-fold.)"""
    stream = _stream(8.0, gps_delay_s)
    ref, fast = _pair(history_s=history_s)
    worst_state = worst_p = 0.0
    n_imu = 0
    for s in stream:
        if isinstance(s, ImuSample):
            n_imu += 1
            if clip and n_imu % 500 == 0:
                s = replace(s, accel_frd_m_s2=(500.0, 0.0, -9.8))
        ref.update(s)
        fast.update(s)
        a = np.array(ref.p + ref.v + list(ref.q) + ref.bias + [ref.baro_bias, ref.accel_bias_z])
        b = np.array(fast.p + fast.v + list(fast.q) + fast.bias + [fast.baro_bias, fast.accel_bias_z])
        worst_state = max(worst_state, float(np.max(np.abs(a - b))))
        worst_p = max(worst_p, float(np.max(np.abs(ref.P - fast.P)) / np.max(np.abs(ref.P))))
    assert ref.health.fused == fast.health.fused and ref.health.gated == fast.health.gated
    assert ref.health.rejected == fast.health.rejected
    assert ref.health.rejected.get("accel_out_of_range", 0) == (16 if clip else 0)
    assert ref.health.fused["gps"] > 70
    assert worst_state < 1e-12 and worst_p < 1e-11
    assert len(fast._ring.t) == (256 if history_s > 0.64 else 128)
    # The buffered covariances (the delayed fixes rewrite them) match too.
    ring = fast._ring
    buffered = [ring.P[s] for s in ring.slots(0)]
    assert len(buffered) == len(ref._cov_history)
    for p_fast, (_, _, p_ref) in zip(buffered, ref._cov_history):
        assert np.max(np.abs(p_fast - p_ref)) < 1e-11 * np.max(np.abs(p_ref))


def test_the_delayed_update_kernel_gates_on_the_past_covariance():
    """A fix far outside the gate leaves the present P, the buffered ones and the state alone."""
    stream = _stream(3.0, 0.2)
    _, fast = _pair()
    for s in stream:
        fast.update(s)
    ring = fast._ring
    before_ring, before_p, before_pos = ring.P.copy(), fast.P.copy(), list(fast.p)
    t = float(ring.t[ring.slots(0)[ring.count // 2]])
    past = fast._past_covariance(t)
    assert past is not None and len(past[2]) > 10
    assert fast._correct_delayed(slice(0, 3), np.array([50.0, 0.0, 0.0]), np.full(3, 1e-4), "gps_position",
                                 past) is None  # fmt: skip
    assert fast.health.gated["gps_position"] == 1
    assert np.array_equal(ring.P, before_ring) and np.array_equal(fast.P, before_p) and fast.p == before_pos
    # Within the gate: all of them move, and the present P stays symmetric positive definite.
    assert fast._correct_delayed(slice(0, 3), np.array([0.01, 0.0, 0.0]), np.full(3, 1e-4), "gps_position",
                                 past) is not None  # fmt: skip
    assert not np.array_equal(ring.P, before_ring) and fast.p != before_pos
    assert np.array_equal(fast.P, fast.P.T) and np.all(np.linalg.eigvalsh(fast.P) > 0)
    assert ek.past_index(ring.t, ring.start, ring.count, float(ring.t[ring.slots(0)[0]]) - 1.0) == -1
