"""Every command's outputs go to a new run folder: a run never overwrites another."""

from __future__ import annotations

import json
import os

from hil.cli import main as cli


def test_two_runs_of_a_command_never_share_a_folder_and_latest_names_the_last(tmp_path, monkeypatch):
    monkeypatch.setenv("FTFOSMC_RUNS_DIR", str(tmp_path / "runs"))
    argv = ["simulate", "--scenario", "hover", "--duration", "3", "--estimator", "truth", "--no-rrd"]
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
    cli(["compare", "--scenario", "hover", "--duration", "4", "--no-rrd", "--estimator", "eskf", "--out",
         str(tmp_path / "eskf")])  # fmt: skip
    assert "controllers fed the eskf estimate from the rtk sensors (not the paper's" in \
        (tmp_path / "eskf" / "table.md").read_text()  # fmt: skip
