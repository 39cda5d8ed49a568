"""Benchmark: the cascade's cost per step, 24 fractional channels, and accuracy vs cost of
the fractional integral against full-history Grünwald–Letnikov and differint 1.0 (GLpoint).

    python tools/bench_controller.py [--horizons 1 10 60]

Accuracy is the absolute error of I^0.68 of f = 1 at t (closed form t^a/Γ(a+1)) with
h = 1 ms; cost is the time to produce that one value at t: for the streaming bank, its
per-step cost (constant); for GL and differint, one evaluation over the whole history
(what each step of a loop would cost at that point of the flight).
"""

from __future__ import annotations

import argparse
import platform
import statistics
import time

import numpy as np
from scipy.special import gamma

from controller.cascade import CascadeController, StateEstimate
from controller.fractional import FractionalIntegralBank, grunwald_letnikov
from controller.model import vehicle_model_from_sim
from controller.reference import paper_square
from sim.vehicle import load_vehicle


def per_call_us(fn, n: int, blocks: int = 10) -> float:
    times = []
    for _ in range(blocks):
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        times.append((time.perf_counter() - t0) / n * 1e6)
    return statistics.median(times)


def bench_cascade(law: str, kernel: str = "python") -> tuple[float, int]:
    c = CascadeController(vehicle_model_from_sim(load_vehicle("paper")), law, kernel=kernel)
    ref = paper_square()
    state = StateEstimate((0.1, 0.2, 0.5), (0.01, 0.02, 0.0), (0.01, -0.02, 0.3), (0.0, 0.01, 0.0))
    sample = ref.sample(12.0)
    for _ in range(200):
        c.step(state, sample)
    return per_call_us(lambda: c.step(state, sample), 500), c.fractional_channels


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--horizons", type=float, nargs="+", default=[1.0, 10.0, 60.0])
    args = parser.parse_args()
    print(f"machine: {platform.machine()}, CPython {platform.python_version()}, numpy {np.__version__}")

    print("\n| cascade (6 axes) | fractional channels | python µs/step (median) | numba µs/step (median) |"
          "\n|---|---:|---:|---:|")
    for law in ("ftfosmc", "fosmc", "bsmc"):
        us, ch = bench_cascade(law)
        fast, _ = bench_cascade(law, "numba")
        print(f"| {law} | {ch} | {us:.1f} | {fast:.1f} |")

    bank = FractionalIntegralBank(np.tile([0.68, 0.68, 0.68, 0.32], 6), 1e-3)
    rng = np.random.default_rng(0)
    f = rng.normal(size=24)
    bank.step(f)
    us24 = per_call_us(lambda: bank.step(f), 2000)
    print(f"\n24 fractional channels (one bank, {bank.nodes_per_channel} exponentials each, "
          f"{bank.state_size} floats of state): {us24:.2f} µs/step (median)")  # fmt: skip

    try:
        import differint.differint as di
    except ImportError:
        di = None
    a, h = 0.68, 1e-3
    print("\n| t (s) | method | abs error of I^0.68 1 | µs per value at t |\n|---:|---|---:|---:|")
    for t_end in args.horizons:
        n = int(round(t_end / h))
        exact = t_end**a / gamma(a + 1)
        one = FractionalIntegralBank([a], h)
        for _ in range(n + 1):
            out = one.step([1.0])[0]
        cost = per_call_us(lambda b=one: b.step([1.0]), 500)
        print(f"| {t_end:g} | streaming SOE (this project) | {abs(out - exact):.2e} | {cost:.1f} |")
        samples = np.ones(n + 1)
        t0 = time.perf_counter()
        gl = grunwald_letnikov(samples, -a, h)
        gl_us = (time.perf_counter() - t0) * 1e6
        print(f"| {t_end:g} | full-history GL (numpy) | {abs(gl - exact):.2e} | {gl_us:.0f} |")
        if di is not None and n <= 60_000:
            t0 = time.perf_counter()
            val = di.GLpoint(-a, lambda x: np.ones_like(x) if hasattr(x, "__len__") else 1.0, 0.0, t_end, n + 1)
            wall = (time.perf_counter() - t0) * 1e6
            print(f"| {t_end:g} | differint 1.0 GLpoint | {abs(val - exact):.2e} | {wall:.0f} |")
    if di is None:
        print("(differint not installed: pip install differint==1.0.0 to run it side by side)")


if __name__ == "__main__":
    main()
