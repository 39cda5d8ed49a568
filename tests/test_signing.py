"""MAVLink 2 signing (firmware_link.signing): byte-compatible with pymavlink's, refusals counted by
reason, the timestamp lock-out attack that pymavlink's own check falls to, over real sockets, and a
signed SITL flight that an attacker on the companion's own socket cannot command."""

import os
import stat
import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from firmware_link import fastwire
from firmware_link.link import Link
from firmware_link.signing import Signer, read_key, write_key
from hil.scenario_file import load_scenario
from hil.sitl import free_port, run_sitl

KEY = bytes(range(32))
OTHER_KEY = bytes(range(1, 33))


def _pymavlink(key: bytes | None, timestamp: int = 0, link_id: int = 0, system=1, component=1):
    mav = mavlink2.MAVLink(None, srcSystem=system, srcComponent=component)
    mav.robust_parsing = True
    if key is not None:
        mav.signing.secret_key = key
        mav.signing.sign_outgoing = True
        mav.signing.timestamp = timestamp
        mav.signing.link_id = link_id
    return mav


def _fixed_signer(key: bytes, next_timestamp: int, link_id: int = 0) -> Signer:
    s = Signer(key, link_id, clock=lambda: 0)
    s.timestamp = next_timestamp - 1
    return s


def _imu_msg(rng, mav):
    v = rng.normal(size=13).tolist()
    return mav.highres_imu_encode(int(rng.integers(0, 2**40)), *v, int(rng.integers(0, 2**16)))


def test_a_key_file_is_32_bytes_mode_600_and_a_bad_one_is_named(tmp_path):
    path = tmp_path / "k"
    key = write_key(str(path))
    assert len(key) == 32 and stat.S_IMODE(os.stat(path).st_mode) == 0o600
    assert read_key(str(path)) == key
    with pytest.raises(FileExistsError):
        write_key(str(path))
    hexed = tmp_path / "hex"
    hexed.write_text(key.hex() + "\n")
    os.chmod(hexed, 0o600)
    assert read_key(str(hexed)) == key
    os.chmod(hexed, 0o644)
    with pytest.raises(ValueError, match="readable by others"):
        read_key(str(hexed))
    short = tmp_path / "short"
    short.write_bytes(b"x" * 31)
    os.chmod(short, 0o600)
    with pytest.raises(ValueError, match=r"--key .*short: expected 32 key bytes"):
        read_key(str(short))
    with pytest.raises(ValueError, match="No such file"):
        read_key(str(tmp_path / "none"))


@pytest.mark.flight
@pytest.mark.parametrize("name", ["HIGHRES_IMU", "HIL_ACTUATOR_CONTROLS", "SET_ATTITUDE_TARGET"])
def test_the_fast_encoder_signs_byte_for_byte_as_pymavlink(name):
    """2000 random messages: pymavlink's signed frame and fastwire's, same key, link id and
    timestamp, are the same bytes; each side's parser accepts the other's."""
    from test_fastwire import _py_message, _random_flat

    rng = np.random.default_rng(5)
    lay = fastwire.V2[name]
    t0 = 10**12
    for i in range(2000):
        flat = _random_flat(rng, lay)
        values = lay.group(flat)
        mav = _pymavlink(KEY, t0 + i, link_id=3)
        mav.seq = i % 256
        ref = _py_message(mavlink2, lay, values).pack(mav)
        ours = fastwire.encode_flat(lay, flat, i % 256, 1, 1, signer=_fixed_signer(KEY, t0 + i, 3))
        assert ours == ref
        rx = _pymavlink(KEY)  # pymavlink's own check, a fresh stream each time
        assert rx.parse_buffer(ours)[0].get_type() == name
        signer = Signer(KEY, clock=lambda: t0)
        assert fastwire.hot_datagram(ref, signer).get_type() == name and signer.verified == 1


def test_refusals_are_counted_by_reason():
    rng = np.random.default_rng(1)
    now = 10**12
    good = _imu_msg(rng, _pymavlink(KEY, now)).pack(_pymavlink(KEY, now))
    wrong = _imu_msg(rng, _pymavlink(OTHER_KEY, now)).pack(_pymavlink(OTHER_KEY, now))
    unsigned = _imu_msg(rng, _pymavlink(None)).pack(_pymavlink(None))
    old_stream = _imu_msg(rng, _pymavlink(KEY, now - 7_000_000)).pack(_pymavlink(KEY, now - 7_000_000, system=9))
    flipped = bytearray(good)
    flipped[-1] ^= 1
    s = Signer(KEY, clock=lambda: now)
    results = []
    for frame in (good, good, wrong, unsigned, old_stream, bytes(flipped)):
        try:
            results.append(fastwire.hot_datagram(frame, s).get_type())
        except fastwire.SignatureRefused as exc:
            results.append(exc.reason)
    assert results == ["HIGHRES_IMU", "replayed", "bad_signature", "unsigned", "stale_stream", "bad_signature"]
    assert s.verified == 1 and dict(s.refused) == {"replayed": 1, "bad_signature": 2, "unsigned": 1,
                                                   "stale_stream": 1}  # fmt: skip
    # The same frames through pymavlink's parser with the signer installed: the same decisions.
    p = Signer(KEY, clock=lambda: now)
    mav = _pymavlink(None)
    p.install(mav)
    frames = (good, good, wrong, unsigned, old_stream, bytes(flipped))
    kept = [m.get_type() for f in frames for m in mav.parse_buffer(f)]
    assert kept == ["HIGHRES_IMU"] + ["BAD_DATA"] * 5
    assert p.refused == s.refused and p.verified == 1


def test_pymavlink_falls_to_the_timestamp_lockout_and_this_link_does_not():
    """One forged frame with the real sender's ids, a timestamp at the top of the range and a
    garbage signature. pymavlink's own check stores the timestamp before the signature fails, so
    every real frame after it is "old": locked out. This signer verifies first: the real sender
    keeps its link, over real UDP sockets, through both the fast path and pymavlink's parser."""
    now = int(time.time() * 1e5)
    tx_mav = _pymavlink(KEY, now)
    forged = bytearray(tx_mav.heartbeat_encode(2, 3, 0, 0, 0).pack(_pymavlink(KEY, 2**48 - 10)))
    forged[-6:] = b"\x00" * 6  # no key: the signature is a guess
    stock = _pymavlink(KEY)
    assert stock.parse_buffer(bytes(forged))[0].get_type() == "BAD_DATA"
    real = [tx_mav.heartbeat_encode(2, 3, 0, 0, 0).pack(tx_mav) for _ in range(5)]
    assert [m.get_type() for f in real for m in stock.parse_buffer(f)] == ["BAD_DATA"] * 5  # locked out

    port = free_port()
    rx = Link(f"udpin:127.0.0.1:{port}", system_id=1, component_id=1, signer=Signer(KEY))
    tx = Link(f"udpout:127.0.0.1:{port}", system_id=1, component_id=191, signer=Signer(KEY))
    attacker = Link(f"udpout:127.0.0.1:{port}", system_id=1, component_id=191)
    try:
        tx.send(tx.codec.heartbeat(2, False))  # the peer speaks first (the server pins it)
        got = _drain(rx, 1)
        fake_hb = bytearray(attacker.codec.heartbeat(2, False).pack(_pymavlink(KEY, 2**48 - 10, system=1,
                                                                                component=191)))  # fmt: skip
        fake_hb[-6:] = b"\x00" * 6
        fake_imu = bytearray(fastwire.encode_flat(fastwire.V2["HIGHRES_IMU"], [1] + [0.0] * 13 + [0, 0], 0, 1, 191,
                                                  signer=_fixed_signer(OTHER_KEY, 2**48 - 10)))  # fmt: skip
        tx.write(bytes(fake_hb))  # from the pinned peer's own address
        tx.write(bytes(fake_imu))
        for k in range(50):
            tx.send(tx.codec.heartbeat(2, False))
            tx.send_hot("HIGHRES_IMU", [k + 2] + [0.0] * 13 + [0x1FF, 0])
        got += _drain(rx, 100)
    finally:
        for link in (rx, tx, attacker):
            link.close()
    assert sum(m.get_type() == "HIGHRES_IMU" for m in got) == 50
    assert sum(m.get_type() == "HEARTBEAT" for m in got) == 51
    assert dict(rx.signer.refused) == {"bad_signature": 2}
    assert rx.stats.malformed == 0


def _drain(link: Link, n: int, timeout_s: float = 5.0) -> list:
    out, end = [], time.monotonic() + timeout_s
    while len(out) < n and time.monotonic() < end:
        out += link.receive(0.05)
    return out


@pytest.mark.flight
def test_a_signed_flight_refuses_an_attacker_on_the_companions_own_socket():
    """At 3 m in a signed SITL hover, from the companion's own socket (the plant's pinned peer):
    unsigned and wrongly signed disarms (with the force magic) and a stream of forged
    HIL_ACTUATOR_CONTROLS answering the IMU (full throttle on two motors — unsigned, it once
    flipped the vehicle). Every one refused by the plant's signer and counted; the flight lands
    and disarms as usual."""
    from firmware_link.codec import Codec
    from firmware_link.companion import COMPANION_COMPONENT
    from sim.board import FORCE_DISARM_MAGIC

    plain = Codec(1, COMPANION_COMPONENT)
    wrong = Signer(OTHER_KEY)
    sent = {"disarm": 0, "setpoint": 0}

    def hook(companion):
        link = companion.link

        def cycle(t, companion):
            if 6.0 < t < 9.0:
                usec = int(round(t * 1e6))
                controls = [1.0, 0.0, 1.0, 0.0] + [0.0] * 12
                for signer in (None, wrong):
                    link.write(fastwire.encode_flat(fastwire.V2["HIL_ACTUATOR_CONTROLS"], [usec, 1, *controls, 0],
                                                    0, 1, COMPANION_COMPONENT, signer=signer))  # fmt: skip
                    sent["setpoint"] += 1
                if sent["disarm"] < 4:
                    cmd = plain.mav.command_long_encode(1, 1, mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0,
                                                        FORCE_DISARM_MAGIC, 0, 0, 0, 0, 0)  # fmt: skip
                    link.write(cmd.pack(plain.mav))
                    wrong_mav = _pymavlink(OTHER_KEY, wrong.next_timestamp(), system=1, component=COMPANION_COMPONENT)
                    link.write(cmd.pack(wrong_mav))
                    sent["disarm"] += 2

        companion.before_cycle.append(cycle)

    m, _ = run_sitl(load_scenario("hover", duration_s=12.0), "hover", duration=12.0, rate=250.0,
                    companion_hook=hook)  # fmt: skip
    assert m["flight_ok"], (m["verdict"]["reasons"], m["companion"]["failsafes"])
    signing = m["link"]["plant"]["signing"]
    assert sent["setpoint"] > 1000 and sent["disarm"] == 4
    assert signing["refused"]["unsigned"] == sent["setpoint"] // 2 + 2
    assert signing["refused"]["bad_signature"] == sent["setpoint"] // 2 + 2
    assert m["plant"]["disarms"] == {"refused_in_air": 0, "forced_in_air": 0}
    assert m["plant"]["outcome"] == "disarmed"
    assert m["link"]["plant"]["dropped"]["malformed"] == 0


@pytest.mark.flight
def test_an_unsigned_link_is_still_possible_for_the_bench():
    m, _ = run_sitl(load_scenario("hover", duration_s=4.0), "hover", duration=4.0, rate=250.0, signed=False)
    assert m["flight_ok"]
    assert m["link"]["plant"]["signing"] is None and m["link"]["companion"]["signing"] is None
