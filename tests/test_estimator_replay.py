"""The estimator on a recorded flight from PX4's jMAVSim (issue 11): the first 12 s of a tlog whose
live run lost its estimate — jMAVSim's GPS comes at 19 Hz, 200 ms late, with its first 3D fix at
9.5 s; the companion's ESKF then tipped its tilt estimate from 0.8° to 101° within 0.7 s, on the
ground, and the vehicle took off on it. Replayed through the same companion
(``tests/data/jmavsim-first-fix.tlog.gz``: HIL_SENSOR, HIL_GPS and HEARTBEAT only)."""

from __future__ import annotations

import gzip
import math
import shutil
from pathlib import Path

import numpy as np

DATA = Path(__file__).parent / "data" / "jmavsim-first-fix.tlog.gz"
SCENARIO = """name = "jmavsim-hover"
duration_s = 15.0
[plant]
model = "rigid-body"
vehicle = "compact"
rate_hz = 250.0
timing = "px4"
[sensors]
profile = "jmavsim"
[reference]
kind = "hover"
position_m = [0.0, 0.0, 1.0]
"""


def test_the_first_fix_of_a_delayed_gps_leaves_the_tilt_estimate_alone(tmp_path):
    from hil.replay import ReplayLink, read_tlog
    from hil.scenario_file import load_scenario
    from hil.session import FlightOptions, build_companion

    tlog = tmp_path / "first-fix.tlog"
    with gzip.open(DATA, "rb") as src, open(tlog, "wb") as dst:
        shutil.copyfileobj(src, dst)
    (tmp_path / "s.toml").write_text(SCENARIO)
    companion = build_companion(ReplayLink(), load_scenario(tmp_path / "s.toml"),
                                FlightOptions(law="ftfosmc", mode="motors", profile="px4-sim", lockstep=True))
    est = companion.core.est
    t0 = t_fix = None
    aligned = False
    tilt_after_fix, speed_after_fix = [], []
    for m in read_tlog(tlog):
        companion.handle(m, m._timestamp)
        if m.get_type() == "HIL_GPS" and m.fix_type >= 3 and t_fix is None:
            t_fix = m.time_usec * 1e-6
        if m.get_type() == "HIL_SENSOR":
            t0 = t0 or m.time_usec * 1e-6
            if aligned:  # the filter has reached the fix at its horizon, and the output has followed
                s = est.state()
                tilt_after_fix.append(math.degrees(math.acos(math.cos(s.euler_rad[0]) * math.cos(s.euler_rad[1]))))
                speed_after_fix.append(float(np.linalg.norm(s.velocity_m_s)))
            aligned = t_fix is not None and est.health.fused["gps"] > 0
    assert t_fix is not None and t_fix - t0 > 9.0  # jMAVSim's cold start
    assert len(tilt_after_fix) > 500  # 2.5 s after the fix
    assert max(tilt_after_fix) < 1.0  # measured 0.5 deg; was 101 deg
    assert max(speed_after_fix) < 0.1  # on the ground; was 3.8 m/s
    assert est.health.fused["gps"] > 40 and "gps_too_old" not in est.health.rejected
    assert est.health.fused["gps_late"] == 0  # every fix before the horizon (jMAVSim's 200 ms, told)
    assert est.health.gated["gps_velocity"] == 0 and not est.health.diverged
