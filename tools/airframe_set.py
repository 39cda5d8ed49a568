"""A generated airframe set flown as users' vehicle files: the pre-flight check's verdict, then the
paper's square under its disturbance (the share the check accepts), truth-fed and ESKF-fed.

    python tools/airframe_set.py [--count 16] [--seed 1] [--rate 250] [--workers 2] [--json out.json]

One row an airframe (docs/robust-flight.md, "Any airframe"): mass, thrust-to-weight, rotor lag,
roll inertia, the check's verdict and the disturbance share, the position and attitude scales the
bandwidth rule chose, then per estimator the verdict, the 3D RMSE (mm) and the largest tilt against
the vehicle's limit. Refused airframes are flown anyway at the full disturbance (``--force``'s
flight) to count how many of them would have flown.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from hil.airframe_trials import MODEL_ERRORS, fly_airframe, fly_airframe_sitl  # noqa: E402
from sim.airframes import airframe_tables  # noqa: E402

ESTIMATORS = ("truth", "eskf")


def _fly(args):
    table, estimator, rate, duration, error = args
    return fly_airframe(table, estimator, rate_hz=rate, duration_s=duration, plant_error=MODEL_ERRORS.get(error))


def model_error_table(tabs: list[dict], rows: list[dict]) -> str:
    """ESKF-fed RMSE (mm) per model error against the nominal flight, and the worst ratio."""
    by = {(r["name"], r["error"]): r for r in rows}
    names = ["nominal", *MODEL_ERRORS]
    out = ["| airframe | " + " | ".join(names) + " | worst / nominal |", "|---|" + "---:|" * (len(names) + 1)]
    for t in tabs:
        cells, nominal = [], by[(t["name"], "nominal")]["rmse_m"]
        for n in names:
            r = by[(t["name"], n)]
            cells.append(f"{1000 * r['rmse_m']:.0f}" + ("" if r.get("flight_ok") else " FAIL"))
        worst = max(by[(t["name"], n)]["rmse_m"] for n in MODEL_ERRORS) / nominal
        out.append(f"| {t['name']} | " + " | ".join(cells) + f" | {worst:.2f} |")
    return "\n".join(out)


def markdown(rows_by_name: dict, tabs: list[dict]) -> str:
    out = ["| airframe | mass (kg) | T/W | lag (ms) | Ix (kg m²) | check | disturbance | s_pos / k_att | "
           "truth: verdict, RMSE (mm), tilt (°) | ESKF: verdict, RMSE (mm), tilt (°) | tilt limit (°) |",
           "|---|---:|---:|---:|---:|---|---:|---|---|---|---:|"]  # fmt: skip
    for t in tabs:
        rows = rows_by_name[t["name"]]
        first = rows["truth"]
        tw = 4 * t["actuator"]["max_thrust_per_rotor_n"] / (t["mass_kg"] * t["gravity_m_s2"])
        check = "accepted" if first["accepted"] else "refused: " + "; ".join(r.split(" (")[0] for r in first["reasons"])
        bw = first.get("bandwidth") or {}

        def cell(r):
            if "flight_ok" not in r:
                return "-"
            ok = "ok" if r["flight_ok"] else f"FAIL ({r['reason'][:40]})"
            return f"{ok}, {1000 * r['rmse_m']:.0f}, {r['tilt_max_deg']:.0f}"

        out.append(f"| {t['name']} | {t['mass_kg']:.2f} | {tw:.2f} | {1000 * t['actuator']['time_constant_s']:.0f} | "
                   f"{t['inertia_kg_m2'][0]:.2g} | {check} | {first['share']:.2f} | "
                   f"{bw.get('position_scale', math.nan):.3f} / {bw.get('attitude_speedup', math.nan):.2f} | "
                   f"{cell(rows['truth'])} | {cell(rows['eskf'])} | {first.get('tilt_limit_deg', math.nan):.0f} |")
    return "\n".join(out)


def summary(rows_by_name: dict) -> str:
    accepted = [r for r in rows_by_name.values() if r["truth"]["accepted"]]
    refused = [r for r in rows_by_name.values() if not r["truth"]["accepted"]]
    flew = [r for r in accepted if all(r[e].get("flight_ok") for e in ESTIMATORS)]
    ratio = [r["eskf"]["rmse_m"] / r["truth"]["rmse_m"] for r in flew]
    refused_flew = [r for r in refused if all(r[e].get("flight_ok") for e in ESTIMATORS)]
    return (f"accepted {len(accepted)}, of them flown ok truth- and ESKF-fed {len(flew)}"
            f" (ESKF/truth RMSE ratio max {max(ratio, default=math.nan):.2f}); refused {len(refused)}, of them "
            f"flown ok anyway {len(refused_flew)}")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--count", type=int, default=16)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--rate", type=float, default=250.0)
    p.add_argument("--duration", type=float, default=None, help="the mission's seconds (default the scenario's 60)")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--only", help="one airframe by name")
    p.add_argument("--json", help="write every row here")
    p.add_argument("--model-error", action="store_true",
                   help="ESKF-fed, each airframe nominal and under the model-error set (±30 %% mass, ±30 %% "
                        "inertia, rotors 20 %% weaker, twice the lag): the plant off, the controller on the file")
    p.add_argument("--sitl", action="store_true",
                   help="lockstep SITL over MAVLink instead (ESKF-fed, at 250 Hz and 1 kHz, one flight at a time)")
    args = p.parse_args()
    tabs = [t for t in airframe_tables(args.count, args.seed) if not args.only or t["name"] == args.only]
    start = time.perf_counter()
    if args.sitl:
        import tempfile

        folder = Path(tempfile.mkdtemp(prefix="airframe-sitl-"))
        print("| airframe | disturbance | 250 Hz: verdict, RMSE (mm), tilt (°) | 1 kHz: verdict, RMSE (mm), tilt (°) |")
        print("|---|---:|---|---|")
        for t in tabs:
            cells = []
            for rate in (250.0, 1000.0):
                r = fly_airframe_sitl(t, rate, folder / t["name"])
                ok = "-" if "flight_ok" not in r else ("ok" if r["flight_ok"] else f"FAIL ({r['reason'][:40]})")
                cells.append(f"{ok}, {1000 * r.get('rmse_m', math.nan):.0f}, {r.get('tilt_max_deg', math.nan):.0f}")
            print(f"| {t['name']} | {r['share']:.2f} | {cells[0]} | {cells[1]} |", flush=True)
        print(f"\n{time.perf_counter() - start:.0f} s", file=sys.stderr)
        return 0
    if args.model_error:
        jobs = [(t, "eskf", args.rate, args.duration, e) for t in tabs for e in ("nominal", *MODEL_ERRORS)]
        with ProcessPoolExecutor(args.workers) as pool:
            rows = list(pool.map(_fly, jobs))
        for r, j in zip(rows, jobs):
            r["error"] = j[4]
        print(model_error_table(tabs, rows))
        print(f"\n{time.perf_counter() - start:.0f} s, {len(jobs)} flights", file=sys.stderr)
        return 0
    jobs = [(t, e, args.rate, args.duration, None) for t in tabs for e in ESTIMATORS]
    with ProcessPoolExecutor(args.workers) as pool:
        rows = list(pool.map(_fly, jobs))
    by_name: dict = {}
    for r in rows:
        by_name.setdefault(r["name"], {})[r["estimator"]] = r
    print(markdown(by_name, tabs))
    print()
    print(summary(by_name))
    print(f"\n{time.perf_counter() - start:.0f} s, {len(jobs)} flights", file=sys.stderr)
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
