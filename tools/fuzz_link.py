"""Fuzz both ends of a lockstep SITL flight with hostile MAVLink while it flies.

    python tools/fuzz_link.py [--frames 1000000] [--unsigned] [--seed 1]

Per target (the companion's socket, and the plant's through the companion's own address, which
the plant has pinned as its peer), ``--frames`` datagrams in three classes, mixed:

* ``bytes`` — random bytes, 1 to 300 of them;
* ``random_id`` — valid-CRC MAVLink 2 frames of random dialect messages with random payloads;
* ``consumed`` — the messages the target consumes (IMU, GPS, baro, heartbeat, ACK, truth for the
  companion; setpoints, commands, heartbeat for the plant) with adversarial field values (NaN,
  ±inf, ±1e38, denormals, integer extremes, timestamps at 0 and 2⁶⁴−1), from foreign ids and from
  the peer's own ids; on a signed link half of them signed with a wrong key.

On a signed link (the default) a frame from the peer's ids must be refused by its signature; on an
unsigned one (``--unsigned``) the peer-id frames carry only values that a check must refuse (a
frame that is in range and in time from the peer's own ids *is* the peer, as far as an unsigned
link can tell). The flight must complete, nothing may raise, and every datagram must be counted
by the receiver (malformed, unknown, foreign, refused by signature, or rejected by a field).
"""

from __future__ import annotations

import argparse
import json
import math
import struct
import time

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from firmware_link.fastwire import crc16

COMPANION_TARGET = ("HIGHRES_IMU", "HIL_GPS", "SCALED_PRESSURE", "HEARTBEAT", "COMMAND_ACK", "HIL_STATE_QUATERNION",
                    "HIL_SENSOR")  # fmt: skip
PLANT_TARGET = ("HIL_ACTUATOR_CONTROLS", "SET_ATTITUDE_TARGET", "COMMAND_LONG", "HEARTBEAT")
#: On an unsigned link, the peer-id frames: the consumed messages a NaN in every float refuses.
UNSIGNED_PEER = ("HIGHRES_IMU", "SCALED_PRESSURE", "HIL_SENSOR", "HIL_ACTUATOR_CONTROLS", "SET_ATTITUDE_TARGET")
_FLOATS = (math.nan, math.inf, -math.inf, 1e38, -1e38, 1e-45, -0.0, 0.0)
#: Values a check must refuse (the unsigned link's peer-id frames carry one of these in a field the
#: receiver reads): NaN and infinities.
_REFUSED_FLOATS = (math.nan, math.inf, -math.inf)
_IDS = list(mavlink2.mavlink_map)


def _frame(msg_id: int, payload: bytes, seq: int, sysid: int, compid: int, signer=None) -> bytes:
    cls = mavlink2.mavlink_map[msg_id]
    n = len(payload)
    while n > 1 and payload[n - 1] == 0:
        n -= 1
    payload = payload[:n]
    flags = 0x01 if signer is not None else 0
    head = struct.pack("<BBBBBBBHB", 0xFD, n, flags, 0, seq & 0xFF, sysid, compid, msg_id & 0xFFFF, msg_id >> 16)
    frame = head + payload + struct.pack("<H", crc16(head[1:] + payload + bytes([cls.crc_extra])))
    return frame + signer.signature_block(frame) if signer is not None else frame


def _adversarial_payload(rng, cls, refusable: bool) -> bytes:
    """A payload of ``cls`` with hostile values: every float from the hostile set; with
    ``refusable``, at least every float field is NaN or infinite."""
    fmt = cls.unpacker.format
    values = []
    for code, count in _codes(fmt):
        for _ in range(count):
            if code in "fd":
                pool = _REFUSED_FLOATS if refusable else _FLOATS
                values.append(pool[int(rng.integers(len(pool)))])
            else:
                bits = struct.calcsize(code) * 8
                signed = code.islower()
                lo, hi = (-(2 ** (bits - 1)), 2 ** (bits - 1) - 1) if signed else (0, 2**bits - 1)
                values.append(int((lo, hi, 0, lo // 2 if signed else hi // 2)[int(rng.integers(4))]))
    return struct.pack(fmt, *values)


def _codes(fmt: str):
    out, count = [], ""
    for ch in fmt.lstrip("<"):
        if ch.isdigit():
            count += ch
        else:
            out.append((ch, int(count or 1)))
            count = ""
    return out


def make_frames(rng, n: int, consumed: tuple, peer: tuple[int, int], wrong_signer=None, unsigned: bool = False):
    """``n`` hostile datagrams (bytes) for one target, and how many of each class."""
    out, classes = [], {"bytes": 0, "random_id": 0, "consumed_foreign": 0, "consumed_peer": 0}
    consumed_ids = [getattr(mavlink2, f"MAVLINK_MSG_ID_{name}") for name in consumed]
    peer_ids = [getattr(mavlink2, f"MAVLINK_MSG_ID_{name}") for name in consumed if name in UNSIGNED_PEER]
    for k in range(n):
        kind = int(rng.integers(4))
        if kind == 0:
            out.append(bytes(rng.integers(0, 256, int(rng.integers(1, 301)), dtype=np.uint8)))
            classes["bytes"] += 1
            continue
        if kind == 1:
            mid = _IDS[int(rng.integers(len(_IDS)))]
            cls = mavlink2.mavlink_map[mid]
            payload = bytes(rng.integers(0, 256, cls.unpacker.size, dtype=np.uint8))
            out.append(_frame(mid, payload, k, int(rng.integers(0, 256)), int(rng.integers(0, 256))))
            classes["random_id"] += 1
            continue
        mid = consumed_ids[int(rng.integers(len(consumed_ids)))]
        if kind == 3 and unsigned:
            mid = peer_ids[int(rng.integers(len(peer_ids)))]
        cls = mavlink2.mavlink_map[mid]
        if kind == 2:
            sysid = int(rng.integers(2, 256))
            out.append(_frame(mid, _adversarial_payload(rng, cls, False), k, sysid, int(rng.integers(0, 256))))
            classes["consumed_foreign"] += 1
        else:
            signer = wrong_signer if (wrong_signer is not None and rng.random() < 0.5) else None
            out.append(_frame(mid, _adversarial_payload(rng, cls, unsigned), k, *peer, signer=signer))
            classes["consumed_peer"] += 1
    return out, classes


def counted(link: dict, peer: dict) -> int:
    """Every datagram the receiver dropped, refused or rejected, by its own counters, and the
    messages it received beyond what its peer sent (taken, and judged by the application)."""
    d = link["dropped"]
    n = d["malformed"] + d["unknown"] + d["foreign"] + d["other_address"]
    n += sum(link["rejected"].values())
    if link.get("signing"):
        n += sum(link["signing"]["refused"].values())
    return n + max(sum(link["received"].values()) - sum(peer["sent"].values()), 0)


def fuzz_flight(frames_per_target: int, *, unsigned: bool = False, seed: int = 1, duration_s: float = 10.0,
                rate_hz: float = 250.0) -> dict:  # fmt: skip
    """A lockstep hover with ``frames_per_target`` hostile datagrams into each side while it flies
    (spread over the cycles from 1 s on). Returns the flight's metrics with a ``fuzz`` summary."""
    from firmware_link.companion import COMPANION_COMPONENT
    from firmware_link.link import Link
    from firmware_link.signing import Signer
    from hil.scenario_file import load_scenario
    from hil.sitl import run_sitl

    rng = np.random.default_rng(seed)
    wrong = None if unsigned else Signer(bytes(rng.integers(0, 256, 32, dtype=np.uint8)))
    to_companion, c_classes = make_frames(rng, frames_per_target, COMPANION_TARGET, (1, 1), wrong, unsigned)
    to_plant, p_classes = make_frames(rng, frames_per_target, PLANT_TARGET, (1, COMPANION_COMPONENT), wrong,
                                      unsigned)  # fmt: skip
    state = {"i": 0, "sender": None, "start_wall": None, "spent_s": 0.0}
    # Spread over the flight: take-off to landing takes about duration + 8 s of sample time.
    per_cycle = max(1, math.ceil(frames_per_target / ((duration_s + 4.0) * rate_hz)))

    def hook(companion):
        link = companion.link

        def after_cycle(t, companion, state_estimate):  # a task: after each cycle's setpoint
            i = state["i"]
            if t < 1.0 or i >= frames_per_target:
                return
            if state["sender"] is None:
                port = link.conn.port.getsockname()[1]
                state["sender"] = Link(f"udpout:127.0.0.1:{port}", system_id=1, component_id=1)
            t0 = time.perf_counter()
            j = min(i + per_cycle, frames_per_target)
            for k in range(i, j):
                state["sender"].write(to_companion[k])
                link.write(to_plant[k])  # from the companion's own (pinned) address
            state["i"] = j
            state["spent_s"] += time.perf_counter() - t0

        companion.tasks.append(after_cycle)

    sc = load_scenario("hover", duration_s=duration_s)
    t0 = time.perf_counter()
    m, _ = run_sitl(sc, "hover", duration=duration_s, rate=rate_hz, companion_hook=hook, signed=not unsigned)
    wall = time.perf_counter() - t0
    if state["sender"] is not None:
        state["sender"].close()
    comp, plant = m["link"]["companion"], m["link"]["plant"]
    m["fuzz"] = {"frames_per_target": frames_per_target, "injected": state["i"], "signed": not unsigned,
                 "wall_s": wall, "injecting_s": state["spent_s"],
                 "companion": {"classes": c_classes, "counted": counted(comp, plant)},
                 "plant": {"classes": p_classes, "counted": counted(plant, comp)}}  # fmt: skip
    return m


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=1_000_000, help="datagrams per target (default 10^6)")
    ap.add_argument("--unsigned", action="store_true", help="fuzz an unsigned link (the bench's)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--duration", type=float, default=60.0, help="the hover's length, s (default 60)")
    args = ap.parse_args()
    m = fuzz_flight(args.frames, unsigned=args.unsigned, seed=args.seed, duration_s=args.duration)
    f = m["fuzz"]
    out = {"flight_ok": m["flight_ok"], "reasons": m["verdict"]["reasons"], **f,
           "companion_link": m["link"]["companion"], "plant_link": m["link"]["plant"]}  # fmt: skip
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
