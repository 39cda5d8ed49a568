"""The in-process closed loop: the plant, its sensors and disturbances, and the flight core — lockstep.

One plant step and one flight-core step per period (1 kHz by default): the same core as the
companion's over MAVLink (:class:`controller.flight.FlightCore` — phases, failsafes, the cascade,
one failure rule), so that ``simulate``, ``compare``, campaigns and tuning give the verdict a
flight on the board would get. The board here arms at once and has no failsafe of its own: a core
that halts (its estimator diverged) ends the flight there, as the companion would leave it to the
board. The controller is fed the true state (``estimator = "truth"``, the paper's conditions) or
an estimator fed by the simulated sensors, which never sees the truth.
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import replace

import numpy as np

from controller.cascade import StateEstimate
from controller.flight import FailsafeConfig
from controller.phase_types import PHASES
from firmware_link.codec import Codec
from firmware_link.controller_file import config_summary
from firmware_link.files import ConfigError
from firmware_link.samples import GpsSample, ImuSample, MocapSample
from hil.build import (
    ESTIMATORS,
    bandwidth_report,
    choices_line,
    hover_thrust_report,
    install_laws,
    make_core,
    make_estimator,
    resolve_controller_config,
)
from hil.progress import Progress, flight_status
from hil.results import EST_COLUMNS, RECORD_COLUMNS, FlightResult, mission_window, record_from_rows
from hil.scenario_file import FlightScenario
from hil.telemetry import cycle_row
from sim.sensors import SensorSuite, load_sensor_profile

#: s of wall time one step may take before it is a stall of this process (``companion_stalled``, a
#: notice, as the companion's loop says it of itself: lockstep flights have no deadline).
STALL_S = 0.1
#: The estimators an in-process flight flies on (a flight stack's own needs a stack: ``fly``).
IN_PROCESS_ESTIMATORS = tuple(e for e in ESTIMATORS if e != "autopilot")


def run_flight(scenario: FlightScenario, law: str | None = None, r: float | None = None,
               attitude_speedup: float | None = None, estimator: str = "truth", sensors: str | None = None,
               noise: bool | None = None, wire: bool = False, telemetry=None, gains: str | None = None,
               controller_config=None, controller_vehicle=None, extra_s: float = 40.0, kernel: str | None = None,
               progress: str | None = None, laws: tuple | None = None, failsafes: FailsafeConfig | None = None,
               before_step=None, force: bool = False) -> FlightResult:  # fmt: skip
    """Fly the scenario through every flight phase (:mod:`controller.phases`): wait for the
    estimate, arm, spool up, take off, the mission (``duration_s`` of the reference), land.
    The metrics are over the mission, on its clock; the verdict over the mission and the phases
    around it; ``full_record`` has it all.

    ``estimator``: "truth", "eskf" or "mahony"; ``sensors``: a profile name (default: the
    scenario's). ``controller_vehicle``: the vehicle the controller believes in (model error);
    default the plant's. ``failsafes``: the core's (default :class:`controller.flight.FailsafeConfig`).

    ``wire``: hand the estimator each step's samples as the MAVLink link does — through the
    codec's bytes (HIL_GPS carries lat/lon in 1e-7° ≈ 1.1 cm steps, SCALED_PRESSURE 0.01 Pa …)
    and with the IMU sample last — so that an in-process flight and a lockstep SITL flight see
    the same numbers.

    ``telemetry``: a :class:`hil.telemetry.Telemetry` that gets each step's cycle and truth rows.
    ``progress``: a label for a status line (:mod:`hil.progress`). ``laws``: your own (position
    law, attitude law) in place of the configured ones (:class:`controller.laws.Law`; None keeps
    that loop's), flown by the Python cascade. ``before_step(t, core)``: called before each
    core step (a planted fault: the tests'). ``force``: fly what the pre-flight check refuses
    (:class:`hil.build.PreflightRefused` otherwise)."""
    if estimator not in IN_PROCESS_ESTIMATORS:
        raise ConfigError(f"estimator: unknown estimator {estimator!r}; expected one of "
                          f"{', '.join(IN_PROCESS_ESTIMATORS)}")  # fmt: skip
    loop_delay = 2.0 / scenario.plant.rate_hz if scenario.plant.timing == "px4" else 0.0
    cfg = controller_config or resolve_controller_config(scenario, law, r, attitude_speedup, gains, loop_delay,
                                                         kernel)  # fmt: skip
    if kernel is not None:
        scenario.plant.kernel = kernel
    plant = scenario.plant.build_plant()
    if laws is not None:
        cfg = replace(cfg, kernel="python")  # a law of your own runs in the Python cascade
    est = suite = profile = None
    if estimator != "truth":
        profile = load_sensor_profile(sensors, noise=noise) if sensors else scenario.plant.sensors
        if noise is not None and not sensors:
            profile = replace(profile, noise=noise)
        suite = SensorSuite(profile, scenario.plant.vehicle.gravity_m_s2, scenario.plant.home, scenario.plant.seed,
                            kernel=scenario.plant.kernel)  # fmt: skip
        est = make_estimator(scenario, profile, estimator, cfg.kernel)
        est.defer_covariance = wire  # the companion runs the covariance step after the setpoint
    core = make_core(scenario, cfg, est if est is not None else "truth", controller_vehicle=controller_vehicle,
                     failsafes=failsafes, force=force)  # fmt: skip
    if progress:  # a command's flight: what the automatic choices chose, before it flies
        print(choices_line(core, estimator, cfg), file=sys.stderr, flush=True)
    if laws is not None:
        install_laws(core.cascade, *laws)
    rate = scenario.plant.rate_hz
    n = int(round((scenario.duration_s + extra_s) * rate))
    # One preallocated row a step (a list assigned once: numpy converts it in one call, where a
    # dozen per-field assignments cost ~10 us a step); the record's series are views of it.
    rows = np.empty((n, RECORD_COLUMNS + (EST_COLUMNS if est is not None else 0)))
    dist = plant.disturbances
    codec = Codec() if wire else None
    phase_index = {p: float(i) for i, p in enumerate(PHASES)}
    # PX4-simulator timing: the controller sees the previous step's state, its answer acts one step later.
    px4 = scenario.plant.timing == "px4"
    held_truth = held_samples = None
    held_levels = [core.cascade.model.command_min] * 4
    start = last_wall = time.perf_counter()
    k = 0
    prog = Progress(flight_status(progress or "", lambda: plant.time_s, lambda: core.director.phase,
                                  scenario.duration_s, lambda: time.perf_counter() - start),
                    on=None if progress else False)  # fmt: skip
    with prog:
        while k < n:
            t = plant.time_s
            truth = plant.truth()
            seen = truth
            if px4:
                seen, held_truth = (held_truth or truth), truth
            if est is None:
                core.fuse(StateEstimate(seen.position_m, seen.velocity_m_s, seen.euler_rad, seen.body_rate_rad_s))
            else:
                samples = suite.update(truth)
                if px4:  # the previous step's samples (none at the first step)
                    samples, held_samples = (held_samples if held_samples is not None else []), samples
                if wire:
                    samples = wire_round_trip(codec, samples)
                for sample in samples:  # (the truth is for evaluation only: the estimator never sees it)
                    if (isinstance(sample, GpsSample) and sample.fix_type >= 3) or isinstance(sample, MocapSample):
                        core.gps_fix(sample.time_s, isinstance(sample, MocapSample))  # a position fix
                    core.fuse(sample)
            if before_step is not None:
                before_step(t, core)
            cyc = core.step(t, armed=True)
            now = time.perf_counter()
            if now - last_wall > STALL_S:  # this process did not run (as the companion notes it)
                core.note("companion_stalled", t, f"{now - last_wall:.2f} s")
            last_wall = now
            if cyc.hold:  # halted: the board's failsafe would have the vehicle from here
                break
            cmd, out, state = cyc.command, cyc.output, cyc.state
            if wire and est is not None:
                est.finish_cycle()
            levels = out.levels.tolist()
            mission = cmd.mission_reference.position_m if cmd.mission_reference is not None else \
                cmd.reference.position_m  # fmt: skip
            row = [t, *truth.position_m, *cmd.reference.position_m, *mission, *truth.euler_rad, *out.attitude_ref_rad,
                   out.thrust_n, *out.moments_nm, *levels, *out.sliding]  # fmt: skip
            if px4:
                levels, held_levels = held_levels, levels
            plant.step(levels)
            row += dist.last_wrench
            row.append(0.0 if truth.on_ground else 1.0)
            row.append(phase_index[cmd.phase])
            if est is not None:
                row += (*state.position_m, *state.velocity_m_s, *state.euler_rad, *truth.velocity_m_s,
                        *truth.quaternion_wxyz, *est.q)  # fmt: skip
            rows[k] = row
            if telemetry is not None:
                telemetry.cycle(cycle_row(t, cmd.reference, out, state))
                telemetry.truth((t, *truth.position_m, *truth.euler_rad, *truth.velocity_m_s, *truth.quaternion_wxyz,
                                 *dist.last_wrench))  # fmt: skip
            k += 1
            if core.over:
                core.disarmed(t)  # the board here disarms at once
                break
    wall = time.perf_counter() - start
    if k >= n and not core.over:
        core.note("time_limit", plant.time_s, "the flight had not landed")
    return _result(scenario, cfg, core, record_from_rows(rows[:k]), wall, plant, estimator, profile, est, r)


def _result(scenario, cfg, core, full, wall, plant, estimator, profile, est, r) -> FlightResult:
    c = plant.counters
    health = None
    if est is not None:
        h = est.health
        health = {"rejected": dict(h.rejected), "gated": dict(h.gated), "fused": dict(h.fused), "diverged": h.diverged}
    d = core.director
    return FlightResult(
        scenario=scenario.name, controller=cfg.law if r is None else f"{cfg.law}(r={r})", model=scenario.plant.model,
        rate_hz=scenario.plant.rate_hz, duration_s=scenario.duration_s,
        record=mission_window(full, d.mission_start_s, scenario.duration_s), wall_s=wall,
        legs=scenario.build_reference().step_times(), controller_faults=core.cascade.faults,
        plant_commands={"accepted": c.accepted, "rejected_non_finite": c.rejected_non_finite, "clamped": c.clamped},
        estimator=estimator, sensors=profile.name if profile else None, estimator_health=health,
        mission_start_s=d.mission_start_s, transitions=list(d.transitions), upsets=[u.summary() for u in d.upsets],
        failures=core.failures(final=True), failsafes=list(core.events), verdict_config=scenario.verdict,
        max_tilt_deg=math.degrees(core.cascade.max_tilt_rad), controller_config=config_summary(cfg),
        bandwidth=bandwidth_report(core.cascade), hover_thrust_estimate=hover_thrust_report(core),
        full_record=full,
    )  # fmt: skip


def wire_round_trip(codec: Codec, samples: list) -> list:
    """The samples as the companion decodes them off the board profile's link, IMU last."""
    out, imu = [], None
    for s in samples:
        if isinstance(s, ImuSample):
            imu = s
            continue
        out.append(codec.gps(s) if isinstance(s, GpsSample) else codec.mocap(s) if isinstance(s, MocapSample)
                   else codec.baro(s))  # fmt: skip
    if imu is not None:
        out.append(codec.imu(imu))
    return [Codec.decode(m) for m in codec.parse(b"".join(codec.pack(m) for m in out))]
