"""The companion's cycle on two checkouts side by side: lockstep SITL flights, taken in turns.

    python tools/bench_compare.py OTHER_CHECKOUT [--rate 1000] [--seconds 30] [--rounds 3]

``OTHER_CHECKOUT`` is a work tree of another commit (``git worktree add /tmp/old <commit>``); each
round flies the same lockstep flight (scenario 2, rigid body, signed, as ``ftfosmc sitl``) with that
tree's code and with this one's, one after the other, each in its own process through its own
``tools/bench_sitl.py`` — so both see the same machine at the same time. Prints each flight's
cycle (IMU decoded → setpoint written) and latency (bytes read → setpoint written) p50/p99 in µs,
and the median of the rounds per tree with the ratio this/other.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent.parent
PROBE = ("import json, sys; sys.path.insert(0, 'tools'); from bench_sitl import sitl; "
         "r = sitl({rate}, {seconds}, False); print(json.dumps(r))")  # fmt: skip
FIELDS = ("cycle_p50", "cycle_p99", "lat_p50", "lat_p99")


def fly(tree: Path, rate: float, seconds: float) -> dict:
    out = subprocess.run([sys.executable, "-c", PROBE.format(rate=rate, seconds=seconds)], cwd=tree,
                         capture_output=True, text=True, timeout=900)  # fmt: skip
    if out.returncode:
        raise RuntimeError(f"{tree}: {out.stderr[-2000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("other", type=Path, help="the other commit's work tree")
    ap.add_argument("--rate", type=float, default=1000.0)
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--rounds", type=int, default=3)
    args = ap.parse_args()
    trees = {"other": args.other.resolve(), "this": HERE}
    print(f"machine: {platform.machine()}, Python {platform.python_version()}; lockstep {args.rate:g} Hz, "
          f"{args.seconds:g} s, {args.rounds} rounds")  # fmt: skip
    print("| round | tree | flight ok | cycle p50/p99 us | latency p50/p99 us | real-time factor |")
    print("|---|---|---|---|---|---|")
    got: dict[str, list[dict]] = {k: [] for k in trees}
    for k in range(args.rounds):
        for name, tree in trees.items():
            r = fly(tree, args.rate, args.seconds)
            got[name].append(r)
            print(f"| {k + 1} | {name} | {r['ok']} | {r['cycle_p50']:.1f}/{r['cycle_p99']:.1f} | "
                  f"{r['lat_p50']:.1f}/{r['lat_p99']:.1f} | {r['rtf']:.2f}x |", flush=True)  # fmt: skip
    med = {name: {f: statistics.median(r[f] for r in rs) for f in FIELDS} for name, rs in got.items()}
    print()
    print("| median | cycle p50 | cycle p99 | latency p50 | latency p99 |")
    print("|---|---|---|---|---|")
    for name in trees:
        print(f"| {name} | " + " | ".join(f"{med[name][f]:.1f}" for f in FIELDS) + " |")
    print("| this/other | " + " | ".join(f"{med['this'][f] / med['other'][f]:.3f}" for f in FIELDS) + " |")


if __name__ == "__main__":
    main()
