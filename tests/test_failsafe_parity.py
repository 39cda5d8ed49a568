"""One flight core, two runners: the same planted failures end in the same failure reasons
in-process (``hil.runner``) and in a lockstep SITL flight over MAVLink against the plant process,
and a clean flight's verdict and tracking agree (the ESKF on the codec's numbers in both).

Each case is a 12 s hover at 250 Hz: a 25 m/s fan for 4 s, a 2 s push of 9 m/s², a NaN in the
estimator's covariance, the GPS lost for 5 s, a stall of 0.3 s in one cycle. The flights are
shared by the tests below (one pair of flights a case for the whole module)."""

from __future__ import annotations

import time

import numpy as np
import pytest

from hil.runner import run_flight
from hil.scenario_file import SCENARIO_DIR, load_scenario
from hil.sitl import run_sitl

pytestmark = pytest.mark.flight

BASE = (SCENARIO_DIR / "hover.toml").read_text().replace("duration_s = 20.0", "duration_s = 12.0")
CASES = {
    "clean": "",
    "fan": '[[disturbances.fan]]\nshape = "step"\ndirection = [1.0, 0.0, 0.0]\nspeed_m_s = 25.0\nstart_s = 5.0\n'
           "duration_s = 4.0\n",
    "push": "[[disturbances.knock]]\nstart_s = 6.0\nduration_s = 2.0\naccel_m_s2 = [9.0, 0.0, 0.0]\n",
    "gps": "[sensors.gps]\noutages_s = [[7.0, 12.0]]\n",
    "nan": "",
    "stall": "",
}  # fmt: skip


def _planted(name: str):
    """The fault that needs the core's hands: ``f(t, core)`` before each step."""
    done = []

    def fault(t: float, core) -> None:
        if name == "nan" and t > 7.0:
            core.est.P[0, 0] = float("nan")  # a diverged filter
        if name == "stall" and t > 7.0 and not done:
            done.append(t)
            time.sleep(0.3)  # this process does not run for 0.3 s

    return fault


@pytest.fixture(scope="module")
def flights(tmp_path_factory):
    out = {}
    folder = tmp_path_factory.mktemp("parity")
    for name, extra in CASES.items():
        path = folder / f"{name}.toml"
        text = BASE.replace("[reference]", extra + "\n[reference]") if extra.startswith("[sensors") else BASE + extra
        path.write_text(text)
        sc = load_scenario(path)
        sc.plant.rate_hz = 250.0
        # force: the fan and the push are past what the pre-flight check accepts — the point
        inproc = run_flight(sc, estimator="eskf", wire=True, before_step=_planted(name), force=True).metrics()
        sc = load_scenario(path)
        fault = _planted(name)
        sitl, _ = run_sitl(sc, str(path), rate=250.0, workdir=folder / name, force=True,
                           companion_hook=lambda c, f=fault: c.before_cycle.append(lambda t, comp: f(t, comp.core)))
        plant_rec = dict(np.load(folder / name / "plant.npz"))
        out[name] = (inproc, sitl, plant_rec)
    return out


def _reasons(events, planted_stall: bool = True) -> list[str]:
    """The failsafes' and notices' reasons; without a planted stall, a ``companion_stalled`` notice is
    the machine's (a step that took over 0.1 s of wall time on a loaded machine), not the case's."""
    return [e["reason"] for e in events if planted_stall or e["reason"] != "companion_stalled"]


@pytest.mark.parametrize("name, expected", [("clean", []), ("fan", ["geofence", "geofence_cut"]),
                                            ("push", ["geofence"]), ("gps", ["gps_timeout"]),
                                            ("nan", ["estimator_diverged"]), ("stall", ["companion_stalled"])])
def test_the_same_planted_failure_ends_in_the_same_reason_in_process_and_over_mavlink(flights, name, expected):
    inproc, sitl, _ = flights[name]
    stall = name == "stall"
    assert _reasons(inproc["failsafes"], stall) == _reasons(sitl["companion"]["failsafes"], stall) == expected
    # The verdicts' reasons, by name (their figures differ in the last digit), the board's own aside
    # (only SITL has a board process: its failsafe, its outcome).
    def names(m):
        return [r.split(":")[0] for r in m["verdict"]["reasons"] if not r.startswith(("board", "companion:"))]

    assert names(inproc) == names(sitl)
    assert inproc["flight_ok"] == sitl["flight_ok"] == (name in ("clean", "stall"))


@pytest.mark.parametrize("name", ["clean", "stall"])
def test_a_clean_flights_verdict_and_tracking_agree_within_10_percent(flights, name):
    inproc, sitl, _ = flights[name]
    a, b = inproc["verdict"]["position_rmse_m"], sitl["verdict"]["position_rmse_m"]
    assert abs(a / b - 1.0) < 0.10, (a, b)
    for axis in "xyz":
        assert abs(inproc["axes"][axis]["rmse"] / sitl["axes"][axis]["rmse"] - 1.0) < 0.10, axis


def test_pushed_away_it_lands_where_it_is(flights):
    """A push of 9 m/s² sideways for 2 s at 1 m (more than the 35° tilt limit can hold: 6.9 m/s²)
    carries the vehicle metres off its hover: the geofence lands it where it tripped (not braked on
    outwards with it: that reached twice the fence, a cut) — a failed flight, landed by itself."""
    _, m, _ = flights["push"]
    fs = m["companion"]["failsafes"]
    assert not m["flight_ok"] and any(t["phase"] == "landing" and t["why"].startswith("geofence")
                                      for t in m["phases"]["transitions"])  # fmt: skip
    assert m["plant"]["outcome"] == "disarmed" and m["plant"]["failsafe"] is None, fs  # it landed itself


def test_a_diverged_estimator_in_flight_hands_the_vehicle_to_the_board(flights):
    """A NaN in the ESKF's covariance at 1 m: the companion stops with ``estimator_diverged`` after
    one level hold, and the board's setpoint-loss failsafe lands the vehicle on its own estimate —
    a failed flight, on the ground at the end, never exit 0; in-process the flight ends there."""
    inproc, m, _ = flights["nan"]
    assert m["plant"]["failsafe"]["reason"] == "setpoint_lost" and m["plant"]["outcome"] == "failsafe_landed"
    assert m["companion"]["failsafes"][0]["at_s"] > 7.0 and m["companion"]["outcome"] == "done"
    assert inproc["failsafes"][0]["at_s"] == pytest.approx(m["companion"]["failsafes"][0]["at_s"], abs=0.02)


def test_gps_lost_it_lands_on_the_imu(flights):
    inproc, m, rec = flights["gps"]
    (fs,) = m["companion"]["failsafes"]
    assert fs["reason"] == "gps_timeout" and 7.9 < fs["at_s"] < 8.3  # the last fix before 7 s, plus 1 s
    assert m["companion"]["outcome"] == "done" and m["companion"]["disarmed_at_s"] < 16.0
    assert rec["position"][-1, 2] == 0.0 and np.abs(rec["position"][:, :2]).max() < 1.0  # IMU-only drift
    assert inproc["failsafes"][0]["at_s"] == pytest.approx(fs["at_s"], abs=0.02)


def test_a_geofence_cut_flight_keeps_its_record_and_metrics_up_to_the_cut(flights):
    """The 25 m/s fan: the fence lands it, the landing cannot bring it back, twice the fence cuts
    the motors. The report still has the mission's tracking, tilt and record up to the cut (it used
    to say no RMSE, no tilt and a false not_finite)."""
    _, m, _ = flights["fan"]
    v = m["verdict"]
    assert v["position_rmse_m"] > 0.5 and v["tilt_max_deg"] > 10.0 and "not_finite" not in v["reasons"]
    assert m["axes"]["x"]["rmse"] > 0.5 and m["finite"]
    cut = next(e["at_s"] for e in m["companion"]["failsafes"] if e["reason"] == "geofence_cut")
    assert "record_ends_early" not in m or "records_incomplete" not in " ".join(v["reasons"])
    assert v["phases"]["landing"]["start_s"] < cut
