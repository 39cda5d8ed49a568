"""Airframes flown as a user's vehicle file would be: the pre-flight check, then the paper's square
under its disturbance (or the share of it the check accepts), truth-fed and ESKF-fed.

What ``tools/airframe_set.py`` tabulates over a generated set (:mod:`sim.airframes`) and the
tests assert on; one function a flight, so that a process pool can fly them side by side.
"""

from __future__ import annotations

import math
import tempfile
from pathlib import Path

from firmware_link.files import dump_toml
from firmware_link.schema import validate
from hil.build import make_controller, preflight_report, resolve_controller_config
from hil.scenario_file import FlightScenario, load_scenario
from sim.disturbances import DisturbancesTable, PaperTable


def scenario_for(vehicle_table: dict, scenario: str = "paper-2", rate_hz: float = 250.0,
                 duration_s: float | None = None, folder: str | Path | None = None) -> FlightScenario:  # fmt: skip
    """``scenario`` flown by the vehicle of ``vehicle_table`` (written as a vehicle file in
    ``folder``, a temporary one by default, and read back the way ``--vehicle FILE`` reads it)."""
    folder = Path(folder or tempfile.mkdtemp(prefix="airframe-"))
    path = folder / f"{vehicle_table['name']}.toml"
    path.write_text(dump_toml(vehicle_table))
    sc = load_scenario(scenario, vehicle=str(path), duration_s=duration_s)
    sc.plant.rate_hz = rate_hz
    return sc


def scale_paper_disturbance(sc: FlightScenario, fraction: float) -> None:
    """The scenario's paper disturbance (Eqs. 13–14) times ``fraction``."""
    data = sc.plant.disturbances.model_dump(exclude_unset=True)
    paper = sc.plant.disturbances.paper
    base = paper.scale if isinstance(paper, PaperTable) else 1.0
    data["paper"] = {"scale": base * fraction}
    sc.plant.disturbances = validate(DisturbancesTable, data, "disturbances")


def checked(sc: FlightScenario):
    """The pre-flight report of ``sc``, and the disturbance share flown: 1 when the check accepts the
    whole disturbance, else the largest share it accepts (two decimals, rounded down; the scenario
    changed to it), 0 when it accepts none (refused)."""
    cfg = resolve_controller_config(sc)
    report = preflight_report(sc, make_controller(sc, config=cfg), cfg)
    if report.ok:
        return report, 1.0
    f = math.floor(100.0 * min(report.disturbance_fraction, 1.0)) / 100.0
    if f <= 0.0:
        return report, 0.0
    trial = sc.plant.disturbances
    scale_paper_disturbance(sc, f)
    again = preflight_report(sc, make_controller(sc, config=cfg), cfg)
    if not again.ok:  # something other than the disturbance (hover, bandwidth) refuses it
        sc.plant.disturbances = trial
        return report, 0.0
    return again, f


#: The model-error set of issue 30: what the plant is, against the file the controller believes.
MODEL_ERRORS = {"mass +30 %": {"mass": 1.3}, "mass -30 %": {"mass": 0.7}, "inertia +30 %": {"inertia": 1.3},
                "inertia -30 %": {"inertia": 0.7}, "rotors 20 % weaker": {"thrust": 0.8}, "lag x2": {"lag": 2.0}}


def with_error(vehicle_table: dict, mass: float = 1.0, inertia: float = 1.0, thrust: float = 1.0,
               lag: float = 1.0) -> dict:  # fmt: skip
    """The airframe as it really is when its file is off by these factors."""
    act = dict(vehicle_table["actuator"], max_thrust_per_rotor_n=vehicle_table["actuator"]["max_thrust_per_rotor_n"]
               * thrust, time_constant_s=vehicle_table["actuator"]["time_constant_s"] * lag)  # fmt: skip
    return dict(vehicle_table, name=vehicle_table["name"] + "-true", mass_kg=vehicle_table["mass_kg"] * mass,
                inertia_kg_m2=[i * inertia for i in vehicle_table["inertia_kg_m2"]], actuator=act)  # fmt: skip


def fly_airframe(vehicle_table: dict, estimator: str, scenario: str = "paper-2", rate_hz: float = 250.0,
                 duration_s: float | None = None, force: bool = True, seed: int | None = None,
                 plant_error: dict | None = None) -> dict:  # fmt: skip
    """One flight of the airframe (the check's share of the disturbance); refused airframes are
    flown at the full disturbance when ``force`` (to count whether the check was right).
    ``plant_error``: :func:`with_error`'s factors — the plant flies the airframe as it really is, the
    controller (and the check) the file."""
    from hil.runner import run_flight

    sc = scenario_for(vehicle_table, scenario, rate_hz, duration_s)
    if seed is not None:
        sc.plant.seed = seed
    report, share = checked(sc)
    believed = None
    if plant_error:
        believed = sc.plant.vehicle
        true = scenario_for(with_error(vehicle_table, **plant_error), scenario, rate_hz, duration_s)
        sc.plant.vehicle = true.plant.vehicle
    row = {"name": vehicle_table["name"], "estimator": estimator, "accepted": share > 0.0, "share": share,
           "reasons": report.reasons(), "preflight": report.as_dict()}  # fmt: skip
    if share == 0.0 and not force:
        return row
    m = run_flight(sc, estimator=estimator, force=True, controller_vehicle=believed).metrics()
    v = m["verdict"]
    ax = m.get("axes") or {}
    row.update(flight_ok=bool(v["flight_ok"]), reason=(v["reasons"] or [""])[0],
               rmse_m=math.sqrt(sum(ax[a]["rmse"] ** 2 for a in "xyz")) if ax else math.nan,
               rmse_axes_m=[ax[a]["rmse"] for a in "xyz"] if ax else None,
               tilt_max_deg=float(v.get("tilt_max_deg", math.nan)),
               tilt_limit_deg=float(m["bandwidth"]["max_tilt_deg"]), bandwidth=m["bandwidth"])  # fmt: skip
    return row


def fly_airframe_sitl(vehicle_table: dict, rate_hz: float, folder: str | Path, scenario: str = "paper-2") -> dict:
    """The airframe over MAVLink in lockstep SITL (the plant its own process, given the vehicle file
    and a scenario file holding the check's share of the disturbance), ESKF-fed."""
    from firmware_link.files import load_toml
    from hil.scenario_file import SCENARIO_DIR
    from hil.sitl import run_sitl

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    sc = scenario_for(vehicle_table, scenario, rate_hz, folder=folder)
    report, share = checked(sc)
    row = {"name": vehicle_table["name"], "rate_hz": rate_hz, "share": share, "accepted": share > 0.0}
    if share == 0.0:
        return row
    data = load_toml(SCENARIO_DIR / f"{scenario}.toml")
    data.setdefault("plant", {}).update(vehicle=str(folder / f"{vehicle_table['name']}.toml"), rate_hz=rate_hz)
    if share < 1.0:
        data.setdefault("disturbances", {})["paper"] = {"scale": share}
    path = folder / f"{vehicle_table['name']}-{scenario}.toml"
    path.write_text(dump_toml(data))
    flown = load_scenario(path)
    m, _ = run_sitl(flown, str(path), rate=rate_hz, workdir=folder / f"sitl-{int(rate_hz)}")
    ax = m.get("axes") or {}
    row.update(flight_ok=bool(m["flight_ok"]), reason=(m["verdict"]["reasons"] or [""])[0],
               rmse_m=math.sqrt(sum(ax[a]["rmse"] ** 2 for a in "xyz")) if ax else math.nan,
               tilt_max_deg=float(m["verdict"].get("tilt_max_deg", math.nan)),
               tilt_limit_deg=float(m["bandwidth"]["max_tilt_deg"]))  # fmt: skip
    return row
