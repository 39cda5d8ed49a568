"""The study commands: ``campaign`` (many flights on Dask), ``tune`` (Optuna over a campaign's
conditions), ``bench`` (a fan-disturbance plan, simulated or on a vehicle), ``fixed-time``."""

from __future__ import annotations

import argparse
from pathlib import Path

from firmware_link.files import ConfigError
from hil.cli.args import link_key
from hil.cli.outputs import run_out
from hil.cli.types import POSITIVE, connection, number, rt_priority


def add_parsers(sub) -> None:
    for add in (_add_campaign, _add_bench, _add_tune, _add_fixed_time):
        add(sub)


def _add_campaign(sub) -> None:
    cp = sub.add_parser("campaign", help="fly a campaign (a grid or a random sample of conditions) on Dask")
    cp.add_argument("spec", help="a campaign TOML file, or a bundled one (paper-seeds)")
    cp.add_argument("--scheduler", metavar="ADDRESS", help="a running Dask scheduler, tcp://HOST:8786 (default: a "
                    "local cluster of one worker per core)")  # fmt: skip
    cp.add_argument("--workers", type=number(1, integer=True, lo_open=False),
                    help="local cluster size (default: this machine's cores)")
    cp.add_argument("--out", help="the campaign's folder (default runs/campaign-<name>-<UTC time>/); an existing "
                    "one of the same campaign resumes where it stopped")  # fmt: skip
    cp.add_argument("--fly", metavar="ID", help="fly one flight of the campaign (f0007) in-process and print its row")
    cp.add_argument("--duration", type=POSITIVE, metavar="S", help="the mission's length (default: the file's)")
    cp.set_defaults(func=_campaign)


def _add_bench(sub) -> None:
    be = sub.add_parser("bench", help="a fan-disturbance bench plan: the fan switched through the board, each run "
                        "judged")  # fmt: skip
    be.add_argument("plan", help="a bench plan TOML file, or a bundled one (fan-bench)")
    where = be.add_mutually_exclusive_group()
    where.add_argument("--sitl", action="store_true", help="against the bundled plant over MAVLink (the default)")
    where.add_argument("--connect", metavar="URL", type=connection,
                       help="a vehicle's board (any pymavlink connection: /dev/ttyACM0, udpout:HOST:PORT, …): "
                       "flown through the companion in real time, then its simulated twin in SITL")  # fmt: skip
    be.add_argument("--out", help="the report's folder (default runs/bench-<plan>-<UTC time>/)")
    be.add_argument("--no-rrd", action="store_true", help="no recording of the flight")
    vg = be.add_argument_group("on a vehicle (--connect)")
    vg.add_argument("--key", metavar="FILE", help="MAVLink 2 signing key of the board link")
    vg.add_argument("--baud", type=number(0, integer=True), default=921600, help="serial baud (default 921600)")
    vg.add_argument("--lockstep", action="store_true", help="the board is a lockstep simulator (default: real time)")
    vg.add_argument("--rt-priority", type=rt_priority, default=50, metavar="N",
                    help="the loop's SCHED_FIFO priority (default 50; 0: the default scheduler)")
    vg.add_argument("--no-twin", action="store_true", help="no simulated twin beside the vehicle's runs")
    be.set_defaults(func=_bench)


def _add_tune(sub) -> None:
    tu = sub.add_parser("tune", help="tune the controller's gains with Optuna over a campaign's conditions")
    tu.add_argument("spec", help="a tuning TOML file, or a bundled one (fan-gusts)")
    tu.add_argument("--trials", type=number(1, integer=True, lo_open=False), help="trials (default: the file's)")
    tu.add_argument("--scheduler", metavar="ADDRESS", help="a running Dask scheduler (default: a local cluster)")
    tu.add_argument("--workers", type=number(1, integer=True, lo_open=False),
                    help="local cluster size (default: this machine's cores)")
    tu.add_argument("--out", help="the run's folder (default runs/tune-<name>-<UTC time>/); an existing one of "
                    "the same file resumes its study")  # fmt: skip
    tu.add_argument("--vehicle", metavar="FILE",
                    help="tune for this vehicle file: its own conditions (the file's, flown by this vehicle, the "
                         "disturbance scaled to what the pre-flight check accepts); e.g. tune airframe --vehicle "
                         "my-quad.toml")  # fmt: skip
    tu.set_defaults(func=_tune)


def _add_fixed_time(sub) -> None:
    ft = sub.add_parser("fixed-time", help="settling time vs initial error on the ideal single axis")
    ft.add_argument("--out", required=True)
    ft.add_argument("--points", type=number(1, integer=True, lo_open=False), default=7)
    ft.add_argument("--duration", type=POSITIVE, default=30.0)
    ft.set_defaults(func=_fixed_time)


def _campaign(args: argparse.Namespace) -> int:
    """Fly a campaign on Dask (or ``--fly ID``: one of its flights, exactly, in-process)."""
    import json
    import math
    import time

    from hil.campaign import expand, fly, load_campaign, run_campaign
    from hil.progress import Progress

    c = load_campaign(args.spec, args.duration)
    flights = expand(c)
    if args.fly:
        match = [f for f in flights if f["id"] == args.fly]
        if not match:
            raise ConfigError(f"--fly: {c.name} has no flight {args.fly!r} (f0000..{flights[-1]['id']})")
        row = fly(c, match[0])
        print(json.dumps({k: v for k, v in row.items() if k != "traceback"}, indent=1, default=str))
        return 0 if row["flight_ok"] else 1
    out = run_out(args, "campaign", c.name, c.path, {"duration_s": c.duration_s})
    state = {"done": 0, "total": len(flights), "failed": 0}
    start = time.monotonic()

    def status() -> str:
        d, n = state["done"], state["total"]
        rate = d / max(time.monotonic() - start, 1e-9)
        left = (n - d) / rate if rate > 0 else math.inf
        eta = f"{left:.0f} s left" if math.isfinite(left) else "starting"
        return f"campaign {c.name}: {d}/{n} flights, {state['failed']} failed, {eta}"

    def progress(done: int, total: int, failed: int) -> None:
        state.update(done=done, total=total, failed=failed)

    with Progress(status):
        summary = run_campaign(c, out, scheduler=args.scheduler, workers=args.workers, progress=progress)
    print((out / "summary.md").read_text())
    print("wrote", out / "flights.parquet", out / "summary.md")
    return 0 if summary["flights"] == len(flights) else 1


def _bench(args: argparse.Namespace) -> int:
    """Fly a fan bench plan (against the bundled plant, or on a vehicle) and report each run's criteria."""
    from hil.bench import run_bench, run_bench_connected
    from hil.bench_plan import load_bench
    from hil.progress import Progress, companion_status

    b = load_bench(args.plan)
    out = run_out(args, "bench", b.plan.name, b.path)
    if args.connect:
        key = link_key(args, args.connect)
        state: dict = {}
        duration = b.plan.settle_s + b.plan.repetitions * sum(r.on_s + r.recovery_s for r in b.plan.runs)

        def line() -> str:
            return state["status"]() if "status" in state else f"bench: connecting to {args.connect}"

        def watch(companion) -> None:
            state["status"] = companion_status(f"bench {b.plan.name}", companion, args.connect, duration)

        with Progress(line):
            report = run_bench_connected(b, args.connect, out, lockstep=args.lockstep, key=key, baud=args.baud,
                                         rrd=not args.no_rrd, twin=not args.no_twin, rt_priority=args.rt_priority,
                                         status=watch)  # fmt: skip
    else:
        with Progress(lambda: f"bench {b.plan.name}: flying the plan (SITL, lockstep)"):
            report = run_bench(b, out, rrd=not args.no_rrd)
    print((out / "bench.md").read_text())
    print("wrote", out / "bench.md", out / "bench.json", out / "runs.parquet", out / "bench.png")
    return 0 if report["passed"] and report["flight_ok"] else 1


def _tune(args: argparse.Namespace) -> int:
    """Tune the controller's gains with Optuna over a campaign's conditions."""
    from hil.progress import Progress
    from hil.tune import for_vehicle, load_tuning, run_tuning

    if args.vehicle:  # the file for this vehicle, written where the run keeps its copy
        import tempfile

        made = for_vehicle(args.spec, args.vehicle, Path(tempfile.mkdtemp(prefix="tune-")))
        out = run_out(args, "tune", load_tuning(made).spec.name, made)
        (out / "tune.toml").write_bytes(made.read_bytes())
        t = load_tuning(out / "tune.toml")
    else:
        t = load_tuning(args.spec)
        out = run_out(args, "tune", t.spec.name, t.path)
    state = {"done": 0, "total": args.trials or t.spec.trials}
    with Progress(lambda: f"tune {t.spec.name}: trial {state['done']}/{state['total']}"):
        result = run_tuning(t, out, trials=args.trials, scheduler=args.scheduler, workers=args.workers,
                            progress=lambda done, total: state.update(done=done, total=total))  # fmt: skip
    print((out / "tune.md").read_text())
    if result["gains_file"] is None:
        why = "nothing flew" if not result["flew"] else "it did not hold on the held-out conditions"
        print("wrote", out / "tune.md", out / "tune.json", f"(no gains.toml: {why})")
        return 1
    print("wrote", out / "gains.toml", out / "tune.md")
    return 0


def _fixed_time(args: argparse.Namespace) -> int:
    import numpy as np

    from hil.fixed_time import fixed_time_study, write_fixed_time

    study = fixed_time_study(np.geomspace(0.01, 10.0, args.points), duration_s=args.duration)
    paths = write_fixed_time(study, args.out)
    print(Path(paths[1]).read_text())
    print("wrote", *paths)
    return 0
