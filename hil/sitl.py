"""Software in the loop: the plant in its own process as the flight board, the companion here.

``run_sitl`` starts ``ftfosmc plant`` as a child process on a fresh local endpoint (UDP
loopback by default; TCP, or a pty pair as a real serial port at 921600 baud), waits for it to
say where to connect, flies the companion against it through :func:`hil.session.flight_session`
(the same as ``fly``), and merges the two sides' records into the metrics of the in-process
runner: the truth from the plant's own record (float64, not the 1 cm HIL_STATE_QUATERNION), the
references, commands, estimates and phases from the companion's, over the whole flight as far
as the companion's cycles cover it (a flight cut short keeps its record up to the cut). Added:
``link`` (both sides' counters), ``loop`` (the companion's timing), ``plant`` and ``companion``
(their reports), and ``flight_ok``: armed, flew the whole scenario, landed and disarmed without
a failsafe. With ``--profile px4-sim`` the plant speaks PX4's simulator protocol over TCP: the
protocol changes, not the vehicle (the bundled plant's airframe and sensors are the scenario's).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from firmware_link.boards import board_class
from firmware_link.controller_file import config_summary
from firmware_link.files import ConfigError
from firmware_link.signing import read_key, write_key
from hil.build import bandwidth_report, hover_thrust_report
from hil.progress import Progress, companion_status
from hil.results import FlightRecord, FlightResult, mission_window
from hil.scenario_file import FlightScenario
from hil.session import FlightOptions, flight_session, warm_up
from hil.telemetry import Telemetry, TelemetryConfig, truth_rows, write_truth
from sim.board_server import read_journal

TRANSPORTS = ("udp", "tcp", "serial")
SPIN_S = float(os.environ.get("FTFOSMC_SPIN_S", "0.002"))
#: The profiles the bundled plant speaks.
PLANT_PROFILES = ("board", "px4-sim")
#: s. The longest run of plant steps without a companion cycle the merged record holds the last
#: cycle over (a lost IMU sample on a lossy link: the board held that setpoint); longer, the record
#: ends there.
MAX_CYCLE_GAP_S = 0.5


@dataclass(frozen=True)
class PlantOptions:
    """The plant process's choices (None: the scenario's)."""

    transport: str = "udp"  # "udp", "tcp" or "serial" (a pty pair); a profile other than the board's: its own
    realtime: bool = False  # the wall clock (default: lockstep)
    model: str | None = None
    duration: float | None = None
    rate: float | None = None
    noise: bool | None = None
    port: int | None = None
    workdir: str | Path | None = None  # where its report goes (default: a temporary folder, removed)
    plant_extra: tuple[str, ...] = ()  # more of ``ftfosmc plant``'s options
    vehicle: str | None = None
    key_file: str | Path | None = None  # both sides' signing key (default: a fresh one)
    signed: bool = True


_FLIGHT = {f.name for f in dataclasses.fields(FlightOptions)}
_PLANT = {f.name for f in dataclasses.fields(PlantOptions)}


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def endpoints(transport: str, port: int | None = None) -> tuple[str, str | None]:
    """(plant's listen URL, companion's connect URL; None: the plant tells it, as for a pty)."""
    if transport == "udp":
        port = port or free_port()
        return f"udpin:127.0.0.1:{port}", f"udpout:127.0.0.1:{port}"
    if transport == "tcp":
        port = port or free_port()
        return f"tcpin:127.0.0.1:{port}", f"tcp:127.0.0.1:{port}"
    if transport == "serial":
        return "pty:", None
    raise ConfigError(f"transport: {transport!r}; expected one of {', '.join(TRANSPORTS)}")


def plant_command(scenario_arg: str, listen: str, report: Path, *, model: str | None, duration: float | None,
                  rate: float | None, profile: str, realtime: bool, noise: bool | None,
                  extra: list[str] | None = None, kernel: str | None = None, rt_priority: int = 0) -> list[str]:
    cmd = [sys.executable, "-m", "hil.cli", "plant", "--listen", listen, "--scenario", scenario_arg,
           "--profile", profile, "--report", str(report)]  # fmt: skip
    if kernel:
        cmd += ["--kernel", kernel]
    if model:
        cmd += ["--model", model]
    if duration is not None:
        cmd += ["--duration", str(duration)]
    if rate is not None:
        cmd += ["--rate", str(rate)]
    if realtime:
        cmd.append("--realtime")
        if rt_priority:
            cmd += ["--rt-priority", str(rt_priority)]
    if noise is False:
        cmd.append("--no-noise")
    return cmd + (extra or [])


def _wait_ready(proc: subprocess.Popen, timeout_s: float = 180.0) -> str:
    """The plant's first stdout line: ``{"ready": URL}`` (after it has built its kernels: a cold
    numba cache compiles them for up to a minute on a slow machine)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            if proc.poll() is not None:
                err = proc.stderr.read()
                raise RuntimeError(f"plant exited before it was ready (status {proc.returncode}): {err.strip()}")
            continue
        try:
            return json.loads(line)["ready"]
        except (ValueError, KeyError):
            continue
    raise RuntimeError("plant did not become ready")


def merge_records(plant: dict, companion: dict, rate_hz: float) -> tuple[FlightRecord | None, str | None, np.ndarray]:
    """The whole flight's record: truth from the plant (every step), the rest from the companion's
    cycle at or before each step — a step without its own cycle (its IMU sample lost) takes the one
    before, as the board held its setpoint — from the companion's first cycle to its last. Returns
    (record, why it ends early — a gap of more than MAX_CYCLE_GAP_S without a cycle, plant steps
    missing — or None, per step whether it took an earlier cycle)."""
    if not (len(plant["t"]) and len(companion["t"])):
        return None, "no plant steps or no companion cycles", np.zeros(0, dtype=bool)
    kp = np.rint(plant["t"] * rate_hz).astype(np.int64)
    kc = np.rint(companion["t"] * rate_hz).astype(np.int64)
    want = np.arange(kc[0], min(kc[-1], kp[-1]) + 1)
    ip = np.searchsorted(kp, want).clip(0, len(kp) - 1)
    ic = (np.searchsorted(kc, want, side="right") - 1).clip(0)
    gap = want - kc[ic]
    bad = (kp[ip] != want) | (gap > MAX_CYCLE_GAP_S * rate_hz)
    why = None
    if bad.any():
        first = int(np.argmax(bad))
        why = (f"plant steps missing from t = {want[first] / rate_hz:.3f} s" if kp[ip[first]] != want[first] else
               f"no companion cycle for {gap[first] / rate_hz:.2f} s at t = {want[first] / rate_hz:.3f} s")  # fmt: skip
        want, ip, ic, gap = want[:first], ip[:first], ic[:first], gap[:first]
    P = {k: v[ip] for k, v in plant.items()}
    C = {k: v[ic] for k, v in companion.items()}
    rec = FlightRecord(
        t=P["t"], position=P["position"], position_ref=C["position_ref"], euler=P["euler"],
        attitude_ref=C["attitude_ref"], inputs=C["inputs"], levels=C["levels"], sliding=C["sliding"],
        disturbance=P["disturbance"], airborne=P["airborne"].astype(bool), est_position=C["est_position"],
        est_velocity=C["est_velocity"], est_euler=C["est_euler"], velocity=P["velocity"],
        quaternion=P["quaternion"], est_quaternion=C["est_quaternion"], phase=C["phase"].astype(np.int8),
        mission_ref=C["mission_ref"],
    )  # fmt: skip
    return rec, why, gap > 0


def _options(flight: FlightOptions | None, plant: PlantOptions | None, overrides: dict):
    unknown = set(overrides) - _FLIGHT - _PLANT
    if unknown:
        raise TypeError(f"run_sitl: no option {', '.join(sorted(unknown))}")
    flight = replace(flight or FlightOptions(), **{k: v for k, v in overrides.items() if k in _FLIGHT})
    plant = replace(plant or PlantOptions(), **{k: v for k, v in overrides.items() if k in _PLANT})
    if flight.profile not in PLANT_PROFILES:
        raise ConfigError(f"--profile {flight.profile}: the bundled plant speaks {' and '.join(PLANT_PROFILES)}")
    return flight, plant


def run_sitl(scenario: FlightScenario, scenario_arg: str, flight: FlightOptions | None = None,
             plant: PlantOptions | None = None, *, companion_hook=None,
             telemetry: TelemetryConfig | Telemetry | None = None, **overrides) -> tuple[dict, FlightResult]:
    """Fly ``scenario`` over MAVLink against the bundled plant. Returns (metrics, result);
    ``metrics["flight_ok"]`` says whether it armed, flew the scenario, landed and disarmed with no
    failsafe. ``overrides``: fields of :class:`hil.session.FlightOptions` or :class:`PlantOptions`
    by name. ``companion_hook(companion)``: called once the companion exists (a test's fault, a
    bench's task). ``telemetry``: stream and record the flight to Rerun (the companion's cycles
    live, the plant's truth record after landing). The link is signed (MAVLink 2) with
    ``key_file``'s key, or with a fresh one for this flight, unless ``signed`` is False."""
    flight, plant = _options(flight, plant, overrides)
    if plant.rate is not None:
        scenario.plant.rate_hz = plant.rate
    if plant.noise is not None:
        scenario.plant.sensors = replace(scenario.plant.sensors, noise=plant.noise)
    tmp = Path(plant.workdir) if plant.workdir else Path(tempfile.mkdtemp(prefix="ftfosmc-sitl-"))
    tmp.mkdir(parents=True, exist_ok=True)
    report_path = tmp / "plant.json"
    transport = plant.transport if flight.profile == "board" else board_class(flight.profile).defaults.transport
    listen, connect = endpoints(transport, plant.port)
    extra = list(plant.plant_extra) + (["--vehicle", plant.vehicle] if plant.vehicle else [])
    if flight.wait_for_start:  # the board waits as long for its arming as the companion waits for its start
        extra += ["--wait", "3600"]
    key = None
    if plant.signed:
        key_file = plant.key_file or tmp / "link.key"
        if plant.key_file is None:
            write_key(str(key_file), overwrite=True)
        key = read_key(str(key_file))
        extra += ["--key", str(key_file)]
    imp = flight.impairment
    if imp is not None and imp.active:
        extra += ["--link-loss", str(imp.loss), "--link-delay-ms", str(imp.delay_s * 1000.0),
                  "--link-duplicate", str(imp.duplicate), "--link-reorder", str(imp.reorder),
                  "--link-seed", str(imp.seed + 1)]  # fmt: skip
    flight = replace(flight, key=key, lockstep=not plant.realtime, scenario_arg=scenario_arg)
    cmd = plant_command(scenario_arg, listen, report_path, model=plant.model, duration=plant.duration,
                        rate=plant.rate, profile=flight.profile, realtime=plant.realtime, noise=plant.noise,
                        extra=extra, kernel=flight.kernel, rt_priority=flight.rt_priority)  # fmt: skip
    tel = telemetry if isinstance(telemetry, Telemetry) else (
        Telemetry(telemetry) if telemetry is not None and telemetry.enabled else None)  # fmt: skip
    # The companion's kernels compile before the plant starts: it waits 30 s for the first HEARTBEAT,
    # less than a cold numba cache takes on a slow machine.
    warm_up(scenario, flight)
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=dict(os.environ, PYTHONUNBUFFERED="1"))  # fmt: skip
    try:
        ready = _wait_ready(proc)  # (for a pty: where to connect)
        connect = connect or ready
        with flight_session(scenario, connect, flight, telemetry=tel, spin_s=SPIN_S) as companion:
            if companion_hook:
                companion_hook(companion)
            start = time.perf_counter()
            with Progress(companion_status("sitl", companion, connect, scenario.duration_s)):
                comp_report = companion.run()
            wall = time.perf_counter() - start
        try:
            proc.wait(timeout=max(60.0, 0.05 * wall))  # a long flight's record takes the plant a while to write
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    plant_report, plant_rec = _plant_side(report_path, proc)
    if not plant.workdir:
        shutil.rmtree(tmp, ignore_errors=True)  # the plant's report and record are loaded: keep no copy
    if tel:
        write_truth(tel, truth_rows(plant_rec))
        if not isinstance(telemetry, Telemetry):
            tel.close()
    return _metrics(scenario, companion, comp_report, plant_report, plant_rec, wall, flight, plant, transport,
                    listen, connect, tel)  # fmt: skip


def _plant_side(report_path: Path, proc) -> tuple[dict, dict]:
    """The plant's report and truth record: its own, or (killed after the wait) its journal, which
    has the flight up to its last 0.1 s — a failed flight that says why."""
    if report_path.exists():
        return json.loads(report_path.read_text()), dict(np.load(report_path.with_suffix(".npz")))
    if report_path.with_suffix(".status.json").exists():
        status, rec = read_journal(report_path)
        why = (proc.stderr.read() or "").strip().splitlines()[-1:] or [""]
        return {**status, "outcome": f"no_report (status {proc.returncode}, last {status['outcome']})",
                "plant_commands": {}, "link": {}, "rtt_us": {}, "stderr": why[0]}, rec  # fmt: skip
    raise RuntimeError(f"plant wrote no report (status {proc.returncode}): {proc.stderr.read().strip()}")


def _metrics(scenario, companion, comp_report, plant_report, plant_rec, wall, flight, plant, transport, listen,
             connect, tel) -> tuple[dict, FlightResult]:  # fmt: skip
    rate_hz = companion.rate_hz
    cfg = companion.controller_config
    t0 = comp_report["phases"]["mission_start_s"]
    failures = list(comp_report["failures"])
    if plant_report["failsafe"] is not None:
        failures.append(f"board failsafe: {plant_report['failsafe']['reason']}")
    if comp_report["outcome"] != "done":
        failures.append(f"companion: {comp_report['outcome']}")
    if plant_report["outcome"] != "disarmed":
        failures.append(f"board: {plant_report['outcome']}")
    full, ends_early, held = merge_records(plant_rec, companion.record(), rate_hz)
    metrics: dict = {}
    if ends_early:
        metrics["record_ends_early"] = ends_early
        if companion.core.director.mission_start_s is not None and not failures:
            failures.append(f"records_incomplete: {ends_early}")
    empty = FlightRecord(*(np.zeros((0, k)) if k else np.zeros(0) for k in (0, 3, 3, 3, 3, 4, 4, 6, 6)),
                         airborne=np.zeros(0, dtype=bool), phase=np.zeros(0, dtype=np.int8),
                         mission_ref=np.zeros((0, 3)))  # fmt: skip
    full = full if full is not None else empty
    record = mission_window(full, t0, scenario.duration_s)
    if t0 is not None and len(held):
        tm = full.t - t0
        metrics["steps_without_a_cycle"] = int(np.sum(held[(tm >= -1e-9) & (tm < scenario.duration_s - 1e-9)]))
    result = FlightResult(
        scenario=scenario.name, controller=cfg.law if flight.r is None else f"{cfg.law}(r={flight.r})",
        model=scenario.plant.model, rate_hz=rate_hz, duration_s=scenario.duration_s, record=record, wall_s=wall,
        legs=scenario.build_reference().step_times(), controller_faults=comp_report["controller_faults"],
        plant_commands=plant_report["plant_commands"], estimator="eskf", sensors=scenario.plant.sensors.name,
        estimator_health=comp_report["estimator_health"], mission_start_s=t0,
        transitions=[(tr["t_s"], tr["phase"], tr["why"]) for tr in comp_report["phases"]["transitions"]],
        upsets=comp_report["phases"].get("upsets", []), failures=failures, failsafes=comp_report["failsafes"],
        verdict_config=scenario.verdict, max_tilt_deg=math.degrees(companion.core.cascade.max_tilt_rad),
        controller_config=config_summary(cfg),
        bandwidth=bandwidth_report(companion.core.cascade), hover_thrust_estimate=hover_thrust_report(companion.core),
        full_record=full,
    )  # fmt: skip
    metrics.update(result.metrics())
    metrics.update({
        "sitl": {"mode": companion.board.mode, "profile": flight.profile, "transport": transport,
                 "clock": "realtime" if plant.realtime else "lockstep", "plant_url": listen, "companion_url": connect},
        "link": {"companion": comp_report["link"], "plant": plant_report["link"]},
        "loop": {**comp_report["loop"], "plant_rtt_us": plant_report["rtt_us"]},
        "plant": {k: v for k, v in plant_report.items() if k != "link"},
        "companion": {k: v for k, v in comp_report.items() if k not in ("link", "loop")},
        "flight_ok": bool(metrics["flight_ok"]),
        **({"telemetry": tel.report()} if tel else {}),
        **({"tlog": str(flight.tlog)} if flight.tlog else {}),
    })  # fmt: skip
    return metrics, result
