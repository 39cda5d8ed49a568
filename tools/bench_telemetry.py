"""Telemetry overhead: the loop with telemetry off, to an .rrd file, and streaming to a viewer.

    python tools/bench_telemetry.py [--seconds 20] [--repeats 3]

Every series of :mod:`hil.telemetry` (49 entities, every control step at 1 kHz). Two loops:
the in-process closed loop (µs per step, one process) and lockstep SITL (the companion's
cycle and the wall time per step, two processes). "streaming" sends to a ``rerun
--serve-web`` server on 127.0.0.1 (the viewer's gRPC proxy), started here. ``--repeats``
runs per case, interleaved, are reported (this machine's speed varies by ±20 % run to run,
more than the overhead being measured); the hot-path cost is also measured directly.
"""

from __future__ import annotations

import argparse
import platform
import tempfile
import time
from pathlib import Path

from hil.runner import run_flight
from hil.scenario_file import load_scenario
from hil.sitl import free_port, run_sitl
from hil.telemetry import Telemetry, TelemetryConfig, serve_web_viewer


def in_process(cfg: TelemetryConfig | None, seconds: float) -> dict:
    sc = load_scenario("paper-2", model="rigid-body", duration_s=seconds)
    tel = Telemetry(cfg) if cfg else None
    r = run_flight(sc, "ftfosmc", estimator="eskf", telemetry=tel)
    if tel:
        tel.close()
    return {"us_per_step": r.wall_s / (seconds * sc.plant.rate_hz) * 1e6,
            "dropped": tel.report()["dropped_rows"] if tel else 0}  # fmt: skip


def sitl(cfg: TelemetryConfig | None, seconds: float) -> dict:
    sc = load_scenario("paper-2", model="rigid-body", duration_s=seconds)
    m, _ = run_sitl(sc, "paper-2", model="rigid-body", duration=seconds, telemetry=cfg)
    p = m["plant"]
    return {"us_per_step": p["wall_s"] / p["steps"] * 1e6, "cycle_p50": m["loop"]["cycle_us_p50"],
            "dropped": m.get("telemetry", {}).get("dropped_rows", 0), "ok": m["flight_ok"]}  # fmt: skip


def hot_path_cost(n: int = 20000) -> dict:
    """µs per control step spent handing telemetry over (building the rows included), measured
    directly with the objects of a real flight step, into a writer that saves to a file."""
    import math

    from controller.cascade import StateEstimate
    from hil.build import make_controller
    from hil.telemetry import cycle_row

    sc = load_scenario("hover")
    ctl = make_controller(sc, "ftfosmc")
    ref = sc.build_reference().sample(3.0)
    state = StateEstimate((0.01, -0.02, 0.9), (0.0, 0.1, 0.2), (0.01, 0.02, 0.0), (0.0, 0.0, 0.0))
    out = ctl.step(state, ref)
    tel = Telemetry(TelemetryConfig(rrd=str(Path(tempfile.mkdtemp()) / "h.rrd")))
    truth = ((0.0, 0.0, 1.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), (0.0,) * 6)
    start = time.perf_counter()
    for k in range(n):
        t = k * 1e-3
        tel.cycle(cycle_row(t, ref, out, state, math.nan, math.nan))
        p, e, v, q, d = truth
        tel.truth((t, *p, *e, *v, *q, *d))
    per_step = (time.perf_counter() - start) / n * 1e6
    tel.close()
    return {"us_per_step": per_step, "dropped": tel.report()["dropped_rows"]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="ftfosmc-bench-tel-"))
    grpc, web = free_port(), free_port()
    server = serve_web_viewer(None, grpc, web)
    time.sleep(3.0)
    cases = {
        "off": None,
        "to a file": TelemetryConfig(rrd=str(tmp / "f.rrd")),
        "streaming": TelemetryConfig(connect=f"rerun+http://127.0.0.1:{grpc}/proxy"),
    }
    print(f"machine: {platform.machine()}, Python {platform.python_version()}; {args.seconds:.0f} s of paper-2, 1 kHz")
    try:
        hp = hot_path_cost()
        print(f"hot path (row building + hand-over, cycle and truth rows, 20 000 steps pushed at once): "
              f"{hp['us_per_step']:.1f} µs per step, "
              f"dropped {hp['dropped']}")  # fmt: skip
        for loop, fn in (("in-process", in_process), ("lockstep SITL", sitl)):
            runs = {name: [] for name in cases}
            for _ in range(args.repeats):  # round robin, so that the machine's drift hits every case alike
                for name, cfg in cases.items():
                    runs[name].append(fn(cfg, args.seconds))
            print(f"\n| {loop} | µs per step, median of {args.repeats} (min–max) | vs off | dropped rows |")
            print("|---|---:|---:|---:|")
            base = None
            for name, rs in runs.items():
                us = sorted(r["us_per_step"] for r in rs)
                med = us[len(us) // 2]
                base = base or med
                print(f"| {name} | {med:.1f} ({us[0]:.0f}–{us[-1]:.0f}) | {100.0 * (med / base - 1.0):+.1f} % | "
                      f"{max(r['dropped'] for r in rs)} |")  # fmt: skip
    finally:
        server.stop()


if __name__ == "__main__":
    main()
