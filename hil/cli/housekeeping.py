"""The housekeeping commands: ``keygen`` (a signing key), ``warmup`` (the kernels compiled into the
cache), ``plant-demo`` (the plant open loop)."""

from __future__ import annotations

import argparse
import sys

from firmware_link.files import ConfigError
from hil.cli.types import POSITIVE


def add_parsers(sub) -> None:
    kg = sub.add_parser("keygen", help="write a fresh MAVLink 2 signing key (32 random bytes, mode 600)")
    kg.add_argument("file")
    kg.add_argument("--force", action="store_true", help="replace an existing key file")
    kg.set_defaults(func=_keygen)

    wu = sub.add_parser("warmup", help="compile every kernel into numba's cache (a flight never compiles in the air)")
    wu.set_defaults(func=_warmup)

    demo = sub.add_parser(
        "plant-demo",
        help="fly the plant open loop (take-off and hover) and print what it simulated",
    )
    demo.add_argument("--vehicle", default="paper", help="bundled vehicle name or TOML path (default: paper)")
    demo.add_argument("--model", default="rigid-body", choices=("paper", "rigid-body"))
    demo.add_argument("--duration", type=POSITIVE, default=5.0, help="seconds of flight (default 5)")
    demo.add_argument("--rate", type=POSITIVE, default=1000.0, help="plant rate, Hz (default 1000)")
    demo.add_argument("--sensors", default="rtk", help="sensor profile: rtk, standard, or a TOML path")
    demo.add_argument("--seed", type=int, default=1)
    demo.set_defaults(func=_plant_demo)


def _keygen(args: argparse.Namespace) -> int:
    from firmware_link.signing import write_key

    try:
        write_key(args.file, overwrite=args.force)
    except FileExistsError:
        raise ConfigError(f"keygen: {args.file} exists (--force replaces it; both sides then need the new key)"
                          ) from None
    print(f"wrote a 32-byte MAVLink 2 signing key to {args.file} (mode 600): give it to both sides with --key")
    return 0


def _warmup(args: argparse.Namespace) -> int:
    """Compile every kernel into the per-user cache (or load it from there) and say how long that took."""
    from controller import kernels
    from hil import kernel_cache, warmup

    if not kernels.available():
        print("ftfosmc: numba is not installed: the Python reference runs (--kernel python)", file=sys.stderr)
        return 1
    kernel_cache.ensure_compiled()
    for what, seconds in {**warmup.companion_kernels(), **warmup.plant_kernels()}.items():
        print(f"{what} kernels: {seconds:.2f} s")
    print(f"numba cache: {kernel_cache.cache_dir()}")
    return 0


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
