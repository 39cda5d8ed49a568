"""The ``ftfosmc`` command: one entry point with subcommands, by family — flights
(:mod:`hil.cli.flights`), studies (:mod:`hil.cli.studies`), housekeeping
(:mod:`hil.cli.housekeeping`); the options they share in :mod:`hil.cli.args`, where they write in
:mod:`hil.cli.outputs`."""

from __future__ import annotations

import argparse
import sys

from firmware_link.files import ConfigError
from hil import kernel_cache

#: The commands that run the compiled kernels: the first of them on a machine compiles them all,
#: into the per-user cache, saying so (``hil.kernel_cache``). (``plant``: its parent compiled them.)
KERNEL_COMMANDS = ("simulate", "compare", "sitl", "fly", "bench", "campaign", "tune", "replay")


def build_parser() -> argparse.ArgumentParser:
    from hil.cli import flights, housekeeping, studies  # (after numba's cache is chosen: main)

    # No abbreviations: "--r 5" is the fractional order, not a prefix of another option.
    parser = argparse.ArgumentParser(prog="ftfosmc", description=__doc__, allow_abbrev=False)
    sub = parser.add_subparsers(dest="command", required=True)
    for family in (housekeeping, flights, studies):
        family.add_parsers(sub)
    for p in sub.choices.values():  # the subcommands' parsers are made apart: told too
        p.allow_abbrev = False
    return parser


def main(argv: list[str] | None = None) -> int:
    import os

    kernel_cache.use_user_cache()  # before anything imports numba
    parser = build_parser()
    args = parser.parse_args(argv)
    from hil.cli.outputs import check_outputs, check_viewer

    try:
        check_viewer(args)
        check_outputs(args)
        if args.command in KERNEL_COMMANDS and getattr(args, "kernel", None) != "python":
            kernel_cache.ensure_compiled()
        return args.func(args)
    except ConfigError as exc:
        print(f"ftfosmc: {exc}", file=sys.stderr)
        return 2
    except (OSError, ValueError) as exc:
        # What the world refused (a port in use, a refused connection, a missing device or file)
        # or a value no earlier check caught: one line, not a traceback (FTFOSMC_DEBUG=1 for it).
        if os.environ.get("FTFOSMC_DEBUG"):
            raise
        what = f"{exc.filename}: " if getattr(exc, "filename", None) else ""
        print(f"ftfosmc {args.command}: {what}{getattr(exc, 'strerror', None) or exc}", file=sys.stderr)
        return 2
