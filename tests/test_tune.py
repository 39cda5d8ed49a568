"""Gain tuning: a 20-trial Optuna study improves on Table 2 on its training conditions, writes a
controller file that ``simulate --gains`` flies, evaluates both on held-out conditions, resumes."""

from __future__ import annotations

import json
import tomllib

import pytest

from firmware_link.files import ConfigError

pytest.importorskip("optuna")
pytest.importorskip("distributed")

pytestmark = pytest.mark.flight


SPEC = """\
name = "t"
scenario = "hover"
duration_s = 4.0
controller = "ftfosmc"
trials = 20
seed = 3
objective = "rmse_mean"
[search]
"ftfosmc.gamma" = { min = 4.0, max = 40.0 }
"ftfosmc.delta2" = { min = 5.0, max = 60.0 }
[train]
fan_speed_m_s = [5.0]
fan_start_s = [2.0]
[test]
fan_speed_m_s = [4.0]
fan_start_s = [2.5]
"""


def test_a_twenty_trial_study_beats_table_2_and_writes_a_gains_file_that_flies(tmp_path):
    from distributed import Client, LocalCluster

    from hil.cli import main
    from hil.tune import load_tuning, run_tuning

    spec = tmp_path / "t.toml"
    spec.write_text(SPEC)
    t = load_tuning(spec)
    out = tmp_path / "run"
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None) as cluster:
        with Client(cluster) as client:
            r = run_tuning(t, out, client=client)
            assert r["trials"] == 20
            assert r["start"]["params"] == {"ftfosmc.gamma": 12.0, "ftfosmc.delta2": 16.3}  # trial 0: Table 2
            assert r["best"]["train"] < 0.9 * r["start"]["train"], r  # a real gain on the training conditions
            assert r["best"]["test"] is not None and r["start"]["test"] is not None
            again = run_tuning(t, out, client=client)  # resumed: the study is done, nothing flown again
    assert again["trials"] == 20 and again["best"] == r["best"]
    gains = tomllib.loads((out / "gains.toml").read_text())
    assert gains["ftfosmc"]["gamma"] == pytest.approx(r["best"]["params"]["ftfosmc.gamma"])
    assert gains["law"] == "ftfosmc" and gains["ftfosmc"]["p1"] == 3.96  # every field, the rest untouched
    assert json.loads((out / "tune.json").read_text())["best"]["trial"] == r["best"]["trial"]
    assert "| tuned (trial" in (out / "tune.md").read_text()
    assert main(["simulate", "--scenario", "hover", "--duration", "4", "--estimator", "truth",
                 "--gains", str(out / "gains.toml"), "--out", str(tmp_path / "sim"), "--no-rrd",
                 "--no-figures"]) == 0  # fmt: skip
    flown = json.loads((tmp_path / "sim" / "metrics.json").read_text())
    assert flown["controller_config"]["ftfosmc"]["gamma"] == pytest.approx(r["best"]["params"]["ftfosmc.gamma"])


def test_a_search_over_a_field_the_controller_lacks_or_out_of_its_range_is_refused(tmp_path):
    from hil.tune import load_tuning

    bad = tmp_path / "b.toml"
    bad.write_text(SPEC.replace('"ftfosmc.gamma"', '"ftfosmc.gama"'))
    with pytest.raises(ConfigError, match="tune.search.ftfosmc.gama: unknown key; did you mean 'gamma'"):
        load_tuning(bad)
    bad.write_text(SPEC.replace('"ftfosmc.gamma" = { min = 4.0', '"ftfosmc.r" = { min = 0.3, max = 1.2 }\n#'))
    with pytest.raises(ConfigError, match=r"tune.search.ftfosmc.r: must be < 1.0, got 1.2"):
        load_tuning(bad)


NOTHING_FLIES = SPEC.replace("trials = 20", "trials = 2").replace("fan_speed_m_s = [5.0]", "fan_speed_m_s = [20.0]")


def test_a_study_whose_best_trial_did_not_fly_exits_non_zero_and_writes_no_controller_file(tmp_path, capsys):
    """A 20 m/s fan on the paper's vehicle (drag 22 m/s², three times what 35° of tilt gives): every
    training flight refused or failed, Table 2's too. The command says so, exits 1, writes no gains."""
    from hil.cli import main

    spec = tmp_path / "none.toml"
    spec.write_text(NOTHING_FLIES)
    out = tmp_path / "run"
    assert main(["tune", str(spec), "--out", str(out), "--workers", "1"]) == 1
    assert not (out / "gains.toml").exists()
    r = json.loads((out / "tune.json").read_text())
    assert r["flew"] is False and r["best_failed_flights"] >= 1 and r["gains_file"] is None
    assert "Nothing flew" in capsys.readouterr().out


def test_tune_for_a_generated_airframe_improves_its_held_out_square_in_seconds(tmp_path, capsys):
    """``tune airframe --vehicle FILE`` on a 0.41 kg airframe with 38 ms rotors (gen-3-0, drawn
    from the class): six trials around its derived gains, the paper's square at the share of the
    disturbance the check accepts (0.61 since the position loop is kept within 5x of the attitude
    loop's time scale; 0.41 before), ESKF-fed; held out on two other seeds at 250 Hz and 1 kHz."""
    from firmware_link.files import dump_toml
    from hil.cli import main
    from sim.airframes import airframe_tables

    table = airframe_tables(1, seed=3)[0]
    vehicle = tmp_path / "gen-3-0.toml"
    vehicle.write_text(dump_toml(table))
    out = tmp_path / "run"
    assert main(["tune", "airframe", "--vehicle", str(vehicle), "--out", str(out), "--workers", "2",
                 "--trials", "6"]) == 0  # fmt: skip
    r = json.loads((out / "tune.json").read_text())
    assert r["best"]["test"] < 0.8 * r["start"]["test"], (r["best"], r["start"])
    assert r["vehicle"] == str(vehicle.resolve()) and not r["held_out_lost"]
    spec = tomllib.loads((out / "tune.toml").read_text())
    assert spec["train"]["disturbance_scale"] == [0.61] and spec["test"]["rate_hz"] == [250.0, 1000.0]
    assert f"--vehicle {vehicle.resolve()}" in capsys.readouterr().out
    # The gains file flies its conditions on a seed neither set used.
    from hil.airframe_trials import scale_paper_disturbance, scenario_for
    from hil.runner import run_flight

    sc = scenario_for(table, "paper-2", 250.0, duration_s=30.0, folder=tmp_path)
    sc.plant.seed = 21
    scale_paper_disturbance(sc, 0.61)
    m = run_flight(sc, estimator="eskf", gains=str(out / "gains.toml")).metrics()
    assert m["flight_ok"], m["verdict"]["reasons"]
    assert m["verdict"]["position_rmse_m"] < r["start"]["test"]
