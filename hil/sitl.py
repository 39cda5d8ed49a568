"""Software in the loop: the plant in its own process as the flight board, the companion here.

``run_sitl`` starts ``ftfosmc plant`` as a child process on a fresh local endpoint (UDP
loopback by default; TCP, or a pty pair as a real serial port at 921600 baud), waits
for it to say where to connect, flies the companion loop against it, and merges the two
sides' records into the metrics of the in-process runner (:mod:`hil.runner`): the truth
comes from the plant's own record (float64, not the 1 cm HIL_STATE_QUATERNION), the
references, commands and estimates from the companion's. Added: ``link`` (both sides'
counters), ``loop`` (the companion's timing), ``plant`` and ``companion`` (their reports),
and ``flight_ok``: armed, flew the whole scenario, landed and disarmed without a failsafe.
"""

from __future__ import annotations

import json
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from firmware_link.companion import COMPANION_COMPONENT, Companion, CompanionConfig
from firmware_link.controller_file import config_summary
from firmware_link.files import ConfigError
from firmware_link.link import Impairment, Link
from firmware_link.signing import Signer, read_key, write_key
from hil import warmup
from hil.progress import Progress, companion_status
from hil.runner import (
    FlightRecord,
    FlightResult,
    FlightScenario,
    bandwidth_report,
    make_controller,
    make_director,
    make_estimator,
    mission_window,
    resolve_controller_config,
)
from hil.telemetry import Telemetry, TelemetryConfig, attach, truth_rows, write_truth
from sim.board_server import read_journal

TRANSPORTS = ("udp", "tcp", "serial")
SPIN_S = float(os.environ.get("FTFOSMC_SPIN_S", "0.002"))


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


def build_companion(link: Link, scenario: FlightScenario, law: str | None, mode: str, profile: str,
                    r: float | None = None, board_rate_p=(20.0, 20.0, 20.0), estimator: str = "eskf",
                    lockstep: bool = True, gains: str | None = None, loop_delay_s: float | None = None,
                    attitude_speedup: float | None = None, adopt_rate: bool = True,
                    kernel: str | None = None, rt_priority: int = 50, rt_cpu: int | None = None,
                    rt_lock_memory: bool = False, tlog_clock: str = "flight",
                    wait_for_start: bool = False) -> Companion:  # fmt: skip
    """The companion for a scenario: its controller (``--gains`` and overrides, the vehicle model
    from the scenario's vehicle file), estimator (tuned for the scenario's sensor profile) and
    flight phases. ``loop_delay_s``: the transport delay the controller is told of (default:
    two steps with PX4-simulator timing, none otherwise). ``adopt_rate``: fly a board that
    streams at another rate than the scenario's on its rate."""
    if loop_delay_s is None:
        loop_delay_s = 2.0 / scenario.plant.rate_hz if scenario.plant.timing == "px4" else 0.0
    cfg = resolve_controller_config(scenario, law, r, attitude_speedup, gains, loop_delay_s=loop_delay_s,
                                    kernel=kernel)  # fmt: skip

    def flight(rate_hz: float, config=None):
        config = config or companion.controller_config
        sc = replace(scenario, plant=replace(scenario.plant, rate_hz=rate_hz))
        controller = make_controller(sc, config=config)
        return controller, make_director(sc, controller, config)

    companion = None
    controller = make_controller(scenario, config=cfg)
    director = make_director(scenario, controller, cfg)
    est = make_estimator(scenario, scenario.plant.sensors, estimator, cfg.kernel)
    ccfg = CompanionConfig(mode=mode, profile=profile, duration_s=scenario.duration_s, rate_hz=scenario.plant.rate_hz,
                           board_rate_p=tuple(board_rate_p), lockstep=lockstep, rt_priority=rt_priority,
                           rt_cpu=rt_cpu, rt_lock_memory=rt_lock_memory, tlog_clock=tlog_clock,
                           wait_for_start=wait_for_start,
                           # ArduCopter's EKF gives LOCAL_POSITION_NED only once it uses GPS (~43 s in SITL)
                           estimate_timeout_s=180.0 if profile == "ardupilot" else 60.0)  # fmt: skip
    companion = Companion(link, controller, est, director, ccfg, rebuild=flight if adopt_rate else None)
    companion.controller_config = cfg
    companion.reconfigure = lambda config: flight(companion.rate_hz, config)
    return companion


def attach_ground_station(companion: Companion, url: str | None = None, *, key: bytes | None = None,
                          baud: int = 57600, params_path: str | None = None):
    """The ground-station side (:class:`firmware_link.gcs.GroundStation`): on ``url`` (any pymavlink
    connection; signed with ``key`` if given) when there is one, and a copy of its streams in the
    companion's tlog either way. Close it after the flight."""
    from importlib.metadata import PackageNotFoundError, version

    from firmware_link.gcs import GCS_COMPONENT, GroundStation

    try:
        release = version("ftfosmc")
    except PackageNotFoundError:
        release = "0"

    link = None
    if url:
        link = Link(url, system_id=1, component_id=GCS_COMPONENT, baud=baud, signer=Signer(key) if key else None)
    return GroundStation(link, tlog=companion.link.tlog, params_path=params_path, version=release).attach(companion)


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


def write_replay_meta(tlog, scenario_arg: str, scenario: FlightScenario, law: str, mode: str, profile: str,
                      r: float | None, realtime: bool) -> Path:
    """What ``ftfosmc replay`` needs to run the same companion over the tlog's messages."""
    path = Path(str(tlog) + ".meta.json")
    path.write_text(json.dumps({"scenario": scenario_arg, "model": scenario.plant.model,
                                "rate_hz": scenario.plant.rate_hz, "duration_s": scenario.duration_s,
                                "controller": law, "r": r, "mode": mode, "profile": profile,
                                "lockstep": not realtime}, indent=2))  # fmt: skip
    return path


#: s. The longest run of plant steps without a companion cycle the merged record holds the last
#: cycle over (a lost IMU sample on a lossy link: the board held that setpoint); longer, the record
#: does not cover the flight.
MAX_CYCLE_GAP_S = 0.5


def merge_records(plant: dict, companion: dict, rate_hz: float, t0: float, duration_s: float,
                  held: list | None = None) -> FlightRecord:  # fmt: skip
    """One record over [t0, t0 + duration): truth from the plant (every step), the rest from the
    companion's cycle at or before each step — a step without its own cycle (its IMU sample lost,
    counted in ``held`` if given) takes the one before, as the board held its setpoint."""
    n = int(round(duration_s * rate_hz))
    kp = np.rint(plant["t"] * rate_hz).astype(np.int64)
    kc = np.rint(companion["t"] * rate_hz).astype(np.int64)
    k0 = int(round(t0 * rate_hz))
    want = np.arange(k0, k0 + n)
    ip = np.searchsorted(kp, want).clip(0, max(len(kp) - 1, 0))
    ic = np.searchsorted(kc, want, side="right") - 1
    if not (len(kp) and len(kc)):
        raise RuntimeError(f"records do not cover the flight: {2 * n} plant/companion steps missing")
    missing = int(np.sum(kp[ip] != want)) + int(np.sum(ic < 0))
    ic = ic.clip(0)
    gap = want - kc[ic]  # steps since the cycle each step takes
    if missing or (n and int(gap.max()) > MAX_CYCLE_GAP_S * rate_hz):
        raise RuntimeError(f"records do not cover the flight: {missing} plant/companion steps missing, "
                           f"the longest gap without a companion cycle {int(gap.max()) if n else 0} steps")  # fmt: skip
    if held is not None:
        held.append(int(np.sum(gap > 0)))
    P = {k: v[ip] for k, v in plant.items()}
    C = {k: v[ic] for k, v in companion.items()}
    return FlightRecord(
        t=P["t"] - t0, position=P["position"], position_ref=C["position_ref"], euler=P["euler"],
        attitude_ref=C["attitude_ref"], inputs=C["inputs"], levels=C["levels"], sliding=C["sliding"],
        disturbance=P["disturbance"], airborne=P["airborne"].astype(bool), est_position=C["est_position"],
        est_velocity=C["est_velocity"], est_euler=C["est_euler"], velocity=P["velocity"],
        quaternion=P["quaternion"], est_quaternion=C["est_quaternion"],
    )  # fmt: skip


def fly_result(companion: Companion, report: dict, scenario: FlightScenario) -> FlightResult:
    """The metrics and verdict of a ``fly`` flight from the companion's own records: the truth
    from HIL_STATE_QUATERNION when the board (a simulator) sends it, else the estimate. The
    truth is used here, after the flight, for evaluation only."""
    comp = companion.record()
    n = len(comp["t"])
    source = "estimate"
    position, euler = comp["est_position"], comp["est_euler"]
    home = getattr(companion.est, "_home", None)
    if companion.truth_rows and home is not None and n:
        tr = companion.truth_rows.array()
        lat0, lon0, alt0, r_m, r_e = home
        north = np.radians(tr[:, 1] - lat0) * r_m
        west = -np.radians(tr[:, 2] - lon0) * r_e
        # jMAVSim's alt is its local NED z (the profile says so), the message's own definition MSL.
        up = -tr[:, 3] if scenario.plant.sensors.truth_altitude == "local_ned" else tr[:, 3] - alt0
        w, x, y, z = tr[:, 4], tr[:, 5], tr[:, 6], tr[:, 7]  # NED/FRD → Euler, then y and z flipped
        roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
        pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
        yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
        k = np.clip(np.searchsorted(tr[:, 0], comp["t"] - 1e-9), 0, len(tr) - 1)
        position = np.column_stack([north, west, up])[k]
        euler = np.column_stack([roll, -pitch, -yaw])[k]
        source = "truth (SIM_STATE)" if companion.cfg.profile == "ardupilot" else "truth (HIL_STATE_QUATERNION)"
    cfg = companion.controller_config
    full = FlightRecord(t=comp["t"], position=position, position_ref=comp["position_ref"], euler=euler,
                        attitude_ref=comp["attitude_ref"], inputs=comp["inputs"], levels=comp["levels"],
                        sliding=comp["sliding"], disturbance=np.zeros((n, 6)), airborne=position[:, 2] > 0.05,
                        est_position=comp["est_position"], est_velocity=comp["est_velocity"],
                        est_euler=comp["est_euler"])  # fmt: skip
    t0 = report["phases"]["mission_start_s"]
    failures = list(report["failures"])
    if report["outcome"] != "done":
        failures.append(f"companion: {report['outcome']}")
    if not any(tr["why"] == "mission complete" for tr in report["phases"]["transitions"]):
        failures.append("mission_incomplete")
    result = FlightResult(
        scenario=scenario.name, controller=cfg.law, model=scenario.plant.model, rate_hz=companion.rate_hz,
        duration_s=scenario.duration_s, record=mission_window(full, t0, scenario.duration_s), wall_s=report["wall_s"],
        legs=scenario.build_reference().step_times(), controller_faults=companion.controller.faults,
        plant_commands={}, estimator="eskf", mission_start_s=t0,
        transitions=[(tr["t_s"], tr["phase"], tr["why"]) for tr in report["phases"]["transitions"]],
        upsets=report["phases"].get("upsets", []),
        failures=failures, verdict_config=scenario.verdict, max_tilt_deg=cfg.max_tilt_deg,
        controller_config=config_summary(cfg), bandwidth=bandwidth_report(companion.controller),
    )  # fmt: skip
    result.verdict_source = source
    return result


def run_sitl(scenario: FlightScenario, scenario_arg: str, *, law: str | None = None, mode: str = "motors",
             profile: str = "board", transport: str = "udp", realtime: bool = False, model: str | None = None,
             duration: float | None = None, rate: float | None = None, noise: bool | None = None,
             r: float | None = None, port: int | None = None, workdir: str | Path | None = None,
             plant_extra: list[str] | None = None, companion_hook=None,
             telemetry: TelemetryConfig | Telemetry | None = None, tlog: str | Path | None = None,
             gains: str | None = None, vehicle: str | None = None,
             kernel: str | None = None, rt_priority: int = 50, key_file: str | Path | None = None,
             signed: bool = True, impairment: Impairment | None = None, gcs: str | None = None,
             gcs_baud: int = 57600, params_path: str | None = None,
             wait_for_start: bool = False) -> tuple[dict, FlightResult | None]:
    """Fly ``scenario`` over MAVLink. Returns (metrics, result); ``metrics["flight_ok"]`` says
    whether it armed, flew the scenario, landed and disarmed with no failsafe.

    ``telemetry``: stream and record the flight to Rerun (the companion's cycles live, the
    plant's truth record after landing); ``tlog``: the companion's link traffic, both
    directions, with a ``.meta.json`` beside it that ``ftfosmc replay`` reads. The link is signed
    (MAVLink 2) with ``key_file``'s key, or with a fresh one for this flight, unless ``signed`` is
    False. ``impairment``: faults put on what each side receives (the plant's with the next seed).
    ``gcs``: a ground station's link (:func:`attach_ground_station`, signed as the board link is);
    ``params_path``: where it saves the parameters; ``wait_for_start``: on the ground until the
    ground station arms it or commands a take-off."""
    if rate is not None:
        scenario.plant.rate_hz = rate
    if noise is not None:
        scenario.plant.sensors = replace(scenario.plant.sensors, noise=noise)
    tmp = Path(workdir) if workdir else Path(tempfile.mkdtemp(prefix="ftfosmc-sitl-"))
    tmp.mkdir(parents=True, exist_ok=True)
    report_path = tmp / "plant.json"
    listen, connect = endpoints(transport if profile == "board" else "tcp", port)
    extra = list(plant_extra or []) + (["--vehicle", vehicle] if vehicle else [])
    if wait_for_start:  # the board waits as long for its arming as the companion waits for its start
        extra += ["--wait", "3600"]
    signer = None
    if signed:
        if key_file is None:
            key_file = tmp / "link.key"
            write_key(str(key_file), overwrite=True)
        signer = Signer(read_key(str(key_file)))
        extra += ["--key", str(key_file)]
    if impairment is not None and impairment.active:
        extra += ["--link-loss", str(impairment.loss), "--link-delay-ms", str(impairment.delay_s * 1000.0),
                  "--link-duplicate", str(impairment.duplicate), "--link-reorder", str(impairment.reorder),
                  "--link-seed", str(impairment.seed + 1)]  # fmt: skip
    # Compiled before the plant starts: it waits --wait (30 s) for the companion's first HEARTBEAT,
    # less than a cold numba cache takes to compile the companion's kernels on a slow machine.
    if resolve_controller_config(scenario, law, r, gains=gains, kernel=kernel).kernel == "numba":
        warmup.companion_kernels()
    cmd = plant_command(scenario_arg, listen, report_path, model=model, duration=duration, rate=rate,
                        profile=profile, realtime=realtime, noise=noise, extra=extra, kernel=kernel,
                        rt_priority=rt_priority)  # fmt: skip
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        ready = _wait_ready(proc)
        connect = connect or ready
        link = Link(connect, system_id=1, component_id=COMPANION_COMPONENT, peer_system=1, spin_s=SPIN_S, tlog=tlog,
                    signer=signer, impairment=impairment)  # fmt: skip
        companion = build_companion(link, scenario, law, mode, profile, r, lockstep=not realtime, gains=gains,
                                    kernel=kernel, rt_priority=rt_priority, wait_for_start=wait_for_start)  # fmt: skip
        if tlog:
            write_replay_meta(tlog, scenario_arg, scenario, companion.controller_config.law, mode, profile, r, realtime)
        if isinstance(telemetry, Telemetry):
            tel = telemetry
        else:
            tel = Telemetry(telemetry) if telemetry and telemetry.enabled else None
        if tel:
            attach(companion, tel)
        ground = attach_ground_station(companion, gcs, key=signer.key if signer else None, baud=gcs_baud,
                                       params_path=params_path)  # fmt: skip
        if companion_hook:
            companion_hook(companion)
        start = time.perf_counter()
        try:
            with Progress(companion_status("sitl", companion, connect, scenario.duration_s)):
                comp_report = companion.run()
        finally:
            ground.close()
        wall = time.perf_counter() - start
        link.close()
        try:
            proc.wait(timeout=max(60.0, 0.05 * wall))  # a long flight's record takes the plant a while to write
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    if report_path.exists():
        plant_report = json.loads(report_path.read_text())
        plant_rec = dict(np.load(report_path.with_suffix(".npz")))
    elif report_path.with_suffix(".status.json").exists():
        # The plant did not end on its own (killed after the wait): its journal has the flight up to
        # its last 0.1 s, and the companion's report is kept — a failed flight that says why.
        status, plant_rec = read_journal(report_path)
        why = (proc.stderr.read() or "").strip().splitlines()[-1:] or [""]
        plant_report = {**status, "outcome": f"no_report (status {proc.returncode}, last {status['outcome']})",
                        "plant_commands": {}, "link": {}, "rtt_us": {}, "stderr": why[0]}  # fmt: skip
    else:
        raise RuntimeError(f"plant wrote no report (status {proc.returncode}): {proc.stderr.read().strip()}")
    if not workdir:
        shutil.rmtree(tmp, ignore_errors=True)  # the plant's report and record are loaded: keep no copy
    if tel:
        write_truth(tel, truth_rows(plant_rec))
        tel.close()
    comp_rec = companion.record()
    rate_hz = companion.rate_hz
    cfg = companion.controller_config
    result = None
    metrics: dict = {}
    t0 = comp_report["phases"]["mission_start_s"]
    failures = list(comp_report["failures"])
    if plant_report["failsafe"] is not None:
        failures.append(f"board failsafe: {plant_report['failsafe']['reason']}")
    if comp_report["outcome"] != "done":
        failures.append(f"companion: {comp_report['outcome']}")
    if plant_report["outcome"] != "disarmed":
        failures.append(f"board: {plant_report['outcome']}")
    if not any(tr["why"] == "mission complete" for tr in comp_report["phases"]["transitions"]):
        failures.append("mission_incomplete")
    rec = None
    if t0 is not None and len(plant_rec["t"]):
        try:
            held: list = []
            rec = merge_records(plant_rec, comp_rec, rate_hz, t0,
                                min(scenario.duration_s, max(plant_rec["t"][-1] - t0, 0.0)), held)  # fmt: skip
            metrics["steps_without_a_cycle"] = held[0]
        except RuntimeError as exc:
            metrics["merge_error"] = str(exc)
            failures.append("records_incomplete")
    empty = mission_window(FlightRecord(*(np.zeros((0, k)) if k else np.zeros(0) for k in (0, 3, 3, 3, 3, 4, 4, 6, 6)),
                                        airborne=np.zeros(0, dtype=bool)), None, 0.0)  # fmt: skip
    result = FlightResult(
        scenario=scenario.name, controller=cfg.law if r is None else f"{cfg.law}(r={r})", model=scenario.plant.model,
        rate_hz=rate_hz, duration_s=scenario.duration_s, record=rec if rec is not None else empty, wall_s=wall,
        legs=scenario.build_reference().step_times(), controller_faults=companion.controller.faults,
        plant_commands=plant_report["plant_commands"], estimator="eskf", sensors=scenario.plant.sensors.name,
        estimator_health=comp_report["estimator_health"], mission_start_s=t0,
        transitions=[(tr["t_s"], tr["phase"], tr["why"]) for tr in comp_report["phases"]["transitions"]],
        upsets=comp_report["phases"].get("upsets", []),
        failures=failures, verdict_config=scenario.verdict, max_tilt_deg=cfg.max_tilt_deg,
        controller_config=config_summary(cfg), bandwidth=bandwidth_report(companion.controller),
    )  # fmt: skip
    metrics.update(result.metrics())
    ok = metrics["flight_ok"]
    metrics.update({
        "sitl": {"mode": mode, "profile": profile, "transport": transport if profile == "board" else "tcp",
                 "clock": "realtime" if realtime else "lockstep", "plant_url": listen, "companion_url": connect},
        "link": {"companion": comp_report["link"], "plant": plant_report["link"]},
        "loop": {**comp_report["loop"], "plant_rtt_us": plant_report["rtt_us"]},
        "plant": {k: v for k, v in plant_report.items() if k != "link"},
        "companion": {k: v for k, v in comp_report.items() if k not in ("link", "loop")},
        "flight_ok": bool(ok),
        **({"telemetry": tel.report()} if tel else {}),
        **({"tlog": str(tlog)} if tlog else {}),
    })  # fmt: skip
    return metrics, result
