"""Campaign throughput: flights of scenario 2 per minute on a local Dask cluster of 1 and of 2
workers (the scaling), against the in-process flight alone in the same run.

    python tools/bench_campaign.py [--flights 12] [--duration 60] [--estimator truth]

Each flight is the paper's scenario 2 (``--duration`` s of mission, plus take-off and landing) at
1 kHz, truth-fed unless told, seeds varied; the cluster's start-up is timed apart from the flights
(a campaign pays it once).
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import tempfile
import time
from pathlib import Path


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--flights", type=int, default=12)
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--estimator", default="truth", choices=("truth", "eskf", "mahony"))
    args = ap.parse_args()
    from distributed import Client, LocalCluster

    from hil.campaign import expand, fly, load_campaign, run_campaign

    tmp = Path(tempfile.mkdtemp(prefix="bench-campaign-"))
    spec = tmp / "bench.toml"
    seeds = list(range(1, args.flights + 1))
    spec.write_text(f'name = "bench"\nscenario = "paper-2"\nduration_s = {args.duration}\n'
                    f'[axes]\nseed = {seeds}\nestimator = ["{args.estimator}"]\n')  # fmt: skip
    c = load_campaign(spec)
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}; "
          f"{args.flights} flights of scenario 2, {args.duration:g} s mission, {args.estimator}-fed, "
          "1 kHz")  # fmt: skip
    first = expand(c)[0]
    fly(c, first)  # kernels loaded in this process
    t = time.perf_counter()
    row = fly(c, first)
    alone = time.perf_counter() - t
    print(f"| in-process, one flight | {alone:.2f} s | {60.0 / alone:.1f} flights/min | "
          f"{row['mission_s'] / alone:.1f}× real time (mission only) |")  # fmt: skip
    for n in (1, 2):
        t0 = time.perf_counter()
        with LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None,
                          host="127.0.0.1") as cluster, Client(cluster) as client:  # fmt: skip
            client.run(lambda: __import__("hil.runner"))
            up = time.perf_counter() - t0
            t1 = time.perf_counter()
            s = run_campaign(c, tmp / f"w{n}", client=client)
            wall = time.perf_counter() - t1
        assert s["flights"] == args.flights
        print(f"| Dask, {n} worker{'s' if n > 1 else ''} | {wall:.1f} s for {args.flights} | "
              f"{60.0 * args.flights / wall:.1f} flights/min | cluster start {up:.1f} s |", flush=True)  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
