"""The compiled kernels beside their Python references, in one run: cost per step, and (``--verify``)
whole flights held to the reference.

    python tools/bench_kernels.py [--n 20000] [--verify] [--seconds 60]

Costs (median of 10 blocks, µs per call from Python): the FTFOSMC cascade step (paper vehicle,
1 kHz, hovering on the square's first point), the FOSMC and BSMC cascades (Python laws, numba
banks), and 24 fractional channels in one bank. ``--verify``: scenario 2 for ``--seconds`` at
1 kHz on both dynamics models, truth- and ESKF-fed, all compiled (cascade and plant) against all
Python: the largest position difference (m) and rotor-command difference (relative to the
largest command) over every step, and each run's wall time.
"""

from __future__ import annotations

import argparse
import platform
import statistics
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from controller.cascade import CascadeController, StateEstimate  # noqa: E402
from controller.fractional import FractionalIntegralBank  # noqa: E402
from controller.model import vehicle_model_from_sim  # noqa: E402
from controller.reference import paper_square  # noqa: E402
from sim.vehicle import load_vehicle  # noqa: E402


def _per_call_us(n: int, fn, *args) -> float:
    runs = []
    for _ in range(10):
        t0 = time.perf_counter()
        for _ in range(n):
            fn(*args)
        runs.append((time.perf_counter() - t0) / n * 1e6)
    return statistics.median(runs)


def costs(n: int) -> list[tuple[str, str, float]]:
    model = vehicle_model_from_sim(load_vehicle("paper"))
    ref = paper_square().sample(1.0)
    state = StateEstimate((0.01, -0.02, 0.98), (0.01, 0.0, 0.02), (0.01, -0.01, 0.0), (0.02, 0.01, 0.0))
    rows = []
    for law in ("ftfosmc", "fosmc", "bsmc"):
        for kernel in ("python", "numba"):
            c = CascadeController(model, law, 1e-3, kernel=kernel)
            for _ in range(200):
                c.step(state, ref)
            rows.append((f"cascade {law}", kernel, _per_call_us(n, c.step, state, ref)))
    f = np.linspace(0.1, 1.0, 24)
    for kernel in ("python", "numba"):
        bank = FractionalIntegralBank(np.full(24, 0.68), 1e-3, kernel=kernel)
        for _ in range(200):
            bank.step(f)
        rows.append(("24 fractional channels", kernel, _per_call_us(n, bank.step, f)))
    return rows


def verify(seconds: float) -> list[tuple]:
    from hil.build import resolve_controller_config
    from hil.runner import run_flight
    from hil.scenario_file import load_scenario

    out = []
    for model in ("paper", "rigid-body"):
        for estimator in ("truth", "eskf"):
            recs, walls = [], []
            for kernel in ("python", "numba"):
                sc = load_scenario("paper-2", duration_s=seconds, model=model)
                sc.plant.kernel = kernel  # the plant's step too: "python" is the whole reference
                cfg = replace(resolve_controller_config(sc, "ftfosmc"), kernel=kernel)
                result = run_flight(sc, estimator=estimator, controller_config=cfg)
                recs.append(result.full_record)
                walls.append(result.wall_s)
            a, b = recs
            dp = float(np.max(np.abs(a.position - b.position))) if len(a.t) == len(b.t) else float("nan")
            dl = float(np.max(np.abs(a.levels - b.levels)) / np.max(np.abs(a.levels))) if len(a.t) == len(b.t) \
                else float("nan")  # fmt: skip
            exact = bool(np.array_equal(a.position, b.position))
            out.append((model, estimator, len(a.t), dp, dl, exact, *walls))
    return out


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--n", type=int, default=20000)
    p.add_argument("--verify", action="store_true")
    p.add_argument("--seconds", type=float, default=60.0)
    args = p.parse_args()
    print(f"machine: {platform.machine()}, {platform.python_implementation()} {platform.python_version()}")
    print("| stage | kernel | µs per call (median) |")
    print("|---|---|---:|")
    for stage, kernel, us in costs(args.n):
        print(f"| {stage} | {kernel} | {us:.1f} |", flush=True)
    if args.verify:
        print(f"\nscenario 2, {args.seconds:g} s at 1 kHz, every phase: numba against python")
        print("| model | fed | steps | max position difference (m) | max command difference (relative) "
              "| bit for bit | wall python (s) | wall numba (s) |")
        print("|---|---|---:|---:|---:|---|---:|---:|")
        for row in verify(args.seconds):
            model, est, n, dp, dl, exact, wp, wn = row
            print(f"| {model} | {est} | {n} | {dp:.1e} | {dl:.1e} | {'yes' if exact else 'no'} | {wp:.1f} | {wn:.1f} |",
                  flush=True)  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
