"""The companion's transport pieces as units: the link's state machine with the board, the IMU
stream's checks, the board profiles' dialects and defaults — no process, no socket (a link that
keeps what is sent, a clock the test turns)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as M

from controller.cascade import ControlOutput
from firmware_link.boards import BOARDS, BoardOptions, board_class
from firmware_link.boards.ardupilot import ArduPilotBoard
from firmware_link.boards.px4_sim import Px4SimBoard
from firmware_link.codec import ARMED_FLAG, Codec
from firmware_link.imu_stream import IMU_JUMP_LIMIT_S, ImuStream
from firmware_link.link_phases import DISARM_RESEND_S, LinkPhase, LinkPhases
from hil.scenario_file import load_scenario
from hil.session import apply_profile
from sim.vehicle import load_vehicle


class Kept:
    """A link that keeps what it is given (the wire's bytes not needed here)."""

    def __init__(self) -> None:
        self.codec = Codec(1, 191)
        self.sent: list = []
        self.hot: list = []

    def send(self, msg) -> None:
        self.sent.append(msg)

    def send_hot(self, name, flat) -> None:
        self.hot.append((name, flat))


class Core:
    """What LinkPhases asks of the flight core."""

    def __init__(self) -> None:
        self.wants_armed = False
        self.over = False
        self.force_disarm = False
        self.events: list = []
        self.disarmed_at: float | None = None

    def note(self, reason, t=None, detail=None) -> None:
        self.events.append((reason, t, detail))

    def disarmed(self, t) -> None:
        self.disarmed_at = t


class Clock:
    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def _model():
    from controller.model import vehicle_model_from_sim

    return vehicle_model_from_sim(load_vehicle("paper"))


def _phases(board_cls=None, mode="motors"):
    link, core, clock = Kept(), Core(), Clock()
    cls = board_cls or BOARDS["board"]
    board = cls(link, _model(), [500.0] * 4, BoardOptions(mode=mode))
    return LinkPhases(board, core, clock), link, core, clock


def _armed_phases(accepted: bool = True):
    """Phases of a board asked to arm at 1 s and answering ``accepted`` (the flight running if so)."""
    ph, link, core, clock = _phases()
    ph.heartbeat(False, False, 0.0)
    core.wants_armed = True
    ph.before_step(1.0)
    ph.ack(accepted, 1.0)
    return ph, link, core, clock


def _output(thrust=7.0, levels=(500.0,) * 4, euler=(0.1, -0.2, 0.5)) -> ControlOutput:
    z3 = np.zeros(3)
    return ControlOutput(thrust, np.array([0.01, -0.02, 0.0]), np.array(levels), np.zeros(4), np.array(euler), z3,
                         np.zeros(6), np.zeros(6), z3, True)  # fmt: skip


# -- the link's phases ---------------------------------------------------------------------------


def test_the_arm_and_the_disarm_as_the_board_confirms_them_each_logged():
    ph, link, core, clock = _phases()
    ph.heartbeat(False, False, 0.0)
    assert ph.phase is LinkPhase.READY
    ph.before_step(1.0)
    assert ph.phase is LinkPhase.READY and not link.sent  # the core does not want it yet
    core.wants_armed = True
    ph.before_step(1.004)
    assert ph.phase is LinkPhase.ARMING and link.sent[-1].command == M.MAV_CMD_COMPONENT_ARM_DISARM
    ph.before_step(1.5)
    assert len(link.sent) == 1  # under a second: not asked again
    ph.before_step(2.1)
    assert len(link.sent) == 2  # no answer for a second: asked again
    ph.ack(True, 2.2)
    assert ph.flying and ph.armed_at_s == 1.004
    core.over, core.force_disarm = True, True
    clock.now = 10.0
    ph.after_step(30.0)
    assert ph.phase is LinkPhase.DISARMING and link.sent[-1].param1 == 0.0 and link.sent[-1].param2 == 21196.0
    assert core.disarmed_at is None  # asked, not confirmed
    ph.ack(True, 30.01)
    assert ph.done and core.disarmed_at == 30.01
    assert [p for _, p, _ in ph.log] == ["ready", "arming", "flying", "disarming", "done"]
    assert ph.log[-2][2] == "landed: the disarm asked with force"


def test_a_refused_disarm_is_asked_again_and_never_called_disarmed():
    ph, link, core, clock = _armed_phases()
    core.over = True
    ph.after_step(20.0)
    ph.ack(False, 20.01)
    ph.heartbeat(True, False, 20.02)  # still armed
    sent = len(link.sent)
    clock.now += DISARM_RESEND_S + 0.01
    ph.tick(clock.now, 20.3)
    assert len(link.sent) == sent + 1 and ph.phase is LinkPhase.DISARMING
    clock.now += ph.board.disarm_timeout_s
    ph.tick(clock.now, 22.5)
    assert ph.done and core.disarmed_at is None
    assert core.events == [("disarm_refused", 22.5, "refused 1 times")]


def test_a_disarmed_heartbeat_confirms_a_disarm_whose_acknowledgement_was_lost():
    ph, link, core, clock = _armed_phases()
    core.over = True
    ph.after_step(5.0)
    ph.heartbeat(False, False, 5.3)
    assert ph.done and core.disarmed_at == 5.3 and "HEARTBEAT" in ph.log[-1][2]


def test_a_refused_arm_ends_the_flight_on_the_ground_and_a_failsafe_heartbeat_in_flight_ends_it():
    ph, link, core, clock = _armed_phases(accepted=False)
    assert ph.done and core.events == [("arm_denied", 1.0, "the board refused the arm")]
    ph, link, core, clock = _armed_phases()
    ph.heartbeat(True, True, 4.0)
    assert ph.done and core.events[-1][0] == "board_failsafe"


def test_refused_on_the_ground_before_arming_is_done_without_a_command():
    ph, link, core, clock = _phases()
    ph.heartbeat(False, False, 0.0)
    core.over = True  # the phases landed before arming (a ground station's disarm, a rate refused)
    ph.before_step(1.0)
    assert ph.done and not link.sent and core.events == []


def test_px4_sim_is_armed_by_its_setpoints_and_disarmed_by_them():
    ph, link, core, clock = _phases(Px4SimBoard)
    ph.heard("the board's first sensor step")
    core.wants_armed = True
    ph.before_step(1.0)
    assert ph.flying and not link.sent  # no command: the armed bit rides in the setpoint
    ph.board.setpoint(1.0, _output(), (0.0, 0.0, 0.0), ph.armed_or_arming, False)
    name, flat = link.hot[-1]
    assert name == "HIL_ACTUATOR_CONTROLS" and flat[-1] == M.MAV_MODE_FLAG_SAFETY_ARMED
    core.over = True
    ph.after_step(9.0)
    assert ph.done and core.disarmed_at == 9.0
    ph.board.setpoint(9.0, _output(), (0.0, 0.0, 0.0), ph.armed_or_arming, True)
    assert link.hot[-1][1][-1] == 0  # the disarm
    ph.board.heartbeat(True)
    assert link.sent[-1].base_mode & ARMED_FLAG


# -- the IMU stream -------------------------------------------------------------------------------


def test_the_imu_stream_refuses_old_stamps_and_jumps_and_allows_for_its_own_stall():
    s = ImuStream()
    assert s.take(1.0, 100.0, 250.0) == "ok" and s.ended is None and s.rate is None
    assert s.take(1.0, 100.001, 250.0) == "repeat" and s.take(0.5, 100.001, 250.0) == "old"
    assert s.take(1.0 + IMU_JUMP_LIMIT_S + 0.1, 100.004, 250.0) == "jump"  # ahead of the wall clock
    assert s.last_t == 1.0  # a refused stamp is never adopted
    assert s.take(2.0, 101.0, 250.0) == "ok"  # a second of the board's clock in a second of ours
    s.stalled(2.0)  # this process did not run for 2 s: the board's samples of that time come in a burst
    assert s.take(3.2, 102.21, 250.0) == "ok"  # (1.2 s of samples after 1.21 s, 2 s of it stalled: the credit)
    assert s.take(5.0, 102.22, 250.0) == "jump"  # the credit is spent


def test_the_rate_is_measured_by_the_mean_without_the_gaps_of_lost_samples():
    def measure(intervals, configured):
        s, t, out = ImuStream(), 0.0, []
        s.take(t, t, configured)
        for dt in intervals:
            t += dt
            assert s.take(t, t, configured) == "ok"
            out.append(s.rate)
        return [r for r in out if r is not None]

    # A stack's 250 Hz stream from a 400 Hz loop: 2.5 and 5 ms by turns (the median says 200 or 400).
    (rate,) = measure([0.0025, 0.005] * 15, 1000.0)
    assert rate == pytest.approx(1.0 / 0.00375)
    # 250 Hz with every fifth sample lost: 250, not the 200 of the plain mean.
    (rate,) = measure([0.008 if k % 5 == 4 else 0.004 for k in range(30)], 1000.0)
    assert rate == pytest.approx(250.0)
    assert measure([0.004] * 30, 250.0) == []  # the configured rate: nothing to say


def test_a_silence_is_a_gap_until_it_fails_then_a_recovery():
    s = ImuStream()
    s.take(1.0, 10.0, 250.0)
    assert s.silence(10.04, 0.05, 0.25) == (pytest.approx(0.04), False)
    assert s.silence(10.1, 0.05, 0.25)[1] is False
    s.take(1.1, 10.12, 250.0)
    assert s.ended == ("imu_gap", "120 ms without an IMU sample, held level")
    s.take(1.104, 10.124, 250.0)
    assert s.ended is None  # said once
    assert s.silence(10.5, 0.05, 0.25) == (pytest.approx(0.376), True)
    assert s.silence(10.6, 0.05, 0.25)[1] is False  # said once
    s.take(1.6, 10.7, 250.0)
    assert s.ended == ("imu_recovered", None)


# -- the boards ------------------------------------------------------------------------------


def test_each_board_refuses_the_setpoints_it_does_not_take_saying_what_it_does():
    with pytest.raises(ValueError, match="px4-sim profile takes motors setpoints"):
        Px4SimBoard(Kept(), _model(), [500.0] * 4, BoardOptions(mode="rates"))
    with pytest.raises(ValueError, match="ArduCopter takes the position loop's attitude target"):
        ArduPilotBoard(Kept(), _model(), [500.0] * 4, BoardOptions(mode="rates"))
    with pytest.raises(ValueError, match="expected one of board, px4-sim, ardupilot"):
        board_class("betaflight")


def test_the_bundled_boards_rate_setpoint_asks_the_rate_that_gives_the_moment():
    link = Kept()
    model = _model()
    board = BOARDS["board"](link, model, [500.0] * 4, BoardOptions(mode="rates", board_rate_p=(20.0, 20.0, 20.0)))
    out = _output(thrust=4.0 * model.thrust_max_n * 0.5)
    board.setpoint(2.0, out, (0.1, 0.2, 0.3), True, False)
    name, flat = link.hot[-1]
    assert name == "SET_ATTITUDE_TARGET" and flat[0] == 2000
    p, q, r, thrust = flat[5:9]
    inertia = model.inertia_kg_m2
    assert p == pytest.approx(0.1 + 0.01 / (inertia[0] * 20.0))
    assert q == pytest.approx(-(0.2 - 0.02 / (inertia[1] * 20.0)))
    assert r == pytest.approx(-0.3) and thrust == pytest.approx(0.5)
    assert board.reanswer() and link.hot[-1] == link.hot[-2]


def test_ardupilot_flies_the_attitude_target_and_on_the_ground_asks_for_nothing_it_could_take_for_flight():
    link = Kept()
    board = ArduPilotBoard(link, _model(), [500.0] * 4, BoardOptions(mode="attitude"))
    board.setpoint(3.0, _output(euler=(0.0, 0.0, 0.5)), (0.0, 0.0, 0.0), True, False)
    msg = link.sent[-1]
    assert msg.type_mask == 0x07 and msg.thrust > 0.0
    assert msg.q[0] == pytest.approx(math.cos(0.25)) and msg.q[3] == pytest.approx(-math.sin(0.25))  # NED yaw
    board.setpoint(3.1, _output(euler=(0.3, 0.2, 0.5)), (0.0, 0.0, 0.0), True, True)
    low = link.sent[-1]
    assert low.thrust == 0.0 and low.q[1] == pytest.approx(0.0) and low.q[2] == pytest.approx(0.0)
    assert not board.reanswer()


def test_a_profile_brings_its_simulators_defaults_to_a_bundled_mission_and_warns_of_a_far_vehicle():
    sc = load_scenario("paper-2")
    assert apply_profile(sc, "px4-sim") == []
    p = sc.plant
    assert (p.vehicle.name, p.sensors.name, p.timing, p.rate_hz) == ("jmavsim-quad", "jmavsim", "px4", 250.0)
    sc = load_scenario("paper-2")
    (warning,) = apply_profile(sc, "px4-sim", vehicle="paper")
    assert sc.plant.vehicle.name == "paper" and "far from what px4-sim flies ('jmavsim-quad'" in warning
    sc = load_scenario("paper-2")
    apply_profile(sc, "board")
    assert sc.plant.vehicle.name == "paper" and sc.plant.rate_hz == 1000.0
    assert Px4SimBoard.defaults.lockstep and Px4SimBoard.defaults.truth_altitude == "local_ned"
