"""The option groups the commands share (a scenario, a flight, a link, the telemetry, a ground
station, link faults) and what the handlers make of them."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from firmware_link.files import ConfigError
from hil.cli.types import POSITIVE, PROBABILITY, connection, number
from hil.scenario_file import SCENARIO_DIR

#: The roll, pitch and yaw of a per-axis option.
AXES = ("ROLL", "PITCH", "YAW")


def scenario_args(p, model_default="the scenario's"):
    p.add_argument("--scenario", default="paper-2",
                   help="paper-1, paper-2, hover, circle, fan-gust or a TOML path (default paper-2)")
    p.add_argument("--model", choices=("paper", "rigid-body"), help=f"dynamics model (default: {model_default})")
    p.add_argument("--duration", type=POSITIVE, help="seconds of the scenario (default: the scenario's)")
    p.add_argument("--vehicle", help="vehicle: paper, compact or a TOML path (default: the scenario's)")
    p.add_argument("--gains", help="controller TOML: every gain, order and limit (default: "
                                   "hil/controllers/default.toml, or the scenario's [controller])")
    p.add_argument("--kernel", choices=("python", "numba"),
                   help="compiled kernels (numba) or the pure-Python reference, for the control step and the "
                        "bundled plant's step (default: numba, or the gains file's / the scenario's)")
    p.add_argument("--force", action="store_true",
                   help="fly what the pre-flight check refuses (the vehicle, the gains and the mission cannot "
                        "fly together: for tests of failure)")


def flight_args(p, estimator="eskf"):
    scenario_args(p)
    p.add_argument("--r", type=number(0.0, 1.0),
                   help="FTFOSMC fractional order (default 0.68; 0.34 the alternative)")
    p.add_argument("--estimator", default=estimator, choices=("eskf", "mahony", "truth"),
                   help=f"state estimator fed by the simulated sensors (default {estimator}); truth: the true "
                        "state, the paper's conditions")
    p.add_argument("--sensors", help="sensor profile: rtk, standard or a TOML path (default: the scenario's)")
    p.add_argument("--attitude-speedup", type=POSITIVE,
                   help="attitude gains = position gains time-scaled by this (default 3; 1 = one set for all six)")


def link_args(p, profiles=("board", "px4-sim")):
    scenario_args(p)
    p.add_argument("--rate", type=POSITIVE, help="loop rate, Hz: IMU and plant step (default: the scenario's)")
    p.add_argument("--profile", default="board", choices=profiles,
                   help="the board (default board: the bundled plant's HIGHRES_IMU etc.); px4-sim: PX4's "
                        "simulator protocol as jMAVSim speaks it (HIL_SENSOR, TCP 4560; with fly it brings "
                        "jMAVSim's vehicle, sensors, timing, 250 Hz and lockstep: docs/jmavsim.md)"
                        + ("; ardupilot: ArduCopter (docs/ardupilot.md)" if "ardupilot" in profiles else "")
                        + ("; px4: PX4 in OFFBOARD (docs/px4.md)" if "px4" in profiles else ""))
    p.add_argument("--baud", type=number(0, integer=True), default=921600,
                   help="serial baud rate (default 921600)")
    p.add_argument("--tlog", help="record all link traffic to this tlog")
    impairment_args(p)
    p.add_argument("--key", metavar="FILE",
                   help="MAVLink 2 signing key (ftfosmc keygen FILE): sign every frame, refuse unsigned, "
                        "wrongly signed and replayed ones (default: unsigned, with a warning)")


def telemetry_args(p) -> None:
    g = p.add_argument_group("telemetry (Rerun)")
    g.add_argument("--viewer", action="store_true", help="spawn the native Rerun viewer and stream to it")
    g.add_argument("--serve", action="store_true", help="serve the web viewer on 127.0.0.1 (gRPC 9876, web 9090)")
    # (--viewer-connect only: --connect is always a MAVLink link, here as in fly and bench)
    g.add_argument("--viewer-connect", dest="viewer_connect", metavar="URL",
                   help="stream to a running viewer, e.g. rerun+http://127.0.0.1:9876/proxy")
    g.add_argument("--rrd", help="the recording file (default: beside the metrics)")
    g.add_argument("--no-rrd", action="store_true", help="do not save a recording")
    g.add_argument("--rrd-full", action="store_true",
                   help="every step in the recording (default: at most 100 Hz, what the dashboard plots)")


def gcs_args(p) -> None:
    g = p.add_argument_group("ground station")
    g.add_argument("--gcs", metavar="URL", type=connection,
                   help="a ground station's link (QGroundControl, MAVProxy, MAVSDK): udpout:127.0.0.1:14550, "
                   "/dev/ttyUSB0,57600, …; signed when the board link is")  # fmt: skip
    g.add_argument("--gcs-baud", type=number(0, integer=True), default=57600, help="its serial baud (default 57600)")
    g.add_argument("--params", metavar="FILE", help="the vehicle's parameter file (a controller file): saved to on "
                   "PREFLIGHT_STORAGE, flown when it exists and --gains is not given")  # fmt: skip
    g.add_argument("--wait-for-start", action="store_true",
                   help="on the ground, the estimate ready, until the ground station arms it (the mission) or "
                   "commands a take-off (climb to its altitude and hold); needs --gcs")  # fmt: skip


def impairment_args(p) -> None:
    g = p.add_argument_group("link faults (tests and bench rehearsal: put on what this side receives)")
    g.add_argument("--link-loss", type=PROBABILITY, default=0.0, metavar="P", help="drop each read with probability P")
    g.add_argument("--link-delay-ms", type=number(0.0, 10_000.0, lo_open=False), default=0.0, metavar="D",
                   help="hold each read D ms")
    g.add_argument("--link-duplicate", type=PROBABILITY, default=0.0, metavar="P", help="deliver a read twice")
    g.add_argument("--link-reorder", type=PROBABILITY, default=0.0, metavar="P", help="swap a read with the next")
    g.add_argument("--link-seed", type=int, default=1, help="the faults' seed (default 1)")


def impairment(args: argparse.Namespace):
    from firmware_link.link import Impairment

    imp = Impairment(args.link_loss, args.link_delay_ms / 1000.0, args.link_duplicate, args.link_reorder,
                     args.link_seed)  # fmt: skip
    return imp if imp.active else None


def link_key(args: argparse.Namespace, url: str) -> bytes | None:
    """The link's signing key (``--key FILE``), or None with a warning: an unsigned link takes
    commands from anyone who can reach it."""
    from firmware_link.signing import read_key

    if args.key:
        return read_key(args.key)
    print(f"ftfosmc {args.command}: warning: the link {url} is unsigned: anyone who can reach it can command "
          "the vehicle (sign it: ftfosmc keygen FILE, then --key FILE on both sides)", file=sys.stderr)  # fmt: skip
    return None


def params_as_gains(args: argparse.Namespace) -> None:
    """``--params FILE`` that exists, without ``--gains``: the vehicle's saved parameters are its gains.
    (And ``--wait-for-start`` needs a ground station to start it.)"""
    if args.wait_for_start and not args.gcs:
        raise ConfigError("--wait-for-start: needs --gcs URL (a ground station to arm it or command its take-off)")
    if args.params and not args.gains and Path(args.params).exists():
        args.gains = args.params


def scenario_data(args) -> tuple[dict, Path]:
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
