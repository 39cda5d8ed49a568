"""Disturbances: the paper's profile, the fan's drag model, Dryden turbulence."""

import math

import numpy as np
import pytest

from sim.disturbances import (
    AirProfile,
    DisturbanceSet,
    DrydenTurbulence,
    PaperDisturbance,
    paper_profile,
    parse_disturbances,
)
from sim.dynamics import make_derivative
from sim.plant import InitialState, Plant
from sim.vehicle import load_vehicle

IDENTITY = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)


@pytest.fixture(scope="module")
def paper():
    return load_vehicle("paper")


@pytest.mark.parametrize("t", [0.0, 0.5, 3.3, 9.999, 10.0, 12.34, 19.999, 20.0, 27.5, 59.9])
def test_paper_profile_equals_eqs_13_14(t):
    expected = math.sin(t) if t < 10 else 2 * math.sin(10 * t) if t < 20 else 2 * math.sin(12 * t)
    assert paper_profile(t) == expected
    # A phase shifts each segment's sinusoid; the segments stay at 10 and 20 s.
    phi = 1.1
    shifted = math.sin(t + phi) if t < 10 else 2 * math.sin(10 * t + phi) if t < 20 else 2 * math.sin(12 * t + phi)
    assert paper_profile(t, phi) == shifted


def test_paper_disturbance_enters_as_acceleration_on_six_axes(paper):
    dist = DisturbanceSet(paper, direct=[PaperDisturbance()])
    f = make_derivative("paper", paper)
    h = paper.hover_level()
    state = [0, 0, 5, 0, 0, 0, 0, 0, 0, 0, 0, 0, h, h, h, h]
    for t in (1.0, 14.2, 33.3):
        d = f(t, state, [h] * 4, dist.wrench)
        free = f(t, state, [h] * 4, None)
        np.testing.assert_allclose(np.subtract(d, free)[3:6], paper_profile(t), rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(np.subtract(d, free)[9:12], paper_profile(t), rtol=1e-9)


def test_axes_mask_and_scale(paper):
    d = PaperDisturbance(scale=0.5, axes=(False, False, True, False, False, False))
    assert d.acceleration(1.0) == (0.0, 0.0, 0.5 * math.sin(1.0), 0.0, 0.0, 0.0)


def test_fan_step_force_is_quadratic_drag(paper):
    fan = AirProfile("step", (0.0, 1.0, 0.0), 4.0, start_s=1.0)
    dist = DisturbanceSet(paper, air=[fan])
    aero = paper.aero
    k = 0.5 * aero.air_density_kg_m3 * aero.drag_coefficient * aero.frontal_area_m2
    assert dist.wrench(0.5, 0.0, 0.0, 0.0, IDENTITY)[:3] == (0.0, 0.0, 0.0)
    fx, fy, fz, tx, ty, tz = dist.wrench(2.0, 0.0, 0.0, 0.0, IDENTITY)
    assert (fx, fy, fz) == pytest.approx((0.0, k * 16.0, 0.0))
    # The centre of pressure 2 cm above the centre of mass: r × F = (cz·(−fy)... ) about x.
    cz = aero.center_of_pressure_m[2]
    assert (tx, ty, tz) == pytest.approx((-cz * fy, 0.0, 0.0))
    # Moving with the air, there is no force.
    assert dist.wrench(2.0, 0.0, 4.0, 0.0, IDENTITY)[:3] == pytest.approx((0.0, 0.0, 0.0))


def test_fan_pushes_a_hovering_vehicle_as_the_drag_says(paper):
    h = paper.hover_level()
    fan = AirProfile("step", (1.0, 0.0, 0.0), 3.0)
    dist = DisturbanceSet(paper, air=[fan])
    plant = Plant(paper, model="paper", disturbances=dist, initial=InitialState((0, 0, 10), actuator_levels=(h,) * 4))
    plant.step((h,) * 4)
    aero = paper.aero
    force = 0.5 * aero.air_density_kg_m3 * aero.drag_coefficient * aero.frontal_area_m2 * 9.0
    assert plant.truth().accel_m_s2[0] == pytest.approx(force / paper.mass_kg, rel=1e-3)


@pytest.mark.parametrize(
    "shape,kw,times,speeds",
    [
        ("step", dict(start_s=1, duration_s=2), [0.5, 1.0, 2.9, 3.1], [0, 5, 5, 0]),
        ("ramp", dict(start_s=1, rise_s=2, duration_s=5), [0.5, 2.0, 3.0, 7.5, 8.1], [0, 2.5, 5, 5, 0]),
        ("gust", dict(start_s=2, duration_s=4), [1.0, 3.0, 4.0, 5.0, 6.5], [0, 2.5, 5, 2.5, 0]),
        ("sinusoid", dict(start_s=0, amplitude_m_s=1.0, frequency_hz=0.25), [0.0, 1.0, 3.0], [5, 6, 4]),
    ],
)
def test_air_profile_shapes(shape, kw, times, speeds):
    prof = AirProfile(shape, (0.0, 0.0, 1.0), 5.0, **kw)
    assert [prof.speed(t) for t in times] == pytest.approx(speeds, abs=1e-12)


@pytest.mark.flight
def test_dryden_stationary_std_correlation_and_determinism():
    def gusts(seed, n=200_000):
        turb = DrydenTurbulence(8.0, 10.0, 20.0, (1.0, 0.0, 0.0), 100.0, seed)
        out = np.empty((n, 3))
        for k in range(n):
            turb.advance(k / 100.0)
            out[k] = turb.velocity
        return turb, out

    turb, v = gusts(3)  # 2000 s, about 600 correlation times of the u filter
    assert turb.sigma_m_s[2] == pytest.approx(0.8)  # σ_w = 0.1 W20
    np.testing.assert_allclose(v[2000:].std(axis=0), turb.sigma_m_s, rtol=0.1)
    # The u filter is first order: correlation exp(-lag/tc), tc = L_u / V.
    tc_steps = int(round(turb.length_m[0] / turb.airspeed_m_s * 100))
    rho = np.corrcoef(v[:-tc_steps, 0], v[tc_steps:, 0])[0, 1]
    assert rho == pytest.approx(math.exp(-1.0), abs=0.1)
    assert abs(np.corrcoef(v[: -10 * tc_steps, 0], v[10 * tc_steps :, 0])[0, 1]) < 0.15
    np.testing.assert_array_equal(gusts(3, 500)[1], gusts(3, 500)[1])
    assert not np.array_equal(gusts(3, 500)[1], gusts(4, 500)[1])


def test_parse_disturbances_builds_all_kinds(paper):
    data = {
        "paper": True,
        "fan": [{"shape": "gust", "direction": [0, 2, 0], "speed_m_s": 3.0, "duration_s": 2.0}],
        "wind": {"velocity_m_s": [1.0, 0.0, 0.0]},
        "dryden": {"wind_speed_20ft_m_s": 4.0},
    }
    dist = parse_disturbances(data, paper, seed=1, path="scenario.disturbances")
    assert len(dist.direct) == 1 and len(dist.air) == 2 and len(dist.turbulence) == 1
    assert dist.air[0].direction == (0.0, 1.0, 0.0)
    assert dist.air_velocity(1.0)[:2] == pytest.approx((1.0, 3.0))
