"""Flying what the controller was not tuned on (issue 11), in-process, ESKF-fed on the rtk
sensors unless a test says otherwise: other airframes, rotor lag, PX4-simulator timing, a
sticky ground, model error, large steps; and the verdict on flights that fail."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from scipy.signal import welch

from controller.config import ControllerConfig, DemandLimits, TakeoffConfig, actuator_scale
from controller.governor import ReferenceGovernor
from controller.reference import ReferenceSample, paper_square
from firmware_link.files import ConfigError
from hil.cli import main as cli
from hil.gains import load_controller_config
from hil.runner import run_flight
from hil.scenario_file import load_scenario
from hil.verdict import tilt_deg
from sim.plant import GroundModel
from sim.vehicle import VEHICLE_DIR


def _scenario(name="paper-2", rate_hz=250.0, vehicle=None, lag_s=None, duration_s=None, **plant):
    sc = load_scenario(name, duration_s=duration_s, vehicle=vehicle)
    sc.plant.rate_hz = rate_hz
    if lag_s is not None:
        v = sc.plant.vehicle
        sc.plant.vehicle = replace(v, actuator=replace(v.actuator, time_constant_s=lag_s))
    for k, v in plant.items():
        setattr(sc.plant, k, v)
    return sc


def _fly(sc, estimator="eskf", **kw):
    result = run_flight(sc, estimator=estimator, **kw)
    return result, result.metrics()


def _rmse(m):
    return np.array([m["axes"][a]["rmse"] for a in "xyz"])


def _settled(m):
    return all(all(m["axes"][a]["settled"]) for a in "xyz")


def _steps(points, duration_s=25.0):
    sc = _scenario("hover", duration_s=duration_s)
    sc.reference_kind, sc.reference_args = "waypoints", {"points": points, "smoothing_s": 0.5}
    return sc


# -- the defaults reproduce the paper; the bundled file is the defaults ---------------------------


def test_the_bundled_controller_file_is_the_defaults():
    assert load_controller_config("default") == ControllerConfig()


@pytest.mark.parametrize("text, field", [
    ("[ftfosmc]\np2 = -1.0\n", r"controller\.ftfosmc\.p2"),
    ("[limits]\nhorizontal_speed = 2.0\n",
     r"controller\.limits\.horizontal_speed: unknown key; did you mean 'horizontal_speed_m_s'"),
    ('disturbance_observer = "sometimes"\n', r"controller\.disturbance_observer\b"),
    ("disturbance_observer_hz = -1.0\n", r"controller\.disturbance_observer_hz"),
])  # fmt: skip
def test_a_bad_controller_file_names_the_field(tmp_path, text, field):
    bad = tmp_path / "g.toml"
    bad.write_text(text)
    with pytest.raises(ConfigError, match=field):
        load_controller_config(bad)


def test_the_bandwidth_rule_leaves_the_paper_vehicle_at_table_2_and_slows_a_weak_one():
    assert actuator_scale(0.0, 0.0, 1143.0, period_s=1e-3) == 1.0  # the paper's vehicle at 1 kHz
    assert actuator_scale(0.005, 0.0, 1143.0, period_s=1e-3) == 1.0
    a20 = actuator_scale(0.02, 0.0, 1143.0, period_s=1e-3)
    a50 = actuator_scale(0.05, 0.0, 1143.0, period_s=1e-3)
    assert 0.4 < a20 < 0.5 and a50 < 0.5 * a20  # the closed form: 1/sqrt((τ/0.01)² + 508/α)
    assert actuator_scale(0.005, 0.0, 183.0, period_s=1e-3) == pytest.approx(1 / math.sqrt(0.25 + 508 / 183))


def test_the_disturbance_observer_is_on_for_a_loop_the_rule_slowed_only():
    from controller.config import disturbance_observer_hz

    cfg = ControllerConfig()
    assert disturbance_observer_hz(cfg, 0.34) == 4.0  # compact at 250 Hz, the attitude loop not given
    # ... and under the attitude loop's bandwidth (12 rad/s × 1.46 for compact at 250 Hz) over 5:
    assert disturbance_observer_hz(cfg, 0.34, 1.46) == pytest.approx(12.0 * 1.46 / (2 * math.pi * 5.0))
    assert disturbance_observer_hz(cfg, 0.34, 30.0) == 4.0  # never above the configured bandwidth
    assert disturbance_observer_hz(cfg, 0.59) == 0.0  # the paper vehicle at 250 Hz: as before
    assert disturbance_observer_hz(replace(cfg, disturbance_observer="on"), 1.0) == 4.0
    assert disturbance_observer_hz(replace(cfg, disturbance_observer="off"), 0.3) == 0.0


def test_the_governor_passes_a_feasible_reference_bit_for_bit_and_bounds_a_step():
    ref, gov = paper_square(), ReferenceGovernor(DemandLimits(), 1e-3)
    for k in range(60000):
        raw = ref.sample(k * 1e-3)
        assert gov.sample(raw) == raw
    assert gov.engaged_steps == 0
    lim = DemandLimits()
    gov = ReferenceGovernor(lim, 1e-3)
    step = [ReferenceSample((0.0, 0.0, 1.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0)] + \
           [ReferenceSample((10.0, 0.0, 1.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0)] * 20000  # fmt: skip
    out = [gov.sample(r) for r in step]
    v = np.array([o.velocity_m_s for o in out])
    a = np.array([o.accel_m_s2 for o in out])
    assert np.max(np.abs(v[:, 0])) <= lim.horizontal_speed_m_s + 1e-9
    assert np.max(np.abs(a[:, 0])) <= lim.horizontal_accel_m_s2 + 1e-9
    assert np.max(np.abs(np.diff(a[:, 0]))) <= lim.jerk_m_s3 * 1e-3 + 1e-9  # continuous acceleration
    assert out[-1] == step[-1] and gov.passing  # caught up, then the raw reference again


# -- other airframes ----------------------------------------------------------------------------


@pytest.mark.flight
@pytest.mark.parametrize("vehicle, rate_hz", [("compact", 250.0), ("compact", 1000.0), ("paper-linear", 250.0)])
def test_other_airframes_fly_scenario_2(vehicle, rate_hz):
    """``compact`` (0.8 kg, 4 N linear rotors, 5 ms lag, a sixth of the paper vehicle's roll
    authority) and the paper vehicle with a linear actuator, every leg settled. Measured: compact
    12/13/13 mm at 250 Hz, 9/10/11 mm at 1 kHz; paper-linear 8/10/10 mm (without the disturbance
    observer compact at 250 Hz was 16/14/13 mm, x's first leg unsettled)."""
    result, m = _fly(_scenario(vehicle=vehicle, rate_hz=rate_hz))
    assert m["flight_ok"], m["verdict"]["reasons"]
    assert np.all(_rmse(m) < 0.025)
    assert m["verdict"]["tilt_max_deg"] < 35.0 + 5.0
    if vehicle == "compact":
        assert m["bandwidth"]["position_scale"] < 0.5  # the rule slowed it: the disturbance observer is on
        w_att = 12.0 * m["bandwidth"]["attitude_speedup"]
        assert m["bandwidth"]["disturbance_observer_hz"] == pytest.approx(min(4.0, w_att / (2 * math.pi * 5.0)))
    assert _settled(m), {a: m["axes"][a]["settled"] for a in "xyz"}
    # Scenario 2 touches down at ~53 s: the impact (an accelerometer sample at its range) does not
    # throw the estimate. Measured 2.6 cm / 0.13 m/s at 250 Hz, 6.4 cm / 0.56 m/s at 1 kHz; before the
    # delayed horizon and the integrated clip, 0.72 m and 1.75 m/s on compact at 250 Hz.
    f = result.full_record
    td = f.t[np.argmax((f.t > 40.0) & (f.position[:, 2] < 0.005))]
    near = (f.t > td - 0.5) & (f.t < td + 3.0)
    z_bound, vz_bound = (0.05, 0.3) if rate_hz == 250.0 else (0.1, 0.8)
    assert np.abs(f.est_position[near, 2] - f.position[near, 2]).max() < z_bound
    assert np.abs(f.est_velocity[near, 2] - f.velocity[near, 2]).max() < vz_bound


# -- delays and lags ----------------------------------------------------------------------------


@pytest.mark.flight
def test_px4_simulator_timing_flies_scenario_2_without_a_limit_cycle():
    """Two steps from state to effect at 250 Hz (PX4's simulators): flies, and the attitude
    error's spectrum has no peak the ideal-timing flight does not have."""
    clean, mc = _fly(_scenario())
    late, ml = _fly(_scenario(timing="px4"))
    assert ml["flight_ok"], ml["verdict"]["reasons"]
    assert _settled(ml) and np.all(_rmse(ml) < 2.0 * _rmse(mc))  # measured 14/13/12 against 10/11/10 mm

    def spectrum(result):
        rec = result.record
        e = rec.euler[:, 0] - rec.attitude_ref[:, 0]
        return welch(e[rec.airborne], fs=250.0, nperseg=1024)

    f, p_clean = spectrum(clean)
    _, p_late = spectrum(late)
    band = f > 2.0  # above the reference's and the disturbance's own frequencies
    assert np.max(p_late[band]) < 3.0 * np.max(p_clean[band])


@pytest.mark.flight
@pytest.mark.parametrize("lag_s", [0.005, 0.02, 0.05])
def test_rotor_lag_on_the_paper_vehicle(lag_s):
    """5 and 20 ms: every leg settled; 20 ms within 3× of the ideal tracking (measured 12/13/14 mm
    against 8/10/10). 50 ms: the pre-flight check refuses the full disturbance (the position loop it
    slows to 1.6 rad/s would leave about 0.1 m of RMSE, the verdict's bound); flown anyway it flies,
    no crash, tilt within the limit, the tracking (measured 25/19/77 mm) reported, not bounded."""
    from hil.build import PreflightRefused

    _, ideal = _fly(_scenario())
    if lag_s >= 0.05:
        with pytest.raises(PreflightRefused, match="disturbance tracking"):
            _fly(_scenario(lag_s=lag_s))
    result, m = _fly(_scenario(lag_s=lag_s), force=lag_s >= 0.05)
    assert m["finite"] and m["verdict"]["tilt_max_deg"] < 35.0
    assert m["verdict"]["position_max_error_m"] < 1.0 and m["verdict"]["altitude_max_error_m"] < 0.5
    if lag_s <= 0.02:
        assert m["flight_ok"], m["verdict"]["reasons"]
        assert np.all(_rmse(m) < 3.0 * _rmse(ideal))
    if lag_s <= 0.02:
        assert _settled(m), {a: m["axes"][a]["settled"] for a in "xyz"}


# -- a sticky ground ----------------------------------------------------------------------------


@pytest.mark.flight
@pytest.mark.parametrize("model", ["paper", "rigid-body"])
def test_take_off_from_a_ground_that_holds_the_vehicle(model):
    """Held until the excess thrust would have given it 0.5 m/s, then let go at that speed: the
    laws wait in reset on the ground, so nothing winds up (measured before the phases: 82°); the
    release is told from a lift-off (the ramp far past the weight): the mission's clock starts at
    the release, not back-dated to when the ramp passed the weight (the square starts on the
    ground: the governor leads the vehicle from its motion into it)."""
    sc = _scenario("paper-1", ground=GroundModel("holding", 0.5, 1.0))
    sc.plant.model = model
    result, m = _fly(sc)
    assert m["flight_ok"], m["verdict"]["reasons"]
    assert m["verdict"]["tilt_max_deg"] <= 10.0  # measured 8.5 deg
    assert _settled(m)
    phases = [p for _, p, _ in result.transitions]
    phases = [p for i, p in enumerate(phases) if i == 0 or p != phases[i - 1]]
    assert phases[:6] == ["wait_estimate", "arming", "spool_up", "takeoff", "mission", "landing"]
    why = {w.split(" at ")[0]: t for t, _, w in result.transitions}
    assert why["released by the ground"] == result.mission_start_s
    full = result.full_record
    held = (full.phase == 3) & ~full.airborne
    assert held.sum() > 0.2 * 250  # it did stick
    assert np.all(np.abs(full.sliding[held]) == 0.0)  # and the laws waited


# -- model error --------------------------------------------------------------------------------


@pytest.mark.parametrize("error", [{"mass": 1.3}, {"mass": 0.7}, {"inertia": 1.5}, {"inertia": 0.5},
                                   {"kf": 1.2}, {"kf": 0.8}, {"mass": 1.3, "inertia": 0.5, "kf": 0.8}])  # fmt: skip
@pytest.mark.flight
def test_model_error(error):
    """The plant differs from what the controller believes: mass ±30 %, inertia ±50 %, thrust
    constant ±20 %, and the corner (heavy, light inertia, weak rotors)."""
    sc = _scenario()
    believed = sc.plant.vehicle
    v = replace(believed, mass_kg=believed.mass_kg * error.get("mass", 1.0),
                inertia_kg_m2=tuple(i * error.get("inertia", 1.0) for i in believed.inertia_kg_m2))  # fmt: skip
    kf = v.actuator.thrust_coefficient * error.get("kf", 1.0)
    v = replace(v, actuator=replace(v.actuator, thrust_coefficient=kf))
    sc.plant.vehicle = v
    result, m = _fly(sc, controller_vehicle=believed)
    assert m["flight_ok"], m["verdict"]["reasons"]
    assert np.all(_rmse(m) < 0.03)


# -- large steps --------------------------------------------------------------------------------


@pytest.mark.parametrize("points", [[[0, 0, 0, 1], [5, 3, 0, 1]], [[0, 0, 0, 1], [5, 5, 0, 1]],
                                    [[0, 0, 0, 1], [5, 10, 0, 1]],
                                    [[0, 0, 0, 1], [5, 3.5355, 3.5355, 3]]],
                         ids=["3m", "5m", "10m", "diagonal-5m-climb-2m"])  # fmt: skip
@pytest.mark.flight
def test_large_steps_are_flown_within_the_limits(points):
    """Steps over 0.5 s that no quadrotor can follow (10 m: 230 m/s² peak): the governor bounds
    them; no crash, tilt within the limit, settled to 2 cm at the end."""
    result, m = _fly(_steps(points))
    assert m["flight_ok"], m["verdict"]["reasons"]
    assert m["verdict"]["tilt_max_deg"] < 35.0
    rec = result.record
    assert np.all(np.abs(rec.position[-1] - np.array(points[-1][1:])) < 0.02)
    # Settled as everywhere here: RMS over the last second within 2 cm (its largest sample is the
    # rtk estimate's noise, 1.8–2.0 cm of 3D error at worst).
    last_second = np.linalg.norm(rec.position[-250:] - np.array(points[-1][1:]), axis=1)
    assert math.sqrt(np.mean(last_second**2)) < 0.02 and last_second.max() < 0.03


# -- the verdict --------------------------------------------------------------------------------


def test_a_vehicle_that_cannot_lift_off_never_took_off():
    sc = _scenario("paper-1", duration_s=10.0)
    cfg = replace(ControllerConfig(), takeoff=replace(TakeoffConfig(), max_thrust_fraction=0.9, timeout_s=2.0))
    result, m = _fly(sc, estimator="truth", controller_config=cfg)
    assert not m["flight_ok"] and "never_took_off" in m["verdict"]["reasons"]


def test_a_lag_the_fixed_gains_cannot_fly_fails_with_its_reasons():
    """Table 2 with the attitude 3× faster (``bandwidth = "fixed"``) on a 20 ms rotor: the pre-flight
    check refuses it (36 rad/s of attitude bandwidth against half the actuator's 50); flown anyway it
    flips or flies away, and the verdict says so — the check was right."""
    from hil.build import PreflightRefused

    cfg = replace(ControllerConfig(), bandwidth="fixed")
    with pytest.raises(PreflightRefused, match="attitude bandwidth: 36 rad/s > 25"):
        _fly(_scenario("paper-1", rate_hz=1000.0, lag_s=0.02, duration_s=20.0), estimator="truth",
             controller_config=cfg)  # fmt: skip
    result, m = _fly(_scenario("paper-1", rate_hz=1000.0, lag_s=0.02, duration_s=20.0), estimator="truth",
                     controller_config=cfg, force=True)  # fmt: skip
    assert not m["flight_ok"]
    reasons = " ".join(m["verdict"]["reasons"])
    assert "tilt" in reasons or "flipped" in reasons or "excursion" in reasons


def _director_in_mission():
    """A flight director taken from the ground through take-off into the mission (3 s at 1 kHz),
    and the resting state it started from."""
    from controller.cascade import StateEstimate
    from controller.phases import FlightDirector

    d = FlightDirector(paper_square(), 60.0, ControllerConfig(), 7.26, 1e-3, 32.0)
    s = StateEstimate((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    for k in range(3000):
        t = k * 1e-3
        up = StateEstimate((0.0, 0.0, 0.2), (0.0, 0.0, 0.3), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)) if t > 1.3 else s
        d.step(t, up)
    assert d.phase == "mission"
    return d, s


def test_a_gps_that_fails_in_flight_is_a_failure_that_lands():
    """The companion's GPS timeout, planted through the phases: the vehicle lands where it is."""
    from controller.cascade import StateEstimate

    d, s = _director_in_mission()
    d.fail(3.0, "gps_timeout", StateEstimate((0.1, 0.2, 0.5), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)))
    cmd = d.step(3.001, s)
    assert d.phase == "landing" and d.failure == "gps_timeout"
    assert cmd.reference.position_m[:2] == (0.1, 0.2)


@pytest.mark.parametrize("roll_deg, z_m, cut", [(160.0, 0.8, True), (60.0, 0.8, False), (46.0, 0.0, True)])
def test_an_upset_not_recovered_in_time_cuts_the_motors_when_inverted_or_down(roll_deg, z_m, cut):
    """Past the recovery's timeout, an inverted vehicle (tilt > cut_tilt_deg), or one lying tilted
    on the ground, has its motors cut — the flight ends, a failure, the companion force-disarms —
    where one upright in the air still levels."""
    from controller.cascade import StateEstimate

    d, s = _director_in_mission()
    knocked = StateEstimate((0.0, 0.0, 0.8), (0.0, 0.0, 0.0), (math.radians(70.0), 0.0, 0.0), (0.0, 0.0, 0.0))
    then = StateEstimate((0.0, 0.0, z_m), (0.0, 0.0, 0.0), (math.radians(roll_deg), 0.0, 0.0), (0.0, 0.0, 0.0))
    phases = [d.step(3.0 + k * 1e-3, knocked if k < 100 else then).phase for k in range(6000)]
    assert phases[0] == "recover" and d.failure.startswith("upset_not_recovered")
    assert d.cut == cut and d.over == cut
    if cut:
        assert phases.index("landed") == pytest.approx(5000, abs=2)  # at the timeout, not before
        assert "motors cut" in d.transitions[-1][2]
    else:
        assert set(phases) == {"recover"}


def test_the_geofence_lands_a_vehicle_that_leaves_the_mission_and_cuts_one_that_keeps_going():
    """The fence is the mission's reference box (and where it armed) grown by fence_margin_m (5 m):
    4.9 m above it nothing happens; 5.5 m above it in the mission the vehicle lands where it is
    (``geofence``); still climbing while landing, past twice the margin, the motors are cut
    (``geofence_cut``) — and below the box is the ground's, never the fence's."""
    from controller.cascade import StateEstimate
    from controller.geofence import mission_box

    d, _ = _director_in_mission()
    lo, hi = mission_box(d.mission, d.duration)
    assert lo == [0.0, 0.0, 0.0] and hi == pytest.approx([0.6, 0.6, 0.6])  # the paper's square and climb

    def at(z, x=0.0):
        return StateEstimate((x, 0.0, z), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))

    top = hi[2]
    assert d.step(3.0, at(top + 4.9)).phase == "mission" and d.failure is None
    cmd = d.step(3.001, at(top + 5.5, x=0.2))
    assert d.phase == "landing" and d.failure == "geofence" and "outside the mission's box" in d.transitions[-1][2]
    assert cmd.reference.position_m[0] == pytest.approx(0.2) and not d.cut
    assert d.step(3.002, at(top + 9.9)).phase == "landing" and not d.cut  # the landing's to bring it back
    cmd = d.step(3.003, at(top + 10.5))
    assert d.cut and d.cut_reason == "geofence_cut" and d.failure == "geofence_cut" and d.phase == "landed"
    assert cmd.phase == "landed" and "motors cut" in d.transitions[-1][2]
    horizontal, _ = _director_in_mission()  # sideways the same: 10.5 m past the box's edge
    horizontal.step(3.0, at(1.0, x=hi[0] + 10.5))
    assert horizontal.cut and horizontal.cut_reason == "geofence_cut"
    below, _ = _director_in_mission()
    below.step(3.0, at(lo[2] - 20.0))  # a wrong estimate below the ground is not a fly-away
    assert not below.cut and below.failure is None


@pytest.mark.flight
def test_simulate_exits_non_zero_with_the_reason(tmp_path, capsys):
    gains = tmp_path / "g.toml"
    gains.write_text('bandwidth = "fixed"\n')
    args = ["simulate", "--no-figures", "--scenario", "paper-1", "--estimator", "truth", "--duration", "12",
            "--vehicle", str(tmp_path / "v.toml"), "--gains", str(gains), "--json", str(tmp_path / "m.json"),
            "--no-rrd"]  # fmt: skip
    (tmp_path / "v.toml").write_text((VEHICLE_DIR / "paper.toml").read_text()
                                     .replace("time_constant_s = 0.0", "time_constant_s = 0.02"))  # fmt: skip
    assert cli(args) == 2  # refused before it flies, with the check's reason
    assert "pre-flight check refused the flight: attitude bandwidth" in capsys.readouterr().err
    assert cli([*args, "--force"]) == 1  # flown anyway: it fails, and says why
    assert "flight failed" in capsys.readouterr().err
    args = ["simulate", "--no-figures", "--scenario", "paper-1", "--estimator", "truth", "--duration", "12",
            "--json", str(tmp_path / "ok.json"), "--no-rrd"]  # fmt: skip
    assert cli(args) == 0


def test_tilt_is_the_angle_between_body_and_world_z():
    r30, r40 = math.radians(30), math.radians(40)
    e = np.array([[r30, 0.0, 1.0], [0.0, math.radians(-20), 0.0], [r30, r40, 2]])
    expected = [30.0, 20.0, math.degrees(math.acos(math.cos(math.radians(30)) * math.cos(math.radians(40))))]
    np.testing.assert_allclose(tilt_deg(e), expected)


# -- upsets -------------------------------------------------------------------------------------


def _released(rate_hz, model, roll_deg=60.0, rate_rad_s=3.0):
    from sim.plant import InitialState

    sc = _scenario("hover", rate_hz=rate_hz, duration_s=10.0)
    sc.plant.model = model
    sc.reference_kind, sc.reference_args = "waypoints", {"points": [[0, 0, 0, 5]], "smoothing_s": 0.5}
    sc.plant.initial = InitialState(position_m=(0, 0, 5), euler_rad=(math.radians(roll_deg), 0, 0),
                                    body_rate_rad_s=(rate_rad_s, 0, 0),
                                    actuator_levels=(sc.plant.vehicle.hover_level(),) * 4)  # fmt: skip
    return sc


@pytest.mark.flight
@pytest.mark.parametrize("rate_hz, model", [(250.0, "paper"), (250.0, "rigid-body"), (1000.0, "rigid-body")])
def test_released_at_60_degrees_and_3_rad_s_it_is_back_in_hover_within_3_s(rate_hz, model):
    """Armed in the air at 60° of roll, rolling on at 3 rad/s, 5 m up (truth-fed: the estimator
    would have been running in the hand). "Back in hover": within 0.2 m of the hover point at
    under 0.3 m/s from then on; the vertical stays above 1 m throughout; the release is the
    vehicle's state at arming, so the flight is still a success."""
    from controller.phase_types import PHASES

    result, m = _fly(_released(rate_hz, model), estimator="truth")
    assert m["flight_ok"], m["verdict"]["reasons"]
    (upset,) = result.upsets
    assert upset["at_arming"] and upset["tilt_deg"] > 60.0 and upset["duration_s"] < 0.6
    f = result.full_record
    flying = slice(0, int(np.argmax(f.phase == PHASES.index("landing"))))
    pos, vel, t = f.position[flying], f.velocity, f.t[flying]
    if vel is None:
        vel = np.gradient(pos, t, axis=0)
    else:
        vel = vel[flying]
    away = (np.linalg.norm(pos - [0.0, 0.0, 5.0], axis=1) > 0.2) | (np.linalg.norm(vel, axis=1) > 0.3)
    back_s = t[np.nonzero(away)[0][-1] + 1]
    assert back_s < 3.0
    assert pos[:, 2].min() > 1.0 and pos[:, 2].min() > 4.0  # measured: 4.60 m at 250 Hz, 4.68 m at 1 kHz


def _knocked(tmp_path, roll_accel_rad_s2):
    path = tmp_path / "knock.toml"
    path.write_text(f"""name = "knock"
duration_s = 12.0
[plant]
model = "rigid-body"
vehicle = "paper"
[sensors]
profile = "rtk"
[reference]
kind = "hover"
position_m = [0.0, 0.0, 3.0]
[[disturbances.knock]]
start_s = 6.0
duration_s = 0.1
angular_accel_rad_s2 = [{roll_accel_rad_s2}, 0.0, 0.0]
""")
    sc = load_scenario(path)
    sc.plant.rate_hz = 250.0
    return sc


def test_a_knock_that_flips_the_vehicle_in_flight_is_recovered_and_is_a_failure(tmp_path):
    """1600 rad/s² of roll for 0.1 s at 3 m (more than the rotors can answer): the vehicle goes
    past 170°, the director levels it and resumes the mission, and the flight is reported as
    upset — never a success. A knock the laws absorb (1000 rad/s²: 44°) starts no recovery."""
    result, m = _fly(_knocked(tmp_path, 1600.0), estimator="truth")
    (upset,) = result.upsets
    assert not upset["at_arming"] and upset["tilt_deg"] > 170.0 and upset["resumed"] == "mission"
    assert upset["duration_s"] < 1.0
    assert not m["flight_ok"] and m["verdict"]["reasons"][0].startswith("upset: tilt")
    f = result.full_record
    after = (f.t > upset["start_s"]) & (f.t < upset["start_s"] + 5.0)
    assert f.position[after, 2].min() > 1.5  # measured 2.29 m
    assert np.linalg.norm(f.position[f.t > upset["end_s"] + 4.0][0] - [0.0, 0.0, 3.0]) < 0.1
    result, m = _fly(_knocked(tmp_path, 1000.0), estimator="truth")
    assert not result.upsets and m["flight_ok"], m["verdict"]["reasons"]
    assert 35.0 < m["verdict"]["tilt_max_deg"] < 50.0


def test_an_upset_is_recovered_on_the_estimate_too(tmp_path):
    """ESKF-fed (rtk sensors): a knock of 1200 rad/s² for 0.1 s at 3 m flips the vehicle past
    130° at up to ~30 rad/s (inside the gyro's 35 rad/s range, so the attitude estimate follows
    it); levelled within 1.5 s on the estimate, the estimate within 5 cm of the truth throughout,
    never below 0.8 m, back at the hover point, and reported as an upset."""
    result, m = _fly(_knocked(tmp_path, 1200.0), estimator="eskf")
    (upset,) = result.upsets
    assert upset["tilt_deg"] > 120.0 and upset["resumed"] == "mission"
    assert upset["duration_s"] < 1.5  # measured 1.07 s (truth-fed 1.02 s)
    assert not m["flight_ok"] and m["verdict"]["reasons"][0].startswith("upset: tilt")
    f = result.full_record
    after = (f.t > upset["start_s"]) & (f.t < upset["start_s"] + 5.0)
    assert np.linalg.norm(f.est_position - f.position, axis=1)[after].max() < 0.05  # measured 1.7 cm
    assert f.position[after, 2].min() > 0.8  # measured 1.02 m
    assert np.linalg.norm(f.position[f.t > upset["end_s"] + 4.0][0] - [0.0, 0.0, 3.0]) < 0.1


def test_the_recovery_levels_about_the_right_axis_and_bounds_the_sideways_push():
    from controller.cascade import CascadeController, StateEstimate
    from controller.config import RecoveryConfig
    from controller.model import vehicle_model_from_sim
    from sim.vehicle import load_vehicle

    model = vehicle_model_from_sim(load_vehicle("paper"))
    c = CascadeController(model, dt_s=0.004)
    cfg = RecoveryConfig()

    def at(roll, pitch, rates=(0.0, 0.0, 0.0), vz=0.0):
        return c.recover(StateEstimate((0, 0, 5), (0, 0, vz), (roll, pitch, 0.3), rates), cfg)

    right, nose_up = at(math.radians(40), 0.0), at(0.0, math.radians(40))
    assert right.moments_nm[0] < 0 and abs(right.moments_nm[1]) < 1e-12  # roll back, nothing else
    assert nose_up.moments_nm[1] < 0 and abs(nose_up.moments_nm[0]) < 1e-12
    np.testing.assert_allclose(right.attitude_ref_rad, [0.0, 0.0, 0.3])  # the heading is held
    # The rate demand is the tilt's rotation vector times the angle gain, limited.
    k_angle = cfg.rate_gain_per_s * c.attitude_speedup / cfg.rate_to_angle_gain_ratio
    small = at(math.radians(5), 0.0)
    assert small.attitude_rate_ref_rad_s[0] == pytest.approx(-k_angle * math.radians(5))
    assert at(math.radians(120), 0.0).attitude_rate_ref_rad_s[0] == -cfg.rate_limit_rad_s
    # Level and still: the weight, plus the vertical-speed feedback when falling.
    assert at(0.0, 0.0).thrust_n == pytest.approx(model.weight_n)
    assert at(0.0, 0.0, vz=-1.0).thrust_n == pytest.approx(model.mass_kg * (model.gravity_m_s2 + cfg.climb_gain_per_s))
    # Tilted: never more than max_lateral_accel sideways; inverted: the floor, and finite.
    for deg in (20.0, 45.0, 60.0, 85.0):
        out = at(math.radians(deg), 0.0)
        assert out.thrust_n * math.sin(math.radians(deg)) / model.mass_kg <= cfg.max_lateral_accel_m_s2 + 1e-9
    upside_down = at(math.pi, 0.0)
    assert upside_down.thrust_n == pytest.approx(0.2 * model.weight_n) and np.isfinite(upside_down.levels).all()
    assert abs(upside_down.moments_nm[0]) > 0
