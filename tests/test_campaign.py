"""Campaigns on Dask: the same rows on a real two-worker cluster as on the local one, no flight lost
to a killed worker, a crash or a failure a row that says why, an interrupted campaign resumed."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from firmware_link.files import ConfigError
from hil.campaign import WALL_COLUMNS, expand, load_campaign, read_table, run_campaign

pytest.importorskip("distributed")

TINY = """\
name = "tiny"
scenario = "paper-2"
duration_s = 4.0
[axes]
controller = ["ftfosmc", "bsmc"]
seed = [1, 2]
disturbance_scale = [0.5, 1.5]
"""


def _write(tmp_path: Path, text: str, name: str = "c.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def _comparable(rows: list[dict]) -> dict:
    return {r["id"]: {k: v for k, v in r.items() if k not in WALL_COLUMNS} for r in rows}


def test_a_grid_is_every_combination_and_a_random_sample_is_reproducible(tmp_path):
    grid = expand(load_campaign(_write(tmp_path, TINY)))
    assert len(grid) == 8 and len({(f["controller"], f["seed"], f["disturbance_scale"]) for f in grid}) == 8
    rand = TINY.replace("[axes]", '[sample]\nmode = "random"\ncount = 50\nseed = 4\n[axes]')
    rand = rand.replace("disturbance_scale = [0.5, 1.5]", "disturbance_scale = {min = 0.5, max = 1.5}")
    a = expand(load_campaign(_write(tmp_path, rand, "r.toml")))
    b = expand(load_campaign(_write(tmp_path, rand, "r2.toml")))
    assert a == b and len(a) == 50
    scales = [f["disturbance_scale"] for f in a]
    assert 0.5 <= min(scales) and max(scales) <= 1.5 and len(set(scales)) == 50
    other = expand(load_campaign(_write(tmp_path, rand.replace("seed = 4", "seed = 5"), "r3.toml")))
    assert other != a
    # Crossed: each draw flown by every law, on the same conditions.
    crossed = expand(load_campaign(_write(tmp_path, rand.replace("seed = 4", 'seed = 4\ncross = ["controller"]'),
                                          "x.toml")))  # fmt: skip
    assert len(crossed) == 100
    for f, g in zip(crossed[0::2], crossed[1::2]):
        assert {f["controller"], g["controller"]} == {"ftfosmc", "bsmc"}
        assert {k: v for k, v in f.items() if k not in ("id", "controller")} == \
            {k: v for k, v in g.items() if k not in ("id", "controller")}  # fmt: skip
    with pytest.raises(ConfigError, match=r"campaign.axes.disturbance_scale: a range needs \[sample\] mode"):
        expand(load_campaign(_write(tmp_path, TINY.replace("[0.5, 1.5]", "{min = 0.5, max = 1.5}"), "g.toml")))
    with pytest.raises(ConfigError, match="campaign.axes.disturbance_scael: unknown key; did you mean"):
        load_campaign(_write(tmp_path, TINY.replace("disturbance_scale", "disturbance_scael"), "t.toml"))


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _dask(what: str, *args: str) -> subprocess.Popen:
    """``dask scheduler`` / ``dask worker`` (the same programs, run by this interpreter)."""
    return subprocess.Popen([sys.executable, "-m", f"distributed.cli.dask_{what}", *args], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True)  # fmt: skip


@pytest.mark.flight
def test_a_real_cluster_gives_the_local_rows_and_a_killed_worker_loses_no_flight(tmp_path):
    """``dask scheduler`` and two ``dask worker`` processes on 127.0.0.1 against the local default:
    bit-for-bit the same rows (the machine's columns aside); one worker is SIGKILLed while the
    campaign runs, and every flight still comes back."""
    from distributed import Client

    c = load_campaign(_write(tmp_path, TINY))
    local = run_campaign(c, tmp_path / "local", workers=2)
    assert local["flights"] == 8
    port = _free_port()
    addr = f"tcp://127.0.0.1:{port}"
    procs = [_dask("scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard")]
    try:
        workers = [_dask("worker", addr, "--nthreads", "1", "--nworkers", "1", "--no-dashboard",
                         "--host", "127.0.0.1") for _ in range(2)]  # fmt: skip
        procs += workers
        client = Client(addr, timeout=60)
        client.wait_for_workers(2, timeout=60)
        killed = []

        def progress(done, total, failed):
            if done >= 2 and not killed:  # mid-campaign: flights on both workers, most still to fly
                os.killpg(workers[0].pid, signal.SIGKILL)
                killed.append(time.monotonic())

        remote = run_campaign(c, tmp_path / "remote", client=client, progress=progress)
        client.close()
    finally:
        for p in procs:
            try:
                os.killpg(p.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            p.wait(timeout=30)
    assert killed and remote["flights"] == 8
    a = read_table(tmp_path / "local" / "flights.parquet")
    b = read_table(tmp_path / "remote" / "flights.parquet")
    assert len(a) == len(b) == 8 and all(r["flight_ok"] for r in a)
    assert _comparable(a) == _comparable(b)
    # The metrics say the flights differ: the disturbance's scale and the law show in the RMSE.
    rm = {(r["controller"], r["disturbance_scale"], r["seed"]): r["rmse_m"] for r in a}
    assert rm[("bsmc", 1.5, 1)] > rm[("bsmc", 0.5, 1)] > rm[("ftfosmc", 0.5, 1)] > 0.0
    # Paired on the same conditions (seed, scale): FTFOSMC's RMSE lower on all four.
    pair = local["paired"]["pairs"]["bsmc vs ftfosmc"]
    assert local["paired"]["conditions"] == 4 and pair["conditions"] == 4 and pair["first_better"] == 0.0
    lo, hi = pair["mean_rmse_difference_ci95_m"]
    assert 0.0 < lo <= pair["mean_rmse_difference_m"] <= hi


@pytest.mark.flight
def test_a_crash_and_a_failure_are_rows_and_an_interrupted_campaign_resumes(tmp_path):
    """A flight that raises (an unknown sensor profile) is a row with its error; one blown away by
    a fan too strong for the vehicle is a failed row with the verdict's reason; rows already
    written are kept, not flown again; the table, the summary and the figures are written."""
    from distributed import Client, LocalCluster

    text = TINY.replace('controller = ["ftfosmc", "bsmc"]\nseed = [1, 2]\ndisturbance_scale = [0.5, 1.5]',
                        'estimator = ["eskf"]\nsensors = ["rtk", "no-such-profile"]\nfan_speed_m_s = [0.0, 25.0]')
    c = load_campaign(_write(tmp_path, text.replace("duration_s = 4.0", "duration_s = 8.0")))
    flights = expand(c)
    assert len(flights) == 4
    out = tmp_path / "out"
    (out / "rows").mkdir(parents=True)
    planted = {**flights[0], "campaign": "tiny", "outcome": "ok", "flight_ok": True, "rmse_m": 0.123,
               "controller": "ftfosmc", "resumed": True}  # fmt: skip
    (out / "rows" / f"{flights[0]['id']}.json").write_text(json.dumps(planted))
    (out / "rows" / f"{flights[1]['id']}.json").write_text('{"id": "f00')  # cut short by the interruption
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None) as cluster:
        with Client(cluster) as client:
            summary = run_campaign(c, out, client=client)
    rows = {r["id"]: r for r in read_table(out / "flights.parquet")}
    assert summary["flights"] == 4 and len(rows) == 4
    assert rows["f0000"]["resumed"] is True and rows["f0000"]["rmse_m"] == 0.123  # kept, not re-flown
    assert rows["f0001"].get("resumed") is None and rows["f0001"]["flight_ok"] is False  # the cut row flown again
    by = {(r["sensors"], r["fan_speed_m_s"]): r for r in rows.values()}
    for fan in (0.0, 25.0):
        crash = by[("no-such-profile", fan)]
        assert crash["outcome"].startswith("error: ConfigError") and "no-such-profile" in crash["outcome"]
        assert crash["rmse_m"] is None
    blown = by[("rtk", 25.0)]
    assert blown["flight_ok"] is False and blown["outcome"].startswith("failed: ")
    # refused before it flew: 25 m/s of air is 36 m/s² of drag against the 6.9 that 35° of tilt gives
    assert "pre-flight check refused the flight: horizontal demand" in blown["outcome"]
    md = (out / "summary.md").read_text()
    assert "| ftfosmc | 4 | 25.0 % |" in md and "--fly f0" in md
    assert (out / "rmse_by_controller.png").stat().st_size > 1000 and (out / "rmse_vs_fan_speed_m_s.png").exists()
    assert json.loads((out / "summary.json").read_text())["controllers"]["ftfosmc"]["success_rate"] == 0.25


@pytest.mark.flight
def test_the_campaign_command_flies_one_flight_again_exactly(tmp_path, capsys):
    from hil.cli import main

    spec = _write(tmp_path, TINY.replace('controller = ["ftfosmc", "bsmc"]', 'controller = ["bsmc"]')
                  .replace("seed = [1, 2]", "seed = [1]"))  # two flights  # fmt: skip
    out = tmp_path / "run"
    assert main(["campaign", str(spec), "--workers", "1", "--out", str(out)]) == 0
    rows = {r["id"]: r for r in read_table(out / "flights.parquet")}
    capsys.readouterr()
    assert main(["campaign", str(spec), "--fly", "f0001"]) == 0
    again = json.loads(capsys.readouterr().out)
    assert {k: v for k, v in again.items() if k not in WALL_COLUMNS} == \
        {k: v for k, v in rows["f0001"].items() if k not in WALL_COLUMNS}  # fmt: skip
    assert main(["campaign", str(spec), "--fly", "f0099"]) == 2
