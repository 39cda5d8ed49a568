"""The hot messages framed and parsed: :mod:`firmware_link.fastwire` beside pymavlink, one run.

    python tools/bench_fastwire.py [--n 20000]

Per message type and direction, the median cost (µs) of one frame: encode (pymavlink: build the
message object and ``pack``; fast: ``encode_flat`` from values in wire order) and decode
(pymavlink: ``decode`` of one frame; fast: ``parse_frame``). Both check the CRC.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402

from firmware_link.codec import Codec  # noqa: E402
from firmware_link.fastwire import HOT_MESSAGES, V2, encode_flat, hot_datagram, parse_frame  # noqa: E402


def _median_us(n: int, fn, *a) -> float:
    runs = []
    for _ in range(5):
        t0 = time.perf_counter()
        for _ in range(n):
            fn(*a)
        runs.append((time.perf_counter() - t0) / n * 1e6)
    return float(np.median(runs))


def _py_encode(cls, ctor_args, mav) -> bytes:
    return cls(*ctor_args).pack(mav)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--n", type=int, default=20000)
    args = p.parse_args()
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    print("| message | encode pymavlink (µs) | encode fast (µs) | decode pymavlink (µs) | decode fast (µs) |")
    print("|---|---|---|---|---|")
    for name in HOT_MESSAGES:
        lay = V2[name]
        cls = mavlink2.mavlink_map[lay.msg_id]
        types = dict(zip(cls.fieldnames, cls.fieldtypes))
        flat = []
        for f, n in zip(lay.fields, lay.lengths):
            code = types[f]
            v = 0.25 if "float" in code else 3
            flat.extend([v] * n if n else [v])
        fields = lay.group(flat)
        args_ctor = [fields[f] for f in cls.fieldnames]
        wire = bytes(cls(*args_ctor).pack(mav))
        enc_py = _median_us(args.n, _py_encode, cls, args_ctor, mav)
        enc_fast = _median_us(args.n, encode_flat, lay, flat, 0, 1, 1)
        dec_py = _median_us(args.n, mav.decode, bytearray(wire))
        dec_fast = _median_us(args.n, parse_frame, wire)
        print(f"| {name} | {enc_py:.1f} | {enc_fast:.1f} | {dec_py:.1f} | {dec_fast:.1f} |", flush=True)
    # The link's whole receive path for one datagram: bytes -> message -> typed sample.
    wire = bytes(mavlink2.MAVLink_hil_sensor_message(123456789, *([0.25] * 13), 0x1FF, 0).pack(mav))
    rx = mavlink2.MAVLink(None)
    slow = _median_us(args.n, _via_pymavlink, rx, wire)
    fast = _median_us(args.n, _via_fastwire, wire)
    print(f"\nHIL_SENSOR datagram -> ImuSample: pymavlink parse_buffer + decode {slow:.1f} us, "
          f"fastwire hot_datagram + decode {fast:.1f} us")
    return 0


def _via_pymavlink(rx, wire):
    (m,) = rx.parse_buffer(wire)
    return Codec.decode(m)


def _via_fastwire(wire):
    return Codec.decode(hot_datagram(wire))


if __name__ == "__main__":
    sys.exit(main())
