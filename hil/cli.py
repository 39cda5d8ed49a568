"""The ``ftfosmc`` command: one entry point with subcommands."""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

from firmware_link.files import ConfigError


def _rt_priority(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if not 0 <= value <= 99:
        raise argparse.ArgumentTypeError(f"{value}: expected 1..99 (SCHED_FIFO) or 0 (off)")
    return value


def _number(lo: float | None = None, hi: float | None = None, *, lo_open: bool = True, integer: bool = False):
    """An argparse type: a finite number in (lo, hi) — [lo, …) with ``lo_open=False`` — named in
    the error argparse prints (``argument --rate: …``, exit 2)."""

    def parse(text: str):
        try:
            value = int(text) if integer else float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not {'an integer' if integer else 'a number'}") from None
        if value != value or value in (float("inf"), float("-inf")):
            raise argparse.ArgumentTypeError(f"{text!r}: expected a finite number")
        if lo is not None and (value <= lo if lo_open else value < lo):
            raise argparse.ArgumentTypeError(f"{text}: expected {'>' if lo_open else '>='} {lo:g}")
        if hi is not None and value >= hi:
            raise argparse.ArgumentTypeError(f"{text}: expected < {hi:g}")
        return value

    return parse


def _connection(text: str) -> str:
    """An argparse type: a pymavlink connection string this project takes (udpin:/udpout:/udp:/
    tcp:/tcpin:HOST:PORT, pty:, or a serial DEVICE[,BAUD]), checked before anything opens it."""
    scheme, sep, rest = text.partition(":")
    if text == "pty:" or (sep and scheme in ("udpin", "udpout", "udp", "tcp", "tcpin")):
        host, sep2, port = rest.rpartition(":")
        if scheme != "pty" and not (sep2 and host and port.isdigit() and 0 < int(port) < 65536):
            raise argparse.ArgumentTypeError(f"{text!r}: expected {scheme}:HOST:PORT with a port 1-65535")
        return text
    device, _, baud = text.partition(",")
    if device.startswith(("/dev/", "COM")) and (not baud or baud.isdigit()):
        return text
    raise argparse.ArgumentTypeError(f"{text!r}: expected udpin:/udpout:/udp:/tcp:/tcpin:HOST:PORT, pty:, "
                                     "or a serial DEVICE[,BAUD] (/dev/…, COMn)")


_POSITIVE = _number(0.0)
_NON_NEGATIVE = _number(0.0, lo_open=False)
_PROBABILITY = _number(0.0, 1.0, lo_open=False)


def _impairment_args(p) -> None:
    g = p.add_argument_group("link faults (tests and bench rehearsal: put on what this side receives)")
    g.add_argument("--link-loss", type=_PROBABILITY, default=0.0, metavar="P", help="drop each read with probability P")
    g.add_argument("--link-delay-ms", type=_number(0.0, 10_000.0, lo_open=False), default=0.0, metavar="D",
                   help="hold each read D ms")
    g.add_argument("--link-duplicate", type=_PROBABILITY, default=0.0, metavar="P", help="deliver a read twice")
    g.add_argument("--link-reorder", type=_PROBABILITY, default=0.0, metavar="P", help="swap a read with the next")
    g.add_argument("--link-seed", type=int, default=1, help="the faults' seed (default 1)")


def _impairment(args: argparse.Namespace):
    from firmware_link.link import Impairment

    imp = Impairment(args.link_loss, args.link_delay_ms / 1000.0, args.link_duplicate, args.link_reorder,
                     args.link_seed)  # fmt: skip
    return imp if imp.active else None
#: Where a command writes: checked (folder made, writable) before anything flies, so that a flight
#: never ends in a traceback over its output path.
_OUTPUT_FILES = ("json", "rrd", "tlog", "report")


def _check_viewer(args: argparse.Namespace) -> None:
    """``--viewer`` where no native viewer can open: one line, exit 2, before anything flies."""
    if getattr(args, "viewer", False):
        from hil.telemetry import display_problem

        why = display_problem()
        if why:
            raise ConfigError(f"--viewer: {why}")


def _check_outputs(args: argparse.Namespace) -> None:
    import os

    paths = [(f"--{name}", Path(getattr(args, name))) for name in _OUTPUT_FILES if getattr(args, name, None)]
    if args.command in ("simulate", "sitl", "fly", "compare") and not getattr(args, "json", None):
        paths.append(("the metrics", _outputs(args, args.command)))
    folders = [("--out", Path(args.out))] if getattr(args, "out", None) else []
    for what, path in paths:
        if path.is_dir():
            raise ConfigError(f"{what}: {path} is a folder; expected a file")
        folders.append((what, path.parent))
    for what, folder in folders:
        try:
            folder.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ConfigError(f"{what}: cannot make {folder}: {exc.strerror or exc}") from None
        if not os.access(folder, os.W_OK):
            raise ConfigError(f"{what}: {folder} is not writable")
    if getattr(args, "run_folder", None) is not None:
        _link_latest(args.run_folder)


def _warmup(args: argparse.Namespace) -> int:
    """Compile every kernel (or load it from numba's cache) and say how long that took."""
    import os

    from controller import kernels
    from hil import warmup

    if not kernels.available():
        print("ftfosmc: numba is not installed: the Python reference runs (--kernel python)", file=sys.stderr)
        return 1
    for what, seconds in {**warmup.companion_kernels(), **warmup.plant_kernels()}.items():
        print(f"{what} kernels: {seconds:.2f} s")
    where = os.environ.get("NUMBA_CACHE_DIR") or "beside the modules (__pycache__)"
    print(f"numba cache: {where}")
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


def _flight_metrics(result, scenario) -> dict:
    from hil.reports import hover_thrust_legs

    m = result.metrics()
    v = scenario.plant.vehicle
    m["hover_thrust"] = hover_thrust_legs(result, v.mass_kg, v.gravity_m_s2, result.legs)
    return m


def _simulate(args: argparse.Namespace) -> int:
    from hil.reports import print_table, write_json
    from hil.runner import run_flight
    from hil.scenario_file import load_scenario
    from hil.telemetry import Telemetry

    scenario = load_scenario(args.scenario, model=args.model, duration_s=args.duration, vehicle=args.vehicle)
    out = _outputs(args, "simulate")
    cfg = _telemetry_config(args, out, f"simulate {scenario.name} {args.controller or 'ftfosmc'}", scenario)
    tel = Telemetry(cfg) if cfg.enabled else None
    try:
        result = run_flight(scenario, args.controller, r=args.r, attitude_speedup=args.attitude_speedup,
                            estimator=args.estimator, sensors=args.sensors, telemetry=tel,
                            gains=args.gains, kernel=args.kernel, progress=f"simulate {scenario.name}")  # fmt: skip
    finally:
        if tel:
            tel.close()
    m = _flight_metrics(result, scenario)
    if tel:
        m["telemetry"] = tel.report()
    print(print_table(m))
    write_json(out, m)
    from hil.reports import write_figures

    figures = [] if args.no_figures else write_figures([result], out.parent,
                                                        f"{out.stem}-{scenario.name}" if args.json else scenario.name)
    print("wrote", out, *([cfg.rrd] if cfg.rrd else []), *figures)
    _hold_viewer(tel)
    return _verdict_status(m)


def _verdict_status(m: dict) -> int:
    """0 for a flight the verdict calls good; 1, with the reasons on stderr, otherwise."""
    if m.get("flight_ok"):
        return 0
    reasons = m.get("verdict", {}).get("reasons") or ["flight_ok is false"]
    print(f"ftfosmc: flight failed: {'; '.join(reasons)}", file=sys.stderr)
    return 1


def _compare(args: argparse.Namespace) -> int:
    """The three laws on one scenario (``--paper``: the paper's scenarios 1 and 2, each in its own
    subfolder of the one run), a table, the metrics and the figures per scenario."""
    out = _outputs(args, "compare").parent
    out.mkdir(parents=True, exist_ok=True)
    if not args.paper:
        return _compare_one(args, args.scenario, out)
    status = 0
    for name in ("paper-1", "paper-2"):
        (out / name).mkdir(exist_ok=True)
        status = max(status, _compare_one(args, name, out / name))
    return status


def _compare_one(args: argparse.Namespace, scenario_name: str, out: Path) -> int:
    from hil.reports import format_table, write_figures, write_json
    from hil.runner import run_flight
    from hil.scenario_file import load_scenario
    from hil.telemetry import Telemetry

    scenario = load_scenario(scenario_name, model=args.model, duration_s=args.duration, vehicle=args.vehicle)
    laws = ("ftfosmc", "fosmc", "bsmc")
    results = []
    for law in laws:
        cfg = _telemetry_config(args, out / f"{law}.json", f"compare {scenario.name} {law}", scenario)
        tel = Telemetry(cfg) if cfg.enabled else None
        try:
            results.append(run_flight(scenario, law, r=args.r if law == "ftfosmc" else None,
                                      attitude_speedup=args.attitude_speedup, estimator=args.estimator,
                                      sensors=args.sensors, telemetry=tel, gains=args.gains,
                                      kernel=args.kernel, progress=f"compare {scenario.name} {law}"))  # fmt: skip
        finally:
            if tel:
                tel.close()
    metrics = [_flight_metrics(r, scenario) for r in results]
    write_json(out / "metrics.json", metrics)
    table = format_table(metrics)
    (out / "table.md").write_text(table)
    figures = write_figures(results, out, scenario.name)
    print(table)
    print("wrote", out / "metrics.json", out / "table.md", *figures)
    failed = [f"{m['controller']}: {'; '.join(m['verdict']['reasons'])}" for m in metrics if not m["flight_ok"]]
    for f in failed:
        print(f"ftfosmc: flight failed: {scenario.name} {f}", file=sys.stderr)
    return 1 if failed else 0


def _fixed_time(args: argparse.Namespace) -> int:
    import numpy as np

    from hil.fixed_time import fixed_time_study, write_fixed_time

    study = fixed_time_study(np.geomspace(0.01, 10.0, args.points), duration_s=args.duration)
    paths = write_fixed_time(study, args.out)
    print(Path(paths[1]).read_text())
    print("wrote", *paths)
    return 0


SCENARIO_DIR = Path(__file__).parent / "scenarios"


def runs_dir() -> Path:
    """Where runs go by default: ``runs/`` in the working folder (``FTFOSMC_RUNS_DIR`` to move it;
    the tests point it at a temporary folder)."""
    import os

    return Path(os.environ.get("FTFOSMC_RUNS_DIR") or "runs")


def _run_folder(command: str, stem: str) -> Path:
    """A new folder name ``<command>-<scenario>-<UTC time>`` under :func:`runs_dir`, never one that
    exists (a second run in the same second gets ``-2``)."""
    import time

    base = runs_dir() / f"{command}-{stem}-{time.strftime('%Y%m%dT%H%M%SZ', time.gmtime())}"
    path, n = base, 1
    while path.exists():
        n += 1
        path = base.with_name(f"{base.name}-{n}")
    return path


def _link_latest(folder: Path) -> None:
    """``runs/latest`` → the run just started (where the file system allows a link)."""
    import os

    link = folder.parent / "latest"
    tmp = folder.parent / f".latest-{os.getpid()}"
    try:
        if tmp.is_symlink():
            tmp.unlink()
        tmp.symlink_to(folder.name, target_is_directory=True)
        os.replace(tmp, link)
    except OSError:
        pass


def _outputs(args, command: str) -> Path:
    """The metrics path: ``--json``; else ``metrics.json`` in ``--out`` or in a new run folder,
    ``runs/<command>-<scenario>-<UTC time>/`` (never one that exists). The recording (``.rrd``) and
    the tlog go beside it unless told otherwise."""
    if getattr(args, "json", None):
        return Path(args.json)
    if getattr(args, "out", None):
        return Path(args.out) / "metrics.json"
    folder = getattr(args, "run_folder", None)
    if folder is None:
        stem = "paper" if getattr(args, "paper", False) else Path(str(args.scenario)).stem
        folder = args.run_folder = _run_folder(command, stem)
    return folder / "metrics.json"


def _telemetry_config(args, metrics_path: Path, name: str, scenario=None):
    from hil.telemetry import TelemetryConfig

    rrd = None if args.no_rrd else (args.rrd or str(metrics_path.with_suffix(".rrd")))
    if rrd:
        Path(rrd).parent.mkdir(parents=True, exist_ok=True)
    frame = None
    if scenario is not None:
        from hil.telemetry import path_frame

        frame = path_frame(scenario.build_reference(), scenario.duration_s)
    return TelemetryConfig(rrd=rrd, spawn=args.viewer, serve=args.serve, connect=args.viewer_connect, name=name,
                           full_rate=args.rrd_full, frame=frame)  # fmt: skip


def _hold_viewer(tel) -> None:
    """With ``--serve``: keep the web viewer up after the flight until Ctrl-C."""
    if tel is None or tel.viewer is None:
        return
    print(f"serving the recording at {tel.viewer.url}; Ctrl-C to stop", flush=True)
    try:
        tel.viewer.proc.wait()
    except KeyboardInterrupt:
        pass
    finally:
        tel.viewer.stop()


def _telemetry_args(p, connect_alias: bool = True) -> None:
    g = p.add_argument_group("telemetry (Rerun)")
    g.add_argument("--viewer", action="store_true", help="spawn the native Rerun viewer and stream to it")
    g.add_argument("--serve", action="store_true", help="serve the web viewer on 127.0.0.1 (gRPC 9876, web 9090)")
    names = ["--viewer-connect"] + (["--connect"] if connect_alias else [])
    g.add_argument(*names, dest="viewer_connect", metavar="URL",
                   help="stream to a running viewer, e.g. rerun+http://127.0.0.1:9876/proxy")
    g.add_argument("--rrd", help="the recording file (default: beside the metrics)")
    g.add_argument("--no-rrd", action="store_true", help="do not save a recording")
    g.add_argument("--rrd-full", action="store_true",
                   help="every step in the recording (default: at most 100 Hz, what the dashboard plots)")


def _scenario_data(args) -> tuple[dict, Path]:
    """A scenario file's data with the command line's overrides (plant-side keys only)."""
    from firmware_link.files import bundled_path, load_toml

    path = bundled_path(args.scenario, SCENARIO_DIR, "scenario")
    data = load_toml(path)
    plant = data.setdefault("plant", {})
    if args.model:
        plant["model"] = args.model
    if getattr(args, "rate", None):
        plant["rate_hz"] = args.rate
    if getattr(args, "vehicle", None):
        v = args.vehicle
        plant["vehicle"] = str(Path(v).resolve()) if v.endswith(".toml") else v
    if args.duration is not None:
        data["duration_s"] = args.duration
    if getattr(args, "seed", None) is not None:
        data["seed"] = args.seed
    if getattr(args, "no_noise", False):
        data.setdefault("sensors", {})["noise"] = False
    return data, path


def _link_key(args: argparse.Namespace, url: str) -> bytes | None:
    """The link's signing key (``--key FILE``), or None with a warning: an unsigned link takes
    commands from anyone who can reach it."""
    from firmware_link.signing import read_key

    if args.key:
        return read_key(args.key)
    print(f"ftfosmc {args.command}: warning: the link {url} is unsigned: anyone who can reach it can command "
          "the vehicle (sign it: ftfosmc keygen FILE, then --key FILE on both sides)", file=sys.stderr)  # fmt: skip
    return None


def _keygen(args: argparse.Namespace) -> int:
    from firmware_link.signing import write_key

    try:
        write_key(args.file, overwrite=args.force)
    except FileExistsError:
        raise ConfigError(f"keygen: {args.file} exists (--force replaces it; both sides then need the new key)"
                          ) from None
    print(f"wrote a 32-byte MAVLink 2 signing key to {args.file} (mode 600): give it to both sides with --key")
    return 0


def _plant(args: argparse.Namespace) -> int:
    import json

    from hil.scenario_file import parse_scenario
    from sim.board import BoardConfig, RateLoopGains
    from sim.board_server import BoardServer, ServeOptions, remove_journal, write_report

    data, path = _scenario_data(args)
    # The whole file validated (the companion's parts too: a typo anywhere is refused here as it
    # would be by fly), the plant's part flown.
    scenario = parse_scenario(data, path).plant
    if args.kernel:
        scenario.kernel = args.kernel
    # Loopback unless told: a flight board's socket open to the network is anyone's to fly.
    listen = args.listen or ("tcpin:127.0.0.1:4560" if args.profile == "px4-sim" else "udpin:127.0.0.1:14560")
    key = _link_key(args, listen)
    opts = ServeOptions(listen=listen, profile=args.profile, clock="realtime" if args.realtime else "lockstep",
                        truth_hz=args.truth_hz, wait_s=args.wait, baud=args.baud, tlog=args.tlog,
                        gps_off_after_s=args.gps_off_after, key=key, impairment=_impairment(args),
                        journal=args.report, rt_priority=args.rt_priority)  # fmt: skip
    p = tuple(args.rate_p)
    board = BoardConfig(rate_gains=RateLoopGains(p=p, i=tuple(args.rate_i), d=tuple(args.rate_d)),
                        failsafe_action=args.failsafe)  # fmt: skip
    server = BoardServer(scenario, opts, board, on_ready=lambda url: print(json.dumps({"ready": url}), flush=True))
    try:
        report = server.run()
    finally:
        server.close()
    if args.report:
        write_report(report, server.record, args.report)
        remove_journal(args.report)
    print(json.dumps({k: report[k] for k in ("outcome", "sim_time_s", "wall_s", "failsafe")}), flush=True)
    return 0 if report["outcome"] in ("disarmed", "failsafe_landed") else 1


def _fly(args: argparse.Namespace) -> int:
    """The companion against a board or a simulator: the flight, its report and its verdict."""
    import json

    from hil.reports import write_json
    from hil.scenario_file import load_scenario
    from hil.session import apply_profile, companion_result, flight_session, warn

    _params_as_gains(args)
    options = _fly_options(args)
    scenario = load_scenario(args.scenario, model=args.model, duration_s=args.duration)
    warn(apply_profile(scenario, options.profile, vehicle=args.vehicle, rate_hz=args.rate), "fly")
    out = _outputs(args, "fly")
    options = replace(options, tlog=args.tlog or str(out.with_suffix(".tlog")), scenario_arg=args.scenario,
                      key=_link_key(args, args.connect))  # fmt: skip
    tel_cfg = _telemetry_config(args, out, f"fly {scenario.name}", scenario)
    from hil.progress import Progress, companion_status

    with flight_session(scenario, args.connect, options, telemetry=tel_cfg) as companion:
        print(f"fly: connecting to {args.connect}; waiting for the board's first IMU sample (up to "
              f"{companion.cfg.connect_timeout_s:.0f} s)", file=sys.stderr, flush=True)  # fmt: skip
        with Progress(companion_status("fly", companion, args.connect, scenario.duration_s)):
            report = companion.run()
    tel = companion.telemetry
    if tel:
        report["telemetry"] = tel.report()
    report["tlog"] = options.tlog
    m = companion_result(companion, report, scenario).metrics()
    m.pop("estimator", None)
    report = {"flight_ok": m["flight_ok"], "verdict": m["verdict"], **report, "metrics": m}
    write_json(out, report)
    print(json.dumps({k: report[k] for k in ("flight_ok", "verdict", "outcome", "failsafes")}, indent=2))
    _hold_viewer(tel)
    return _verdict_status(report)


def _fly_options(args: argparse.Namespace):
    """``fly``'s command line as a flight's options, refused before anything opens if they cannot fly."""
    from hil.session import FlightOptions, check_mode

    profile = "ardupilot" if args.autopilot == "ardupilot" else args.profile
    if profile == "ardupilot" and args.state != "autopilot":
        raise ConfigError("--state own with --profile ardupilot is not built yet (ArduPilot's GPS_RAW_INT has "
                          "no vertical velocity, which the estimator fuses): fly it with --state autopilot")
    options = FlightOptions(profile=profile, mode=args.mode, state=args.state, law=args.controller, r=args.r,
                            gains=args.gains, kernel=args.kernel, board_rate_p=tuple(args.board_rate_p),
                            lockstep=args.lockstep, loop_delay_s=args.loop_delay, rt_priority=args.rt_priority,
                            rt_cpu=args.cpu, rt_lock_memory=args.mlock, tlog_clock=args.tlog_clock, baud=args.baud,
                            impairment=_impairment(args), gcs=args.gcs, gcs_baud=args.gcs_baud,
                            params_path=args.params, wait_for_start=args.wait_for_start)  # fmt: skip
    check_mode(options)
    return options


def _params_as_gains(args: argparse.Namespace) -> None:
    """``--params FILE`` that exists, without ``--gains``: the vehicle's saved parameters are its gains.
    (And ``--wait-for-start`` needs a ground station to start it.)"""
    if args.wait_for_start and not args.gcs:
        raise ConfigError("--wait-for-start: needs --gcs URL (a ground station to arm it or command its take-off)")
    if args.params and not args.gains and Path(args.params).exists():
        args.gains = args.params


def _gcs_args(p) -> None:
    g = p.add_argument_group("ground station")
    g.add_argument("--gcs", metavar="URL", type=_connection,
                   help="a ground station's link (QGroundControl, MAVProxy, MAVSDK): udpout:127.0.0.1:14550, "
                   "/dev/ttyUSB0,57600, …; signed when the board link is")  # fmt: skip
    g.add_argument("--gcs-baud", type=_number(0, integer=True), default=57600, help="its serial baud (default 57600)")
    g.add_argument("--params", metavar="FILE", help="the vehicle's parameter file (a controller file): saved to on "
                   "PREFLIGHT_STORAGE, flown when it exists and --gains is not given")  # fmt: skip
    g.add_argument("--wait-for-start", action="store_true",
                   help="on the ground, the estimate ready, until the ground station arms it (the mission) or "
                   "commands a take-off (climb to its altitude and hold); needs --gcs")  # fmt: skip


def _sitl(args: argparse.Namespace) -> int:
    from hil.reports import print_table, write_json
    from hil.scenario_file import load_scenario
    from hil.sitl import run_sitl

    _params_as_gains(args)
    model = args.model or "rigid-body"
    scenario = load_scenario(args.scenario, model=model, duration_s=args.duration, vehicle=args.vehicle)
    if args.rate:
        scenario.plant.rate_hz = args.rate
    out = _outputs(args, "sitl")
    out.parent.mkdir(parents=True, exist_ok=True)
    from hil.telemetry import Telemetry

    cfg = _telemetry_config(args, out, f"sitl {scenario.name} {args.mode}", scenario)
    tel = Telemetry(cfg) if cfg.enabled else None
    tlog = args.tlog or str(out.with_suffix(".tlog"))
    metrics, _ = run_sitl(scenario, args.scenario, law=args.controller, mode=args.mode, profile=args.profile,
                          transport=args.transport, realtime=args.realtime, model=model, duration=args.duration,
                          rate=args.rate, noise=False if args.no_noise else None, r=args.r, telemetry=tel,
                          tlog=tlog, gains=args.gains, vehicle=args.vehicle, kernel=args.kernel,
                          key_file=args.key, signed=not args.unsigned, impairment=_impairment(args), gcs=args.gcs,
                          gcs_baud=args.gcs_baud, params_path=args.params,
                          wait_for_start=args.wait_for_start)  # fmt: skip
    if metrics.get("axes"):  # (a flight that never flew its mission has no tracking to print)
        print(print_table(metrics))
    loop = metrics["loop"]
    print(f"sitl: {metrics['sitl']['transport']} {metrics['sitl']['clock']} {metrics['sitl']['mode']}: "
          f"flight_ok={metrics['flight_ok']} cycles={loop['cycles']} deadline_misses={loop['deadline_misses']} "
          f"cycle p50/p99 {loop['cycle_us_p50'] or 0:.0f}/{loop['cycle_us_p99'] or 0:.0f} us, "
          f"latency p50/p99 {loop['latency_us_p50'] or 0:.0f}/{loop['latency_us_p99'] or 0:.0f} us")  # fmt: skip
    write_json(out, metrics)
    print("wrote", out, tlog, *([cfg.rrd] if cfg.rrd else []))
    _hold_viewer(tel)
    return _verdict_status(metrics)


def _replay(args: argparse.Namespace) -> int:
    import json

    from hil.replay import replay

    if not Path(args.tlog).is_file():
        raise ConfigError(f"replay: {args.tlog}: no such file")
    rrd = args.rrd or str(Path(args.tlog).with_suffix(".replay.rrd"))
    report = replay(args.tlog, rrd, {"scenario": args.scenario, "mode": args.mode, "controller": args.controller})
    print(json.dumps(report, indent=2))
    return 0


def build_parser() -> argparse.ArgumentParser:
    # No abbreviations: "--r 5" is the fractional order, not a prefix of another option.
    parser = argparse.ArgumentParser(prog="ftfosmc", description=__doc__, allow_abbrev=False)
    sub = parser.add_subparsers(dest="command", required=True)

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
    demo.add_argument("--duration", type=_POSITIVE, default=5.0, help="seconds of flight (default 5)")
    demo.add_argument("--rate", type=_POSITIVE, default=1000.0, help="plant rate, Hz (default 1000)")
    demo.add_argument("--sensors", default="rtk", help="sensor profile: rtk, standard, or a TOML path")
    demo.add_argument("--seed", type=int, default=1)
    demo.set_defaults(func=_plant_demo)

    def scenario_args(p, model_default="the scenario's"):
        p.add_argument("--scenario", default="paper-2",
                       help="paper-1, paper-2, hover, circle, fan-gust or a TOML path (default paper-2)")
        p.add_argument("--model", choices=("paper", "rigid-body"), help=f"dynamics model (default: {model_default})")
        p.add_argument("--duration", type=_POSITIVE, help="seconds of the scenario (default: the scenario's)")
        p.add_argument("--vehicle", help="vehicle: paper, compact or a TOML path (default: the scenario's)")
        p.add_argument("--gains", help="controller TOML: every gain, order and limit (default: "
                                       "hil/controllers/default.toml, or the scenario's [controller])")
        p.add_argument("--kernel", choices=("python", "numba"),
                       help="compiled kernels (numba) or the pure-Python reference, for the control step and the "
                            "bundled plant's step (default: numba, or the gains file's / the scenario's)")

    def flight_args(p, estimator="eskf"):
        scenario_args(p)
        p.add_argument("--r", type=_number(0.0, 1.0),
                       help="FTFOSMC fractional order (default 0.68; 0.34 the alternative)")
        p.add_argument("--estimator", default=estimator, choices=("eskf", "mahony", "truth"),
                       help=f"state estimator fed by the simulated sensors (default {estimator}); truth: the true "
                            "state, the paper's conditions")
        p.add_argument("--sensors", help="sensor profile: rtk, standard or a TOML path (default: the scenario's)")
        p.add_argument("--attitude-speedup", type=_POSITIVE,
                       help="attitude gains = position gains time-scaled by this (default 3; 1 = one set for all six)")

    sim = sub.add_parser("simulate", help="fly a scenario in-process and print its metrics")
    flight_args(sim)
    sim.add_argument("--controller", choices=("ftfosmc", "fosmc", "bsmc"), help="the law (default: the gains file's)")
    sim.add_argument("--json", help="the metrics file (default: metrics.json in the run's folder)")
    sim.add_argument("--out", help="the run's folder (default runs/simulate-<scenario>-<UTC time>/)")
    sim.add_argument("--no-figures", action="store_true", help="do not draw the flight's figures (PNG)")
    _telemetry_args(sim)
    sim.set_defaults(func=_simulate)

    cmp_ = sub.add_parser("compare", help="fly FTFOSMC, FOSMC and BSMC; write metrics, a table and figures")
    flight_args(cmp_, estimator="truth")
    cmp_.add_argument("--out", help="output folder (default runs/compare-<scenario>-<UTC time>/)")
    cmp_.add_argument("--paper", action="store_true",
                      help="the paper's scenarios 1 and 2 in one run (paper-1/ and paper-2/ in its folder)")
    _telemetry_args(cmp_)
    cmp_.set_defaults(func=_compare)

    def link_args(p, profiles=("board", "px4-sim")):
        scenario_args(p)
        p.add_argument("--rate", type=_POSITIVE, help="loop rate, Hz: IMU and plant step (default: the scenario's)")
        p.add_argument("--profile", default="board", choices=profiles,
                       help="the board (default board: the bundled plant's HIGHRES_IMU etc.); px4-sim: PX4's "
                            "simulator protocol as jMAVSim speaks it (HIL_SENSOR, TCP 4560; with fly it brings "
                            "jMAVSim's vehicle, sensors, timing, 250 Hz and lockstep: docs/jmavsim.md)"
                            + ("; ardupilot: ArduCopter (docs/ardupilot.md)" if "ardupilot" in profiles else ""))
        p.add_argument("--baud", type=_number(0, integer=True), default=921600,
                       help="serial baud rate (default 921600)")
        p.add_argument("--tlog", help="record all link traffic to this tlog")
        _impairment_args(p)
        p.add_argument("--key", metavar="FILE",
                       help="MAVLink 2 signing key (ftfosmc keygen FILE): sign every frame, refuse unsigned, "
                            "wrongly signed and replayed ones (default: unsigned, with a warning)")

    pl = sub.add_parser("plant", help="the plant as a MAVLink flight board (one flight, then exit)")
    link_args(pl)
    pl.add_argument("--listen", type=_connection,
                    help="udpin:/tcpin:/udpout:/tcp: URL, a serial device, or pty: for a new pty pair "
                         "(default udpin:127.0.0.1:14560; px4-sim: tcpin:127.0.0.1:4560)")
    pl.add_argument("--realtime", action="store_true", help="step on the wall clock (default: lockstep)")
    pl.add_argument("--rt-priority", type=_rt_priority, default=0, metavar="N",
                    help="with --realtime: SCHED_FIFO at N when permitted (default 0: off; sitl gives the plant "
                         "the companion's)")  # fmt: skip
    pl.add_argument("--truth-hz", type=_NON_NEGATIVE, default=0.0, help="HIL_STATE_QUATERNION rate (default 0: off)")
    pl.add_argument("--wait", type=_NON_NEGATIVE, default=30.0, help="seconds to wait for the companion (default 30)")
    pl.add_argument("--seed", type=int, help="override the scenario's seed")
    pl.add_argument("--no-noise", action="store_true", help="sensors without noise or bias")
    pl.add_argument("--gps-off-after", type=_NON_NEGATIVE, help="the GPS fails at this time (s) and stays silent")
    pl.add_argument("--failsafe", default="land", choices=("land", "cut"), help="setpoint/heartbeat loss action")
    axes = ("ROLL", "PITCH", "YAW")
    pl.add_argument("--rate-p", type=_NON_NEGATIVE, nargs=3, default=[20.0, 20.0, 20.0], metavar=axes,
                    help="board rate loop P, (rad/s^2)/(rad/s) (default 20 20 20)")
    pl.add_argument("--rate-i", type=_NON_NEGATIVE, nargs=3, default=[0.0, 0.0, 0.0], metavar=axes)
    pl.add_argument("--rate-d", type=_NON_NEGATIVE, nargs=3, default=[0.0, 0.0, 0.0], metavar=axes)
    pl.add_argument("--report", help="write the plant's report (JSON) and its truth record (.npz) here")
    pl.set_defaults(func=_plant)

    fl = sub.add_parser("fly", help="the companion: fly a board (or a simulator) over MAVLink")
    link_args(fl, profiles=("board", "px4-sim", "ardupilot"))
    fl.add_argument("--connect", required=True, type=_connection,
                    help="pymavlink URL: udpout:/udpin:/tcp:/tcpin: or DEVICE[,BAUD]")
    fl.add_argument("--mode", choices=("rates", "motors", "attitude"),
                    help="the setpoints: motors (HIL_ACTUATOR_CONTROLS), rates (SET_ATTITUDE_TARGET body rates + "
                         "thrust) or attitude (its attitude + thrust); default: the profile's (board, px4-sim: "
                         "motors; ardupilot: attitude, the only one it flies)")
    fl.add_argument("--autopilot", default="board", choices=("board", "ardupilot"),
                    help="ardupilot: the same as --profile ardupilot (ArduCopter in GUIDED_NOGPS; docs/ardupilot.md)")
    fl.add_argument("--state", default="own", choices=("own", "autopilot"),
                    help="own: our estimator on the board's sensors (default); autopilot: the stack's own "
                         "estimate (ATTITUDE_QUATERNION, LOCAL_POSITION_NED)")
    fl.add_argument("--controller", choices=("ftfosmc", "fosmc", "bsmc"), help="the law (default: the gains file's)")
    fl.add_argument("--r", type=_number(0.0, 1.0), help="FTFOSMC fractional order")
    fl.add_argument("--board-rate-p", type=_POSITIVE, nargs=3, default=[20.0, 20.0, 20.0], metavar=axes,
                    help="the board's rate-loop P for rates mode (default 20 20 20)")
    fl.add_argument("--loop-delay", type=_NON_NEGATIVE, metavar="S",
                    help="transport delay from state to effect the controller is told of (default: none; the "
                         "scenario's px4 timing: two steps)")
    fl.add_argument("--lockstep", action=argparse.BooleanOptionalAction, default=None,
                    help="the board is a lockstep simulator: its silence is a stall, not a sensor timeout "
                         "(default: the profile's: px4-sim lockstep, the others real time)")
    fl.add_argument("--rt-priority", type=_rt_priority, default=50, metavar="N",
                    help="real-time flights: SCHED_FIFO priority of the loop, 1-99, 0 off (default 50; without "
                         "permission the report says so and the loop runs as before)")
    fl.add_argument("--cpu", type=_number(0, integer=True, lo_open=False), metavar="K",
                    help="pin the loop to this core")
    fl.add_argument("--mlock", action="store_true",
                    help="lock the process memory (mlockall); off by default: Python allocates pages all the "
                         "time, and pre-faulting each one cost deadlines here (docs/hot-path.md)")
    fl.add_argument("--tlog-clock", choices=("flight", "wall"), default="flight",
                    help="the tlog's timestamps with --lockstep: the flight's clock (default) or the wall's")
    fl.add_argument("--json", help="the report (default: metrics.json in the run's folder; tlog and rrd beside)")
    fl.add_argument("--out", help="the run's folder (default runs/fly-<scenario>-<UTC time>/)")
    _telemetry_args(fl, connect_alias=False)  # --connect is the MAVLink link here
    _gcs_args(fl)
    fl.set_defaults(func=_fly)

    st = sub.add_parser("sitl", help="plant process + companion over MAVLink: arm, fly the scenario, land")
    scenario_args(st, model_default="rigid-body")
    st.add_argument("--rate", type=_POSITIVE, help="loop rate, Hz (default: the scenario's, 1000)")
    st.add_argument("--mode", default="motors", choices=("rates", "motors"))
    st.add_argument("--profile", default="board", choices=("board", "px4-sim"))
    st.add_argument("--transport", default="udp", choices=("udp", "tcp", "serial"),
                    help="udp loopback (default), tcp, or serial: a pty pair at 921600 baud")
    st.add_argument("--realtime", action="store_true", help="real-time clock (default: lockstep)")
    st.add_argument("--controller", choices=("ftfosmc", "fosmc", "bsmc"), help="the law (default: the gains file's)")
    st.add_argument("--r", type=_number(0.0, 1.0), help="FTFOSMC fractional order")
    st.add_argument("--no-noise", action="store_true", help="sensors without noise or bias")
    st.add_argument("--json", help="the metrics (default: metrics.json in the run's folder; tlog and rrd beside)")
    st.add_argument("--out", help="the run's folder (default runs/sitl-<scenario>-<UTC time>/)")
    st.add_argument("--tlog", help="the link's tlog (default: beside the metrics)")
    sign = st.add_mutually_exclusive_group()
    sign.add_argument("--key", metavar="FILE", help="MAVLink 2 signing key for both sides (default: a fresh one)")
    sign.add_argument("--unsigned", action="store_true", help="an unsigned link (default: signed, a fresh key)")
    _impairment_args(st)
    _telemetry_args(st)
    _gcs_args(st)
    st.set_defaults(func=_sitl)

    rp = sub.add_parser("replay", help="rebuild the Rerun recording of a flight from its tlog")
    rp.add_argument("tlog")
    rp.add_argument("--rrd", help="output recording (default: FILE.replay.rrd)")
    rp.add_argument("--scenario", help="re-run the companion with this scenario (default: the tlog's .meta.json)")
    rp.add_argument("--mode", choices=("rates", "motors"))
    rp.add_argument("--controller", choices=("ftfosmc", "fosmc", "bsmc"))
    rp.set_defaults(func=_replay)

    cp = sub.add_parser("campaign", help="fly a campaign (a grid or a random sample of conditions) on Dask")
    cp.add_argument("spec", help="a campaign TOML file, or a bundled one (paper-seeds)")
    cp.add_argument("--scheduler", metavar="ADDRESS", help="a running Dask scheduler, tcp://HOST:8786 (default: a "
                    "local cluster of one worker per core)")  # fmt: skip
    cp.add_argument("--workers", type=_number(1, integer=True, lo_open=False),
                    help="local cluster size (default: this machine's cores)")
    cp.add_argument("--out", help="the campaign's folder (default runs/campaign-<name>-<UTC time>/); an existing "
                    "one of the same campaign resumes where it stopped")  # fmt: skip
    cp.add_argument("--fly", metavar="ID", help="fly one flight of the campaign (f0007) in-process and print its row")
    cp.add_argument("--duration", type=_POSITIVE, metavar="S", help="the mission's length (default: the file's)")
    cp.set_defaults(func=_campaign)

    be = sub.add_parser("bench", help="a fan-disturbance bench plan: the fan switched through the board, each run "
                        "judged")  # fmt: skip
    be.add_argument("plan", help="a bench plan TOML file, or a bundled one (fan-bench)")
    where = be.add_mutually_exclusive_group()
    where.add_argument("--sitl", action="store_true", help="against the bundled plant over MAVLink (the default)")
    where.add_argument("--connect", metavar="URL", type=_connection,
                       help="a vehicle's board (any pymavlink connection: /dev/ttyACM0, udpout:HOST:PORT, …): "
                       "flown through the companion in real time, then its simulated twin in SITL")  # fmt: skip
    be.add_argument("--out", help="the report's folder (default runs/bench-<plan>-<UTC time>/)")
    be.add_argument("--no-rrd", action="store_true", help="no recording of the flight")
    vg = be.add_argument_group("on a vehicle (--connect)")
    vg.add_argument("--key", metavar="FILE", help="MAVLink 2 signing key of the board link")
    vg.add_argument("--baud", type=_number(0, integer=True), default=921600, help="serial baud (default 921600)")
    vg.add_argument("--lockstep", action="store_true", help="the board is a lockstep simulator (default: real time)")
    vg.add_argument("--rt-priority", type=_rt_priority, default=50, metavar="N",
                    help="the loop's SCHED_FIFO priority (default 50; 0: the default scheduler)")
    vg.add_argument("--no-twin", action="store_true", help="no simulated twin beside the vehicle's runs")
    be.set_defaults(func=_bench)

    tu = sub.add_parser("tune", help="tune the controller's gains with Optuna over a campaign's conditions")
    tu.add_argument("spec", help="a tuning TOML file, or a bundled one (fan-gusts)")
    tu.add_argument("--trials", type=_number(1, integer=True, lo_open=False), help="trials (default: the file's)")
    tu.add_argument("--scheduler", metavar="ADDRESS", help="a running Dask scheduler (default: a local cluster)")
    tu.add_argument("--workers", type=_number(1, integer=True, lo_open=False),
                    help="local cluster size (default: this machine's cores)")
    tu.add_argument("--out", help="the run's folder (default runs/tune-<name>-<UTC time>/); an existing one of "
                    "the same file resumes its study")  # fmt: skip
    tu.set_defaults(func=_tune)

    ft = sub.add_parser("fixed-time", help="settling time vs initial error on the ideal single axis")
    ft.add_argument("--out", required=True)
    ft.add_argument("--points", type=_number(1, integer=True, lo_open=False), default=7)
    ft.add_argument("--duration", type=_POSITIVE, default=30.0)
    ft.set_defaults(func=_fixed_time)
    for p in sub.choices.values():  # the subcommands' parsers are made apart: told too
        p.allow_abbrev = False
    return parser


def _run_out(args: argparse.Namespace, command: str, name: str, spec: Path, extra: dict | None = None) -> Path:
    """The folder of a campaign, tuning or bench run: ``--out`` (an existing one resumes, if the copy
    of the file the run wrote there, ``<command>.toml``, is ``spec``'s and its ``<command>.json``, if
    any, holds the same ``extra`` settings), else a new run folder linked as ``runs/latest``."""
    import json

    out = Path(args.out) if args.out else _run_folder(command, name)
    copy, kept = out / f"{command}.toml", out / f"{command}.json"
    if copy.exists() and (copy.read_bytes() != spec.read_bytes()
                          or (kept.exists() and json.loads(kept.read_text()) != (extra or {}))):  # fmt: skip
        raise ConfigError(f"--out: {out} holds another {command} run (its {copy.name} or its settings differ); "
                          "resume it with its own")  # fmt: skip
    out.mkdir(parents=True, exist_ok=True)
    if not args.out:
        _link_latest(out)
    return out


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
    out = _run_out(args, "campaign", c.name, c.path, {"duration_s": c.duration_s})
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
    from hil.bench import load_bench, run_bench, run_bench_connected
    from hil.progress import Progress, companion_status

    b = load_bench(args.plan)
    out = _run_out(args, "bench", b.plan.name, b.path)
    if args.connect:
        key = _link_key(args, args.connect)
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
    from hil.tune import load_tuning, run_tuning

    t = load_tuning(args.spec)
    out = _run_out(args, "tune", t.spec.name, t.path)
    state = {"done": 0, "total": args.trials or t.spec.trials}
    with Progress(lambda: f"tune {t.spec.name}: trial {state['done']}/{state['total']}"):
        run_tuning(t, out, trials=args.trials, scheduler=args.scheduler, workers=args.workers,
                   progress=lambda done, total: state.update(done=done, total=total))  # fmt: skip
    print((out / "tune.md").read_text())
    print("wrote", out / "gains.toml", out / "tune.md")
    return 0


def main(argv: list[str] | None = None) -> int:
    import os

    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        _check_viewer(args)
        _check_outputs(args)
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


if __name__ == "__main__":
    sys.exit(main())
