"""Motion capture (issue 31): ATT_POS_MOCAP and VISION_POSITION_ESTIMATE through the real codec,
the ``mocap`` sensor profile's fixes fused by the ESKF (position and heading; the Python and the
compiled filter alike), the paper's scenario 2 on it within 1.5x of the truth-fed flight, a 1 s
occlusion dead-reckoned and counted, and the same fixes over a real socket from the plant."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

import sim
from controller.eskf import EskfEstimator
from controller.fixes import heading_as_field
from controller.frames import quaternion_from_euler
from firmware_link.codec import Codec, RejectedMessage
from firmware_link.samples import MocapSample
from hil.runner import run_flight
from hil.scenario_file import load_scenario


def _wire(msg):
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    return mav.parse_buffer(msg.pack(mav))[0]


def test_mocap_fixes_round_trip_through_both_messages_and_bad_ones_are_refused_by_field():
    """ATT_POS_MOCAP carries the quaternion and the NED position (float32: to 1e-7 relative),
    VISION_POSITION_ESTIMATE the position and Euler angles: both decode to the same fix and yaw;
    a quaternion that is not one, a NaN coordinate, are refused naming the message and field."""
    codec = Codec()
    q = quaternion_from_euler(0.05, -0.1, 2.5)
    fix = MocapSample(12.345678, (1.25, -0.5, -2.0), q)
    back = Codec.decode(codec.parse(codec.pack(codec.mocap(fix)))[0])
    assert back.time_s == pytest.approx(fix.time_s, abs=1e-6)
    assert back.position_ned_m == pytest.approx(fix.position_ned_m, rel=1e-7)
    assert back.q_ned_frd_wxyz == pytest.approx(q, abs=1e-7) and back.yaw_ned_rad == pytest.approx(2.5, abs=1e-6)
    vpe = Codec.decode(_wire(mavlink2.MAVLink_vision_position_estimate_message(12345678, 1.25, -0.5, -2.0,
                                                                                 0.05, -0.1, 2.5)))  # fmt: skip
    assert vpe.q_ned_frd_wxyz == pytest.approx(q, abs=1e-7) and vpe.yaw_ned_rad == pytest.approx(2.5, abs=1e-6)
    with pytest.raises(RejectedMessage, match=r"ATT_POS_MOCAP\.q"):
        Codec.decode(_wire(mavlink2.MAVLink_att_pos_mocap_message(10, [0.5, 0, 0, 0], 0, 0, 0, [math.nan] * 21)))
    with pytest.raises(RejectedMessage, match=r"VISION_POSITION_ESTIMATE\.x"):
        Codec.decode(_wire(mavlink2.MAVLink_vision_position_estimate_message(10, math.nan, 0, 0, 0, 0, 0)))


def test_a_heading_is_fused_as_the_field_that_has_its_innovation():
    """The synthetic field of a measured yaw, rotated by the estimate, points at the estimate's yaw
    minus the measured one (the magnetometer update's innovation is then measured − estimated),
    whatever the roll and pitch."""
    rng = np.random.default_rng(4)
    for _ in range(200):
        roll, pitch = rng.uniform(-0.6, 0.6, 2)
        yaw_est, yaw_meas = rng.uniform(-math.pi, math.pi, 2)
        q = quaternion_from_euler(roll, pitch, yaw_est)
        b = heading_as_field(q, yaw_meas)
        r = EskfEstimator._rotation_of(q)
        hx, hy = (sum(r[k][i] * b[i] for i in range(3)) for k in (0, 1))
        d = (yaw_est - yaw_meas + math.pi) % (2 * math.pi) - math.pi
        assert math.atan2(hy, hx) == pytest.approx(d, abs=1e-9) and math.hypot(*b) == pytest.approx(1.0)


def _rmse(result) -> np.ndarray:
    m = result.metrics()
    return np.array([m["axes"][a]["rmse"] for a in "xyz"])


@pytest.mark.flight
def test_scenario_2_on_motion_capture_flies_within_1_5x_of_the_truth_fed_flight():
    """Issue 4's criterion on ``mocap`` (120 Hz, 1 mm, 10 ms late, no GPS): ESKF-fed tracking on
    each axis within 1.5x of truth-fed; the Python filter and the compiled one the same flight."""
    truth = run_flight(load_scenario("paper-2"), estimator="truth")
    fed = {k: run_flight(load_scenario("paper-2"), estimator="eskf", sensors="mocap", kernel=k)
           for k in ("numba", "python")}  # fmt: skip
    for result in fed.values():
        assert result.metrics()["flight_ok"]
        assert np.all(_rmse(result) <= 1.5 * _rmse(truth)), (_rmse(result), _rmse(truth))
        health = result.metrics()["estimator_health"]
        assert health["fused"]["mocap"] > 5000 and health["fused"]["mocap_yaw"] > 5000 and health["fused"]["gps"] == 0
    np.testing.assert_allclose(fed["numba"].full_record.est_position, fed["python"].full_record.est_position,
                               atol=1e-9)  # fmt: skip


@pytest.mark.flight
def test_a_one_second_occlusion_is_dead_reckoned_counted_and_tracked_out_of(tmp_path):
    """The cameras lose the vehicle for 1 s in the mission: no failsafe (``mocap_timeout_s`` 1.5 s),
    the gap noted (``position_fix_gap``, 1.0 s); the estimate dead-reckons within 3 cm of the truth
    over it and is back within 2 mm of it 2 s after the fixes return."""
    text = (Path(sim.__file__).parent / "sensor_profiles" / "mocap.toml").read_text()
    profile = tmp_path / "occluded.toml"
    profile.write_text(text + "outages_s = [[30.0, 31.0]]\n")
    result = run_flight(load_scenario("paper-2"), estimator="eskf", sensors=str(profile))
    m = result.metrics()
    gaps = [f for f in m["failsafes"] if f["reason"] == "position_fix_gap"]
    assert m["flight_ok"] and "gps_timeout" not in json.dumps(m["failsafes"]), m["verdict"]
    assert len(gaps) == 1 and 30.9 < gaps[0]["at_s"] < 31.1 and gaps[0]["detail"].startswith("1.0")
    rec = result.full_record
    err = np.linalg.norm(rec.est_position - rec.position, axis=1)
    during = (rec.t >= 30.0) & (rec.t < 31.05)
    after = (rec.t >= 33.0) & (rec.t < 40.0)
    assert err[during].max() < 0.03 and err[after].max() < 0.002, (err[during].max(), err[after].max())


@pytest.mark.flight
def test_the_plant_sends_att_pos_mocap_and_the_companion_flies_on_it_over_udp(tmp_path):
    """The lockstep SITL on ``mocap``: the plant process sends ATT_POS_MOCAP at 120 Hz on the
    board's link (no GPS fix), the companion's ESKF fuses it, and the square flies."""
    out = tmp_path / "m.json"
    paper2 = Path(sim.__file__).parents[1] / "hil" / "scenarios" / "paper-2.toml"
    scenario = tmp_path / "paper-2-mocap.toml"
    scenario.write_text(paper2.read_text().replace('profile = "rtk"', 'profile = "mocap"'))
    proc = subprocess.run([sys.executable, "-m", "hil.cli", "sitl", "--scenario", str(scenario), "--duration", "20",
                           "--json", str(out), "--no-rrd", "--out", str(tmp_path)],
                          capture_output=True, text=True, timeout=600)  # fmt: skip
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    m = json.loads(out.read_text())
    assert m["flight_ok"] and m["estimator_health"]["fused"]["mocap"] > 1500
    assert max(m["axes"][a]["rmse"] for a in "xyz") < 0.01
