"""Ground-station link benchmark: what ``--gcs`` costs the control loop, and what its streams take
of a 57 600 baud radio.

    python tools/bench_gcs.py [--seconds 30] [--rate 1000]

Three lockstep SITL hovers in one run, one after the other on this machine: without a ground
station, with one listening on UDP, and with one flooding the link with PARAM_REQUEST_READ at
1 kHz of wall time. For each: the companion's cycle p50/p99 (IMU decoded → setpoint written), the
ground station's own work per cycle (after the setpoint), and what the flood cost (rate-limited,
counted). Then the default streams' budget per message: frames a second of the flight's clock,
times the frame's size on the wire (MAVLink 2, unsigned and signed), against the 5 760 bytes a
second of 57 600 baud (10 bits a byte).
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import platform
import socket
import time

from pymavlink.dialects.v20 import common as M

LINE_BYTES_S = 57600 / 10


def _peer(port: int, stop, flood_hz: float, got) -> None:
    """A ground station on udpin:127.0.0.1:port (a process of its own, as a ground station is):
    reads everything; floods if asked."""
    mav = M.MAVLink(None, srcSystem=255, srcComponent=190)
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", port))
    s.settimeout(0.05)
    peer = None
    next_t = time.perf_counter()
    i = n_bytes = 0
    while not stop.is_set():
        try:
            data, peer = s.recvfrom(65536)
            n_bytes += len(data)
        except TimeoutError:
            pass
        if flood_hz and peer is not None:
            now = time.perf_counter()
            while now >= next_t:
                s.sendto(mav.param_request_read_encode(1, 1, b"", i % 50).pack(mav), peer)
                mav.seq = (mav.seq + 1) % 256
                i += 1
                next_t += 1.0 / flood_hz
    got["flood_sent"] = i
    got["bytes"] = n_bytes
    s.close()


def fly(seconds: float, rate: float, gcs: str | None) -> dict:
    from hil.scenario_file import load_scenario
    from hil.sitl import free_port, run_sitl

    manager = mp.Manager()
    stop, got = manager.Event(), manager.dict()
    url, peer = None, None
    if gcs is not None:
        port = free_port()
        url = f"udpout:127.0.0.1:{port}"
        peer = mp.Process(target=_peer, args=(port, stop, 1000.0 if gcs == "flood" else 0.0, got), daemon=True)
        peer.start()
    sc = load_scenario("hover", model="rigid-body", duration_s=seconds)
    m, _ = run_sitl(sc, "hover", model="rigid-body", duration=seconds, rate=rate, signed=False, gcs=url)
    stop.set()
    if peer:
        peer.join(5)
    g = m["companion"].get("ground_station", {})
    got = dict(got)
    manager.shutdown()
    return {"loop": m["loop"], "gcs": g, "peer": got, "flight_ok": m["flight_ok"],
            "sim_s": m["plant"]["sim_time_s"]}  # fmt: skip


def frame_bytes(name: str, signed: bool) -> int:
    """A MAVLink 2 frame's size with its payload's trailing zeros kept (the worst case)."""
    cls = getattr(M, f"MAVLink_{name.lower()}_message")
    return 10 + cls.unpacker.size + 2 + (13 if signed else 0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--rate", type=float, default=1000.0)
    args = ap.parse_args()
    print(f"machine: {platform.machine()} {platform.processor() or ''}, python {platform.python_version()}")
    cases = (("no --gcs", None), ("--gcs", "listen"), ("--gcs, flooded at 1 kHz", "flood"))
    rows = {name: fly(args.seconds, args.rate, gcs) for name, gcs in cases}
    print(f"\nlockstep hover, {args.seconds:g} s at {args.rate:g} Hz, one after another in this run")
    print("| | cycle p50 (µs) | cycle p99 (µs) | ground station p50/p99 per cycle (µs) | flood sent / rate-limited |")
    print("|---|---:|---:|---:|---:|")
    for name, r in rows.items():
        lp, g = r["loop"], r["gcs"]
        svc = g.get("service_us", {})
        flood = f"{r['peer'].get('flood_sent', 0)} / {g.get('rate_limited', 0)}" if "flood" in name else "-"
        print(f"| {name} | {lp['cycle_us_p50']:.0f} | {lp['cycle_us_p99']:.0f} | "
              f"{svc.get('p50') or 0:.1f} / {svc.get('p99') or 0:.1f} | {flood} |")  # fmt: skip
    base, with_gcs = rows["no --gcs"]["loop"]["cycle_us_p99"], rows["--gcs"]["loop"]["cycle_us_p99"]
    print(f"\ncycle p99 with --gcs / without: {with_gcs / base:.3f}")
    g = rows["--gcs"]
    sent, span = g["gcs"]["sent"], g["sim_s"]
    print(f"\nthe default streams over {span:.1f} s of the flight's clock (57 600 baud: {LINE_BYTES_S:.0f} B/s)")
    print("| message | Hz | bytes a frame (unsigned / signed) | B/s unsigned | B/s signed |")
    print("|---|---:|---:|---:|---:|")
    total_u = total_s = 0.0
    for name, n in sorted(sent.items(), key=lambda kv: -kv[1]):
        hz = n / span
        bu, bs = frame_bytes(name, False), frame_bytes(name, True)
        total_u += hz * bu
        total_s += hz * bs
        print(f"| {name} | {hz:.1f} | {bu} / {bs} | {hz * bu:.0f} | {hz * bs:.0f} |")
    print(f"| all | | | {total_u:.0f} ({100 * total_u / LINE_BYTES_S:.0f} %) | "
          f"{total_s:.0f} ({100 * total_s / LINE_BYTES_S:.0f} %) |")  # fmt: skip
    print(f"measured on the wire (unsigned, what the peer read): {g['peer'].get('bytes', 0) / span:.0f} B/s")


if __name__ == "__main__":
    main()
