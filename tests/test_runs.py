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
