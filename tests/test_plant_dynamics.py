"""The plant's dynamics against closed forms and an independent integrator."""

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from sim.disturbances import DisturbanceSet, PaperDisturbance
from sim.dynamics import LEVELS_START, make_derivative
from sim.plant import InitialState, Plant
from sim.vehicle import load_vehicle

MODELS = ("paper", "rigid-body")


@pytest.fixture(scope="module")
def paper():
    return load_vehicle("paper")


def test_hover_speed_closed_form(paper):
    expected = math.sqrt(paper.mass_kg * paper.gravity_m_s2 / (4 * paper.actuator.thrust_coefficient))
    assert paper.hover_level() == pytest.approx(expected, rel=1e-15)
    assert paper.hover_level() == pytest.approx(474.9, abs=0.15)


@pytest.mark.parametrize("model", MODELS)
@pytest.mark.parametrize("vehicle_name", ["paper", "compact"])
def test_hover_holds_still_for_10_s(model, vehicle_name):
    vehicle = load_vehicle(vehicle_name)
    h = vehicle.hover_level()
    plant = Plant(vehicle, model=model, initial=InitialState(position_m=(1.0, -2.0, 3.0), actuator_levels=(h,) * 4))
    for _ in range(10_000):
        plant.step((h, h, h, h))
    truth = plant.truth()
    drift = np.linalg.norm(np.subtract(truth.position_m, (1.0, -2.0, 3.0)))
    assert drift < 1e-9
    assert max(abs(a) for a in truth.euler_rad) < 1e-12


def _pure_moment_levels(vehicle, axis, delta_n):
    """Rotor levels around hover that give a moment about one body axis only."""
    t0 = vehicle.weight_n / 4
    # Γ2 = d(−T1 + T2 + T3 − T4), Γ3 = d(−T1 + T2 − T3 + T4), Γ4 = −c(Q1 + Q2 − Q3 − Q4).
    pattern = {0: (-1, 1, 1, -1), 1: (-1, 1, -1, 1), 2: (-1, -1, 1, 1)}[axis]
    return [vehicle.actuator.level_for_thrust(t0 + s * delta_n) for s in pattern]


@pytest.mark.parametrize("model", MODELS)
@pytest.mark.parametrize("axis", [0, 1, 2])
def test_pure_torque_gives_torque_over_inertia(paper, model, axis):
    levels = _pure_moment_levels(paper, axis, 0.05)
    d = paper.arm_length_m * math.sqrt(0.5)
    expected_moment = [4 * d * 0.05, 4 * d * 0.05, 4 * 0.05 * paper.yaw_moment_per_thrust_m()][axis]
    f = make_derivative(model, paper)
    state = [0.0, 0.0, 5.0, 0.0, 0.0, 0.0] + ([0.0] * 6 if model == "paper" else [1.0] + [0.0] * 6) + levels
    ds = f(0.0, state, levels, None)
    acc = ds[9:12] if model == "paper" else ds[10:13]
    for k in range(3):
        want = expected_moment / paper.inertia_kg_m2[k] if k == axis else 0.0
        assert acc[k] == pytest.approx(want, rel=1e-9, abs=1e-9)


@pytest.mark.parametrize("model", MODELS)
def test_gyroscopic_torque_has_math_md_signs(paper, model):
    # Rotors 1, 2 spin counter-clockwise (+z): speeding them up makes Ω_r = Σ s_i ω_i > 0.
    h = paper.hover_level()
    levels = [h + 40, h + 40, h - 40, h - 40]
    omega_r = sum(s * w for s, w in zip(paper.rotor_spin, levels, strict=True))
    assert omega_r == pytest.approx(160.0)
    jr, (ix, iy, _) = paper.rotor_inertia_kg_m2, paper.inertia_kg_m2
    f = make_derivative(model, paper)
    for rates in ((0.0, 0.7, 0.0), (0.5, 0.0, 0.0)):
        p, q, _ = rates
        if model == "paper":
            state = [0, 0, 5, 0, 0, 0, 0, 0, 0, p, q, 0.0, *levels]
            acc = f(0.0, state, levels, None)[9:11]
        else:
            state = [0, 0, 5, 0, 0, 0, 1, 0, 0, 0, p, q, 0.0, *levels]
            acc = f(0.0, state, levels, None)[10:12]
        # φ̈ = −Jr θ̇ Ω_r / Ix − Kax φ̇ / Ix,  θ̈ = +Jr φ̇ Ω_r / Iy − Kay θ̇ / Iy  (r = 0)
        kax, kay, _ = paper.rotational_drag_nms_rad
        assert acc[0] == pytest.approx((-jr * q * omega_r - kax * p) / ix, rel=1e-9)
        assert acc[1] == pytest.approx((jr * p * omega_r - kay * q) / iy, rel=1e-9)
    assert -jr * 0.7 * omega_r / ix < 0  # the sign itself, not only the formula


@pytest.mark.parametrize("model", MODELS)
def test_drag_decays_velocity_at_the_coefficient_rate(paper, model):
    h = paper.hover_level()
    init = InitialState(position_m=(0, 0, 10), velocity_m_s=(1.0, -0.5, 0.0), body_rate_rad_s=(0.3, 0, 0),
                        actuator_levels=(h,) * 4)  # fmt: skip
    plant = Plant(paper, model=model, initial=init, ground=False)  # a rolling vehicle sinks
    for _ in range(5000):
        plant.step((h,) * 4)
    kx, ky, _ = paper.translational_drag_ns_m
    kax = paper.rotational_drag_nms_rad[0]
    rate_p = plant.state[9] if model == "paper" else plant.state[10]
    assert rate_p == pytest.approx(0.3 * math.exp(-kax / paper.inertia_kg_m2[0] * 5.0), rel=1e-8)
    # A rolled vehicle's thrust pushes along y, never along x: vx decays at kx/m exactly.
    assert plant.state[3] == pytest.approx(1.0 * math.exp(-kx / paper.mass_kg * 5.0), rel=1e-8)


def _command_schedule(vehicle, k):
    """A time-varying command: moments about all axes that change every 0.1 s."""
    t = 0.1 * k
    t0 = vehicle.weight_n / 4
    d_roll = 0.0004 * math.sin(1.3 * t)
    d_pitch = 0.0003 * math.cos(0.9 * t)
    d_yaw = 0.004 * math.sin(0.5 * t)
    d_thrust = 0.05 * math.sin(0.7 * t)
    thrusts = [
        t0 + d_thrust - d_roll - d_pitch - d_yaw,
        t0 + d_thrust + d_roll + d_pitch - d_yaw,
        t0 + d_thrust + d_roll - d_pitch + d_yaw,
        t0 + d_thrust - d_roll + d_pitch + d_yaw,
    ]
    return [vehicle.actuator.level_for_thrust(x) for x in thrusts]


class SmoothDisturbance:
    """A smooth time-varying disturbance on all six axes (the paper's jumps at 10 s and 20 s
    would fall on a Runge-Kutta stage and measure the profile, not the integrator)."""

    def acceleration(self, t):
        return (0.05 * math.sin(t), 0.04 * math.cos(1.7 * t), 0.03 * math.sin(2.3 * t),
                0.02 * math.sin(3 * t), 0.02 * math.cos(2 * t), 0.01 * math.sin(t))  # fmt: skip


@pytest.mark.flight
@pytest.mark.parametrize("model", MODELS)
@pytest.mark.parametrize("vehicle_name", ["paper", "compact"])
def test_rk4_agrees_with_solve_ivp_over_10_s(model, vehicle_name):
    vehicle = load_vehicle(vehicle_name)
    h = vehicle.hover_level()
    dist = DisturbanceSet(vehicle, direct=[SmoothDisturbance()])
    init = InitialState(position_m=(0, 0, 20), actuator_levels=(h,) * 4)
    plant = Plant(vehicle, model=model, disturbances=dist, initial=init, ground=False)
    f = make_derivative(model, vehicle)
    lv = LEVELS_START[model]
    ideal = vehicle.actuator.time_constant_s == 0
    y = np.array(plant.state)
    worst = 0.0
    for k in range(100):
        cmd = _command_schedule(vehicle, k)
        for _ in range(100):
            plant.step(cmd)
        if ideal:
            y[lv : lv + 4] = cmd
        sol = solve_ivp(lambda t, s, c=cmd: f(t, s, c, dist.wrench), (0.1 * k, 0.1 * (k + 1)), y,
                        method="DOP853", rtol=1e-12, atol=1e-12)  # fmt: skip
        y = sol.y[:, -1]
        if model == "rigid-body":
            y[6:10] /= np.linalg.norm(y[6:10])
        worst = max(worst, float(np.max(np.abs(np.array(plant.state[:lv]) - y[:lv]))))
    assert worst < 1e-6
    assert np.linalg.norm(np.array(plant.state[:3]) - [0, 0, 20]) > 0.01  # it did move


def _flight(model, roll_moment_n, steps=1500):
    vehicle = load_vehicle("paper")
    h = vehicle.hover_level()
    plant = Plant(vehicle, model=model, initial=InitialState(position_m=(0, 0, 10), actuator_levels=(h,) * 4))
    positions = []
    for k in range(steps):
        t = k / 1000
        # A roll doublet and a yaw pulse, then hover.
        if t < 0.25:
            levels = _pure_moment_levels(vehicle, 0, roll_moment_n)
        elif t < 0.5:
            levels = _pure_moment_levels(vehicle, 0, -roll_moment_n)
        elif t < 0.75:
            levels = _pure_moment_levels(vehicle, 2, 40 * roll_moment_n)
        else:
            levels = (h,) * 4
        plant.step(levels)
        positions.append(plant.truth().position_m + plant.truth().euler_rad)
    return np.array(positions)


def test_models_agree_at_small_angles_and_differ_at_large():
    """The paper model treats Euler rates as body rates: an O(angle) relative error."""

    def relative_difference(moment_n):
        paper_run, rigid_run = (_flight(m, moment_n) for m in MODELS)
        attitude_peak = np.max(np.abs(rigid_run[:, 3:]))
        return attitude_peak, np.max(np.abs(paper_run - rigid_run)), np.max(np.abs(paper_run[:, 3:] - rigid_run[:, 3:]))

    small_peak, small_diff, small_att = relative_difference(0.0005)
    large_peak, large_diff, large_att = relative_difference(0.005)
    assert small_peak < 0.15 and large_peak > 0.9  # about 6 and 60 degrees
    assert small_att / small_peak < 0.03
    assert large_att / large_peak > 0.1
    assert large_diff > 50 * small_diff


@pytest.mark.parametrize("model", MODELS)
def test_ground_rest_and_smooth_lift_off(paper, model):
    plant = Plant(paper, model=model)
    low = paper.actuator.level_for_thrust(0.9 * paper.weight_n / 4)
    for _ in range(500):
        plant.step((low,) * 4)
        assert plant.state[2] == 0.0
    assert plant.truth().on_ground
    high = paper.actuator.level_for_thrust(1.1 * paper.weight_n / 4)
    zs, vzs = [], []
    for _ in range(500):
        plant.step((high,) * 4)
        zs.append(plant.state[2])
        vzs.append(plant.state[5])
    assert min(zs) >= 0.0 and not plant.truth().on_ground
    # From rest, z(t) = ½ a t² with a = 0.1 g, less a little drag.
    a = 0.1 * paper.gravity_m_s2
    assert zs[-1] == pytest.approx(0.5 * a * 0.5**2, rel=2e-3)
    # Smooth: velocity grows by a·dt every step from the first one on, no jump.
    steps = np.diff([0.0] + vzs)
    assert np.allclose(steps, a * 1e-3, rtol=2e-3)


def test_plant_is_deterministic(paper):
    runs = []
    for _ in range(2):
        plant = Plant(paper, model="rigid-body", disturbances=DisturbanceSet(paper, direct=[PaperDisturbance()]))
        for k in range(2000):
            plant.step(_command_schedule(paper, k // 100))
        runs.append(list(plant.state))
    assert runs[0] == runs[1]


@pytest.mark.parametrize("rate_hz", [1000.0, 250.0, 100.0])
def test_rotor_lag_is_solved_exactly_at_any_rate(rate_hz):
    """A step of the command: each level follows ``c + (a0 − c) e^(−t/τ)`` to rounding, with a
    5 ms lag at a 4 ms and a 10 ms step too (the plant used to refuse τ < 2 dt); and the body
    agrees with an independent integration of the lagged model."""
    from dataclasses import replace

    base = load_vehicle("compact")
    tau = base.actuator.time_constant_s
    h = base.hover_level()
    init = InitialState(position_m=(0, 0, 20), actuator_levels=(h,) * 4)
    plant = Plant(base, model="rigid-body", rate_hz=rate_hz, initial=init, ground=False)
    cmd = (h + 0.1, h - 0.05, h + 0.02, h - 0.07)
    n = int(round(0.1 * rate_hz))
    for k in range(1, n + 1):
        plant.step(cmd)
        t = k / rate_hz
        expected = [c + (h - c) * math.exp(-t / tau) for c in cmd]
        np.testing.assert_allclose(plant.truth().actuator_levels, expected, rtol=0, atol=1e-12)
    f = make_derivative("rigid-body", replace(base))
    y0 = np.array(Plant(base, model="rigid-body", initial=init, ground=False).state)
    sol = solve_ivp(lambda t, s: f(t, s, cmd, None), (0.0, 0.1), y0, method="DOP853", rtol=1e-12, atol=1e-12)
    lv = LEVELS_START["rigid-body"]
    err = np.max(np.abs(np.array(plant.state[:lv]) - sol.y[:lv, -1]))
    # RK4 on the body: measured 6.1e-8, 1.5e-5, 5.4e-4
    assert err < {1000.0: 1e-6, 250.0: 1e-4, 100.0: 1e-3}[rate_hz], err
    assert np.max(np.abs(sol.y[10:13, -1])) > 0.1  # the rotors' differences did turn it
