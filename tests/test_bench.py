"""Fan bench plans against the SITL plant: the fan switched through the board (relay and servo
commands, acknowledged, switched at the commanded step), every run's criteria computed, a fan
too strong for the vehicle reported as failed by the right criterion, the report files written."""

from __future__ import annotations

import json

import pytest

from firmware_link.files import ConfigError
from hil.bench import run_bench
from hil.bench_plan import MAV_CMD_DO_SET_RELAY, MAV_CMD_DO_SET_SERVO, load_bench
from hil.campaign import read_table
from hil.telemetry import rrd_series

pytestmark = pytest.mark.flight


SERVO_PLAN = """\
name = "t"
rate_hz = 250.0
hover_m = [0.0, 0.0, 1.0]
settle_s = 3.0
[safety]
geofence_m = 3.0
[fan]
position_m = [0.0, 1.5, 1.0]
max_speed_m_s = 14.0
switch = "servo"
servo = 9
[[runs]]
name = "gentle"
shape = "ramp"
speed_m_s = 2.0
rise_s = 1.0
on_s = 3.0
recovery_s = 4.0
[[runs]]
name = "steep"
speed_m_s = 7.0
on_s = 3.0
recovery_s = 4.0
[runs.criteria]
max_tilt_deg = 10.0
[[runs]]
name = "too strong"
speed_m_s = 14.0
on_s = 3.0
recovery_s = 4.0
[runs.criteria]
hard_deviation_m = 1.0
"""

RELAY_PLAN = """\
name = "r"
rate_hz = 250.0
settle_s = 3.0
[safety]
tether = true
[fan]
position_m = [1.5, 0.0, 1.0]
max_speed_m_s = 3.0
switch = "relay"
relay = 2
[[runs]]
name = "step"
on_s = 2.0
recovery_s = 3.0
"""


def _plan(tmp_path, text, name="p.toml"):
    p = tmp_path / name
    p.write_text(text)
    return load_bench(p)


def test_a_plan_flies_end_to_end_and_a_fan_too_strong_fails_by_its_criterion(tmp_path):
    """Three runs: a gentle ramp that passes; a 7 m/s step the vehicle holds (2.5 cm) but only by
    tilting past its run's 10° criterion — failed by that criterion alone; and a fan too strong for
    the vehicle (14 m/s: more than its 35° tilt limit can hold), failed by its deviation and stopped
    at the hard limit, which stops the fan and lands the vehicle (the flight failed by that, and by
    the tilt command it held at the limit against the fan: 8 % of the flight, measured)."""
    out = tmp_path / "out"
    report = run_bench(_plan(tmp_path, SERVO_PLAN), out)
    failures = report["flight_failures"]
    assert failures[:2] == ["bench_hard_limit", "mission_incomplete"] and not report["flight_ok"]
    # and what the too-strong fan did to the attitude, if it shows (the tilt command at its limit)
    assert all(f.startswith("tilt_command_at_limit") for f in failures[2:]), failures
    gentle, steep, strong = report["runs"]
    assert gentle["flown"] and gentle["passed"], gentle
    assert 0.0 < gentle["max_deviation_m"] < 0.2 and gentle["recovery_s"] is not None
    assert steep["flown"] and len(steep["failed"]) == 1 and steep["failed"][0].startswith("max_tilt"), steep
    assert steep["max_deviation_m"] < 0.2 and steep["max_tilt_deg"] > 10.0
    assert strong["flown"] and not strong["passed"]
    assert strong["failed"][0].startswith("max_deviation") and strong["failed"][-1].startswith("hard_limit")
    assert report["aborted"][1] == 2 and 1.0 < report["aborted"][2] < 1.5  # caught as it crossed 1 m
    # The wind the plant applied grows with the fan: drag ∝ speed².
    assert strong["wind_force_max_n"] > 3 * steep["wind_force_max_n"] > 30 * gentle["wind_force_max_n"] > 0.0
    # The force the estimate implies (its acceleration against its thrust) is the plant's wind force.
    assert steep["implied_force_max_n"] == pytest.approx(steep["wind_force_horizontal_max_n"], rel=0.15)
    assert steep["implied_force_rms_error_n"] < 0.1 * steep["wind_force_horizontal_max_n"]
    forces = read_table(out / "forces.parquet")
    assert len(forces) > 500 and {"wind_y_n", "implied_y_n"} <= set(forces[0])
    # Servo commands streamed through the ramp, acknowledged, each switched by the board.
    servo = [f for f in report["fan"] if f["command"] == "servo"]
    assert len(servo) > 10 and all(f["switched_s"] is not None for f in servo)
    assert {a["command"] for a in report["acks"]} == {MAV_CMD_DO_SET_SERVO}
    assert all(a["result"] == 0 for a in report["acks"]) and len(report["acks"]) == len(servo)
    ramp = [f["speed_m_s"] for f in servo if f["window"] == 0]
    assert ramp == sorted(ramp[:-1]) + [0.0] and max(ramp) == pytest.approx(2.0, abs=0.02)  # up, then off
    # The files, read back.
    saved = json.loads((out / "bench.json").read_text())
    assert saved["runs"][1]["passed"] is False and saved["passed"] is False and saved["aborted"][1] == 2
    rows = read_table(out / "runs.parquet")
    assert [r["run"] for r in rows] == ["gentle", "steep", "too strong"]
    assert rows[1]["failed"].startswith("max_tilt") and rows[0]["passed"] and not rows[2]["passed"]
    assert (out / "bench.png").stat().st_size > 5000 and "FAILED" in (out / "bench.md").read_text()
    series = rrd_series(out / "metrics.rrd")
    assert len(series["position/y/estimate"][0]) > 100


def test_the_board_switches_a_relay_fan_at_the_commanded_step_and_says_so(tmp_path):
    out = tmp_path / "out"
    b = _plan(tmp_path, RELAY_PLAN)
    report = run_bench(b, out, rrd=False)
    assert report["flight_ok"] and report["passed"], report
    on, off = report["fan"]
    assert (on["command"], on["value"], off["value"]) == ("relay", 1.0, 0.0)
    step = 1.0 / b.plan.rate_hz
    for f in (on, off):  # sent after a cycle, taken by the board at its next step
        assert 0.0 <= f["switched_s"] - f["commanded_s"] <= step + 1e-9, f
    assert on["commanded_s"] == pytest.approx(3.0, abs=step + 1e-9)  # the plan's time: after the settling
    assert off["commanded_s"] - on["commanded_s"] == pytest.approx(2.0, abs=step + 1e-9)
    assert (on["speed_m_s"], off["speed_m_s"]) == (3.0, 0.0)
    assert [a["command"] for a in report["acks"]] == [MAV_CMD_DO_SET_RELAY] * 2
    assert all(a["result"] == 0 for a in report["acks"])
    run = report["runs"][0]
    assert run["wind_force_max_n"] > 0.0  # the fan blew while on


def test_the_jet_slows_past_six_nozzle_diameters_as_a_round_free_jet_does(tmp_path):
    import math

    from hil.bench_plan import jet_factor, scenario_data

    near = _plan(tmp_path, RELAY_PLAN).plan  # 1.5 m from a 0.05 m² nozzle (d = 0.252 m): inside its core
    assert jet_factor(near) == 1.0
    far = _plan(tmp_path, RELAY_PLAN.replace("position_m = [1.5, 0.0, 1.0]", "position_m = [3.0, 0.0, 1.0]"),
                "far.toml").plan  # fmt: skip
    d = math.sqrt(4 * 0.05 / math.pi)
    assert jet_factor(far) == pytest.approx(6 * d / 3.0)
    fan = scenario_data(far, 10.0)["disturbances"]["bench_fan"]
    assert fan["max_speed_m_s"] == pytest.approx(3.0 * 6 * d / 3.0) and fan["direction"] == [-1.0, 0.0, 0.0]


def test_a_plan_without_a_tether_or_a_geofence_is_refused_and_a_relay_cannot_ramp(tmp_path):
    b = _plan(tmp_path, RELAY_PLAN.replace("tether = true", "tether = false"))
    with pytest.raises(ConfigError, match="bench.safety: confirm a tether"):
        run_bench(b, tmp_path / "out")
    assert not (tmp_path / "out" / "scenario.toml").exists()
    with pytest.raises(ConfigError, match=r"bench.runs\[0\]: a relay switches the fan on at its one speed"):
        _plan(tmp_path, RELAY_PLAN.replace('name = "step"', 'name = "step"\nshape = "ramp"'), "q.toml")
    with pytest.raises(ConfigError, match=r"bench.fan.swich: unknown key; did you mean 'switch'"):
        _plan(tmp_path, RELAY_PLAN.replace('switch = "relay"', 'swich = "relay"'), "s.toml")


OPERATOR_PLAN = """\
name = "op"
rate_hz = 250.0
settle_s = 2.0
[safety]
tether = true
[fan]
position_m = [1.5, 0.0, 1.0]
max_speed_m_s = 8.0
switch = "operator"
[[runs]]
name = "step"
speed_m_s = 7.0
on_s = 2.0
recovery_s = 3.0
"""


def test_a_vehicle_bench_waits_for_the_operator_and_flies_its_twin_at_the_confirmed_times(tmp_path):
    """``ftfosmc bench --connect`` on a board (the plant process, lockstep) with an operator plan:
    the bench prompts at the run's on- and off-times and waits for each Enter; the run's times are
    the confirmed ones (on-time from the confirmation, never shorter); judged on the companion's
    estimate. No one switched the plant's fan (the operator only pressed Enter), so the vehicle stayed
    level, and its simulated twin — the same plan in SITL, its fan switched at those confirmed
    times — leant into the fan: the report sets the two side by side."""
    import os
    import subprocess
    import sys
    import time

    from firmware_link.files import dump_toml
    from hil.bench_plan import scenario_data
    from hil.sitl import _wait_ready, endpoints, plant_command

    b = _plan(tmp_path, OPERATOR_PLAN)
    scenario = tmp_path / "board.toml"  # the board's plant: the plan's hover and fan, long enough for the waits
    scenario.write_text(dump_toml(scenario_data(b.plan, 60.0)))
    listen, connect = endpoints("udp")
    board = subprocess.Popen(plant_command(str(scenario), listen, tmp_path / "plant.json", model=None, duration=None,
                                           rate=None, profile="board", realtime=False, noise=None),
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                             env=dict(os.environ, PYTHONUNBUFFERED="1"))  # fmt: skip
    out = tmp_path / "out"
    try:
        _wait_ready(board)
        bench = subprocess.Popen([sys.executable, "-m", "hil.cli", "bench", str(b.path), "--connect", connect,
                                  "--lockstep", "--out", str(out), "--no-rrd"], stdin=subprocess.PIPE,
                                 stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)  # fmt: skip
        prompts, said = [], []
        for line in bench.stderr:
            said.append(line.rstrip())
            if "press Enter" in line:
                prompts.append(line.strip())
                time.sleep(0.2)  # the operator takes a moment
                bench.stdin.write("\n")
                bench.stdin.flush()
        code = bench.wait(60)
        board.wait(60)
    finally:
        for p in (board, *([bench] if "bench" in locals() else [])):
            if p.poll() is None:
                p.kill()
    assert len(prompts) == 2 and "ON at 7 m/s" in prompts[0] and "OFF" in prompts[1], said[-30:]
    report = json.loads((out / "bench.json").read_text())
    assert code == 0 and report["passed"] and report["flight_ok"], report
    assert report["judged_on"] == "estimate" and report["clock"] == "lockstep"
    on, off = report["fan"]
    assert (on["command"], on["value"], off["value"]) == ("operator", 7.0, 0.0)
    assert on["result"] == off["result"] == "operator"
    step = 1.0 / b.plan.rate_hz
    assert on["commanded_s"] == pytest.approx(2.0, abs=step + 1e-9)  # prompted at the plan's time
    assert on["confirmed_s"] > on["commanded_s"] + 10 * step  # the operator's wait (lockstep: sim time ran on)
    run = report["runs"][0]
    assert run["on_s"] == pytest.approx(on["confirmed_s"], abs=1e-9)  # the run began when the fan did
    assert off["commanded_s"] == pytest.approx(on["confirmed_s"] + 2.0, abs=step + 1e-9)  # on_s from then
    assert run["off_s"] == pytest.approx(off["confirmed_s"], abs=1e-9)
    assert run["end_s"] == pytest.approx(run["off_s"] + 3.0)
    # The twin, flown at the confirmed times, was pushed by its fan; the vehicle, with no fan, was not.
    twin = json.loads((out / "twin" / "bench.json").read_text())
    t_on, t_off = twin["fan"][0], twin["fan"][-1]
    assert t_on["commanded_s"] == pytest.approx(on["confirmed_s"], abs=step + 1e-9)
    assert t_off["commanded_s"] == pytest.approx(off["confirmed_s"], abs=step + 1e-9) and t_off["speed_m_s"] == 0.0
    # (The position holds within centimetres either way — the controller rejects a 7 m/s fan by
    # tilting into it: 16° at 7 m/s, tests above — so the fan shows in the tilt and the force.)
    side = report["twin"]["runs"][0]
    assert side["max_tilt_deg_twin"] > 3 * side["max_tilt_deg_real"] > 0.0, side
    assert side["implied_force_max_n_twin"] > 3 * side["implied_force_max_n_real"], side
    assert json.loads((tmp_path / "plant.json").read_text())["fan"]["events"] == []
    assert "simulated twin" in (out / "bench.md").read_text() and (out / "bench.png").stat().st_size > 5000
