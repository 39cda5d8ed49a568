"""Issue 11's conditions, each flown by FTFOSMC, FOSMC and BSMC, in-process: a Markdown table.

    python tools/robust_flight.py [--rate 250] [--estimator eskf] [--laws ftfosmc,fosmc,bsmc] [--only NAME]
    python tools/robust_flight.py --release     # the release's level / back-in-hover / lowest-height figures

Every row is one flight through every phase (take-off, mission, landing) with the rtk sensors;
the columns are the verdict, its first reason, the mission's RMSE per axis (mm), the largest
tilt and whether every leg settled (RMS over a leg's last second within max(2 %, 2 cm)), and the
upsets the phases recovered from (a release's is the vehicle's state at arming, not a failure).
The mission (and so its RMSE and tilt) starts once a released vehicle is level.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from hil.build import PreflightRefused  # noqa: E402
from hil.runner import run_flight  # noqa: E402
from hil.scenario_file import load_scenario
from sim.plant import GroundModel, InitialState  # noqa: E402


def _lag(sc, tau):
    v = sc.plant.vehicle
    sc.plant.vehicle = replace(v, actuator=replace(v.actuator, time_constant_s=tau))


def _gps_delay(sc, d):
    p = sc.plant.sensors
    sc.plant.sensors = replace(p, gps=replace(p.gps, delay_s=d))


def _waypoints(sc, points, duration_s=25.0):
    sc.reference_kind, sc.reference_args = "waypoints", {"points": points, "smoothing_s": 0.5}
    sc.plant.duration_s = duration_s


def _release(sc):
    _waypoints(sc, [[0, 0, 0, 5]], 10.0)
    sc.plant.initial = InitialState(position_m=(0, 0, 5), euler_rad=(math.radians(60), 0, 0),
                                    body_rate_rad_s=(3, 0, 0), actuator_levels=(sc.plant.vehicle.hover_level(),) * 4)


def _model_error(sc, mass=1.0, inertia=1.0, kf=1.0):
    believed = sc.plant.vehicle
    v = replace(believed, mass_kg=believed.mass_kg * mass,
                inertia_kg_m2=tuple(i * inertia for i in believed.inertia_kg_m2))  # fmt: skip
    sc.plant.vehicle = replace(v, actuator=replace(v.actuator, thrust_coefficient=v.actuator.thrust_coefficient * kf))
    return believed


CASES = {
    "paper vehicle (reference)": ("paper-2", {}, None),
    "compact": ("paper-2", {"vehicle": "compact"}, None),
    "compact, 1 kHz": ("paper-2", {"vehicle": "compact", "rate": 1000.0}, None),
    "paper, linear actuator": ("paper-2", {"vehicle": "paper-linear"}, None),
    "GPS delay 200 ms": ("paper-2", {}, lambda sc: _gps_delay(sc, 0.2)),
    "PX4-simulator timing": ("paper-2", {}, lambda sc: setattr(sc.plant, "timing", "px4")),
    "rotor lag 5 ms": ("paper-2", {}, lambda sc: _lag(sc, 0.005)),
    "rotor lag 20 ms": ("paper-2", {}, lambda sc: _lag(sc, 0.02)),
    "rotor lag 50 ms": ("paper-2", {}, lambda sc: _lag(sc, 0.05)),
    "holding ground, scenario 1, paper model": ("paper-1", {}, lambda sc: setattr(sc.plant, "ground",
                                                                                GroundModel("holding"))),
    "holding ground, scenario 1, rigid body": ("paper-1", {"model": "rigid-body"},
                                               lambda sc: setattr(sc.plant, "ground", GroundModel("holding"))),
    "mass +30 %": ("paper-2", {}, lambda sc: _model_error(sc, mass=1.3)),
    "mass -30 %": ("paper-2", {}, lambda sc: _model_error(sc, mass=0.7)),
    "inertia +50 %": ("paper-2", {}, lambda sc: _model_error(sc, inertia=1.5)),
    "inertia -50 %": ("paper-2", {}, lambda sc: _model_error(sc, inertia=0.5)),
    "thrust constant +20 %": ("paper-2", {}, lambda sc: _model_error(sc, kf=1.2)),
    "thrust constant -20 %": ("paper-2", {}, lambda sc: _model_error(sc, kf=0.8)),
    "model error corner (m +30 %, I -50 %, kf -20 %)": ("paper-2", {}, lambda sc: _model_error(sc, 1.3, 0.5, 0.8)),
    "step 3 m in x": ("hover", {}, lambda sc: _waypoints(sc, [[0, 0, 0, 1], [5, 3, 0, 1]])),
    "step 5 m in x": ("hover", {}, lambda sc: _waypoints(sc, [[0, 0, 0, 1], [5, 5, 0, 1]])),
    "step 10 m in x": ("hover", {}, lambda sc: _waypoints(sc, [[0, 0, 0, 1], [5, 10, 0, 1]])),
    "5 m diagonal, 2 m climb": ("hover", {}, lambda sc: _waypoints(sc, [[0, 0, 0, 1], [5, 3.5355, 3.5355, 3]])),
    "released at 60 deg, 3 rad/s, 5 m (truth-fed)": ("hover", {"estimator": "truth"}, _release),
}


def fly(name: str, law: str, rate: float, estimator: str, seed: int | None = None, model: str | None = None,
        gains: str | None = None):
    scenario, opts, mod = CASES[name]
    sc = load_scenario(scenario, model=model or opts.get("model"), vehicle=opts.get("vehicle"))
    sc.plant.rate_hz = opts.get("rate", rate)
    if seed is not None:
        sc.plant.seed = seed
    believed = mod(sc) if mod else None
    kw = dict(estimator=opts.get("estimator", estimator), controller_vehicle=believed, gains=gains)
    try:
        return run_flight(sc, law, **kw).metrics()
    except PreflightRefused as exc:  # flown anyway, to show whether the check was right
        m = run_flight(sc, law, force=True, **kw).metrics()
        m["refused"] = exc.report.reasons()
        return m


def row(name: str, law: str, m: dict) -> str:
    v = m["verdict"]
    ax = m.get("axes") or {}
    rmse = " / ".join(f"{1000 * ax[a]['rmse']:.1f}" for a in "xyz") if ax else "-"
    settled = all(all(ax[a]["settled"]) for a in "xyz") if ax else False
    why = v["reasons"][0] if v["reasons"] else ""
    ups = m["phases"].get("upsets") or []
    upsets = ", ".join(f"{u['tilt_deg']:.0f}° → level in {u['duration_s']:.2f} s" if u["duration_s"] is not None
                       else f"{u['tilt_deg']:.0f}° (not level)" for u in ups) or "-"  # fmt: skip
    verdict = ("refused, forced: " if m.get("refused") else "") + ("ok" if v["flight_ok"] else "FAIL")
    return (f"| {name} | {law} | {verdict} | {rmse} | {v.get('tilt_max_deg', math.nan):.1f} "
            f"| {'yes' if settled else 'no'} | {upsets} | {why} |")  # fmt: skip


def release_figures(rate_hz: float, model: str, law: str = "ftfosmc") -> dict:
    """The release case truth-fed: time to level, time back in hover (within 0.2 m of the hover
    point at under 0.3 m/s from then on, before landing) and the lowest height."""
    import numpy as np

    from controller.phase_types import PHASES

    sc = load_scenario("hover", model=model)
    sc.plant.rate_hz = rate_hz
    _release(sc)
    result = run_flight(sc, law, estimator="truth")
    f = result.full_record
    flying = slice(0, int(np.argmax(f.phase == PHASES.index("landing"))))
    pos, t = f.position[flying], f.t[flying]
    vel = np.gradient(pos, t, axis=0)
    away = (np.linalg.norm(pos - [0.0, 0.0, 5.0], axis=1) > 0.2) | (np.linalg.norm(vel, axis=1) > 0.3)
    upset = result.upsets[0] if result.upsets else {}
    last_away = np.nonzero(away)[0]
    back = 0.0 if not len(last_away) else None if last_away[-1] + 1 >= len(t) else float(t[last_away[-1] + 1])
    return {"level_s": upset.get("duration_s"), "back_s": back,
            "lowest_z_m": float(pos[:, 2].min()), "flight_ok": result.metrics()["flight_ok"]}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--rate", type=float, default=250.0)
    p.add_argument("--estimator", default="eskf")
    p.add_argument("--laws", default="ftfosmc,fosmc,bsmc")
    p.add_argument("--only", help="one case (a substring of its name)")
    p.add_argument("--release", action="store_true", help="only the release figures (docs/robust-flight.md)")
    p.add_argument("--seeds", help="fly each case on these sensor/noise seeds (e.g. 1-16) and count the seeds "
                                   "on which every leg settled")
    p.add_argument("--model", choices=("paper", "rigid-body"), help="every case on this dynamics model")
    p.add_argument("--gains", help="a controller file for every case (e.g. disturbance_observer = \"off\")")
    args = p.parse_args()
    if args.release:
        print("| release at 60 deg, 3 rad/s, 5 m | law | level after (s) | back in hover (s) | lowest z (m) | ok |")
        print("|---|---|---|---|---|---|")
        for model, rate in (("paper", 250.0), ("rigid-body", 250.0), ("rigid-body", 1000.0)):
            for law in args.laws.split(","):
                r = release_figures(rate, model, law)
                back = "never" if r["back_s"] is None else f"{r['back_s']:.2f}"
                print(f"| {model}, {rate:.0f} Hz | {law} | {r['level_s']:.2f} | {back} | "
                      f"{r['lowest_z_m']:.2f} | {r['flight_ok']} |", flush=True)
        return 0
    print("| case | law | verdict | RMSE x / y / z (mm) | max tilt (deg) | legs settled | upsets | first reason |")
    print("|---|---|---|---|---|---|---|---|")
    start = time.perf_counter()
    seeds = None
    if args.seeds:
        lo, _, hi = args.seeds.partition("-")
        seeds = list(range(int(lo), int(hi or lo) + 1))
    for name in CASES:
        if args.only and (args.only != name if args.only in CASES else args.only not in name):
            continue
        for law in args.laws.split(","):
            if seeds is None:
                print(row(name, law, fly(name, law, args.rate, args.estimator, model=args.model, gains=args.gains)),
                      flush=True)
                continue
            settled = 0
            for seed in seeds:
                m = fly(name, law, args.rate, args.estimator, seed, args.model, args.gains)
                settled += all(all(m["axes"][a]["settled"]) for a in "xyz") if m.get("axes") else 0
                print(row(f"{name}, seed {seed}", law, m), flush=True)
            print(f"| {name} | {law} | every leg settled on {settled} of {len(seeds)} seeds | | | | | |", flush=True)
    print(f"\n{time.perf_counter() - start:.0f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
