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
        np.testing.assert_allclose([*fast.p, *fast.v, *fast.bias], [*ref.p, *ref.v, *ref.bias], rtol=0, atol=1e-12)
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


@pytest.mark.flight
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
        a = np.array([*ref.p, *ref.v, *ref.q, *ref.q_filter, *ref.bias, *ref.p_out, *ref.v_out,
                     ref.baro_bias, ref.accel_bias_z])  # fmt: skip
        b = np.array([*fast.p, *fast.v, *fast.q, *fast.q_filter, *fast.bias, *fast.p_out, *fast.v_out,
                     fast.baro_bias, fast.accel_bias_z])  # fmt: skip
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


def _damaged(stream):
    """The stream with every class of bad IMU sample the front end refuses or flags, at known
    places: non-finite fields, an accelerometer at its range (clipped, kept) and past it
    (refused), a gyro past its range, a repeated and a backwards stamp, a NaN magnetometer, a
    0.3 s gap, and fields given as ints."""
    out, n = [], 0
    for s in stream:
        if not isinstance(s, ImuSample):
            out.append(s)
            continue
        n += 1
        k = n % 400
        if k == 50:
            out.append(replace(s, accel_frd_m_s2=(float("nan"), 0.0, -9.8)))
        elif k == 100:
            out.append(replace(s, gyro_frd_rad_s=(0.0, float("inf"), 0.0)))
        elif k == 150:
            s = replace(s, accel_frd_m_s2=(0.0, 0.0, -16 * 9.80665))  # at the range: clipped, integrated
        elif k == 200:
            out.append(replace(s, accel_frd_m_s2=(0.0, 400.0, -9.8)))
        elif k == 250:
            out.append(replace(s, gyro_frd_rad_s=(40.0, 0.0, 0.0)))
        elif k == 300:
            s = replace(s, mag_frd_gauss=(float("nan"), 0.0, 0.4))
        elif k == 350:
            s = replace(s, accel_frd_m_s2=(0, 0, -10), gyro_frd_rad_s=(0, 0, 0))  # ints
        out.append(s)
        if k == 120:
            out.append(s)  # the same sample twice
            out.append(replace(s, time_s=s.time_s - 0.01))  # backwards
    gap_at = len(out) // 2
    t_gap = 0.3
    shifted = [replace(s, time_s=s.time_s + t_gap) if i >= gap_at else s for i, s in enumerate(out)]
    return shifted


@pytest.mark.flight
def test_the_compiled_front_end_refuses_and_flags_what_the_reference_does():
    """Every bad-sample class through both filters: the same refusals by reason, the same
    clipped count, states within 1e-12 — and no new machine code for int fields (the kernel has
    one signature; ints convert)."""
    from controller import eskf_kernels

    stream = _damaged(_stream(4.0, 0.05))
    ref, fast = _pair(fusion_horizon_s=0.06)
    worst = 0.0
    for s in stream:
        ref.update(s)
        fast.update(s)
        a = np.array([*ref.p, *ref.v, *ref.q, *ref.bias, *ref.p_out, *ref.v_out, ref.baro_bias, ref.accel_bias_z])
        b = np.array([*fast.p, *fast.v, *fast.q, *fast.bias, *fast.p_out, *fast.v_out, fast.baro_bias,
                      fast.accel_bias_z])  # fmt: skip
        worst = max(worst, float(np.max(np.abs(a - b))))
        assert ref.state().position_m == pytest.approx(fast.state().position_m, abs=1e-12)
    rej = ref.health.rejected
    assert rej == fast.health.rejected
    assert rej["non_finite"] == 20 and rej["accel_out_of_range"] == 10 and rej["gyro_out_of_range"] == 10
    assert rej["imu_time_not_increasing"] >= 20
    assert ref.health.clipped == fast.health.clipped == 10
    assert ref.health.fused == fast.health.fused and ref.health.fused["mag"] > 100
    assert worst < 1e-12
    assert len(eskf_kernels.imu_sample.signatures) == 1


def test_the_rings_grow_for_a_horizon_longer_than_they_hold():
    """Rings of 8 rows under a 0.2 s horizon at 1 kHz (200 samples waiting): grown in order, the
    filter stays the reference's."""
    stream = _stream(2.0, 0.15)
    ref, fast = _pair(fusion_horizon_s=0.2)
    fast._imu_ring = np.zeros((8, fast._imu_ring.shape[1]))
    fast._out_ring = np.zeros((8, fast._out_ring.shape[1]))
    for s in stream:
        ref.update(s)
        fast.update(s)
    assert fast._imu_ring.shape[0] >= 256
    a, b = np.array([*ref.p_out, *ref.v_out, *ref.q]), np.array([*fast.p_out, *fast.v_out, *fast.q])
    assert np.max(np.abs(a - b)) < 1e-12
    assert ref.health.fused == fast.health.fused and ref.health.fused["gps"] > 15


def test_a_deferred_horizon_step_gives_the_same_estimate():
    """The real-time loop's split (output first, horizon step after the setpoint) in the compiled
    filter: every state equal to the undeferred reference's."""
    stream = _stream(2.0, 0.05)
    ref, fast = _pair(fusion_horizon_s=0.06)
    fast.defer_covariance = True
    for s in stream:
        ref.update(s)
        fast.update(s)
        if isinstance(s, ImuSample):
            assert fast.state().position_m == pytest.approx(ref.state().position_m, abs=1e-12)
            fast.finish_cycle()
    assert ref.health.fused == fast.health.fused


@pytest.mark.flight
def test_a_gps_jump_is_gated_then_reset_to_as_the_reference_does():
    """The fixes jump 5 m north at 2 s: gated for ``gps_reset_s`` (2 s), then the filter resets to
    GPS (counted) — the same gate counts, the same reset, the same state in both."""
    stream = [replace(s, lat_deg=s.lat_deg + 5.0 / 111_000.0) if hasattr(s, "lat_deg") and s.time_s > 2.0 else s
              for s in _stream(6.0, 0.05)]  # fmt: skip
    ref, fast = _pair(fusion_horizon_s=0.06)
    for s in stream:
        ref.update(s)
        fast.update(s)
    assert ref.health.fused["gps_resets"] == fast.health.fused["gps_resets"] == 1
    assert ref.health.gated == fast.health.gated and ref.health.gated["gps_position"] >= 19
    a, b = np.array([*ref.p_out, *ref.v_out, *ref.q]), np.array([*fast.p_out, *fast.v_out, *fast.q])
    assert np.max(np.abs(a - b)) < 1e-12
