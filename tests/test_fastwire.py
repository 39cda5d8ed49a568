"""The fast codec of the hot messages against pymavlink: the same bytes out, the same values in,
the same frames refused (issue 12). Random messages over each field's whole range."""

from __future__ import annotations

import math
import os
import struct

import numpy as np
import pytest
from pymavlink.dialects.v10 import common as mavlink1
from pymavlink.dialects.v20 import common as mavlink2

from firmware_link import fastwire
from firmware_link.fastwire import HOT_MESSAGES, FrameError, crc16, encode, parse_frame

#: Messages per type and direction; FASTWIRE_SAMPLES raises it (the issue's 10⁵: a minute more).
SAMPLES = int(os.environ.get("FASTWIRE_SAMPLES", "10000"))
_INT = {"B": (0, 2**8 - 1), "b": (-(2**7), 2**7 - 1), "H": (0, 2**16 - 1), "h": (-(2**15), 2**15 - 1),
        "I": (0, 2**32 - 1), "i": (-(2**31), 2**31 - 1), "Q": (0, 2**64 - 1), "q": (-(2**63), 2**63 - 1)}  # fmt: skip


def _codes(lay):
    """One struct code per flattened value."""
    fmt = lay.packer.format.lstrip("<")
    out, count = [], ""
    for ch in fmt:
        if ch.isdigit():
            count += ch
        else:
            out.extend([ch] * int(count or 1))
            count = ""
    return out


def _random_flat(rng, lay):
    vals = []
    for code in _codes(lay):
        if code == "f":
            kind = rng.integers(5)
            if kind == 0:
                vals.append(0.0)  # zeros exercise MAVLink 2's truncation
            elif kind == 1:
                vals.append(float(np.float32(rng.normal() * 10.0 ** rng.integers(-30, 30))))
            else:
                vals.append(float(np.float32(rng.normal() * 100.0)))
        else:
            lo, hi = _INT[code]
            vals.append(0 if rng.random() < 0.2 else int(rng.integers(lo, hi, endpoint=True, dtype=np.uint64
                                                                     if code == "Q" else np.int64)))  # fmt: skip
    return vals


def _pymavlink(version):
    mod = mavlink2 if version == 2 else mavlink1
    return mod, mod.MAVLink(None, srcSystem=1, srcComponent=1)


def _py_message(mod, lay, fields):
    cls = mod.mavlink_map[lay.msg_id]
    return cls(*(fields[name] for name in cls.fieldnames))


def _same(a, b):
    if isinstance(a, list):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, float) and math.isnan(a):
        return isinstance(b, float) and math.isnan(b)
    return a == b


def test_the_crc_is_mavlinks():
    """Ours and pymavlink's agree, from the MAVLink seed and from any other."""
    from pymavlink.generator.mavcrc import x25crc_slow

    rng = np.random.default_rng(5)
    for n in (0, 1, 7, 64, 280, *rng.integers(2, 300, 200)):
        data = bytes(rng.integers(0, 256, n, dtype=np.uint8))
        assert crc16(data) == x25crc_slow(data).crc
        seed = int(rng.integers(0, 1 << 16))
        theirs = x25crc_slow()
        theirs.crc = seed
        theirs.accumulate(data)
        assert crc16(data, seed) == theirs.crc
    assert crc16(b"123456789") == 0x6F91  # CRC-16/MCRF4XX check value


@pytest.mark.flight
@pytest.mark.parametrize("version", [2, 1])
@pytest.mark.parametrize("name", HOT_MESSAGES)
def test_random_messages_are_byte_identical_both_ways(name, version):
    mod, mav = _pymavlink(version)
    lay = (fastwire.V2 if version == 2 else fastwire.V1)[name]
    rng = np.random.default_rng(abs(hash((name, version))) % 2**32)
    for k in range(SAMPLES):
        fields = lay.group(_random_flat(rng, lay))
        mav.seq = k % 256
        msg = _py_message(mod, lay, fields)
        wire = msg.pack(mav)
        ours = encode(name, fields, k % 256, 1, 1, version)
        assert ours == wire, (k, fields)
        frame = parse_frame(wire)
        theirs = mav.decode(bytearray(wire))
        assert (frame.seq, frame.system_id, frame.component_id) == (k % 256, 1, 1)
        got = frame.fields()
        for field in lay.fields:
            assert _same(got[field], getattr(theirs, field)), (k, field, got[field], getattr(theirs, field))


@pytest.mark.parametrize("version", [2, 1])
def test_damaged_frames_are_refused_as_pymavlink_refuses_them(version):
    mod, mav = _pymavlink(version)
    rng = np.random.default_rng(11)
    for name in HOT_MESSAGES:
        lay = (fastwire.V2 if version == 2 else fastwire.V1)[name]
        wire = bytearray(encode(name, lay.group(_random_flat(rng, lay)), 3, 1, 1, version))
        for _ in range(200):
            bad = bytearray(wire)
            i = int(rng.integers(1, len(bad)))
            bad[i] ^= 1 << int(rng.integers(8))
            ours = theirs = None
            try:
                ours = parse_frame(bytes(bad))
            except FrameError as exc:
                ours = exc.reason
            try:
                mav.decode(bad)
                theirs = "ok"
            except Exception:  # pymavlink raises MAVError (or struct.error) on what it refuses
                theirs = "refused"
            if isinstance(ours, str):
                assert theirs == "refused", (name, i, ours)
            elif ours is not None:  # a flip that leaves a valid frame (never, with the CRC)
                assert theirs == "ok"
        for cut in range(1, len(wire)):
            with pytest.raises(FrameError) as err:
                parse_frame(bytes(wire[:cut]))
            assert err.value.reason in ("truncated", "bad_length", "bad_crc")


def test_other_messages_and_signed_frames_are_left_to_pymavlink():
    _, mav = _pymavlink(2)
    hb = mavlink2.MAVLink_heartbeat_message(2, 0, 0, 0, 0, 3).pack(mav)
    assert parse_frame(hb) is None
    lay = fastwire.V2["HIGHRES_IMU"]
    frame = bytearray(encode("HIGHRES_IMU", lay.group([0] + [0.0] * 13 + [0, 0]), 0, 1, 1))
    frame[2] |= fastwire.SIGNED
    assert parse_frame(bytes(frame) + bytes(13)) is None
    with pytest.raises(FrameError, match="bad_magic"):
        parse_frame(b"\x55" + bytes(20))
    assert struct.calcsize("<QfffffffffffffHB") == fastwire.V2["HIGHRES_IMU"].size


def test_the_link_takes_hot_datagrams_on_the_fast_path_and_the_rest_through_pymavlink():
    """Over a real UDP socket pair: setpoints sent with ``send_hot`` arrive as pymavlink would decode
    them (every field), a sensor datagram arrives as a FastMessage with pymavlink's values, a bad
    checksum is counted as malformed and yields nothing, and a datagram of two frames (or a
    heartbeat) still goes through pymavlink."""
    from firmware_link.codec import Codec
    from firmware_link.fastwire import FastMessage
    from firmware_link.link import Link

    rx = Link("udpin:127.0.0.1:0", system_id=1, component_id=1)
    port = rx.conn.port.getsockname()[1]
    tx = Link(f"udpout:127.0.0.1:{port}", system_id=1, component_id=191)
    try:
        tx.send_hot("HIL_ACTUATOR_CONTROLS", Codec.motors_flat(1.25, (0.1, 0.2, 0.3, 0.4), True, True))
        tx.send_hot("SET_ATTITUDE_TARGET", Codec.rates_flat(2.5, (0.1, -0.2, 0.3), 0.55, 1, 1))
        imu = tx.codec.hil_sensor(_imu_sample())
        tx.send(imu)
        good = bytearray(imu.pack(tx.codec.mav))
        good[-1] ^= 0xFF
        tx.write(bytes(good))
        both = tx.codec.pack(tx.codec.heartbeat(2, False)) + tx.codec.pack(imu)
        tx.write(both)
        got = []
        for _ in range(50):
            got += rx.receive(0.05)
            if len(got) >= 5:
                break
        kinds = [m.get_type() for m in got]
        assert kinds == ["HIL_ACTUATOR_CONTROLS", "SET_ATTITUDE_TARGET", "HIL_SENSOR", "HEARTBEAT", "HIL_SENSOR"]
        assert [isinstance(m, FastMessage) for m in got] == [True, True, True, False, False]
        assert rx.stats.malformed == 1
        act = Codec.decode(got[0])
        assert act.controls == tuple(np.float32([0.1, 0.2, 0.3, 0.4]).tolist()) and act.armed and act.lockstep
        att = Codec.decode(got[1])
        assert att.time_s == 2.5 and att.thrust == pytest.approx(0.55) and att.rates_frd_rad_s[1] == pytest.approx(-0.2)
        fast, slow = Codec.decode(got[2]), Codec.decode(got[4])
        assert fast == slow  # the same sample whichever path it took
        assert got[2].get_srcComponent() == 191 and got[2].get_msgbuf()[:1] == b"\xfd"
        assert parse_frame(got[2].get_msgbuf()).values == parse_frame(got[4].get_msgbuf()).values
    finally:
        rx.close()
        tx.close()


def _imu_sample():
    from firmware_link.samples import ImuSample

    return ImuSample(3.0, (0.1, -0.2, -9.8), (0.01, 0.02, -0.03), (0.2, 0.01, 0.4))
