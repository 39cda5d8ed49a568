"""The ``ftfosmc`` command: one entry point with subcommands."""

from __future__ import annotations

import argparse
import sys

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
