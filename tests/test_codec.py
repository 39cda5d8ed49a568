"""The MAVLink wire contract: real pymavlink bytes both ways, frames, rejection of bad input."""

import math
from dataclasses import replace

import numpy as np
import pytest

from controller.eskf import EskfEstimator
from controller.estimator import EstimatorConfig
from firmware_link.codec import Codec, MotorSetpoint, RateSetpoint, RejectedMessage, frd_from_flu, ned_from_nwu
from sim.plant import InitialState, Plant
from sim.sensors import BaroSample, GpsSample, Home, ImuSample, SensorSuite, load_sensor_profile
from sim.vehicle import load_vehicle


def _flight_samples(seconds=3.0):
    vehicle = load_vehicle("paper")
    h = vehicle.hover_level()
    plant = Plant(vehicle, initial=InitialState(position_m=(1.0, -2.0, 5.0), velocity_m_s=(0.4, -0.3, 0.2),
                                                euler_rad=(0.05, -0.04, 1.2), actuator_levels=(h,) * 4))  # fmt: skip
    suite = SensorSuite(load_sensor_profile("standard"), vehicle.gravity_m_s2, Home(), seed=5)
    out = []
    for k in range(int(seconds * 1000)):
        c = h + 2 * math.sin(k / 300)  # collective only: it climbs and sinks without tumbling
        plant.step((c, c, c, c))
        out += suite.update(plant.truth())
    return out


def _wire(codec, samples):
    data = b""
    for s in samples:
        if isinstance(s, ImuSample):
            data += codec.pack(codec.imu(s))
        elif isinstance(s, GpsSample):
            data += codec.pack(codec.gps(s))
        elif isinstance(s, BaroSample):
            data += codec.pack(codec.baro(s))
    return [Codec.decode(m) for m in codec.parse(data)]


def test_round_trip_through_mavlink2_bytes_keeps_every_field_to_its_precision():
    samples = _flight_samples()
    codec = Codec()
    decoded = _wire(codec, samples)
    assert len(decoded) == len(samples)
    for s, d in zip(samples, decoded, strict=True):
        assert type(d).__name__ == type(s).__name__
        assert d.time_s == pytest.approx(s.time_s, abs=1e-6 if isinstance(s, (ImuSample, GpsSample)) else 1e-3)
        if isinstance(s, ImuSample):  # float32 on the wire
            np.testing.assert_allclose(d.accel_frd_m_s2, s.accel_frd_m_s2, rtol=1e-6, atol=1e-6)
            np.testing.assert_allclose(d.gyro_frd_rad_s, s.gyro_frd_rad_s, rtol=1e-6, atol=1e-7)
            np.testing.assert_allclose(d.mag_frd_gauss, s.mag_frd_gauss, rtol=1e-6, atol=1e-7)
        elif isinstance(s, GpsSample):  # 1e-7 deg, mm, cm/s
            assert d.lat_deg == pytest.approx(s.lat_deg, abs=0.6e-7)
            assert d.lon_deg == pytest.approx(s.lon_deg, abs=0.6e-7)
            assert d.alt_m == pytest.approx(s.alt_m, abs=0.6e-3)
            np.testing.assert_allclose(d.vel_ned_m_s, s.vel_ned_m_s, atol=0.006)
            assert (d.fix_type, d.satellites) == (s.fix_type, s.satellites)
        else:  # press_abs is a float32 in hPa
            assert d.pressure_pa == pytest.approx(s.pressure_pa, rel=1e-6)
            assert d.temperature_c == pytest.approx(s.temperature_c, abs=0.006)


def test_the_estimator_fed_over_the_wire_matches_the_estimator_fed_directly():
    samples = _flight_samples(5.0)
    home = Home()
    prof = load_sensor_profile("standard")
    cfg = EstimatorConfig(home_lat_deg=home.lat_deg, home_lon_deg=home.lon_deg, home_alt_m=home.alt_m,
                          gps_pos_sigma_m=(prof.gps.horizontal_noise_m, prof.gps.vertical_noise_m))  # fmt: skip
    direct, wired = EskfEstimator(cfg), EskfEstimator(cfg)
    for s in samples:
        direct.update(s)
    for d in _wire(Codec(), samples):
        wired.update(d)
    a, b = direct.state(), wired.state()
    # HIL_GPS carries lat/lon in 1e-7 deg (1.1 cm) and velocity in cm/s: the two estimates differ by
    # about that quantum, not more.
    np.testing.assert_allclose(a.position_m, b.position_m, atol=0.03)
    np.testing.assert_allclose(a.euler_rad, b.euler_rad, atol=2e-3)  # 0.1 deg: float32 mag, quantised GPS
    assert direct.health.fused == wired.health.fused


def test_setpoints_round_trip():
    codec = Codec(system_id=1, component_id=191)
    rate = RateSetpoint(12.345, (0.1, -0.2, 0.05), 0.62)
    motors = MotorSetpoint(12.345, (0.5, 0.51, 0.49, 0.5), armed=True, lockstep=True)
    data = codec.pack(codec.rates(rate)) + codec.pack(codec.motors(motors))
    msgs = codec.parse(data)
    assert [m.get_srcComponent() for m in msgs] == [191, 191]
    r, m = (Codec.decode(x) for x in msgs)
    assert r.time_s == pytest.approx(12.345) and r.thrust == pytest.approx(0.62)
    np.testing.assert_allclose(r.rates_frd_rad_s, rate.rates_frd_rad_s, rtol=1e-6)
    np.testing.assert_allclose(m.controls, motors.controls, rtol=1e-6)
    assert m.armed and m.lockstep and m.time_s == pytest.approx(12.345)


def test_bad_fields_are_rejected_naming_the_message_and_field():
    codec = Codec()
    imu = ImuSample(1.0, (0.0, math.nan, -9.8), (0.0, 0.0, 0.0), (0.2, 0.0, 0.4))
    (msg,) = codec.parse(codec.pack(codec.imu(imu)))
    with pytest.raises(RejectedMessage, match="HIGHRES_IMU.yacc"):
        Codec.decode(msg)
    (msg,) = codec.parse(codec.pack(codec.rates(RateSetpoint(1.0, (0.0, 0.0, 0.0), 1.5))))
    with pytest.raises(RejectedMessage, match="SET_ATTITUDE_TARGET.thrust"):
        Codec.decode(msg)
    bad_mask = codec.mav.set_attitude_target_encode(0, 1, 1, 0, [1, 0, 0, 0], 0.0, 0.0, 0.0, 0.5)
    with pytest.raises(RejectedMessage, match="type_mask"):
        Codec.decode(codec.parse(codec.pack(bad_mask))[0])
    nan_motor = codec.motors(MotorSetpoint(1.0, (0.5, math.inf, 0.5, 0.5), True, False))
    with pytest.raises(RejectedMessage, match=r"HIL_ACTUATOR_CONTROLS.controls\[1\]"):
        Codec.decode(codec.parse(codec.pack(nan_motor))[0])


def test_a_time_past_2_to_the_53_microseconds_is_refused_and_encoding_never_overflows():
    """One HIGHRES_IMU with time_usec = 2⁶⁴ − 1 used to be echoed into the setpoint, whose encoder
    raised struct.error and ended the companion. Decoding refuses it (naming the field) on every
    message of the contract that carries time_usec; encoding clamps to the field's range."""
    codec = Codec()
    far = 2.0**64 * 1e-6  # seconds: encodes as 2⁶⁴ − 1
    imu = ImuSample(far, (0.0, 0.0, -9.8), (0.0, 0.0, 0.0), (0.2, 0.0, 0.4))
    messages = [codec.imu(imu), codec.hil_sensor(imu, BaroSample(far, 101000.0, 15.0, 0.0)),
                codec.gps(GpsSample(far, 47.0, 8.0, 500.0, (0.0, 0.0, 0.0), 3, 9, 0.5, 0.5)),
                codec.motors(MotorSetpoint(far, (0.5, 0.5, 0.5, 0.5), True, False))]  # fmt: skip
    for m in messages:
        assert m.time_usec == 2**64 - 1
        (msg,) = codec.parse(codec.pack(m))
        with pytest.raises(RejectedMessage, match=f"{m.get_type()}.time_usec"):
            Codec.decode(msg)
    assert codec.motors(MotorSetpoint(-5.0, (0.5,) * 4, True, False)).time_usec == 0
    ok = codec.parse(codec.pack(codec.imu(replace(imu, time_s=2.0**53 * 1e-6))))[0]
    assert Codec.decode(ok).time_s == 2.0**53 * 1e-6  # the bound itself is taken


def test_garbage_and_truncated_frames_are_skipped_and_valid_ones_kept():
    codec = Codec()
    samples = [s for s in _flight_samples(0.2) if isinstance(s, ImuSample)][:20]
    frames = [codec.pack(codec.imu(s)) for s in samples]
    rng = np.random.default_rng(0)
    stream = b""
    for i, f in enumerate(frames):
        stream += rng.integers(0, 256, 17, dtype=np.uint8).tobytes() if i % 3 == 0 else b""
        stream += f[: len(f) // 2] if i == 7 else f  # one truncated frame
    msgs = codec.parse(stream)
    bad = [m for m in msgs if m.get_type() == "BAD_DATA"]
    good = [Codec.decode(m) for m in msgs if m.get_type() != "BAD_DATA"]
    times = {round(d.time_s * 1e6) for d in good}
    # A truncated frame makes the parser read the following bytes as its body; it resynchronises
    # within a few frames (measured: 4). Every frame outside that stretch survives.
    far = {round(s.time_s * 1e6) for i, s in enumerate(samples) if not 7 <= i <= 12}
    assert far <= times
    assert len(times) >= len(samples) - 6
    assert len(bad) > 0  # the garbage is reported (the link counts it as malformed), never decoded


def test_frame_conversions_are_involutions_and_match_the_plant():
    v = (0.3, -1.2, 4.5)
    assert frd_from_flu(frd_from_flu(v)) == v and ned_from_nwu(ned_from_nwu(v)) == v
    vehicle = load_vehicle("paper")
    plant = Plant(vehicle, initial=InitialState(position_m=(0, 0, 3), velocity_m_s=(0.5, -0.25, 0.1),
                                                body_rate_rad_s=(0.1, -0.2, 0.3),
                                                actuator_levels=(vehicle.hover_level(),) * 4))  # fmt: skip
    plant.step()
    prof = replace(load_sensor_profile("rtk"), noise=False)
    suite = SensorSuite(prof, vehicle.gravity_m_s2)
    truth = plant.truth()
    imu = suite.imu.sample(truth)
    gps = suite.gps.measure(truth)
    np.testing.assert_allclose(imu.gyro_frd_rad_s, frd_from_flu(truth.body_rate_rad_s), atol=1e-15)
    np.testing.assert_allclose(gps.vel_ned_m_s, ned_from_nwu(truth.velocity_m_s), atol=1e-15)
