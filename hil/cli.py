"""The ``ftfosmc`` command: one entry point with subcommands."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from sim.config import ConfigError


def _plant_demo(args: argparse.Namespace) -> int:
    from hil.plant_demo import run_plant_demo

    report = run_plant_demo(
        vehicle=args.vehicle,
        model=args.model,
        duration_s=args.duration,
        rate_hz=args.rate,
        sensors=args.sensors,
        seed=args.seed,
    )
    print(report.text())
    return 0


def _flight_metrics(result, scenario) -> dict:
    from hil.reports import hover_thrust_legs

    m = result.metrics()
    v = scenario.plant.vehicle
    m["hover_thrust"] = hover_thrust_legs(result, v.mass_kg, v.gravity_m_s2, result.legs)
    return m


def _simulate(args: argparse.Namespace) -> int:
    from hil.reports import print_table, write_json
    from hil.runner import load_scenario, run_flight

    scenario = load_scenario(args.scenario, model=args.model, duration_s=args.duration)
    result = run_flight(scenario, args.controller, r=args.r, attitude_speedup=args.attitude_speedup,
                        estimator=args.estimator, sensors=args.sensors)  # fmt: skip
    m = _flight_metrics(result, scenario)
    print(print_table(m))
    if args.json:
        write_json(Path(args.json), m)
    return 0 if m["finite"] else 1


def _compare(args: argparse.Namespace) -> int:
    from hil.reports import format_table, write_figures, write_json
    from hil.runner import load_scenario, run_flight

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    scenario = load_scenario(args.scenario, model=args.model, duration_s=args.duration)
    laws = ("ftfosmc", "fosmc", "bsmc")
    results = [run_flight(scenario, law, r=args.r if law == "ftfosmc" else None, attitude_speedup=args.attitude_speedup,
                          estimator=args.estimator, sensors=args.sensors) for law in laws]  # fmt: skip
    metrics = [_flight_metrics(r, scenario) for r in results]
    write_json(out / "metrics.json", metrics)
    table = format_table(metrics)
    (out / "table.md").write_text(table)
    figures = write_figures(results, out, scenario.name)
    print(table)
    print("wrote", out / "metrics.json", out / "table.md", *figures)
    return 0


def _fixed_time(args: argparse.Namespace) -> int:
    import numpy as np

    from hil.fixed_time import fixed_time_study, write_fixed_time

    study = fixed_time_study(np.geomspace(0.01, 10.0, args.points), duration_s=args.duration)
    paths = write_fixed_time(study, args.out)
    print(Path(paths[1]).read_text())
    print("wrote", *paths)
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="ftfosmc", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)

    demo = sub.add_parser(
        "plant-demo",
        help="fly the plant open loop (take-off and hover) and print what it simulated",
    )
    demo.add_argument("--vehicle", default="paper", help="bundled vehicle name or TOML path (default: paper)")
    demo.add_argument("--model", default="rigid-body", choices=("paper", "rigid-body"))
    demo.add_argument("--duration", type=float, default=5.0, help="seconds of flight (default 5)")
    demo.add_argument("--rate", type=float, default=1000.0, help="plant rate, Hz (default 1000)")
    demo.add_argument("--sensors", default="rtk", help="sensor profile: rtk, standard, or a TOML path")
    demo.add_argument("--seed", type=int, default=1)
    demo.set_defaults(func=_plant_demo)

    def flight_args(p):
        p.add_argument("--scenario", default="paper-2", help="paper-1, paper-2, hover, circle or a TOML path")
        p.add_argument("--model", choices=("paper", "rigid-body"), help="dynamics model (default: the scenario's)")
        p.add_argument("--duration", type=float, help="seconds (default: the scenario's)")
        p.add_argument("--r", type=float, help="FTFOSMC fractional order (default 0.68; 0.34 the alternative)")
        p.add_argument("--estimator", default="eskf", choices=("eskf", "mahony", "truth"),
                       help="state estimator fed by the simulated sensors (default eskf); truth: the true state")
        p.add_argument("--sensors", help="sensor profile: rtk, standard or a TOML path (default: the scenario's)")
        p.add_argument("--attitude-speedup", type=float, default=3.0,
                       help="attitude gains = position gains time-scaled by this (default 3; 1 = one set for all six)")

    sim = sub.add_parser("simulate", help="fly a scenario in-process and print its metrics")
    flight_args(sim)
    sim.add_argument("--controller", default="ftfosmc", choices=("ftfosmc", "fosmc", "bsmc"))
    sim.add_argument("--json", help="write the metrics to this file")
    sim.set_defaults(func=_simulate)

    cmp_ = sub.add_parser("compare", help="fly FTFOSMC, FOSMC and BSMC; write metrics, a table and figures")
    flight_args(cmp_)
    cmp_.add_argument("--out", required=True, help="output folder")
    cmp_.set_defaults(func=_compare)

    ft = sub.add_parser("fixed-time", help="settling time vs initial error on the ideal single axis")
    ft.add_argument("--out", required=True)
    ft.add_argument("--points", type=int, default=7)
    ft.add_argument("--duration", type=float, default=30.0)
    ft.set_defaults(func=_fixed_time)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except ConfigError as exc:
        print(f"ftfosmc: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
