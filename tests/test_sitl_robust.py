"""Issue 11 over MAVLink: the plant in its own process, the companion here or as ``ftfosmc fly``."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from hil.scenario_file import SCENARIO_DIR, load_scenario
from hil.sitl import _wait_ready, endpoints, plant_command, run_sitl

pytestmark = pytest.mark.flight


def _rmse(m):
    return np.array([m["axes"][a]["rmse"] for a in "xyz"])


def test_sitl_flies_the_compact_airframe_at_250_hz():
    """The plant process is given the vehicle too (``--vehicle``): 5 ms rotor lag at a 4 ms step,
    which the plant used to refuse. Every leg settled: the bandwidth rule slowed the loop, so the
    disturbance observer is on (measured 11.8/12.3/12.8 mm)."""
    sc = load_scenario("paper-2", vehicle="compact")
    sc.plant.rate_hz = 250.0
    m, _ = run_sitl(sc, "paper-2", rate=250.0, vehicle="compact")
    assert m["flight_ok"], m["verdict"]["reasons"]
    assert np.all(_rmse(m) < 0.025)
    assert all(all(m["axes"][a]["settled"]) for a in "xyz"), {a: m["axes"][a]["settled"] for a in "xyz"}
    assert m["bandwidth"]["rotor_time_constant_s"] == 0.005
    w_att = 12.0 * m["bandwidth"]["attitude_speedup"]
    assert 0.0 < m["bandwidth"]["disturbance_observer_hz"] == pytest.approx(w_att / (2 * math.pi * 5.0))


def test_sitl_with_px4_simulator_timing(tmp_path):
    """PX4's simulators' timing on the plant side (the previous step's state out, the answer one
    step late); the companion is told of the two-step delay."""
    text = (SCENARIO_DIR / "paper-2.toml").read_text().replace('rate_hz = 1000.0', 'rate_hz = 250.0\ntiming = "px4"')
    path = tmp_path / "px4.toml"
    path.write_text(text)
    sc = load_scenario(path, duration_s=30.0)
    assert sc.plant.timing == "px4"
    m, _ = run_sitl(sc, str(path), duration=30.0)
    assert m["flight_ok"], m["verdict"]["reasons"]
    assert np.all(_rmse(m) < 0.03)
    assert m["controller_config"]["loop_delay_s"] == pytest.approx(2 / 250.0)


def test_fly_without_rate_adopts_a_250_hz_board_and_reports_a_verdict(tmp_path):
    """``ftfosmc fly`` configured for the scenario's 1 kHz against a board streaming at 250 Hz:
    it measures the rate before arming, adopts it, flies, and its JSON carries the metrics and
    the verdict, judged on the board's truth message when the board sends one."""
    listen, connect = endpoints("udp")
    report = tmp_path / "plant.json"
    cmd = plant_command("hover", listen, report, model=None, duration=8.0, rate=250.0, profile="board",
                        realtime=False, noise=None, extra=["--truth-hz", "50"])  # fmt: skip
    plant = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        _wait_ready(plant)
        out = tmp_path / "fly.json"
        fly = subprocess.run([sys.executable, "-m", "hil.cli", "fly", "--connect", connect, "--scenario", "hover",
                              "--duration", "8", "--lockstep", "--json", str(out), "--no-rrd"],
                             capture_output=True, text=True, timeout=300)  # fmt: skip
        plant.wait(60)
    finally:
        if plant.poll() is None:
            plant.kill()
    assert fly.returncode == 0, fly.stderr[-2000:]
    r = json.loads(out.read_text())
    assert r["flight_ok"] and r["rate_hz"] == 250.0
    assert [f["reason"] for f in r["failsafes"]] == ["rate_adopted"]
    assert r["verdict"]["source"].startswith("truth")
    assert r["metrics"]["axes"]["z"]["rmse"] < 0.05
    assert json.loads(report.read_text())["outcome"] == "disarmed"
