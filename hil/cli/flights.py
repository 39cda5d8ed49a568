"""The flight commands: ``simulate`` and ``compare`` (in-process), ``sitl`` (the plant in its own
process), ``fly`` (a board or a simulator), ``plant`` (the bundled board), ``replay`` (a tlog)."""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

from firmware_link.files import ConfigError
from hil.cli.args import (
    AXES,
    flight_args,
    gcs_args,
    impairment,
    impairment_args,
    link_args,
    link_key,
    params_as_gains,
    scenario_args,
    scenario_data,
    telemetry_args,
)
from hil.cli.outputs import hold_viewer, outputs, telemetry_config, verdict_status
from hil.cli.types import NON_NEGATIVE, POSITIVE, connection, number, rt_priority


def add_parsers(sub) -> None:
    for add in (_add_simulate, _add_compare, _add_plant, _add_fly, _add_sitl, _add_replay):
        add(sub)


def _add_simulate(sub) -> None:
    sim = sub.add_parser("simulate", help="fly a scenario in-process and print its metrics")
    flight_args(sim)
    sim.add_argument("--controller", choices=("ftfosmc", "fosmc", "bsmc"), help="the law (default: the gains file's)")
    sim.add_argument("--json", help="the metrics file (default: metrics.json in the run's folder)")
    sim.add_argument("--out", help="the run's folder (default runs/simulate-<scenario>-<UTC time>/)")
    sim.add_argument("--no-figures", action="store_true", help="do not draw the flight's figures (PNG)")
    telemetry_args(sim)
    sim.set_defaults(func=_simulate)


def _add_compare(sub) -> None:
    cmp_ = sub.add_parser("compare", help="fly FTFOSMC, FOSMC and BSMC; write metrics, a table and figures")
    flight_args(cmp_, estimator="truth")
    cmp_.add_argument("--out", help="output folder (default runs/compare-<scenario>-<UTC time>/)")
    cmp_.add_argument("--paper", action="store_true",
                      help="the paper's scenarios 1 and 2 in one run (paper-1/ and paper-2/ in its folder)")
    telemetry_args(cmp_)
    cmp_.set_defaults(func=_compare)


def _add_plant(sub) -> None:
    pl = sub.add_parser("plant", help="the plant as a MAVLink flight board (one flight, then exit)")
    link_args(pl)
    pl.add_argument("--listen", type=connection,
                    help="udpin:/tcpin:/udpout:/tcp: URL, a serial device, or pty: for a new pty pair "
                         "(default udpin:127.0.0.1:14560; px4-sim: tcpin:127.0.0.1:4560)")
    pl.add_argument("--realtime", action="store_true", help="step on the wall clock (default: lockstep)")
    pl.add_argument("--rt-priority", type=rt_priority, default=0, metavar="N",
                    help="with --realtime: SCHED_FIFO at N when permitted (default 0: off; sitl gives the plant "
                         "the companion's)")  # fmt: skip
    pl.add_argument("--truth-hz", type=NON_NEGATIVE, default=0.0, help="HIL_STATE_QUATERNION rate (default 0: off)")
    pl.add_argument("--wait", type=NON_NEGATIVE, default=30.0, help="seconds to wait for the companion (default 30)")
    pl.add_argument("--seed", type=int, help="override the scenario's seed")
    pl.add_argument("--no-noise", action="store_true", help="sensors without noise or bias")
    pl.add_argument("--gps-off-after", type=NON_NEGATIVE, help="the GPS fails at this time (s) and stays silent")
    pl.add_argument("--gps-message", default="hil_gps", choices=("hil_gps", "gps_raw_int"),
                    help="the board profile's GPS message (default hil_gps: north, east and down velocity; "
                         "gps_raw_int: a flight stack's, ground speed and course, no vertical velocity)")
    pl.add_argument("--failsafe", default="land", choices=("land", "cut"), help="setpoint/heartbeat loss action")
    pl.add_argument("--rate-p", type=NON_NEGATIVE, nargs=3, default=[20.0, 20.0, 20.0], metavar=AXES,
                    help="board rate loop P, (rad/s^2)/(rad/s) (default 20 20 20)")
    pl.add_argument("--rate-i", type=NON_NEGATIVE, nargs=3, default=[0.0, 0.0, 0.0], metavar=AXES)
    pl.add_argument("--rate-d", type=NON_NEGATIVE, nargs=3, default=[0.0, 0.0, 0.0], metavar=AXES)
    pl.add_argument("--report", help="write the plant's report (JSON) and its truth record (.npz) here")
    pl.set_defaults(func=_plant)


def _add_fly(sub) -> None:
    fl = sub.add_parser("fly", help="the companion: fly a board (or a simulator) over MAVLink")
    link_args(fl, profiles=("board", "px4-sim", "ardupilot", "px4"))
    fl.add_argument("--connect", required=True, type=connection,
                    help="pymavlink URL: udpout:/udpin:/tcp:/tcpin: or DEVICE[,BAUD]")
    fl.add_argument("--mode", choices=("rates", "motors", "attitude"),
                    help="the setpoints: motors (HIL_ACTUATOR_CONTROLS), rates (SET_ATTITUDE_TARGET body rates + "
                         "thrust) or attitude (its attitude + thrust); default: the profile's (board, px4-sim: "
                         "motors; px4: rates; ardupilot: attitude, the only one it flies)")
    fl.add_argument("--autopilot", default="board", choices=("board", "ardupilot", "px4"),
                    help="ardupilot: the same as --profile ardupilot (ArduCopter in GUIDED_NOGPS; docs/ardupilot.md); "
                         "px4: --profile px4 (PX4 in OFFBOARD; docs/px4.md)")
    fl.add_argument("--state", default="own", choices=("own", "autopilot"),
                    help="own: our estimator on the board's sensors (default); autopilot: the stack's own "
                         "estimate (ATTITUDE_QUATERNION, LOCAL_POSITION_NED)")
    fl.add_argument("--controller", choices=("ftfosmc", "fosmc", "bsmc"), help="the law (default: the gains file's)")
    fl.add_argument("--r", type=number(0.0, 1.0), help="FTFOSMC fractional order")
    fl.add_argument("--board-rate-p", type=POSITIVE, nargs=3, default=[20.0, 20.0, 20.0], metavar=AXES,
                    help="the board's rate-loop P for rates mode (default 20 20 20)")
    fl.add_argument("--loop-delay", type=NON_NEGATIVE, metavar="S",
                    help="transport delay from state to effect the controller is told of (default: none; the "
                         "scenario's px4 timing: two steps)")
    fl.add_argument("--lockstep", action=argparse.BooleanOptionalAction, default=None,
                    help="the board is a lockstep simulator: its silence is a stall, not a sensor timeout "
                         "(default: the profile's: px4-sim lockstep, the others real time)")
    fl.add_argument("--rt-priority", type=rt_priority, default=50, metavar="N",
                    help="real-time flights: SCHED_FIFO priority of the loop, 1-99, 0 off (default 50; without "
                         "permission the report says so and the loop runs as before)")
    fl.add_argument("--cpu", type=number(0, integer=True, lo_open=False), metavar="K",
                    help="pin the loop to this core")
    fl.add_argument("--mlock", action="store_true",
                    help="lock the process memory (mlockall); off by default: Python allocates pages all the "
                         "time, and pre-faulting each one cost deadlines here (docs/hot-path.md)")
    fl.add_argument("--tlog-clock", choices=("flight", "wall"), default="flight",
                    help="the tlog's timestamps with --lockstep: the flight's clock (default) or the wall's")
    fl.add_argument("--json", help="the report (default: metrics.json in the run's folder; tlog and rrd beside)")
    fl.add_argument("--out", help="the run's folder (default runs/fly-<scenario>-<UTC time>/)")
    telemetry_args(fl)
    gcs_args(fl)
    fl.set_defaults(func=_fly)


def _add_sitl(sub) -> None:
    st = sub.add_parser("sitl", help="plant process + companion over MAVLink: arm, fly the scenario, land")
    scenario_args(st, model_default="rigid-body")
    st.add_argument("--rate", type=POSITIVE, help="loop rate, Hz (default: the scenario's, 1000)")
    st.add_argument("--mode", default="motors", choices=("rates", "motors"))
    st.add_argument("--profile", default="board", choices=("board", "px4-sim"))
    st.add_argument("--transport", default="udp", choices=("udp", "tcp", "serial"),
                    help="udp loopback (default), tcp, or serial: a pty pair at 921600 baud")
    st.add_argument("--realtime", action="store_true", help="real-time clock (default: lockstep)")
    st.add_argument("--controller", choices=("ftfosmc", "fosmc", "bsmc"), help="the law (default: the gains file's)")
    st.add_argument("--r", type=number(0.0, 1.0), help="FTFOSMC fractional order")
    st.add_argument("--no-noise", action="store_true", help="sensors without noise or bias")
    st.add_argument("--json", help="the metrics (default: metrics.json in the run's folder; tlog and rrd beside)")
    st.add_argument("--out", help="the run's folder (default runs/sitl-<scenario>-<UTC time>/)")
    st.add_argument("--tlog", help="the link's tlog (default: beside the metrics)")
    sign = st.add_mutually_exclusive_group()
    sign.add_argument("--key", metavar="FILE", help="MAVLink 2 signing key for both sides (default: a fresh one)")
    sign.add_argument("--unsigned", action="store_true", help="an unsigned link (default: signed, a fresh key)")
    impairment_args(st)
    telemetry_args(st)
    gcs_args(st)
    st.set_defaults(func=_sitl)


def _add_replay(sub) -> None:
    rp = sub.add_parser("replay", help="rebuild the Rerun recording of a flight from its tlog")
    rp.add_argument("tlog")
    rp.add_argument("--rrd", help="output recording (default: FILE.replay.rrd)")
    rp.add_argument("--scenario", help="re-run the companion with this scenario (default: the tlog's .meta.json)")
    rp.add_argument("--mode", choices=("rates", "motors"))
    rp.add_argument("--controller", choices=("ftfosmc", "fosmc", "bsmc"))
    rp.set_defaults(func=_replay)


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
    out = outputs(args, "simulate")
    cfg = telemetry_config(args, out, f"simulate {scenario.name} {args.controller or 'ftfosmc'}", scenario)
    tel = Telemetry(cfg) if cfg.enabled else None
    try:
        result = run_flight(scenario, args.controller, r=args.r, attitude_speedup=args.attitude_speedup,
                            estimator=args.estimator, sensors=args.sensors, telemetry=tel,
                            gains=args.gains, kernel=args.kernel, progress=f"simulate {scenario.name}",
                            force=args.force)  # fmt: skip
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
    hold_viewer(tel)
    return verdict_status(m)


def _compare(args: argparse.Namespace) -> int:
    """The three laws on one scenario (``--paper``: the paper's scenarios 1 and 2, each in its own
    subfolder of the one run), a table, the metrics and the figures per scenario."""
    out = outputs(args, "compare").parent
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
        cfg = telemetry_config(args, out / f"{law}.json", f"compare {scenario.name} {law}", scenario)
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


def _plant(args: argparse.Namespace) -> int:
    import json

    from hil.scenario_file import parse_scenario
    from sim.board import BoardConfig, RateLoopGains
    from sim.board_server import BoardServer, ServeOptions, remove_journal, write_report

    data, path = scenario_data(args)
    # The whole file validated (the companion's parts too: a typo anywhere is refused here as it
    # would be by fly), the plant's part flown.
    scenario = parse_scenario(data, path).plant
    if args.kernel:
        scenario.kernel = args.kernel
    # Loopback unless told: a flight board's socket open to the network is anyone's to fly.
    listen = args.listen or ("tcpin:127.0.0.1:4560" if args.profile == "px4-sim" else "udpin:127.0.0.1:14560")
    key = link_key(args, listen)
    opts = ServeOptions(listen=listen, profile=args.profile, clock="realtime" if args.realtime else "lockstep",
                        truth_hz=args.truth_hz, wait_s=args.wait, baud=args.baud, tlog=args.tlog,
                        gps_off_after_s=args.gps_off_after, gps_message=args.gps_message, key=key,
                        impairment=impairment(args),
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

    params_as_gains(args)
    options = _fly_options(args)
    scenario = load_scenario(args.scenario, model=args.model, duration_s=args.duration)
    warn(apply_profile(scenario, options.profile, vehicle=args.vehicle, rate_hz=args.rate), "fly")
    out = outputs(args, "fly")
    options = replace(options, tlog=args.tlog or str(out.with_suffix(".tlog")), scenario_arg=args.scenario,
                      key=link_key(args, args.connect))  # fmt: skip
    tel_cfg = telemetry_config(args, out, f"fly {scenario.name}", scenario)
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
    hold_viewer(tel)
    return verdict_status(report)


def _fly_options(args: argparse.Namespace):
    """``fly``'s command line as a flight's options, refused before anything opens if they cannot fly."""
    from hil.session import FlightOptions, check_mode

    profile = args.autopilot if args.autopilot != "board" else args.profile
    options = FlightOptions(profile=profile, mode=args.mode, state=args.state, law=args.controller, r=args.r,
                            gains=args.gains, kernel=args.kernel, board_rate_p=tuple(args.board_rate_p),
                            lockstep=args.lockstep, loop_delay_s=args.loop_delay, rt_priority=args.rt_priority,
                            rt_cpu=args.cpu, rt_lock_memory=args.mlock, tlog_clock=args.tlog_clock, baud=args.baud,
                            impairment=impairment(args), gcs=args.gcs, gcs_baud=args.gcs_baud,
                            params_path=args.params, wait_for_start=args.wait_for_start,
                            force=args.force)  # fmt: skip
    check_mode(options)
    return options


def _sitl(args: argparse.Namespace) -> int:
    from hil.reports import print_table, write_json
    from hil.scenario_file import load_scenario
    from hil.sitl import run_sitl

    params_as_gains(args)
    model = args.model or "rigid-body"
    scenario = load_scenario(args.scenario, model=model, duration_s=args.duration, vehicle=args.vehicle)
    if args.rate:
        scenario.plant.rate_hz = args.rate
    out = outputs(args, "sitl")
    out.parent.mkdir(parents=True, exist_ok=True)
    from hil.telemetry import Telemetry

    cfg = telemetry_config(args, out, f"sitl {scenario.name} {args.mode}", scenario)
    tel = Telemetry(cfg) if cfg.enabled else None
    tlog = args.tlog or str(out.with_suffix(".tlog"))
    metrics, _ = run_sitl(scenario, args.scenario, law=args.controller, mode=args.mode, profile=args.profile,
                          transport=args.transport, realtime=args.realtime, model=model, duration=args.duration,
                          rate=args.rate, noise=False if args.no_noise else None, r=args.r, telemetry=tel,
                          tlog=tlog, gains=args.gains, vehicle=args.vehicle, kernel=args.kernel,
                          key_file=args.key, signed=not args.unsigned, impairment=impairment(args), gcs=args.gcs,
                          gcs_baud=args.gcs_baud, params_path=args.params,
                          wait_for_start=args.wait_for_start, force=args.force)  # fmt: skip
    if metrics.get("axes"):  # (a flight that never flew its mission has no tracking to print)
        print(print_table(metrics))
    loop = metrics["loop"]
    print(f"sitl: {metrics['sitl']['transport']} {metrics['sitl']['clock']} {metrics['sitl']['mode']}: "
          f"flight_ok={metrics['flight_ok']} cycles={loop['cycles']} deadline_misses={loop['deadline_misses']} "
          f"cycle p50/p99 {loop['cycle_us_p50'] or 0:.0f}/{loop['cycle_us_p99'] or 0:.0f} us, "
          f"latency p50/p99 {loop['latency_us_p50'] or 0:.0f}/{loop['latency_us_p99'] or 0:.0f} us")  # fmt: skip
    write_json(out, metrics)
    print("wrote", out, tlog, *([cfg.rrd] if cfg.rrd else []))
    hold_viewer(tel)
    return verdict_status(metrics)


def _replay(args: argparse.Namespace) -> int:
    import json

    from hil.replay import replay

    if not Path(args.tlog).is_file():
        raise ConfigError(f"replay: {args.tlog}: no such file")
    rrd = args.rrd or str(Path(args.tlog).with_suffix(".replay.rrd"))
    report = replay(args.tlog, rrd, {"scenario": args.scenario, "mode": args.mode, "controller": args.controller})
    print(json.dumps(report, indent=2))
    return 0
