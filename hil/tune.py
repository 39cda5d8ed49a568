"""Gain tuning with Optuna: the controller's gains searched against a campaign statistic.

A tuning file (``ftfosmc tune SPEC.toml``) names a scenario, the training conditions and the
held-out ones (each a campaign's ``[axes]``: seeds, fans, disturbances, ...), the search space
(controller-file fields, ``"ftfosmc.delta2" = {min = .., max = ..}``) and the objective. Every
trial is one controller; its flights are the training conditions, flown on the Dask cluster the
campaigns use (:mod:`hil.campaign`), and its value is the objective over them: a percentile (or
the mean, or the largest) of the 3D position RMSE, a failed flight counted as ``failed_rmse_m``,
plus ``effort_weight`` times the mean moment effort. Trial 0 is the starting controller (the
scenario's, Table 2 for FTFOSMC), so the study says how much the search gained over it; the
sampler is TPE (seeded: the same file, the same trials), and a trial whose running mean RMSE is
worse than the median of the earlier trials at the same number of flights is pruned (Optuna's
median pruner, on the partial campaign). The study lives in ``study.db`` (Optuna's SQLite
storage): a stopped tuning run resumes.

At the end the best controller is written as a controller file (``gains.toml``, every field: it
flies with ``--gains``), and both it and the starting controller are flown on the held-out
conditions, which the search never saw (``tune.json``, ``tune.md``).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from pathlib import Path
from typing import Annotated

import numpy as np
from pydantic import Field

from firmware_link.files import ConfigError, bundled_path, dump_toml, load_toml
from firmware_link.schema import Boolean, Integer, Schema, String, choice, number, validate
from hil.campaign import AxesTable, Campaign, CampaignFile, RangeTable, expand, fly

TUNE_DIR = Path(__file__).parent / "tuning"


class SearchRange(RangeTable):
    """One gain's range; ``log``: sampled on a log scale (for gains over decades)."""

    log: Boolean = False


class TuneFile(Schema):
    """A tuning file."""

    name: String
    scenario: String = "paper-2"
    duration_s: number(gt=0.0) | None = None
    model: choice("paper", "rigid-body") | None = None
    vehicle: String | None = None  # a bundled vehicle or a TOML path (beside the file); default: the scenario's
    rate_hz: number(gt=0.0) | None = None  # the loop's rate; default: the scenario's
    controller: choice("ftfosmc", "fosmc", "bsmc") = "ftfosmc"
    trials: Annotated[Integer, Field(ge=1)] = 20
    seed: Annotated[Integer, Field(ge=0)] = 0
    objective: choice("rmse_p95", "rmse_mean", "rmse_max") = "rmse_p95"
    failed_rmse_m: number(gt=0.0) = 1.0
    effort_weight: number(ge=0.0) = 0.0
    search: dict[str, SearchRange]
    train: AxesTable
    test: AxesTable


@dataclasses.dataclass(frozen=True)
class Tuning:
    spec: TuneFile
    path: Path

    def campaign(self, which: str) -> Campaign:
        """The training or the held-out conditions as a campaign (a grid of the axes' lists)."""
        s = self.spec
        axes = getattr(s, which).model_copy(update={"controller": [s.controller]})
        spec = CampaignFile(name=f"{s.name}-{which}", scenario=s.scenario, duration_s=s.duration_s, model=s.model,
                            vehicle=s.vehicle, rate_hz=s.rate_hz, axes=axes)  # fmt: skip
        return Campaign(spec, self.path)


def for_vehicle(name_or_path: str | Path, vehicle: str, out: Path) -> Path:
    """The tuning file ``name_or_path`` for ``vehicle`` (a TOML path): written into ``out`` with
    the vehicle's absolute path and, where its conditions name no disturbance scale, the paper
    disturbance scaled to the share of it the pre-flight check accepts for this vehicle
    (:func:`hil.airframe_trials.checked`). A check that accepts none of it is a ConfigError."""
    import math

    from hil.airframe_trials import checked
    from hil.scenario_file import load_scenario

    path = bundled_path(name_or_path, TUNE_DIR, "tuning file")
    data = load_toml(path)
    vehicle_path = str(Path(vehicle).resolve()) if vehicle.endswith(".toml") else vehicle
    data["vehicle"] = vehicle_path
    scenario = data.get("scenario", "paper-2")
    if scenario.endswith(".toml"):
        scenario = str((path.parent / scenario).resolve())
        data["scenario"] = scenario
    sc = load_scenario(scenario, duration_s=data.get("duration_s"), vehicle=vehicle_path)
    if data.get("rate_hz"):
        sc.plant.rate_hz = float(data["rate_hz"])
    report, share = checked(sc)
    if share == 0.0:
        raise ConfigError(f"tune --vehicle: the pre-flight check refuses {vehicle} on {scenario}: "
                          + "; ".join(report.reasons()))  # fmt: skip
    if math.isfinite(share) and share < 1.0:
        for which in ("train", "test"):
            data.setdefault(which, {}).setdefault("disturbance_scale", [share])
    out.mkdir(parents=True, exist_ok=True)
    target = out / "tune.toml"
    target.write_text(dump_toml(data, f"{path.name} for the vehicle {vehicle} (ftfosmc tune --vehicle)"))
    return target


def load_tuning(name_or_path: str | Path) -> Tuning:
    path = bundled_path(name_or_path, TUNE_DIR, "tuning file")
    t = Tuning(validate(TuneFile, load_toml(path), "tune"), path.resolve())
    from firmware_link.controller_file import parse_controller_config

    if not t.spec.search:
        raise ConfigError("tune.search: no gain to search")
    for key, rng in t.spec.search.items():  # each searched name a controller field, its ends in its range
        for end in (rng.min, rng.max):
            parse_controller_config(_gains({key: end}), path="tune.search")
    return t


def _gains(values: dict[str, float]) -> dict:
    """``{"ftfosmc.delta2": 16.3, "max_tilt_deg": 30}`` as a controller file's data."""
    out: dict = {}
    for key, v in values.items():
        table, _, field = key.rpartition(".")
        (out.setdefault(table, {}) if table else out)[field] = float(v)
    return out


def objective(spec: TuneFile, rows: list[dict]) -> float:
    """The statistic a trial is judged by (lower is better)."""
    rmse = np.array([r["rmse_m"] if r.get("flight_ok") and r.get("rmse_m") is not None else spec.failed_rmse_m
                     for r in rows])  # fmt: skip
    if spec.objective == "rmse_p95":
        value = float(np.percentile(rmse, 95))
    elif spec.objective == "rmse_mean":
        value = float(rmse.mean())
    else:
        value = float(rmse.max())
    if spec.effort_weight:
        value += spec.effort_weight * float(np.mean([r.get("effort_moments") or 0.0 for r in rows]))
    return value


def _tune_task(tune_path: str, which: str, params: dict, gains: dict) -> dict:
    t = load_tuning(tune_path)
    return fly(t.campaign(which), params, gains)


def _fly_all(client, t: Tuning, which: str, gains: dict, report=None) -> list[dict]:
    """Every flight of one set with ``gains``; ``report(rows so far)`` after each (it may raise to
    stop: the rest are cancelled)."""
    from distributed import as_completed

    flights = expand(t.campaign(which))
    futures = [client.submit(_tune_task, str(t.path), which, f, gains, pure=False) for f in flights]
    rows: list[dict] = []
    try:
        for fut in as_completed(futures):
            rows.append(fut.result())
            if report:
                report(rows)
    except BaseException:
        for f in futures:
            f.cancel()
        raise
    return sorted(rows, key=lambda r: r["id"])


def run_tuning(t: Tuning, out: Path, *, trials: int | None = None, scheduler: str | None = None,
               workers: int | None = None, client=None, progress=None) -> dict:  # fmt: skip
    """The study (resumed from ``out/study.db`` if there), the best gains written as a controller
    file, and the held-out evaluation of it against the starting controller."""
    import optuna
    from distributed import Client, LocalCluster

    from firmware_link.controller_file import config_summary, parse_controller_config
    from hil.build import resolve_controller_config
    from hil.scenario_file import load_scenario

    out.mkdir(parents=True, exist_ok=True)
    if t.path != (out / "tune.toml").resolve():
        (out / "tune.toml").write_bytes(t.path.read_bytes())
    s = t.spec
    name = s.scenario if not s.scenario.endswith(".toml") else t.path.parent / s.scenario
    base = resolve_controller_config(load_scenario(name), s.controller)
    start = {}
    for key in s.search:
        table, _, field = key.rpartition(".")
        start[key] = getattr(getattr(base, table), field) if table else getattr(base, field)
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = optuna.create_study(study_name=s.name, storage=f"sqlite:///{out / 'study.db'}", load_if_exists=True,
                                direction="minimize", sampler=optuna.samplers.TPESampler(seed=s.seed),
                                pruner=optuna.pruners.MedianPruner(n_startup_trials=3, n_warmup_steps=1))  # fmt: skip
    if not study.trials:
        study.enqueue_trial(start)  # trial 0: the starting controller
    cluster = own = None
    if client is None:
        if scheduler:
            client = Client(scheduler)
        else:
            cluster = LocalCluster(n_workers=workers or os.cpu_count() or 1, threads_per_worker=1, processes=True,
                                   dashboard_address=None, host="127.0.0.1")  # fmt: skip
            client = Client(cluster)
        own = client
    total = trials or s.trials

    def run_trial(trial) -> float:
        values = {k: trial.suggest_float(k, r.min, r.max, log=r.log) for k, r in s.search.items()}

        def report(rows):
            step = len(rows)
            trial.report(objective(s, rows), step)
            if step < len(expand(t.campaign("train"))) and trial.should_prune():
                raise optuna.TrialPruned()

        rows = _fly_all(client, t, "train", _gains(values), report)
        trial.set_user_attr("failed", sum(1 for r in rows if not r.get("flight_ok")))
        if progress:
            progress(trial.number + 1, total)
        return objective(s, rows)

    try:
        done = sum(1 for tr in study.trials if tr.state.is_finished())
        if done < total:
            study.optimize(run_trial, n_trials=total - done)
        best = study.best_trial
        baseline = next(tr for tr in study.trials if tr.number == 0)
        tuned_gains = _gains(best.params)
        cfg = parse_controller_config(tuned_gains, base=base, path="tune")
        failed = best.user_attrs.get("failed", 0)
        gains_file = out / "gains.toml"
        held_base = _fly_all(client, t, "test", _gains(start))
        held_best = _fly_all(client, t, "test", tuned_gains)
        # Held out: the tuned controller must fly every held-out flight the starting one flew, and
        # be no worse there — else it learned its training conditions, not the vehicle.
        lost = sum(1 for a, b in zip(held_base, held_best) if a.get("flight_ok") and not b.get("flight_ok"))
        worse = objective(s, held_best) > objective(s, held_base)
        if failed or lost or worse:  # no controller file to fly
            gains_file.unlink(missing_ok=True)
        else:
            write_gains(cfg, gains_file, f"tuned by ftfosmc tune {t.path.name}, trial {best.number}")
    finally:
        if own is not None:
            own.close()
        if cluster is not None:
            cluster.close()
    trials_out = [{"number": tr.number, "state": tr.state.name, "value": tr.value, "params": tr.params}
                  for tr in study.trials]  # fmt: skip
    result = {
        "name": s.name, "objective": s.objective, "trials": len(study.trials),
        "pruned": sum(1 for tr in study.trials if tr.state.name == "PRUNED"),
        "start": {"params": start, "train": baseline.value, "test": objective(s, held_base)},
        "best": {"trial": best.number, "params": best.params, "train": best.value, "test": objective(s, held_best)},
        "gains_file": str(gains_file) if gains_file.exists() else None, "flew": not failed,
        "best_failed_flights": failed, "held_out_lost": lost, "held_out_worse": worse, "vehicle": s.vehicle,
        "controller": config_summary(cfg), "history": trials_out,
    }  # fmt: skip
    (out / "tune.json").write_text(json.dumps(result, indent=1, default=str))
    (out / "tune.md").write_text(tune_markdown(result))
    return result


def tune_markdown(r: dict) -> str:
    def mm(v):
        return "-" if v is None or not math.isfinite(v) else f"{1000 * v:.2f}"

    lines = [f"# Tuning {r['name']}", "",
             f"{r['trials']} trials ({r['pruned']} pruned), objective `{r['objective']}` of the position RMSE (mm; "
             "a failed flight counts as `failed_rmse_m`).", "",
             "| controller | training conditions | held-out conditions |", "|---|---:|---:|",
             f"| starting (trial 0) | {mm(r['start']['train'])} | {mm(r['start']['test'])} |",
             f"| tuned (trial {r['best']['trial']}) | {mm(r['best']['train'])} | {mm(r['best']['test'])} |", "",
             "| gain | starting | tuned |", "|---|---:|---:|"]  # fmt: skip
    for k, v in r["best"]["params"].items():
        lines.append(f"| `{k}` | {r['start']['params'][k]:.4g} | {v:.4g} |")
    if not r.get("flew", True):
        lines += ["", f"Nothing flew: the best trial failed {r['best_failed_flights']} of its training flights, "
                      "so no controller file was written (the vehicle, the search space or the conditions "
                      "need a change first)."]
    elif r.get("held_out_lost") or r.get("held_out_worse"):
        lines += ["", f"Not kept: on the held-out conditions the tuned controller lost {r['held_out_lost']} flight(s) "
                      "the starting one flew" + (" and was worse" if r["held_out_worse"] else "")
                  + ", so no controller file was written (it fitted its training conditions, not the vehicle)."]
    else:
        vehicle = f"--vehicle {r['vehicle']} " if r.get("vehicle") else ""
        lines += ["", f"Fly it: `ftfosmc simulate {vehicle}--gains {r['gains_file']}` (it holds for the conditions "
                      "it was tuned and checked on, above)."]
    return "\n".join(lines) + "\n"


def write_gains(cfg, path: Path, comment: str) -> None:
    """A controller file with every field of ``cfg`` (what ``--gains`` reads back)."""
    from firmware_link.controller_file import config_summary

    path.write_text(dump_toml(config_summary(cfg), comment))
