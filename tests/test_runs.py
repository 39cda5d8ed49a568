"""Every command's outputs go to a new run folder: a run never overwrites another."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from hil.cli import main as cli

pytestmark = pytest.mark.flight


def test_two_runs_of_a_command_never_share_a_folder_and_latest_names_the_last(tmp_path, monkeypatch):
    monkeypatch.setenv("FTFOSMC_RUNS_DIR", str(tmp_path / "runs"))
    argv = ["simulate", "--no-figures", "--scenario", "hover", "--duration", "3", "--estimator", "truth", "--no-rrd"]
    assert cli(argv) == 0
    assert cli(argv + ["--r", "0.34"]) == 0
    runs = sorted(p for p in (tmp_path / "runs").iterdir() if not p.is_symlink())
    assert len(runs) == 2 and all(p.name.startswith("simulate-hover-20") for p in runs)
    r = [json.loads((p / "metrics.json").read_text())["controller"] for p in runs]
    assert r == ["ftfosmc", "ftfosmc(r=0.34)"]  # each folder holds its own run
    latest = tmp_path / "runs" / "latest"
    if latest.is_symlink():
        assert os.readlink(latest) == runs[1].name
    out = tmp_path / "mine"
    assert cli(argv + ["--out", str(out)]) == 0 and (out / "metrics.json").exists()
    assert len([p for p in (tmp_path / "runs").iterdir() if not p.is_symlink()]) == 2  # --out is not a run folder


def test_compare_flies_the_papers_conditions_by_default_and_its_table_says_so(tmp_path):
    """``compare`` with no estimator flag is truth-fed (the paper's table) and its table names the
    conditions and units; a reference without legs (a circle) gets no leg columns."""
    for scenario, legs in (("hover", True), ("circle", False)):
        out = tmp_path / scenario
        cli(["compare", "--scenario", scenario, "--duration", "4", "--no-rrd", "--out", str(out)])
        table = (out / "table.md").read_text()
        metrics = json.loads((out / "metrics.json").read_text())
        assert [m["estimator"] for m in metrics] == ["truth"] * 3
        assert "controllers fed the true state (the paper's conditions" in table
        assert "Errors in m (x, y, z) and rad" in table and "N²·s" in table
        assert ("settling (s) per leg" in table) == legs
        assert all(any(a["settling_time_s"] for a in m["axes"].values()) == legs for m in metrics)
    from hil.reports import conditions

    eskf = {**metrics[0], "estimator": "eskf", "sensors": "rtk"}  # what an --estimator eskf run's metrics say
    assert "controllers fed the eskf estimate from the rtk sensors (not the paper's" in conditions(eskf)


def test_the_readmes_tour_runs_from_an_empty_folder_and_writes_what_it_names(tmp_path, monkeypatch):
    """Every command of the README's tour, run as the README gives it (shortened with --duration) from
    an empty folder: each succeeds, and every file the tour names is there afterwards."""
    import re
    import shlex

    readme = (Path(__file__).resolve().parent.parent / "README.md").read_text()
    tour = readme.split("## A five-minute tour", 1)[1].split("```bash", 1)[1].split("```", 1)[0]
    commands = [shlex.split(line.split("#", 1)[0]) for line in tour.strip().splitlines()]
    assert [c[:2] for c in commands] == [["ftfosmc", "sitl"], ["rerun", "runs/latest/metrics.rrd"],
                                         ["ftfosmc", "compare"], ["ftfosmc", "simulate"],
                                         ["ftfosmc", "campaign"]]  # fmt: skip
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("FTFOSMC_RUNS_DIR")  # the README's runs/ in the (empty) working folder
    for argv in commands:
        if argv[0] == "rerun":  # the viewer: the file it opens must be there
            assert (tmp_path / argv[1]).is_file()
            continue
        assert cli(argv[1:] + ["--duration", "4"]) == 0, argv
        latest = tmp_path / "runs" / "latest"
        names = {"sitl": ("metrics.json", "metrics.tlog", "metrics.rrd"),
                 "compare": ("table.md", "metrics.json", "paper-2-positions.png"),
                 "simulate": ("metrics.json", "metrics.rrd", "fan-gust-positions.png"),
                 "campaign": ("flights.parquet", "summary.md", "rmse_by_controller.png")}[argv[1]]  # fmt: skip
        folder = max((p for p in (tmp_path / "runs").iterdir() if p.name.startswith(argv[1])), key=lambda p: p.name)
        assert all((folder / n).is_file() for n in names), (argv, sorted(q.name for q in folder.iterdir()))
        if latest.is_symlink():
            assert latest.resolve() == folder.resolve()
    for claim in re.findall(r"`(runs/[^`]+)`", readme):
        assert claim.startswith("runs/latest") or "<" in claim, claim  # only paths the tour makes
