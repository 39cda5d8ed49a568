"""One way to open a flight over a link: ``fly``, ``sitl``, ``bench --connect`` and the bench's
simulated twin all go through :func:`flight_session`.

A flight's choices are one frozen record (:class:`FlightOptions`); a board profile brings the
defaults it implies (:func:`apply_profile`); the session then compiles the kernels (before any
link opens: a cold cache would keep a board waiting), opens the link (signed when a key is given),
builds the flight core and the companion, writes what ``replay`` needs, attaches the telemetry
and the ground station, and closes it all after — whatever ended the flight::

    with flight_session(scenario, url, options) as companion:
        report = companion.run()
"""

from __future__ import annotations

import contextlib
import json
import math
import sys
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from controller.flight import FailsafeConfig
from firmware_link.boards import BoardOptions, board_class
from firmware_link.companion import COMPANION_COMPONENT, Companion, CompanionConfig
from firmware_link.controller_file import config_summary
from firmware_link.files import ConfigError
from firmware_link.link import Impairment, Link
from firmware_link.signing import Signer
from hil import warmup
from hil.build import (
    bandwidth_report,
    choices_line,
    hover_thrust_report,
    make_controller,
    make_core,
    make_director,
    make_estimator,
    make_hover_thrust,
    resolve_controller_config,
)
from hil.results import FlightRecord, FlightResult, mission_window
from hil.scenario_file import FlightScenario
from hil.telemetry import Telemetry, TelemetryConfig, attach
from sim.sensors import Home, load_sensor_profile
from sim.vehicle import load_vehicle

#: A vehicle this far from the one a simulator flies (mass, thrust, inertia: the larger ratio)
#: is named in a warning: the controller would be told of a vehicle the simulator does not fly.
FAR_RATIO = 1.3


@dataclass(frozen=True)
class FlightOptions:
    """One flight's choices over a link (None: the board profile's or the scenario's own)."""

    profile: str = "board"  # the board (firmware_link.boards)
    mode: str | None = None  # the setpoints: "motors", "rates" or "attitude" (None: the profile's)
    state: str = "own"  # "own": our estimator on the board's sensors; "autopilot": the stack's own estimate
    law: str | None = None
    r: float | None = None
    gains: str | None = None
    kernel: str | None = None
    board_rate_p: tuple[float, float, float] = (20.0, 20.0, 20.0)
    lockstep: bool | None = None  # None: the profile's
    loop_delay_s: float | None = None  # None: two steps with PX4-simulator timing, none otherwise
    adopt_rate: bool = True  # a board streaming at another rate is flown at its rate
    rt_priority: int = 50
    rt_cpu: int | None = None
    rt_lock_memory: bool = False
    tlog: str | None = None
    tlog_clock: str = "flight"
    scenario_arg: str | None = None  # the scenario as given (what replay loads again)
    key: bytes | None = None  # the link's signing key (None: unsigned)
    baud: int = 921600
    impairment: Impairment | None = None
    gcs: str | None = None
    gcs_baud: int = 57600
    params_path: str | None = None
    wait_for_start: bool = False
    force: bool = False  # fly what the pre-flight check refuses
    failsafes: FailsafeConfig = field(default_factory=FailsafeConfig)

    @property
    def board(self):
        return board_class(self.profile)

    @property
    def setpoints(self) -> str:
        return self.mode or self.board.defaults.mode

    @property
    def on_lockstep(self) -> bool:
        return self.board.defaults.lockstep if self.lockstep is None else self.lockstep


def apply_profile(scenario: FlightScenario, profile: str, *, vehicle: str | None = None, sensors: str | None = None,
                  rate_hz: float | None = None) -> list[str]:  # fmt: skip
    """The board profile's defaults into ``scenario`` (for a board that is a simulator of its own:
    ``fly``): its vehicle, sensors, timing and rate replace a *bundled* scenario's (a mission: its
    plant's are the bundled board's), never a scenario file's own or the command line's (``vehicle``,
    ``sensors``, ``rate_hz``, which win over both). Returns the warnings: a vehicle far from the one
    the simulator flies."""
    d = board_class(profile).defaults
    plant = scenario.plant
    if vehicle is not None:
        plant.vehicle = load_vehicle(vehicle)
    elif d.vehicle and scenario.bundled:
        plant.vehicle = load_vehicle(d.vehicle)
    if sensors is not None:
        plant.sensors = load_sensor_profile(sensors)
    elif d.sensors and scenario.bundled:
        plant.sensors = load_sensor_profile(d.sensors)
    if d.timing and scenario.bundled:
        plant.timing = d.timing
    if d.home and scenario.bundled:
        lat, lon, alt, field = d.home
        plant.home = Home(lat_deg=lat, lon_deg=lon, alt_m=alt, mag_field_ned_gauss=tuple(field))
    if rate_hz is not None:
        plant.rate_hz = rate_hz
    elif d.rate_hz and scenario.bundled:
        plant.rate_hz = d.rate_hz
    if not d.vehicle:
        return []
    ref, v = load_vehicle(d.vehicle), plant.vehicle
    ratios = {"mass": v.mass_kg / ref.mass_kg, "thrust": v.actuator.max_thrust_n() / ref.actuator.max_thrust_n(),
              "roll inertia": v.inertia_kg_m2[0] / ref.inertia_kg_m2[0]}  # fmt: skip
    far = {k: x for k, x in ratios.items() if max(x, 1.0 / x) > FAR_RATIO}
    if not far:
        return []
    what = ", ".join(f"{k} ×{x:.2f}" for k, x in far.items())
    return [f"the vehicle {v.name!r} is far from what {profile} flies ({ref.name!r}: {what}): the controller "
            f"is tuned for the one you named, the simulator flies its own (--vehicle {ref.name} to match)"]


def build_companion(link, scenario: FlightScenario, options: FlightOptions) -> Companion:
    """The companion for ``scenario``: its controller (``--gains`` and overrides, the vehicle model
    from the scenario's vehicle file), estimator (tuned for the scenario's sensor profile), flight
    core and board profile."""
    o, board_cls = options, options.board
    timing_delay = 2.0 / scenario.plant.rate_hz if scenario.plant.timing == "px4" else 0.0
    loop_delay = timing_delay if o.loop_delay_s is None else o.loop_delay_s
    cfg = resolve_controller_config(scenario, o.law, o.r, None, o.gains, loop_delay_s=loop_delay, kernel=o.kernel)
    est = make_estimator(scenario, scenario.plant.sensors, "autopilot" if o.state == "autopilot" else "eskf",
                         cfg.kernel, origin=board_cls.defaults.origin)  # fmt: skip
    fs = o.failsafes
    if board_cls.defaults.estimate_timeout_s is not None:
        fs = replace(fs, estimate_timeout_s=max(fs.estimate_timeout_s, board_cls.defaults.estimate_timeout_s))
    core = make_core(scenario, cfg, est, failsafes=fs, wait_for_start=o.wait_for_start, force=o.force)
    print(choices_line(core, "eskf" if o.state != "autopilot" else "autopilot", cfg), file=sys.stderr, flush=True)
    board = board_cls(link, core.cascade.model, core.cascade.mixer.hover_levels(),
                      BoardOptions(mode=o.setpoints, board_rate_p=tuple(o.board_rate_p),
                                   rate_hz=scenario.plant.rate_hz))  # fmt: skip
    ccfg = CompanionConfig(rate_hz=scenario.plant.rate_hz, lockstep=o.on_lockstep, rt_priority=o.rt_priority,
                           rt_cpu=o.rt_cpu, rt_lock_memory=o.rt_lock_memory, tlog_clock=o.tlog_clock)  # fmt: skip

    def rebuild(rate_hz: float, config=None):
        """The cascade and phases for another loop rate (or another configuration, on the ground)."""
        config = config or companion.controller_config
        sc = replace(scenario, plant=replace(scenario.plant, rate_hz=rate_hz))
        cascade = make_controller(sc, config=config)
        return cascade, make_director(sc, cascade, config), make_hover_thrust(cascade, config)

    companion = Companion(link, core, board, ccfg, rebuild=rebuild if o.adopt_rate else None, controller_config=cfg)
    companion.reconfigure = lambda config: rebuild(companion.rate_hz, config)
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


def write_replay_meta(tlog, scenario_arg: str, scenario: FlightScenario, law: str, mode: str, profile: str,
                      r: float | None, lockstep: bool) -> Path:
    """What ``ftfosmc replay`` needs to run the same companion over the tlog's messages."""
    path = Path(str(tlog) + ".meta.json")
    path.write_text(json.dumps({"scenario": scenario_arg, "model": scenario.plant.model,
                                "rate_hz": scenario.plant.rate_hz, "duration_s": scenario.duration_s,
                                "controller": law, "r": r, "mode": mode, "profile": profile,
                                "lockstep": lockstep}, indent=2))  # fmt: skip
    return path


def warm_up(scenario: FlightScenario, options: FlightOptions) -> None:
    """The companion's kernels compiled (or loaded from the cache) now, before any board waits on us."""
    o = options
    if resolve_controller_config(scenario, o.law, o.r, gains=o.gains, kernel=o.kernel).kernel == "numba":
        warmup.companion_kernels()


@contextlib.contextmanager
def flight_session(scenario: FlightScenario, url: str, options: FlightOptions, *,
                   telemetry: TelemetryConfig | Telemetry | None = None, spin_s: float = 0.0):
    """The companion for one flight over ``url``, ready to ``run()`` (module docstring); the link,
    the ground station and the telemetry are closed after, the telemetry's report kept on
    ``companion.telemetry``."""
    o = options
    warm_up(scenario, o)
    link = Link(url, system_id=1, component_id=COMPANION_COMPONENT, baud=o.baud, peer_system=1, spin_s=spin_s,
                tlog=o.tlog, signer=Signer(o.key) if o.key else None, impairment=o.impairment)  # fmt: skip
    tel = ground = None
    try:
        companion = build_companion(link, scenario, o)
        if o.tlog:
            write_replay_meta(o.tlog, o.scenario_arg or scenario.name, scenario, companion.controller_config.law,
                              companion.board.mode, o.profile, o.r, o.on_lockstep)  # fmt: skip
        tel = telemetry if isinstance(telemetry, Telemetry) else (
            Telemetry(telemetry) if telemetry is not None and telemetry.enabled else None)  # fmt: skip
        companion.telemetry = tel
        if tel is not None:
            attach(companion, tel)
        ground = attach_ground_station(companion, o.gcs, key=o.key, baud=o.gcs_baud, params_path=o.params_path)
        yield companion
    finally:
        if ground is not None:
            ground.close()
        link.close()
        if tel is not None and not isinstance(telemetry, Telemetry):
            tel.close()


def warn(lines: list[str], command: str) -> None:
    for line in lines:
        print(f"ftfosmc {command}: warning: {line}", file=sys.stderr)


def check_mode(options: FlightOptions) -> None:
    """A setpoint mode the board does not take: refused before anything opens, saying why."""
    cls = options.board
    if options.setpoints not in cls.modes:
        raise ConfigError(f"--mode {options.setpoints}: the {cls.name} profile takes {' or '.join(cls.modes)} "
                          f"setpoints{cls.mode_hint()}")  # fmt: skip


def companion_result(companion: Companion, report: dict, scenario: FlightScenario) -> FlightResult:
    """The metrics and verdict of a flight from the companion's own records (``fly``, ``bench
    --connect``): the truth from the board's truth stream when it sends one (a simulator:
    HIL_STATE_QUATERNION, SIM_STATE; its altitude read by the profile's convention), else the
    estimate. The truth is used here, after the flight, for evaluation only."""
    comp = companion.record()
    n = len(comp["t"])
    source = "estimate"
    position, euler = comp["est_position"], comp["est_euler"]
    home = companion.core.est.home
    if companion.truth.rows and home is not None and n:
        tr = companion.truth.rows.array()
        lat0, lon0, alt0, r_m, r_e = home
        north = np.radians(tr[:, 1] - lat0) * r_m
        west = -np.radians(tr[:, 2] - lon0) * r_e
        # jMAVSim's alt is its local NED z (the profile says so), the message's own definition MSL.
        up = -tr[:, 3] if companion.board.defaults.truth_altitude == "local_ned" else tr[:, 3] - alt0
        w, x, y, z = tr[:, 4], tr[:, 5], tr[:, 6], tr[:, 7]  # NED/FRD → Euler, then y and z flipped
        roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
        pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
        yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
        k = np.clip(np.searchsorted(tr[:, 0], comp["t"] - 1e-9), 0, len(tr) - 1)
        position = np.column_stack([north, west, up])[k]
        euler = np.column_stack([roll, -pitch, -yaw])[k]
        protocol = getattr(companion.board, "protocol", None)  # a stack names its truth message
        source = f"truth ({getattr(protocol, 'truth_message', '') or 'HIL_STATE_QUATERNION'})"
    cfg = companion.controller_config
    full = FlightRecord(t=comp["t"], position=position, position_ref=comp["position_ref"], euler=euler,
                        attitude_ref=comp["attitude_ref"], inputs=comp["inputs"], levels=comp["levels"],
                        sliding=comp["sliding"], disturbance=np.zeros((n, 6)), airborne=position[:, 2] > 0.05,
                        est_position=comp["est_position"], est_velocity=comp["est_velocity"],
                        est_euler=comp["est_euler"], phase=comp["phase"].astype(np.int8),
                        mission_ref=comp["mission_ref"])  # fmt: skip
    t0 = report["phases"]["mission_start_s"]
    failures = list(report["failures"])
    if report["outcome"] != "done":
        failures.append(f"companion: {report['outcome']}")
    result = FlightResult(
        scenario=scenario.name, controller=cfg.law, model=scenario.plant.model, rate_hz=companion.rate_hz,
        duration_s=scenario.duration_s, record=mission_window(full, t0, scenario.duration_s), wall_s=report["wall_s"],
        legs=scenario.build_reference().step_times(), controller_faults=report["controller_faults"],
        plant_commands={}, estimator="autopilot" if companion.core.est.takes_autopilot_state else "eskf",
        mission_start_s=t0, transitions=[(tr["t_s"], tr["phase"], tr["why"]) for tr in report["phases"]["transitions"]],
        upsets=report["phases"].get("upsets", []), failures=failures, failsafes=report["failsafes"],
        verdict_config=scenario.verdict, max_tilt_deg=math.degrees(companion.core.cascade.max_tilt_rad),
        controller_config=config_summary(cfg),
        bandwidth=bandwidth_report(companion.core.cascade), hover_thrust_estimate=hover_thrust_report(companion.core),
        full_record=full,
    )  # fmt: skip
    result.verdict_source = source
    return result
