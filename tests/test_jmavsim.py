"""The companion against PX4's own simulator, jMAVSim, headless in lockstep at 250 Hz.

Runs when ``JMAVSIM_JAR`` points at a jar built by ``tools/build_jmavsim.sh`` (and ``java`` is on
the PATH); skipped with that reason otherwise. jMAVSim is the TCP server on 4560; ``fly --profile
px4-sim`` connects with nothing else named: the profile brings jMAVSim's quadrotor, its GPS (200 ms
late, stamped when sent, no fix for the first seconds: ``sim/sensor_profiles/jmavsim.toml``), its
two-step timing, 250 Hz and lockstep (docs/jmavsim.md is the same route by hand).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

JAR = os.environ.get("JMAVSIM_JAR")
pytestmark = [
    pytest.mark.jmavsim,
    pytest.mark.flight,
    pytest.mark.skipif(not JAR or not Path(JAR).is_file() or shutil.which("java") is None,
                       reason="JMAVSIM_JAR not set to a built jMAVSim jar (tools/build_jmavsim.sh), or no java"),
]

def _fly_against_jmavsim(tmp_path, *fly_args) -> tuple[int, dict, str]:
    """jMAVSim headless in lockstep at 250 Hz (its own checkout's working folder), and ``ftfosmc fly
    --profile px4-sim`` against it with nothing but ``fly_args``: the profile brings the rest."""
    jar = Path(JAR).resolve()
    sim = subprocess.Popen(["java", "-Djava.awt.headless=true", "-jar", str(jar), "-tcp", "127.0.0.1:4560",
                            "-lockstep", "-r", "250", "-no-gui"], cwd=jar.parents[2],
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # fmt: skip
    try:
        time.sleep(4.0)
        out = tmp_path / "fly.json"
        fly = subprocess.run([sys.executable, "-m", "hil.cli", "fly", "--connect", "tcp:127.0.0.1:4560",
                              "--profile", "px4-sim", *fly_args, "--json", str(out), "--no-rrd"],
                             capture_output=True, text=True, timeout=300)  # fmt: skip
    finally:
        sim.kill()
        sim.wait(10)
    assert out.exists(), fly.stderr[-2000:]
    return fly.returncode, json.loads(out.read_text()), fly.stderr


def test_the_profiles_defaults_fly_jmavsims_hover(tmp_path):
    """``fly --profile px4-sim --scenario hover``: jMAVSim's quadrotor, its sensors, PX4's timing,
    250 Hz and lockstep from the profile; waits for jMAVSim's fix (9.5 s), arms, takes off, hovers
    at 1 m, lands, disarms (the disarm is the setpoint's)."""
    code, r, err = _fly_against_jmavsim(tmp_path, "--scenario", "hover")
    phases = [t["phase"] for t in r["phases"]["transitions"]]
    phases = [p for i, p in enumerate(phases) if i == 0 or p != phases[i - 1]]
    assert phases == ["wait_estimate", "arming", "spool_up", "takeoff", "mission", "landing", "landed", "disarmed"]
    assert r["estimator_health"]["rejected"].get("gps_no_3d_fix", 0) > 0  # it did wait for the fix
    assert code == 0 and r["flight_ok"], r["verdict"]["reasons"]
    assert r["rate_hz"] == 250.0 and "far from" not in err
    _judged_on_jmavsim_truth(r)


def test_the_profiles_defaults_fly_the_papers_square_on_jmavsim(tmp_path):
    """``fly --profile px4-sim`` and nothing else: the paper's square (its scenario 2's reference;
    jMAVSim's physics has no disturbance of the paper's)."""
    code, r, _ = _fly_against_jmavsim(tmp_path)
    assert code == 0 and r["flight_ok"], r["verdict"]["reasons"]
    _judged_on_jmavsim_truth(r)


def test_a_mission_that_ends_at_2_m_s_lands_level_on_jmavsim(tmp_path):
    code, r, _ = _fly_against_jmavsim(tmp_path, "--scenario", "circle-fast")
    landing = r["verdict"]["phases"]["landing"]
    assert code == 0 and r["flight_ok"], r["verdict"]["reasons"]
    assert landing["tilt_max_deg"] <= 20.0, landing


def test_a_vehicle_far_from_jmavsims_is_flown_with_a_warning(tmp_path):
    code, r, err = _fly_against_jmavsim(tmp_path, "--scenario", "hover", "--vehicle", "paper", "--duration", "5")
    assert "warning: the vehicle 'paper' is far from what px4-sim flies ('jmavsim-quad'" in err
    assert r["metrics"]["bandwidth"] is not None  # flown, whatever its verdict


def _judged_on_jmavsim_truth(r):
    """The companion asked for HIL_STATE_QUATERNION (SET_MESSAGE_INTERVAL, 50 Hz) and the verdict
    is on it: its lat/lon are jMAVSim's GPS position (truth plus its random walk), its alt the local
    NED z (the px4-sim profile's convention). jMAVSim's noise is not seeded: measured over 8 flights
    9-29 mm per axis, one axis of one flight past 30 mm, 3D 25-41 mm; bounded here at 4 cm per
    axis, 5 cm in 3D."""
    assert r["verdict"]["source"] == "truth (HIL_STATE_QUATERNION)" and r["truth_messages_seen"] > 500
    axes = r["metrics"]["axes"]
    assert all(axes[a]["rmse"] < 0.04 for a in "xyz"), {a: axes[a]["rmse"] for a in "xyz"}
    assert r["verdict"]["position_rmse_m"] < 0.05
