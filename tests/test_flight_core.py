"""The flight core as a unit: every failsafe and every phase transition, no process and no socket.

The core (:class:`controller.flight.FlightCore`) is driven here as a runner drives it — samples in,
``step(t, armed)``, the runner's flags — with the estimate scripted by the test (a state the
vehicle "is in"), so that each rule is met exactly when the test says and nothing else moves.
"""

from __future__ import annotations

import math

import pytest

from controller.cascade import StateEstimate
from controller.config import ControllerConfig
from controller.flight import NOTICES, FailsafeConfig, FlightCore, TruthState
from controller.phases import Phase
from controller.reference import ReferenceSample
from hil.build import make_core
from hil.scenario_file import load_scenario

RATE = 250.0
DT = 1.0 / RATE


class Scripted(TruthState):
    """An estimator whose estimate the test sets (the Estimator protocol, nothing more): the truth
    state's members, with a GPS, a readiness and a divergence the test sets."""

    uses_gps = True

    def __init__(self) -> None:
        super().__init__()
        self.now = _at((0.0, 0.0, 0.0))
        self.is_ready = True
        self.samples = 0

    def update(self, sample) -> bool:
        self.samples += 1
        return True

    def state(self) -> StateEstimate:
        return self.now

    def ready(self) -> bool:
        return self.is_ready and not self.health.diverged

    def position_sigma_m(self):
        return (0.01, 0.01, 0.01)


class StillAbove:
    """A mission that starts in the air: hold (0, 0, 1) from t = 0."""

    def sample(self, t: float) -> ReferenceSample:
        return ReferenceSample((0.0, 0.0, 1.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0)


def _at(p, v=(0.0, 0.0, 0.0), euler=(0.0, 0.0, 0.0)) -> StateEstimate:
    return StateEstimate(tuple(p), tuple(v), tuple(euler), (0.0, 0.0, 0.0))


def _core(scenario="hover", duration_s=5.0, failsafes=None, wait_for_start=False, **controller) -> tuple:
    sc = load_scenario(scenario, duration_s=duration_s)
    sc.plant.rate_hz = RATE
    est = Scripted()
    core = make_core(sc, ControllerConfig(kernel="python", **controller), est, failsafes=failsafes,
                     wait_for_start=wait_for_start)  # fmt: skip
    return core, est


class Flight:
    """Steps a core period by period; ``follow``: the estimate is the phases' reference (a vehicle
    that tracks perfectly), else it stays where the test puts it."""

    def __init__(self, core: FlightCore, est: Scripted) -> None:
        self.core, self.est, self.t = core, est, 0.0
        self.armed = False
        self.gps = True  # a 3D fix with every step

    def step(self, follow: bool = True):
        core, t = self.core, self.t
        if self.gps:
            core.gps_fix(t)
        self.armed = self.armed or core.wants_armed  # the board acknowledges at once
        cyc = core.step(t, armed=self.armed)
        if follow and cyc.command is not None and core.director.phase not in (Phase.SPOOL_UP,):
            ref = cyc.command.reference
            if core.director.phase == Phase.TAKEOFF and not cyc.command.fly:  # the ramp: lifts off at the weight
                thrust = cyc.output.thrust_n if cyc.output is not None else 0.0
                z = self.est.now.position_m[2] + (0.002 if thrust > core.director.weight else 0.0)
                self.est.now = _at((0.0, 0.0, z), (0.0, 0.0, 0.5 if z > 0 else 0.0))
            else:
                self.est.now = _at(ref.position_m, ref.velocity_m_s)
        self.t = round(t + DT, 9)
        return cyc

    def until(self, phase: Phase, limit_s: float = 60.0, follow: bool = True):
        end = self.t + limit_s
        while self.core.director.phase != phase:
            assert self.t < end, f"never reached {phase}: {self.core.director.transitions[-3:]}"
            self.step(follow)
        return self

    def run(self, seconds: float, follow: bool = True):
        for _ in range(int(round(seconds * RATE))):
            self.step(follow)
        return self


def _whys(core) -> list[tuple[str, str]]:
    return [(str(p), w) for _, p, w in core.director.transitions]


# -- the phases ------------------------------------------------------------------------------


def test_a_clean_flight_goes_through_every_phase_and_is_disarmed_only_when_the_board_says_so():
    core, est = _core()
    f = Flight(core, est).until(Phase.LANDED, limit_s=40.0)
    phases = [p for p, _ in _whys(core)]
    phases = [p for i, p in enumerate(phases) if i == 0 or p != phases[i - 1]]
    assert phases == ["wait_estimate", "arming", "spool_up", "takeoff", "mission", "landing", "landed"]
    assert core.over and not core.force_disarm and core.failures() == [] and core.events == []
    assert core.armed_at_s is not None and core.armed_at_s < core.director.mission_start_s
    f.run(1.0)
    assert core.director.phase == Phase.LANDED  # no acknowledgement yet: not disarmed
    core.disarmed(f.t)
    assert core.director.phase == Phase.DISARMED and _whys(core)[-1] == ("disarmed", "disarmed")


def test_it_waits_for_the_estimate_and_the_arm():
    core, est = _core()
    est.is_ready = False
    f = Flight(core, est).run(2.0)
    assert core.director.phase == Phase.WAIT_ESTIMATE and not core.wants_armed
    est.is_ready = True
    f.step()
    assert core.director.phase == Phase.ARMING and core.wants_armed
    assert core.armed_at_s is None  # not until the board has armed
    f.step()
    assert core.director.phase == Phase.SPOOL_UP and core.armed_at_s == pytest.approx(f.t - DT)


def test_wait_for_start_holds_it_on_the_ground_until_a_start_or_a_take_off():
    core, est = _core(wait_for_start=True)
    f = Flight(core, est).run(1.0)
    assert core.director.phase == Phase.ARMING and not core.wants_armed
    assert core.takeoff(0.2) == "altitude 0.2 m: 0.5 to 50 m above the ground"
    assert core.takeoff(1.5) is None and core.wants_armed
    assert core.takeoff(2.0) == "not on the ground, waiting" and core.start() is None
    f.until(Phase.HOLD, limit_s=20.0)
    assert "at the take-off altitude (1.5 m)" in _whys(core)[-1][1]
    f.run(1.0)
    assert est.now.position_m[2] == pytest.approx(1.5, abs=1e-6) and core.director.mission_start_s is None
    assert core.resume(f.t) is None and core.director.phase == Phase.MISSION


def test_commands_in_flight_land_hold_resume_return_and_kill():
    core, est = _core(duration_s=30.0)
    f = Flight(core, est).until(Phase.MISSION, limit_s=20.0).run(2.0)
    assert core.hold(f.t) is None and core.director.phase == Phase.HOLD
    stopped = core.director.mission_start_s
    f.run(1.0)
    assert core.resume(f.t) is None and core.director.mission_start_s == pytest.approx(stopped + 1.0, abs=2 * DT)
    assert core.return_home(f.t) is None and core.director.phase == Phase.RETURN
    f.until(Phase.LANDING, limit_s=20.0)
    assert _whys(core)[-1] == ("landing", "returned above the take-off point")
    assert core.land(f.t) is None  # already landing: taken
    core.kill(f.t, "test")
    assert core.over and core.force_disarm and core.failures() == ["kill"]
    assert [e["reason"] for e in core.events] == ["kill"]
    assert core.hold(f.t) == "not in flight: landed" and core.land(f.t) == "on the ground"


def test_reconfigure_on_the_ground_keeps_a_commanded_take_off_and_the_events():
    core, est = _core(wait_for_start=True)
    Flight(core, est).run(0.5)
    core.note("rate_adopted", 0.1, "test")
    assert core.takeoff(2.0) is None
    sc = load_scenario("hover", duration_s=5.0)
    sc.plant.rate_hz = 200.0
    other = make_core(sc, ControllerConfig(kernel="python"), Scripted())
    core.reconfigure(other.cascade, other.director, rate_hz=200.0)
    assert core.director is other.director and core.director.takeoff_altitude_m == 2.0
    assert core.rate_hz == 200.0 and core.events[0]["reason"] == "rate_adopted" and core.failures() == []


# -- the failsafes --------------------------------------------------------------------------


def test_an_estimate_never_ready_halts_the_core_on_the_ground():
    core, est = _core(failsafes=FailsafeConfig(estimate_timeout_s=2.0))
    est.is_ready = False
    f = Flight(core, est).run(2.5)
    assert core.halted == "estimate_not_ready" and not core.wants_armed
    assert f.step().hold and core.failures() == ["estimate_not_ready"] and core.armed_at_s is None


@pytest.mark.parametrize("when", ["arming", "flying"])
def test_a_diverged_estimator_halts_the_core_with_a_level_hold(when):
    core, est = _core()
    f = Flight(core, est)
    f.until(Phase.ARMING) if when == "arming" else f.until(Phase.MISSION, limit_s=20.0)
    est.health.diverged = True
    cyc = f.step()
    assert cyc.hold and cyc.output is None and core.halted == "estimator_diverged"
    assert core.failures() == ["estimator_diverged"]


def test_a_diverged_estimator_before_the_estimate_is_ready_is_no_failsafe():
    core, est = _core()
    est.is_ready = False
    est.health.diverged = True
    Flight(core, est).run(1.0)
    assert core.halted is None and core.events == []


def test_no_gps_fix_for_the_timeout_lands_where_the_estimate_is():
    core, est = _core(duration_s=20.0)
    f = Flight(core, est).until(Phase.MISSION, limit_s=20.0).run(1.0)
    f.gps = False
    lost = f.t - DT
    f.until(Phase.LANDING, limit_s=3.0)
    (e,) = core.events
    assert e["reason"] == "gps_timeout" and e["at_s"] == pytest.approx(lost + 1.0, abs=2 * DT)
    assert _whys(core)[-1] == ("landing", "gps_timeout") and core.failures() == ["gps_timeout"]


def test_the_gps_timeout_counts_from_arming_not_from_the_first_sample():
    """A board whose GPS has no fix for seconds before arming (jMAVSim's 9.5 s) is no GPS failure."""
    core, est = _core()
    est.is_ready = False
    f = Flight(core, est)
    f.gps = False
    f.run(5.0)
    est.is_ready, f.gps = True, True
    f.until(Phase.MISSION, limit_s=20.0).run(2.0)
    assert core.events == []


def test_far_from_the_reference_for_the_hold_time_lands_where_it_is():
    core, est = _core(duration_s=20.0, failsafes=FailsafeConfig(watchdog_position_m=2.0, watchdog_hold_s=1.0))
    f = Flight(core, est).until(Phase.MISSION, limit_s=20.0).run(1.0)
    est.now = _at((2.5, 0.0, 1.0))  # blown 2.5 m off, held there
    away = f.t
    f.run(0.9, follow=False)
    assert core.director.phase == Phase.MISSION  # not yet: 1 s
    f.run(0.2, follow=False)
    (e,) = core.events
    assert e["reason"] == "position_watchdog" and e["at_s"] == pytest.approx(away + 1.0, abs=2 * DT)
    assert "2.5 m from the reference" in e["detail"] and core.director.phase == Phase.LANDING
    assert core.director._descent.sample(f.t).position_m[0] == pytest.approx(2.5, abs=1e-6)  # it lands there


def test_late_cycles_past_the_fraction_land_it_and_a_few_do_not():
    core, est = _core(duration_s=20.0, failsafes=FailsafeConfig(deadline_watchdog_fraction=0.2))
    f = Flight(core, est)
    core.feed_deadline(0.0, True)  # before arming: not watched
    assert core._late == 0
    f.until(Phase.MISSION, limit_s=20.0)
    for k in range(int(RATE)):  # one late cycle in ten: under the 20 %
        f.step()
        core.feed_deadline(f.t, k % 10 == 0)
    assert core.events == []
    for k in range(int(RATE)):  # one in three
        f.step()
        core.feed_deadline(f.t, k % 3 == 0)
    (e,) = core.events
    assert e["reason"] == "deadline_watchdog" and core.director.phase == Phase.LANDING
    assert e["detail"].endswith(f"of the last {int(RATE)} cycles late")


def test_an_operator_stop_lands_it_and_fails_the_flight():
    core, est = _core(duration_s=20.0)
    f = Flight(core, est).until(Phase.MISSION, limit_s=20.0)
    core.operator_stop(f.t)
    assert core.director.phase == Phase.LANDING and core.failures() == ["operator_stop"]
    f.until(Phase.LANDED, limit_s=20.0)
    assert core.failures() == ["operator_stop"] and not core.force_disarm


def test_the_geofence_lands_and_twice_past_it_cuts():
    core, est = _core(duration_s=20.0)
    f = Flight(core, est).until(Phase.MISSION, limit_s=20.0)
    est.now = _at((6.0, 0.0, 1.0))  # past the box and the 5 m margin
    f.step(follow=False)
    assert core.director.phase == Phase.LANDING and core.failures() == ["geofence"]
    assert core.events[0]["reason"] == "geofence" and "outside the mission's box" in core.events[0]["detail"]
    est.now = _at((11.0, 0.0, 1.0))
    f.step(follow=False)
    assert core.over and core.force_disarm and core.director.cut_reason == "geofence_cut"
    assert core.failures() == ["geofence", "geofence_cut"]  # the event, then the escalation


def test_an_upset_is_recovered_and_still_fails_the_flight():
    core, est = _core(duration_s=20.0)
    f = Flight(core, est).until(Phase.MISSION, limit_s=20.0)
    est.now = _at((0.0, 0.0, 1.0), euler=(math.radians(60.0), 0.0, 0.0))
    f.step(follow=False)
    assert core.director.phase == Phase.RECOVER
    est.now = _at((0.0, 0.0, 1.0))
    f.run(0.2, follow=False)
    assert core.director.phase == Phase.MISSION
    (upset,) = core.failures()
    assert upset.startswith("upset: tilt 60 deg") and "recovered in" in upset


def test_an_upset_inverted_past_the_recovery_time_cuts_the_motors():
    core, est = _core(duration_s=20.0)
    f = Flight(core, est).until(Phase.MISSION, limit_s=20.0)
    est.now = _at((0.0, 0.0, 1.0), euler=(math.radians(120.0), 0.0, 0.0))
    f.run(5.1, follow=False)
    assert core.over and core.force_disarm and core.director.cut_reason == "upset_cut"
    reasons = core.failures()
    assert reasons[0].startswith("upset_not_recovered: still 120 deg") and "upset_cut" in reasons
    assert [e["reason"] for e in core.events] == ["upset_not_recovered", "upset_cut"]


def test_the_runners_own_failsafes_are_failures_and_notices_are_not():
    core, est = _core()
    Flight(core, est).run(0.5)
    for n in NOTICES:
        core.note(n, 0.1)
    core.note("imu_timeout", 0.2, "no IMU sample for 0.30 s")
    core.note("board_lost", 0.3)
    assert core.failures() == ["imu_timeout", "board_lost"]
    core.halt("mode_taken", 0.4)
    assert core.halted == "mode_taken" and core.failures() == ["imu_timeout", "board_lost", "mode_taken"]


# -- the catch-up -------------------------------------------------------------------------------


def test_missed_periods_are_stepped_through_and_a_long_gap_is_not():
    core, est = _core(duration_s=20.0)
    f = Flight(core, est).until(Phase.MISSION, limit_s=20.0).run(0.5)
    steps = core.catch_up_steps
    f.t = round(f.t + 3 * DT, 9)  # three samples lost
    f.step()
    assert core.catch_up_steps == steps + 3 and core.long_gaps == 0
    f.t = round(f.t + 0.2, 9)  # 0.2 s: past CATCH_UP_MAX_S
    f.step()
    assert core.catch_up_steps == steps + 3 and core.long_gaps == 1


# -- landing -------------------------------------------------------------------------------------


def test_a_landing_that_times_out_in_the_air_lands_on_and_is_a_failure():
    core, est = _core(duration_s=2.0, landing_timeout_s=3.0)
    f = Flight(core, est).until(Phase.LANDING, limit_s=20.0)
    est.now = _at((0.0, 0.0, 1.0))  # it does not come down (an updraft, a stuck estimate)
    f.run(3.1, follow=False)
    assert core.director.phase == Phase.LANDING and core.failures() == ["landing_timeout"]
    assert "still 1.0 m up, landing on" in _whys(core)[-1][1]
    f.run(3.0, follow=False)
    assert core.over and _whys(core)[-1] == ("landed", "landing_timeout")


def test_a_landing_that_times_out_on_the_ground_is_landed():
    core, est = _core(duration_s=2.0, landing_timeout_s=3.0)
    f = Flight(core, est).until(Phase.LANDING, limit_s=20.0)
    est.now = _at((0.0, 0.0, 0.1))  # 10 cm up, a land detector that never agrees
    f.run(3.1, follow=False)
    assert core.over and core.failures() == ["landing_timeout"]


def test_a_mission_that_ends_at_speed_brakes_before_it_descends():
    """A circle at 2 m/s (2 m across: its 2 m/s² inside the governor's limit): the landing's reference
    starts with the mission's own motion and slows to rest within that limit, then descends there
    (it used to step from 2 m/s to rest: 36-41° of tilt on jMAVSim)."""
    core, est = _core("circle", duration_s=14.0)
    core.director.mission = type(core.director.mission)(radius_m=2.0, period_s=2.0 * math.pi, altitude_m=1.0)
    f = Flight(core, est).until(Phase.LANDING, limit_s=40.0)
    landing = core.director._descent
    end = core.last.command.reference  # the landing's first reference
    assert math.hypot(*end.velocity_m_s[:2]) == pytest.approx(2.0, rel=0.05)  # from the mission's motion
    t = [landing.t0 + k * DT for k in range(int((landing.t_end - landing.t0) / DT) + 2)]
    refs = [landing.sample(x) for x in t]
    speed = [math.hypot(*r.velocity_m_s[:2]) for r in refs]
    accel = [math.hypot(*r.accel_m_s2[:2]) for r in refs]
    limits = core.director.cfg.limits
    assert max(accel) <= limits.horizontal_accel_m_s2 + 1e-6
    k_brake = int((landing.braking_until_s - landing.t0) / DT)
    assert all(b <= a + 1e-9 for a, b in zip(speed[:k_brake], speed[1:k_brake]))  # slows, never speeds up
    assert speed[k_brake + 1] < 1e-6 and refs[k_brake + 1].position_m[2] == pytest.approx(1.0, abs=1e-6)
    assert refs[-1].position_m[2] == pytest.approx(0.0, abs=1e-9) and max(speed[k_brake + 1:]) < 1e-6
    f.until(Phase.LANDED, limit_s=20.0)


def test_the_brake_is_smooth_from_any_motion_and_ends_at_rest():
    from controller.moves import BrakeMove

    for v0, a0 in [((2.0, 0.0, 0.0), (0.0, 4.0, 0.0)), ((0.0, -1.0, 0.5), (0.3, 0.0, -1.0)), ((0.0,) * 3, (1.0, 0, 0))]:
        b = BrakeMove((1.0, 2.0, 3.0), v0, a0, 0.3, 10.0, 2.0, 5.0)
        s0 = b.sample(10.0)
        assert s0.position_m == pytest.approx((1.0, 2.0, 3.0)) and s0.velocity_m_s == pytest.approx(v0)
        assert s0.accel_m_s2 == pytest.approx(a0)
        end = b.sample(b.t_end)
        assert end.velocity_m_s == pytest.approx((0.0,) * 3, abs=1e-9)
        assert end.accel_m_s2 == pytest.approx((0.0,) * 3, abs=1e-9)
        dt = 1e-4  # the velocity is the position's derivative, the acceleration the velocity's
        mid = b.t0 + 0.37 * b.duration
        p0, p1, pm = b.sample(mid - dt), b.sample(mid + dt), b.sample(mid)
        for k in range(3):
            assert (p1.position_m[k] - p0.position_m[k]) / (2 * dt) == pytest.approx(pm.velocity_m_s[k], abs=1e-6)
            assert (p1.velocity_m_s[k] - p0.velocity_m_s[k]) / (2 * dt) == pytest.approx(pm.accel_m_s2[k], abs=1e-5)
        # along each axis it never turns back: the velocity keeps its sign until it is zero
        vs = [b.sample(b.t0 + b.duration * u / 200).velocity_m_s for u in range(201)]
        for k in range(3):
            signs = {math.copysign(1, v[k]) for v in vs if abs(v[k]) > 1e-9}
            assert len(signs) <= 1


def test_a_release_by_a_holding_ground_is_settled_before_the_mission_starts():
    """A mission that starts above the ground (``waypoints`` from 1 m) after a release: the climb is
    led from the vehicle's motion and the mission's clock starts once it is still at the start."""
    core, est = _core(duration_s=5.0)
    core.director.mission = StillAbove()
    f = Flight(core, est).until(Phase.TAKEOFF)
    while core.director._thrust < 1.3 * core.director.weight:  # the ground holds it while the ramp rises
        f.step(follow=False)
    est.now = _at((0.0, 0.0, 0.06), (0.0, 0.0, 0.8))  # let go: up at 0.8 m/s
    f.step(follow=False)
    assert "released by the ground at 1.3" in _whys(core)[-1][1] and core.director.mission_start_s is None
    f.run(0.3)
    assert core.director.phase == Phase.TAKEOFF and core.director.mission_start_s is None  # settling
    f.until(Phase.MISSION, limit_s=10.0)
    assert _whys(core)[-1] == ("mission", "settled after the release")
    assert core.director.mission_start_s == pytest.approx(f.t - DT)  # its clock from the settle, not the release
    assert est.now.position_m == pytest.approx((0.0, 0.0, 1.0), abs=0.1) and core.failures() == []
