"""The board emulation's logic: mixer, rate loop, arming, failsafe timing; and the link's
new messages (HIL_SENSOR, HIL_STATE_QUATERNION, arming) through real bytes."""

import math

import numpy as np
import pytest

from firmware_link.codec import Codec, RejectedMessage, q_ned_frd_from_nwu_flu
from firmware_link.link import Link
from sim.board import Board, BoardConfig, Mixer, RateLoopGains
from sim.dynamics import RotorModel
from sim.plant import Plant
from sim.sensors import BaroSample, ImuSample
from sim.vehicle import load_vehicle


@pytest.mark.parametrize("name", ["paper", "compact"])
def test_mixer_inverts_the_plants_allocation(name):
    v = load_vehicle(name)
    mixer, rotors = Mixer(v), RotorModel(v)
    rng = np.random.default_rng(3)
    w = v.weight_n
    for _ in range(200):
        scale = np.array([0.02 * w * v.arm_length_m, 0.02 * w * v.arm_length_m, 0.002 * w])
        cmd = (w * rng.uniform(0.8, 1.5), *(rng.uniform(-1, 1, 3) * scale))
        levels = mixer.mix(cmd[0], cmd[1:])
        got = rotors.outputs(levels)[:4]
        assert np.allclose(got, cmd, rtol=1e-9, atol=1e-12)


def test_mixer_saturation_keeps_the_moments_and_yields_collective():
    v = load_vehicle("paper")
    mixer, rotors = Mixer(v), RotorModel(v)
    full = 4 * v.actuator.max_thrust_n()
    m = (0.05, -0.03, 0.0)
    levels = mixer.mix(full, m)  # no headroom at full collective: the collective gives way
    g1, g2, g3, _, _ = rotors.outputs(levels)
    assert g2 == pytest.approx(m[0], rel=1e-9) and g3 == pytest.approx(m[1], rel=1e-9)
    assert g1 < full
    assert max(levels) <= v.actuator.command_max + 1e-9


def _truth(v):
    return Plant(v).truth()


def test_rate_loop_produces_inertia_times_gain_times_error():
    v = load_vehicle("paper")
    board = Board(v, BoardConfig(rate_gains=RateLoopGains(p=(20.0, 15.0, 10.0))))
    assert board.arm(True, 0.0)
    board.setpoint_rates((0.1, -0.2, 0.05), 0.5, 0.0)
    levels = board.command(_truth(v), (0.02, 0.0, 0.0), 0.0)
    g1, g2, g3, g4, _ = RotorModel(v).outputs(levels)
    ix, iy, iz = v.inertia_kg_m2
    assert g1 == pytest.approx(0.5 * 4 * v.actuator.max_thrust_n(), rel=1e-9)
    assert g2 == pytest.approx(ix * 20.0 * 0.08, rel=1e-9)  # roll: FRD = FLU
    assert g3 == pytest.approx(-iy * 15.0 * -0.2, rel=1e-9)  # pitch FRD → FLU flips
    assert g4 == pytest.approx(-iz * 10.0 * 0.05, rel=1e-9)


def test_motor_setpoints_map_linearly_onto_the_rotor_speed():
    v = load_vehicle("paper")
    board = Board(v)
    board.arm(True, 0.0)
    board.setpoint_motors((0.0, 0.25, 0.5, 1.0), 0.0)
    assert board.command(_truth(v), (0, 0, 0), 0.0) == pytest.approx([0.0, 250.0, 500.0, 1000.0])
    board.arm(False, 0.1)
    assert board.command(_truth(v), (0, 0, 0), 0.1) == [0.0] * 4
    assert board.flight_over and not board.arm(True, 0.2)  # one flight per run


def _stream(board, rate_hz, until_s, start_s=0.0):
    t, dt = start_s, 1.0 / rate_hz
    while t < until_s:
        board.setpoint_rates((0, 0, 0), 0.5, t)
        board.heartbeat(t)
        board.check(t)
        t += dt
    return t


def test_a_disarm_in_the_air_is_refused_unless_forced():
    """One forged COMMAND_LONG disarm used to cut the motors at 1 m: in the air the board now
    refuses it (counted) unless param2 is 21196 (PX4's and ArduPilot's force), then counts that
    too; on the ground a plain disarm ends the flight as before. Through real bytes."""
    from sim.board import FORCE_DISARM_MAGIC
    from sim.plant import InitialState

    v = load_vehicle("paper")
    codec = Codec()
    flying = Plant(v, initial=InitialState(position_m=(0.0, 0.0, 1.0))).truth()
    grounded = Plant(v).truth()
    assert not flying.on_ground and grounded.on_ground

    def disarm(board, force):
        (msg,) = codec.parse(codec.pack(codec.arm(False)))
        if force:
            msg.param2 = FORCE_DISARM_MAGIC
        return board.arm(msg.param1 > 0.5, 1.0, force=msg.param2 == FORCE_DISARM_MAGIC)

    board = Board(v)
    assert board.arm(True, 0.0)
    board.command(flying, (0.0, 0.0, 0.0), 0.5)
    assert not disarm(board, force=False) and board.armed
    assert board.report()["disarms"] == {"refused_in_air": 1, "forced_in_air": 0}
    assert disarm(board, force=True) and not board.armed
    assert board.report()["disarms"] == {"refused_in_air": 1, "forced_in_air": 1}
    board = Board(v)
    assert board.arm(True, 0.0)
    board.command(grounded, (0.0, 0.0, 0.0), 0.5)
    assert disarm(board, force=False) and not board.armed and board.flight_over
    assert board.report()["disarms"] == {"refused_in_air": 0, "forced_in_air": 0}


@pytest.mark.parametrize("rate_hz, trips", [(1000.0, False), (2.5, False), (1.9, True), (1.0, True)])
def test_setpoint_rate_below_2_hz_trips_the_failsafe(rate_hz, trips):
    board = Board(load_vehicle("paper"))
    board.arm(True, 0.0)
    t, dt = 0.0, 1e-3
    next_sp = 0.0
    while t < 6.0:
        if t >= next_sp:
            board.setpoint_rates((0, 0, 0), 0.5, t)
            next_sp += 1.0 / rate_hz
        board.heartbeat(t)
        board.check(t)
        t += dt
    assert (board.failsafe is not None) == trips
    if trips:
        assert board.failsafe["reason"] == "setpoint_lost"


def test_lost_stream_trips_one_second_after_and_heartbeat_loss_trips_too():
    board = Board(load_vehicle("paper"))
    board.arm(True, 0.0)
    last = _stream(board, 1000.0, 2.0)
    t = last
    while board.failsafe is None:
        board.heartbeat(t)
        board.check(t)
        t += 1e-3
    # fewer than 2 setpoints in the last second: 1 s after the last-but-one
    assert board.failsafe["reason"] == "setpoint_lost"
    assert board.failsafe["at_s"] == pytest.approx(last - 2e-3 + 1.0, abs=2.5e-3)

    board = Board(load_vehicle("paper"), BoardConfig(failsafe_action="cut"))
    board.arm(True, 0.0)
    t = 0.0
    board.heartbeat(0.0)
    while board.failsafe is None:
        board.setpoint_rates((0, 0, 0), 0.5, t)
        board.check(t)
        t += 1e-3
    assert board.failsafe["reason"] == "heartbeat_lost" and board.failsafe["at_s"] == pytest.approx(3.0, abs=2e-3)
    assert not board.armed  # cut: motors off at once


def test_land_failsafe_brings_the_vehicle_down_and_disarms():
    v = load_vehicle("paper")
    from sim.plant import InitialState

    h = v.hover_level()
    plant = Plant(v, initial=InitialState(position_m=(0, 0, 2.0), euler_rad=(0.2, -0.1, 0.3), actuator_levels=(h,) * 4))
    board = Board(v)
    board.arm(True, 0.0)
    board.trip("setpoint_lost", 0.0)
    peak_down = 0.0
    while board.armed and plant.time_s < 20.0:
        tr = plant.truth()
        p, q, r = tr.body_rate_rad_s
        plant.step(board.command(tr, (p, -q, -r), plant.time_s))
        if not tr.on_ground:
            peak_down = min(peak_down, tr.velocity_m_s[2])
    tr = plant.truth()
    assert not board.armed and tr.on_ground
    assert 3.5 < plant.time_s < 6.0  # 2 m at 0.5 m/s
    assert peak_down > -0.7  # descended at about the land speed, no fall
    assert abs(tr.euler_rad[0]) < 0.01 and abs(tr.euler_rad[1]) < 0.01


def test_hil_sensor_and_truth_round_trip_through_bytes():
    c = Codec()
    imu = ImuSample(1.234567, (0.1, -0.2, -9.8), (0.01, 0.02, -0.03), (0.2, 0.01, 0.4))
    baro = BaroSample(1.234567, 95000.0, 21.5, 540.0)
    for b in (None, baro):
        (msg,) = c.parse(c.pack(c.hil_sensor(imu, b)))
        got_imu, got_baro = Codec.decode(msg)
        assert got_imu.time_s == pytest.approx(imu.time_s, abs=1e-6)
        assert np.allclose(got_imu.accel_frd_m_s2, imu.accel_frd_m_s2, rtol=1e-6)
        if b is None:
            assert got_baro is None
        else:
            assert got_baro.pressure_pa == pytest.approx(95000.0, rel=1e-6)
    bad = c.hil_sensor(imu)
    bad.xgyro = math.nan
    with pytest.raises(RejectedMessage, match="HIL_SENSOR.xgyro"):
        Codec.decode(c.parse(c.pack(bad))[0])
    # NWU/FLU → NED/FRD quaternion: the same rotation seen in the flipped frames
    from sim.plant import quaternion_from_euler

    q = quaternion_from_euler(0.1, -0.2, 0.7)
    qn = q_ned_frd_from_nwu_flu(q)
    # FRD/NED Euler angles: roll same, pitch and yaw negated
    w, x, y, z = qn
    assert math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y)) == pytest.approx(0.1)
    assert math.asin(2 * (w * y - z * x)) == pytest.approx(0.2)
    assert math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)) == pytest.approx(-0.7)


def test_link_counts_garbage_unknown_and_foreign_frames_and_writes_a_tlog(tmp_path):
    from pymavlink import mavutil

    rx = Link("udpin:127.0.0.1:0", peer_system=1, tlog=tmp_path / "rx.tlog")
    port = rx.conn.port.getsockname()[1]
    tx = Link(f"udpout:127.0.0.1:{port}", system_id=1)
    other = Link(f"udpout:127.0.0.1:{port}", system_id=1)  # the peer's ids from another address
    good = [tx.codec.heartbeat(2, True) for _ in range(5)]
    for m in good:
        tx.send(m)
    foreign = Codec(42, 1)
    tx.write(foreign.pack(foreign.heartbeat(2, False)))  # another system's id from the peer's address
    other.send(other.codec.heartbeat(2, False))
    frame = bytearray(tx.codec.pack(tx.codec.heartbeat(2, True)))
    frame[7:10] = b"\xfa\xff\x00"  # a message id outside the dialect
    tx.write(bytes(frame))
    tx.write(bytes(np.random.default_rng(1).integers(0, 256, 300, dtype=np.uint8)))
    got = []
    for _ in range(20):
        got += rx.receive(0.05)
    st = rx.stats
    assert st.received["HEARTBEAT"] == 5 and len(got) == 5
    assert st.foreign == 1 and st.unknown >= 1 and st.malformed >= 1
    assert st.other_address == 1 and rx.peer_addr == tx.conn.port.getsockname()  # pinned to the first
    assert tx.conn.port.getsockname()[0] == "127.0.0.1"  # a sender to loopback listens on loopback only
    rx.close()
    log = mavutil.mavlink_connection(str(tmp_path / "rx.tlog"))
    msgs = []
    while (m := log.recv_match()) is not None:
        msgs.append(m)
    assert [m.get_type() for m in msgs] == ["HEARTBEAT"] * 5
    assert all(m._timestamp > 1.7e9 for m in msgs)
    tx.close()
    other.close()


@pytest.mark.parametrize("hold_s", [0.1, 10.0])
def test_a_setpoint_gap_is_held_level_not_on_the_last_motor_commands(hold_s):
    """One lopsided motor setpoint at 1 m (front 2 % above back), then silence for the
    0.9 s before the timeout's failsafe. With the gap hold (0.1 s): the board levels the vehicle
    at zero climb with its rate loop — within 5 cm of its height and 0.05 rad of level at 0.9 s.
    With the old behaviour (the last commands standing: a hold longer than the gap) it tilts and
    drops, as the 2 s SIGSTOP in SITL showed."""
    from sim.plant import InitialState

    v = load_vehicle("paper")
    h = v.hover_level()
    mx = Board(v).mixer
    plant = Plant(v, initial=InitialState(position_m=(0, 0, 1.0), actuator_levels=(h,) * 4))
    board = Board(v, BoardConfig(setpoint_hold_s=hold_s))
    board.arm(True, 0.0)
    u = (h - mx.command_min) / (mx.command_max - mx.command_min)
    board.setpoint_motors((u * 1.01, u * 0.99, u * 1.01, u * 0.99), 0.0)  # front above back (PX4 quad-X)
    while plant.time_s < 0.9:
        tr = plant.truth()
        p, q, r = tr.body_rate_rad_s
        board.check(plant.time_s)
        plant.step(board.command(tr, (p, -q, -r), plant.time_s))
    tr = plant.truth()
    assert board.failsafe is None
    tilt = max(abs(tr.euler_rad[0]), abs(tr.euler_rad[1]))
    if hold_s < 1.0:
        assert board.gaps["episodes"] == 1 and board.gaps["held_steps"] > 700
        assert abs(tr.position_m[2] - 1.0) < 0.05 and tilt < 0.05, (tr.position_m, tr.euler_rad)
    else:
        assert tilt > 0.3 or tr.position_m[2] < 0.8, (tr.position_m, tr.euler_rad)
