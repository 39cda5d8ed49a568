"""The README's paper-condition table, regenerated: the paper's scenarios 1 and 2 on both dynamics
models, FTFOSMC, FOSMC and BSMC, truth-fed, plus FTFOSMC with r = 0.34 and with one gain set.

    python tools/paper_table.py [--out DIR]

Runs ``ftfosmc compare --scenario S --model M --estimator truth --out DIR/S-M`` for the four
pairs and ``ftfosmc simulate --scenario paper-2 --model M --estimator truth (--r 0.34 |
--attitude-speedup 1) --json …`` for the extra rows, then prints the Markdown table from their
``metrics.json`` files: RMSE per axis (m), legs settled (of the 3/3/2 step legs), the worst
settling time (s) and x/y overshoot of any leg, roll/pitch RMSE (rad, airborne), the total
variation of Γ1 and Γ3 and ∫Γ3², and the wall-clock speed.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

LAWS = {"ftfosmc": "FTFOSMC", "fosmc": "FOSMC", "bsmc": "BSMC"}


def _run(args: list[str]) -> None:
    subprocess.run([sys.executable, "-m", "hil.cli", *args], check=True, stdout=subprocess.DEVNULL)


def row(label: str, m: dict) -> str:
    ax = m["axes"]
    settled = [s for a in "xyz" for s in ax[a]["settled"]]
    times = [s for a in "xyz" for s in ax[a]["settling_time_s"] if s is not None]
    over = [o for a in "xy" for o in ax[a]["overshoot"] if o is not None]
    tv, effort = m["control_tv"], m["control_effort"]
    return (f"| {label} | {ax['x']['rmse']:.4f} | {ax['y']['rmse']:.4f} | {ax['z']['rmse']:.4f} | "
            f"{sum(settled)}/{len(settled)} | {max(times):.2f} | {100 * max(over):.1f} % | {ax['roll']['rmse']:.4f} | "
            f"{ax['pitch']['rmse']:.4f} | {tv['thrust']:.0f} | {tv['pitch']:.0f} | {effort['pitch']:.3g} | "
            f"{m['realtime_factor']:.1f} |")  # fmt: skip


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, help="keep the runs here (default: a temporary folder)")
    args = p.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        out = args.out or Path(tmp)
        print("| scenario · model | controller | x RMSE (m) | y RMSE | z RMSE | legs settled | worst settling (s) "
              "| worst x/y overshoot | roll RMSE (rad) | pitch RMSE | TV Γ1 (N) | TV Γ3 (N·m) | ∫Γ3² | × real time |")
        print("|---|---|---:|---:|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|")
        for scenario in ("paper-1", "paper-2"):
            for model in ("paper", "rigid-body"):
                d = out / f"{scenario}-{model}"
                _run(["compare", "--scenario", scenario, "--model", model, "--estimator", "truth", "--out", str(d)])
                for m in json.loads((d / "metrics.json").read_text()):
                    print(row(f"{scenario} · {model} | {LAWS[m['controller']]}", m), flush=True)
        for extra, label in ((["--r", "0.34"], "FTFOSMC r = 0.34"), (["--attitude-speedup", "1"],
                                                                    "FTFOSMC, one gain set")):
            for model in ("paper", "rigid-body"):
                f = out / f"simulate-{model}-{extra[0].strip('-')}.json"
                _run(["simulate", "--scenario", "paper-2", "--model", model, "--estimator", "truth", *extra,
                      "--json", str(f), "--no-rrd"])  # fmt: skip
                print(row(f"paper-2 · {model} | {label}", json.loads(f.read_text())), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
