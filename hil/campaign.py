"""Campaigns: many in-process flights over a grid or a random sample of conditions, on Dask.

A campaign file (``ftfosmc campaign SPEC.toml``) names a scenario and the axes it varies — seeds,
the controller and its order, the estimator and sensors, the paper's disturbance (scale, phase), a
fan (speed, direction), Dryden turbulence, rotor lag, the controller's error about the vehicle's
mass and inertia. :func:`expand` turns it into flights, each a dict of parameters with an id;
:func:`fly` flies one in-process (:func:`hil.runner.run_flight`, the compiled kernels) and
returns its row: the parameters, the verdict, the metrics. Every flight is a function of its
parameters alone (seeded noise, lockstep time), so a campaign's rows are the same on one machine
or on a cluster, in any order.

:func:`run_campaign` submits the flights to a ``distributed`` cluster (a ``LocalCluster`` over
this machine's cores unless given a scheduler's address), writes each row as it comes back
(``rows/ID.json``: a campaign interrupted resumes from what is written), and at the end the table
(``flights.parquet``), a summary per controller (``summary.json``, ``summary.md``) and figures. A
flight that raises is a row that says why (``outcome = "error: …"``); a worker that dies takes no
flight with it (the scheduler gives its flights to another worker).
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import math
import os
import time
import traceback
import typing
from pathlib import Path
from typing import Annotated

import numpy as np
from pydantic import Field, create_model, model_validator

from firmware_link.files import ConfigError, bundled_path, load_toml
from firmware_link.schema import (
    Integer,
    Number,
    Schema,
    String,
    choice,
    field_error,
    number,
    table_or,
    tagged,
    validate,
)

CAMPAIGN_DIR = Path(__file__).parent / "campaigns"


class SampleTable(Schema):
    """``[sample]``: ``grid`` (every combination of the axes' lists) or ``random`` (``count``
    draws, each axis drawn from its list or its range with the sampler's ``seed``). ``cross``:
    axes flown at every one of their values for each draw (``["controller"]``: the laws compared
    on the same conditions, paired)."""

    mode: choice("grid", "random") = "grid"
    count: Annotated[Integer, Field(ge=1)] = 40
    seed: Annotated[Integer, Field(ge=0)] = 0
    cross: list[String] = []


class RangeTable(Schema):
    """A range to draw from uniformly (random sampling only)."""

    min: Number
    max: Number

    @model_validator(mode="after")
    def _ordered(self):
        if not self.max >= self.min:
            raise field_error("max", f"must be >= min ({self.min}), got {self.max}")
        return self


def _axis(item):
    """An axis: a list of values, or (random sampling) a ``{min, max}`` range."""
    return tagged(table_or("list"), table=RangeTable, list=list[item]) | None


class AxesTable(Schema):
    """``[axes]``: what the campaign varies (an axis left out keeps the scenario's value)."""

    seed: _axis(Annotated[Integer, Field(ge=0)]) = None
    controller: list[choice("ftfosmc", "fosmc", "bsmc")] | None = None
    r: _axis(number(gt=0.0, lt=1.0)) = None
    estimator: list[choice("truth", "eskf", "mahony")] | None = None
    sensors: list[String] | None = None
    disturbance_scale: _axis(number(ge=0.0)) = None
    disturbance_phase_rad: _axis(Number) = None
    fan_speed_m_s: _axis(number(ge=0.0)) = None
    fan_direction_deg: _axis(Number) = None  # azimuth of the air's velocity, world frame, from +x
    fan_start_s: _axis(number(ge=0.0)) = None
    dryden_m_s: _axis(number(ge=0.0)) = None
    rotor_lag_s: _axis(number(ge=0.0)) = None
    rate_hz: _axis(number(gt=0.0)) = None  # the loop's rate (the campaign file's rate_hz, else the scenario's)
    mass_error: _axis(number(gt=-1.0)) = None  # the controller believes m (1 + e)
    inertia_error: _axis(number(gt=-1.0)) = None  # ... and I (1 + e)


def _item(annotation):
    """The value type of an axis (``list[T]``, alone or in a union with a range, → T)."""
    stack = [annotation]
    while stack:
        a = stack.pop()
        if typing.get_origin(a) is list:
            return typing.get_args(a)[0]
        stack += list(typing.get_args(a))
    raise TypeError(annotation)


#: One flight's parameters, each checked as its axis's values are (a range's ends included).
FlightParams = create_model("FlightParams", __base__=Schema,
                            **{k: (_item(f.annotation) | None, None)
                               for k, f in AxesTable.model_fields.items()})  # fmt: skip


class CampaignFile(Schema):
    """A campaign file (``hil/campaigns/*.toml``)."""

    name: String
    scenario: String = "paper-2"
    duration_s: number(gt=0.0) | None = None  # default: the scenario's
    model: choice("paper", "rigid-body") | None = None
    vehicle: String | None = None  # a bundled vehicle or a TOML path (beside the file); default: the scenario's
    rate_hz: number(gt=0.0) | None = None  # the loop's rate; default: the scenario's
    sample: SampleTable = SampleTable()
    axes: AxesTable = AxesTable()


#: The integer-valued axes (a random draw from a range is rounded).
INTEGER_AXES = {"seed"}
#: Defaults of the fan axes when a fan is in the campaign (a step of air).
FAN_DEFAULTS = {"fan_direction_deg": 90.0, "fan_start_s": 5.0}


@dataclasses.dataclass(frozen=True)
class Campaign:
    """A validated campaign and where its relative paths are; ``duration_s``: the mission's length
    set on the command line (``--duration``) over the file's."""

    spec: CampaignFile
    path: Path
    duration_s: float | None = None

    @property
    def name(self) -> str:
        return self.spec.name


def load_campaign(name_or_path: str | Path, duration_s: float | None = None) -> Campaign:
    path = bundled_path(name_or_path, CAMPAIGN_DIR, "campaign")
    spec = validate(CampaignFile, load_toml(path), "campaign")
    if duration_s is not None:
        spec = spec.model_copy(update={"duration_s": float(duration_s)})
    return Campaign(spec, path.resolve(), duration_s)


def expand(c: Campaign) -> list[dict]:
    """The campaign's flights, in a fixed order: ``{"id": "f0007", <axis>: value, ...}``."""
    axes = {k: v for k, v in c.spec.axes if v is not None}
    s = c.spec.sample
    flights: list[dict] = []
    if s.mode == "grid":
        for k, v in axes.items():
            if isinstance(v, RangeTable):
                raise ConfigError(f"campaign.axes.{k}: a range needs [sample] mode = \"random\"; a grid takes a list")
        names = list(axes)
        for combo in itertools.product(*(axes[k] for k in names)):
            flights.append(dict(zip(names, combo)))
    else:
        for k in s.cross:
            if k not in axes or isinstance(axes[k], RangeTable):
                raise ConfigError(f"campaign.sample.cross: {k!r} is not a list in [axes]")
        for k, v in axes.items():  # a range's ends within the axis's own bounds
            if isinstance(v, RangeTable):
                for end in ("min", "max"):
                    validate(FlightParams, {k: getattr(v, end)}, "campaign.axes")
        rng = np.random.default_rng(s.seed)
        crossed = list(itertools.product(*(axes[k] for k in s.cross)))
        for _ in range(s.count):
            f = {}
            for k, v in axes.items():  # the schema's order: the same draws for the same file
                if k in s.cross:
                    continue
                if isinstance(v, RangeTable):
                    x = float(rng.uniform(v.min, v.max))
                    f[k] = int(round(x)) if k in INTEGER_AXES else x
                else:
                    f[k] = v[int(rng.integers(len(v)))]
            for combo in crossed:
                flights.append({**dict(zip(s.cross, combo)), **f})
    return [{"id": f"f{i:04d}", **f} for i, f in enumerate(flights)]


def _build(c: Campaign, params: dict, gains: dict | None = None):
    """The scenario, controller settings and believed vehicle of one flight (``gains``: a
    controller file's data, applied over the scenario's controller: a tuning trial's)."""
    from firmware_link.controller_file import parse_controller_config
    from hil.build import resolve_controller_config
    from hil.scenario_file import load_scenario

    spec = c.spec
    name = c.path.parent / spec.scenario if spec.scenario.endswith(".toml") else spec.scenario
    vehicle = spec.vehicle
    if vehicle is not None and vehicle.endswith(".toml"):
        vehicle = str((c.path.parent / vehicle).resolve())
    scenario = load_scenario(name, model=spec.model, duration_s=spec.duration_s, vehicle=vehicle)
    plant = scenario.plant
    if "rate_hz" in params or spec.rate_hz is not None:
        plant.rate_hz = float(params.get("rate_hz", spec.rate_hz))
    if "seed" in params:
        plant.seed = int(params["seed"])
    dist = plant.disturbances
    update: dict = {}
    if "disturbance_scale" in params or "disturbance_phase_rad" in params:
        from sim.disturbances import PaperTable

        paper = dist.paper if isinstance(dist.paper, PaperTable) else PaperTable()  # on, if it was off
        update["paper"] = paper.model_copy(update={
            "scale": float(params.get("disturbance_scale", paper.scale)),
            "phase_rad": float(params.get("disturbance_phase_rad", paper.phase_rad))})  # fmt: skip
    if "fan_speed_m_s" in params:
        from sim.disturbances import FanTable

        az = math.radians(float(params.get("fan_direction_deg", FAN_DEFAULTS["fan_direction_deg"])))
        fan = FanTable(shape="step", direction=(math.cos(az), math.sin(az), 0.0),
                       speed_m_s=float(params["fan_speed_m_s"]),
                       start_s=float(params.get("fan_start_s", FAN_DEFAULTS["fan_start_s"])))  # fmt: skip
        update["fan"] = [*dist.fan, fan]
    if "dryden_m_s" in params:
        from sim.disturbances import DrydenTable

        d = dist.dryden or DrydenTable(wind_speed_20ft_m_s=0.0)
        update["dryden"] = d.model_copy(update={"wind_speed_20ft_m_s": float(params["dryden_m_s"])})
    if update:
        plant.disturbances = dist.model_copy(update=update)
    if "rotor_lag_s" in params:
        v = plant.vehicle
        plant.vehicle = dataclasses.replace(v, actuator=dataclasses.replace(
            v.actuator, time_constant_s=float(params["rotor_lag_s"])))  # fmt: skip
    believed = None
    if "mass_error" in params or "inertia_error" in params:
        v = plant.vehicle
        em, ei = float(params.get("mass_error", 0.0)), float(params.get("inertia_error", 0.0))
        believed = dataclasses.replace(v, mass_kg=v.mass_kg * (1.0 + em),
                                       inertia_kg_m2=tuple(i * (1.0 + ei) for i in v.inertia_kg_m2))  # fmt: skip
    cfg = resolve_controller_config(scenario, params.get("controller"), params.get("r"))
    if gains:
        cfg = parse_controller_config(gains, base=cfg, path="gains")
    return scenario, cfg, believed


#: Columns that depend on the machine, not the flight (left out when two runs are compared).
WALL_COLUMNS = ("wall_s", "worker")


def fly(c: Campaign, params: dict, gains: dict | None = None) -> dict:
    """One flight's row: its parameters, the outcome, the verdict's and the metrics' figures. A
    flight that raises is a row too (``outcome`` says why, the figures are null). ``gains``: a
    controller file's data over the scenario's controller."""
    from hil.build import PreflightRefused
    from hil.runner import run_flight

    row: dict = {"campaign": c.name, **params, "outcome": "", "flight_ok": False,
                 "controller": params.get("controller")}  # fmt: skip
    start = time.perf_counter()
    try:
        scenario, cfg, believed = _build(c, params, gains)
        row["controller"] = cfg.law
        row["r"] = cfg.ftfosmc.r if cfg.law == "ftfosmc" else None
        res = run_flight(scenario, estimator=params.get("estimator", "truth"), sensors=params.get("sensors"),
                         controller_config=cfg, controller_vehicle=believed)  # fmt: skip
        m = res.metrics()
        v = m["verdict"]
        row["flight_ok"] = bool(m["flight_ok"])
        row["outcome"] = "ok" if m["flight_ok"] else "failed: " + "; ".join(v.get("reasons", []))
        row["rmse_m"] = float(v.get("position_rmse_m", math.nan))
        row["max_error_m"] = float(v.get("position_max_error_m", math.nan))
        row["tilt_max_deg"] = float(v.get("tilt_max_deg", math.nan))
        for ax in ("x", "y", "z"):
            a = m.get("axes", {}).get(ax, {})
            row[f"rmse_{ax}_m"] = float(a.get("rmse", math.nan))
            settle = [s for s in a.get("settling_time_s", []) if s is not None]
            row[f"settling_{ax}_s"] = float(max(settle)) if settle else None
        effort = m.get("control_effort", {})
        row["effort_moments"] = float(sum(effort.get(k, 0.0) for k in ("roll", "pitch", "yaw")))
        row["mission_s"] = float(res.duration_s)
    except PreflightRefused as exc:  # a flight the check refuses is a failed flight, with the check's reason
        row["outcome"] = f"failed: {exc}"
        row["flight_ok"] = False
    except Exception as exc:  # noqa: BLE001 - a flight that crashes is a result, not a lost campaign
        row["outcome"] = f"error: {type(exc).__name__}: {exc}"
        row["traceback"] = traceback.format_exc(limit=8)
    row["wall_s"] = time.perf_counter() - start
    row["worker"] = os.getpid()
    # Not a number (no fix, a crash): null in the table, never a NaN (NaN != NaN in any comparison).
    return {k: None if isinstance(v, float) and not math.isfinite(v) else v for k, v in row.items()}


# -- running ------------------------------------------------------------------------------
def _fly_task(campaign_path: str, params: dict, duration_s: float | None = None) -> dict:
    """What a worker runs: the campaign read from its file (workers share the file system or
    the installed package's bundled campaigns), then :func:`fly`."""
    return fly(load_campaign(campaign_path, duration_s), params)


def _done(rows_dir: Path) -> dict[str, dict]:
    out = {}
    for p in sorted(rows_dir.glob("f*.json")):
        try:
            row = json.loads(p.read_text())
        except (OSError, json.JSONDecodeError):
            continue  # a row cut short by an interruption: flown again
        out[row["id"]] = row
    return out


def _write_row(rows_dir: Path, row: dict) -> None:
    tmp = rows_dir / f".{row['id']}.json.tmp"
    tmp.write_text(json.dumps(row, default=_json_default))
    tmp.replace(rows_dir / f"{row['id']}.json")  # whole or not at all: a resume never reads half a row


def _json_default(v):
    if isinstance(v, (np.floating, np.integer)):
        return v.item()
    raise TypeError(f"{type(v).__name__} in a campaign row")


def run_campaign(c: Campaign, out: Path, *, scheduler: str | None = None, workers: int | None = None,
                 progress=None, client=None) -> dict:  # fmt: skip
    """Fly every flight of ``c`` not yet in ``out/rows`` on a Dask cluster: ``scheduler`` (an
    address, ``tcp://HOST:8786``), or ``client`` (a ``distributed.Client``), or a ``LocalCluster``
    of ``workers`` processes (default: this machine's cores), one thread each (the flights are
    CPU-bound Python and numba: threads would share one GIL). Returns the summary; writes
    ``flights.parquet``, ``summary.json``, ``summary.md`` and figures beside the rows.
    ``progress(done, total, failed)`` is called as rows come in."""
    from distributed import Client, LocalCluster, as_completed

    out.mkdir(parents=True, exist_ok=True)
    rows_dir = out / "rows"
    rows_dir.mkdir(exist_ok=True)
    (out / "campaign.toml").write_bytes(c.path.read_bytes())
    (out / "campaign.json").write_text(json.dumps({"duration_s": c.duration_s}))  # what --out checks to resume
    flights = expand(c)
    done = _done(rows_dir)
    todo = [f for f in flights if f["id"] not in done]
    cluster = own = None
    if client is None:
        if scheduler:
            client = Client(scheduler)
        else:
            n = workers or os.cpu_count() or 1
            cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None,
                                   host="127.0.0.1")  # fmt: skip
            client = Client(cluster)
        own = client
    failed = sum(1 for r in done.values() if not r.get("flight_ok"))
    try:
        futures = [client.submit(_fly_task, str(c.path), f, c.duration_s, key=f"{c.name}-{f['id']}", pure=False)
                   for f in todo]  # fmt: skip
        if progress:
            progress(len(done), len(flights), failed)
        for fut in as_completed(futures):
            row = fut.result()
            _write_row(rows_dir, row)
            done[row["id"]] = row
            failed += 0 if row.get("flight_ok") else 1
            if progress:
                progress(len(done), len(flights), failed)
    finally:
        if own is not None:
            own.close()
        if cluster is not None:
            cluster.close()
    rows = [done[f["id"]] for f in flights]
    write_table(rows, out / "flights.parquet")
    summary = summarize(c, rows)
    (out / "summary.json").write_text(json.dumps(summary, indent=1, default=_json_default))
    (out / "summary.md").write_text(summary_markdown(summary))
    figures(rows, out, [k for k in flights[0] if k != "id"] if flights else [])
    return summary


def write_table(rows: list[dict], path: Path) -> None:
    """The rows as one Parquet table (a column per key; absent values null)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    keys: list[str] = []
    for r in rows:
        keys += [k for k in r if k not in keys and k != "traceback"]
    cols = {k: [r.get(k) for r in rows] for k in keys}
    pq.write_table(pa.table(cols), path)


def read_table(path: Path) -> list[dict]:
    import pyarrow.parquet as pq

    return pq.read_table(path).to_pylist()


def _refly_command(c: Campaign, row: dict) -> str:
    duration = f" --duration {c.duration_s:g}" if c.duration_s is not None else ""
    return f"ftfosmc campaign {c.path}{duration} --fly {row['id']}"


def summarize(c: Campaign, rows: list[dict]) -> dict:
    """Per controller: flights, success rate, RMSE and settling percentiles, the worst flights
    with the command that re-flies each."""
    by: dict[str, list[dict]] = {}
    for r in rows:
        by.setdefault(str(r.get("controller") or "?"), []).append(r)
    out = {"campaign": c.name, "flights": len(rows), "controllers": {}, "paired": paired(rows)}
    for law, rs in sorted(by.items()):
        ok = [r for r in rs if r.get("flight_ok")]
        rmse = np.array([r["rmse_m"] for r in rs if _finite(r.get("rmse_m"))])
        settle = np.array([r[k] for r in rs for k in ("settling_x_s", "settling_y_s", "settling_z_s")
                           if _finite(r.get(k))])  # fmt: skip
        worst = sorted(rs, key=lambda r: (bool(r.get("flight_ok")), -(r.get("rmse_m") or 0.0)
                                          if _finite(r.get("rmse_m")) else -math.inf))[:3]  # fmt: skip
        out["controllers"][law] = {
            "flights": len(rs),
            "success_rate": len(ok) / len(rs),
            "rmse_m": _percentiles(rmse),
            "settling_s": _percentiles(settle),
            "worst": [{"id": r["id"], "outcome": r["outcome"], "rmse_m": r.get("rmse_m"),
                       "command": _refly_command(c, r)} for r in worst],  # fmt: skip
        }
    return out


def paired(rows: list[dict], resamples: int = 2000, seed: int = 0) -> dict | None:
    """The laws on the same conditions (flights equal in every parameter but the controller): per
    pair of laws, how often the first's RMSE is lower (with a 95 % Wilson interval) and the mean
    RMSE difference (with a 95 % bootstrap interval, ``resamples`` draws seeded by ``seed``); a
    failed flight counts as a loss. None when no condition was flown by two laws."""
    skip = {"id", "controller", "r", "campaign"}
    groups: dict = {}
    for r in rows:
        params = tuple(sorted((k, r[k]) for k in r if k in _PARAM_KEYS and k not in skip))
        groups.setdefault(params, {})[str(r.get("controller"))] = r
    laws = sorted({law for g in groups.values() for law in g})
    if len(laws) < 2:
        return None
    rng = np.random.default_rng(seed)
    out = {"conditions": sum(1 for g in groups.values() if len(g) > 1), "pairs": {}}
    for a, b in itertools.combinations(laws, 2):
        wins, diffs = [], []
        for g in groups.values():
            if a in g and b in g:
                ra, rb = g[a], g[b]
                ea = ra["rmse_m"] if ra.get("flight_ok") and _finite(ra.get("rmse_m")) else math.inf
                eb = rb["rmse_m"] if rb.get("flight_ok") and _finite(rb.get("rmse_m")) else math.inf
                wins.append(1.0 if ea < eb else 0.0 if ea > eb else 0.5)
                if math.isfinite(ea) and math.isfinite(eb):
                    diffs.append(ea - eb)
        n = len(wins)
        if n == 0:
            continue
        p = float(np.mean(wins))
        z = 1.959964
        centre = (p + z * z / (2 * n)) / (1 + z * z / n)
        half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
        d = np.array(diffs)
        ci = None
        if d.size:
            means = d[rng.integers(0, d.size, size=(resamples, d.size))].mean(axis=1)
            ci = [float(np.percentile(means, 2.5)), float(np.percentile(means, 97.5))]
        out["pairs"][f"{a} vs {b}"] = {"conditions": n, "first_better": p, "first_better_ci95": [centre - half,
                                       centre + half], "mean_rmse_difference_m": float(d.mean()) if d.size else None,
                                       "mean_rmse_difference_ci95_m": ci}  # fmt: skip
    return out


#: The keys of a row that are a flight's parameters (its axes).
_PARAM_KEYS = set(AxesTable.model_fields)


def _finite(v) -> bool:
    return isinstance(v, (int, float)) and math.isfinite(v)


def _percentiles(a: np.ndarray) -> dict:
    if a.size == 0:
        return {"p50": None, "p95": None, "max": None}
    return {"p50": float(np.percentile(a, 50)), "p95": float(np.percentile(a, 95)), "max": float(a.max())}


def summary_markdown(s: dict) -> str:
    def mm(v):
        return "-" if v is None else f"{1000 * v:.1f}"

    def sec(v):
        return "-" if v is None else f"{v:.2f}"

    lines = [f"# Campaign {s['campaign']}: {s['flights']} flights", "",
             "RMSE: 3D position over the mission (mm, from the truth); settling: the 2 % band, s after a leg's "
             "start (\"-\": none settled).", "",
             "| controller | flights | success | RMSE p50 | RMSE p95 | RMSE max | settling p50 | settling p95 |",
             "|---|---:|---:|---:|---:|---:|---:|---:|"]  # fmt: skip
    for law, v in s["controllers"].items():
        r, st = v["rmse_m"], v["settling_s"]
        lines.append(f"| {law} | {v['flights']} | {100 * v['success_rate']:.1f} % | {mm(r['p50'])} | {mm(r['p95'])} "
                     f"| {mm(r['max'])} | {sec(st['p50'])} | {sec(st['p95'])} |")  # fmt: skip
    pairs = (s.get("paired") or {}).get("pairs", {})
    if pairs:
        lines += ["", f"The laws on the same conditions ({s['paired']['conditions']} conditions; a failed flight "
                  "loses; 95 % intervals):", "",
                  "| pair | first better | mean RMSE difference (mm) |", "|---|---:|---:|"]  # fmt: skip
        for name, v in pairs.items():
            lo, hi = v["first_better_ci95"]
            d, ci = v["mean_rmse_difference_m"], v["mean_rmse_difference_ci95_m"]
            diff = "-" if d is None else f"{1000 * d:+.2f} [{1000 * ci[0]:+.2f}, {1000 * ci[1]:+.2f}]"
            lines.append(f"| {name} | {100 * v['first_better']:.1f} % [{100 * lo:.1f}, {100 * hi:.1f}] | {diff} |")
    lines += ["", "Worst flights (re-fly one exactly with its command):", ""]
    for law, v in s["controllers"].items():
        for w in v["worst"]:
            lines.append(f"- {law} `{w['id']}`: {w['outcome']}, RMSE {mm(w['rmse_m'])} mm — `{w['command']}`")
    return "\n".join(lines) + "\n"


def figures(rows: list[dict], out: Path, axes: list[str]) -> list[Path]:
    """RMSE per controller (a box each), and RMSE against each numeric axis of the campaign."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written = []
    laws = sorted({str(r.get("controller")) for r in rows})
    data = [[1000 * r["rmse_m"] for r in rows if str(r.get("controller")) == law and _finite(r.get("rmse_m"))]
            for law in laws]  # fmt: skip
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.boxplot([d or [math.nan] for d in data], tick_labels=laws)
    ax.set_ylabel("position RMSE (mm)")
    ax.set_title("RMSE per controller")
    fig.tight_layout()
    p = out / "rmse_by_controller.png"
    fig.savefig(p, dpi=100)
    plt.close(fig)
    written.append(p)
    varied = [k for k in axes if k not in ("controller", "estimator", "sensors")
              and len({r.get(k) for r in rows if k in r}) > 1]  # fmt: skip
    for k in varied:
        fig, ax = plt.subplots(figsize=(6, 4))
        for law in laws:
            pts = [(r[k], 1000 * r["rmse_m"]) for r in rows
                   if str(r.get("controller")) == law and _finite(r.get("rmse_m")) and _finite(r.get(k))]  # fmt: skip
            if pts:
                x, y = zip(*pts)
                ax.plot(x, y, "o", label=law, alpha=0.7)
        ax.set_xlabel(k)
        ax.set_ylabel("position RMSE (mm)")
        ax.legend()
        fig.tight_layout()
        p = out / f"rmse_vs_{k}.png"
        fig.savefig(p, dpi=100)
        plt.close(fig)
        written.append(p)
    return written
