"""SITL benchmark: lockstep real-time factor at 250 Hz and 1 kHz, real-time latency at 1 kHz,
and the anchor measured in the same run — a bare pymavlink UDP ping-pong between two processes.
Every flight is signed (MAVLink 2, as ``ftfosmc sitl`` flies) but the rows marked unsigned.

    python tools/bench_sitl.py [--seconds 30] [--realtime-seconds 60]

Both processes run on this machine (the plant as a child process, the companion here), as
``ftfosmc sitl`` runs them. The lockstep factor is the plant's simulated time over its wall
time for the flight (arming to disarm).
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import platform
import subprocess
import sys
import time

import numpy as np


def _echo(port: int, n: int) -> None:
    from pymavlink import mavutil

    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=1, source_component=1)
    for _ in range(n):
        msg = conn.recv_match(type="HIGHRES_IMU", blocking=True, timeout=5)
        if msg is None:
            return
        conn.mav.hil_actuator_controls_send(msg.time_usec, [0.5] * 16, 0, 1)


def ping_pong(n: int = 5000) -> dict:
    """pymavlink both sides (mavutil recv_match, *_send): HIGHRES_IMU out, HIL_ACTUATOR_CONTROLS back."""
    from pymavlink import mavutil

    from hil.sitl import free_port

    port = free_port()
    child = mp.get_context("spawn").Process(target=_echo, args=(port, n + 1))
    child.start()
    time.sleep(1.0)
    conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1, source_component=191)
    rtt = []
    for k in range(n + 1):
        t0 = time.perf_counter()
        conn.mav.highres_imu_send(k, 0, 0, -9.81, 0, 0, 0, 0.2, 0, 0.4, 1013, 0, 0, 20, 0x1FFF)
        if conn.recv_match(type="HIL_ACTUATOR_CONTROLS", blocking=True, timeout=5) is None:
            break
        if k:
            rtt.append(time.perf_counter() - t0)
    child.join(5)
    a = np.array(rtt) * 1e6
    return {"p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99)), "n": len(a)}


def sitl(rate_hz: float, seconds: float, realtime: bool, mode: str = "motors", rt_priority: int = 50,
         signed: bool = True) -> dict:
    from hil.scenario_file import load_scenario
    from hil.sitl import run_sitl

    sc = load_scenario("paper-2", model="rigid-body", duration_s=seconds)
    m, _ = run_sitl(sc, "paper-2", model="rigid-body", duration=seconds, rate=rate_hz, realtime=realtime, mode=mode,
                    rt_priority=rt_priority, signed=signed)  # fmt: skip
    loop = m["loop"]
    sched = (m.get("companion", {}).get("realtime") or {}).get("scheduler", "?")
    return {"ok": m["flight_ok"], "rtf": m["plant"]["realtime_factor"], "cycles": loop["cycles"],
            "rmse_mm": 1000 * m["verdict"].get("position_rmse_m", float("nan")), "sched": sched,
            "misses": loop["deadline_misses"] + loop["superseded_samples"],
            "samples": loop["cycles"] + loop["superseded_samples"],
            "cycle_p50": loop["cycle_us_p50"], "cycle_p99": loop["cycle_us_p99"],
            "lat_p50": loop["latency_us_p50"], "lat_p99": loop["latency_us_p99"],
            "rtt_p50": loop["plant_rtt_us"]["p50"], "rtt_p99": loop["plant_rtt_us"]["p99"],
            "jitter": loop["jitter_us_std"]}  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seconds", type=float, default=30.0, help="lockstep flight length (s)")
    ap.add_argument("--realtime-seconds", type=float, default=60.0, help="real-time flight length (s)")
    ap.add_argument("--hogs", type=int, default=0,
                    help="also fly real time with this many busy CPU hogs beside it, with and without SCHED_FIFO")
    args = ap.parse_args()
    print(f"machine: {platform.machine()}, {mp.cpu_count()} cores, Python {platform.python_version()}")
    pp = ping_pong()
    print(f"anchor: bare pymavlink UDP ping-pong, two processes: p50 {pp['p50']:.0f} us, p99 {pp['p99']:.0f} us "
          f"({pp['n']} round trips)")  # fmt: skip
    # Deadline misses: samples answered later than one period, plus those never answered (read
    # together with a newer one, which alone is answered).
    print("| run | flight ok | RMSE (mm) | scheduler | real-time factor | cycles | "
          "deadline misses (late + unanswered) | cycle p50/p99 us | latency p50/p99 us | "
          "plant RTT p50/p99 us | jitter std us |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    runs = [("lockstep 250 Hz", 250.0, args.seconds, False, 50, 0),
            ("lockstep 250 Hz, unsigned", 250.0, args.seconds, False, 50, 0),
            ("lockstep 1 kHz", 1000.0, args.seconds, False, 50, 0),
            ("lockstep 1 kHz, unsigned", 1000.0, args.seconds, False, 50, 0),
            ("real time 1 kHz", 1000.0, args.realtime_seconds, True, 50, 0),
            ("real time 1 kHz, no SCHED_FIFO", 1000.0, args.realtime_seconds, True, 0, 0)]  # fmt: skip
    if args.hogs:
        runs += [(f"real time 1 kHz, {args.hogs} CPU hogs", 1000.0, args.realtime_seconds, True, 50, args.hogs),
                 (f"real time 1 kHz, {args.hogs} CPU hogs, no SCHED_FIFO", 1000.0, args.realtime_seconds, True, 0,
                  args.hogs)]  # fmt: skip
    for name, rate, secs, rt, prio, hogs in runs:
        procs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(hogs)]
        try:
            r = sitl(rate, secs, rt, rt_priority=prio, signed="unsigned" not in name)
        finally:
            for pr in procs:
                pr.kill()
                pr.wait()
        print(f"| {name}, {secs:.0f} s | {r['ok']} | {r['rmse_mm']:.1f} | {r['sched']} | {r['rtf']:.2f}x "
              f"| {r['cycles']} | {r['misses']} ({100 * r['misses'] / max(r['samples'], 1):.2f} %) | "
              f"{r['cycle_p50']:.0f}/{r['cycle_p99']:.0f} | {r['lat_p50']:.0f}/{r['lat_p99']:.0f} | "
              f"{r['rtt_p50']:.0f}/{r['rtt_p99']:.0f} | {r['jitter']:.0f} |", flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
