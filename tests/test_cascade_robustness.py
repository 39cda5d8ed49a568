"""The cascade's two limit cycles at 1 kHz (controller.laws' boundary layer, controller.config's
position ceiling): in-process flights on the ESKF, the measurements of docs/controller.md."""

from __future__ import annotations

import numpy as np
import pytest

from controller.laws import BsmcGains, FosmcGains, FtfosmcGains, relay_array
from tools.held_commands import fly_with_holds


def test_the_switching_function_is_the_relay_outside_its_boundary_layer_and_linear_inside():
    eps = 0.05
    s = np.array([-1.0, -eps, -0.5 * eps, -1e-9, 0.0, 0.25 * eps, eps, 3.0])
    assert relay_array(s, eps).tolist() == [-1.0, -1.0, -0.5, -1e-9 / eps, 0.0, 0.25, 1.0, 1.0]
    assert relay_array(s, 0.0).tolist() == np.sign(s).tolist()  # 0: the papers' relay
    assert relay_array(s[:3], [0.0, 1.0, 0.1]).tolist() == [-1.0, -eps, -0.25]  # one per element
    # Scaled with the gains as each law's surface scales: σ as k^(2−r), s as k.
    k, g = 3.0, FtfosmcGains()
    assert g.time_scaled(k).boundary == pytest.approx(g.boundary * k ** (2.0 - g.r))
    assert FosmcGains().time_scaled(k).boundary == pytest.approx(FosmcGains().boundary * k)
    assert BsmcGains().time_scaled(k).boundary == pytest.approx(BsmcGains().boundary * k)


def _hover(tmp_path, gains_toml: str, holds: bool = False, seed: int = 1, duration_s: float = 14.0):
    """Hover at 1 kHz on the ESKF; ``holds``: tools/held_commands.py's 0.1 s holds every 1.5–4 s."""
    path = tmp_path / "gains.toml"
    path.write_text(gains_toml)
    return fly_with_holds(str(path), seed, 1000.0, 0.1, duration_s, holds)


def _band_share(x: np.ndarray, lo_hz: float, hi_hz: float, rate_hz: float = 1000.0) -> float:
    from scipy.signal import welch

    f, p = welch(x - x.mean(), fs=rate_hz, nperseg=1024)
    return float(p[(f >= lo_hz) & (f < hi_hz)].sum() / p.sum())


@pytest.mark.flight
def test_the_relay_limit_cycle_of_the_1khz_hover_is_gone_with_the_boundary_layer(tmp_path):
    """The papers' relay (boundary 0) limit-cycles at ~11 Hz whatever excites it: the rotors'
    commands spread across the four rotors by hundreds of rad/s and most of the attitude's power
    is in 8–20 Hz. With the boundary layer the spread is a fraction and the band is quiet."""
    full = "position_scale_max = 1.0\n"  # Table 2's time scale, as docs/controller.md's table
    relay = full + "[ftfosmc]\nboundary = 0.0\n"
    ok, spread_bl, euler_bl = _hover(tmp_path, full)
    _, spread_relay, euler_relay = _hover(tmp_path, relay)
    assert ok.verdict()["flight_ok"]
    share_relay = _band_share(euler_relay[:, 0], 8.0, 20.0)
    share_bl = _band_share(euler_bl[:, 0], 8.0, 20.0)
    p99_relay, p99_bl = np.percentile(spread_relay, 99), np.percentile(spread_bl, 99)
    assert share_relay > 0.5 and share_bl < 0.2, (share_relay, share_bl)
    assert p99_relay > 150.0 and p99_bl < 0.35 * p99_relay, (p99_relay, p99_bl)


@pytest.mark.flight
def test_a_board_holding_the_last_motor_command_does_not_tip_the_1khz_hover(tmp_path):
    """0.1 s holds every 1.5–4 s: under the 0.7 ceiling the cascade rides them out within a few
    degrees. At Table 2's full time scale (ceiling 1) it used to fall into its large limit cycle
    (tilt target between the ±35° limits, > 30°); since the mixer gives the collective priority
    over yaw (docs/controller.md) it rides them out there too (measured 14.5°)."""
    held, _, euler = _hover(tmp_path, "", holds=True, duration_s=30.0)
    tilt = np.degrees(np.max(np.abs(euler[:, :2]), axis=1))
    assert held.verdict()["flight_ok"], held.verdict()["reasons"]
    assert tilt.max() < 15.0, tilt.max()
    _, _, euler_full = _hover(tmp_path, "position_scale_max = 1.0\n", holds=True, duration_s=30.0)
    tilt_full = np.degrees(np.max(np.abs(euler_full[:, :2]), axis=1))
    assert tilt_full.max() < 20.0, tilt_full.max()


def test_a_state_interpolated_between_two_takes_each_field_linearly_and_yaw_the_short_way():
    from controller.cascade import StateEstimate
    from controller.signals import StateInterpolation

    a = StateEstimate((0.0, 1.0, 2.0), (1.0, 0.0, -1.0), (0.1, -0.2, 3.0), (0.0, 2.0, 0.0), (0.0, 0.0, 1.0))
    b = StateEstimate((1.0, 1.0, 0.0), (3.0, 0.0, -1.0), (0.3, 0.2, -3.0), (1.0, -2.0, 0.0), (2.0, 0.0, 1.0))
    h = StateInterpolation(a, b).at(0.25)
    assert h.position_m == pytest.approx((0.25, 1.0, 1.5)) and h.velocity_m_s == pytest.approx((1.5, 0.0, -1.0))
    assert h.body_rate_rad_s == pytest.approx((0.25, 1.0, 0.0)) and h.accel_m_s2 == pytest.approx((0.5, 0.0, 1.0))
    step = (-3.0 + 2 * np.pi) - 3.0  # 3 → −3 rad is +0.283 rad across π, not −6
    assert h.euler_rad == pytest.approx((0.15, -0.1, 3.0 + 0.25 * step))
    assert StateInterpolation(a, b).at(0.0) == a
    assert StateInterpolation(a, b).at(1.0).euler_rad[2] == pytest.approx(3.0 + step)  # b's yaw, unwrapped
    no_accel = StateEstimate(b.position_m, b.velocity_m_s, b.euler_rad, b.body_rate_rad_s)
    assert StateInterpolation(a, no_accel).at(0.5).accel_m_s2 is None


def test_periods_caught_up_on_interpolated_states_answer_like_a_controller_that_saw_them():
    """A 40-period gap while the vehicle rolled up to 1.2 rad/s: stepped through on states between
    the last one seen and the newest, the answers after the gap are within 5 % of those of a
    controller that saw every period; stepped through on the newest state alone (the catch-up
    before) the first backward difference was a spike of Δė/T held in the fractional memories,
    and the answers are 20 % off."""
    from controller.cascade import CascadeController, StateEstimate
    from controller.model import vehicle_model_from_sim
    from controller.reference import ReferenceSample
    from controller.signals import StateInterpolation
    from sim.vehicle import load_vehicle

    model = vehicle_model_from_sim(load_vehicle("paper"))
    ref = ReferenceSample((0.0, 0.0, 1.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0)

    def state(k):  # hover, then 30 rad/s² of roll for 40 ms, then a steady 1.2 rad/s
        t = max(k - 200, 0) * 1e-3
        roll = 15.0 * min(t, 0.04) ** 2 + 1.2 * max(t - 0.04, 0.0)
        return StateEstimate((0.0, 0.0, 1.0), (0.0, 0.0, 0.0), (roll, 0.0, 0.0), (min(30.0 * t, 1.2), 0.0, 0.0))

    ctrls = [CascadeController(model, "ftfosmc", 1e-3, kernel="python") for _ in range(3)]
    for k in range(210):
        for c in ctrls:
            c.step(state(k), ref)
    seen, interpolated, newest = ctrls
    for k in range(210, 250):
        seen.step(state(k), ref)
    between = StateInterpolation(state(209), state(250))
    for j in range(1, 41):
        interpolated.step(between.at(j / 41), ref)
        newest.step(state(250), ref)
    err_i, err_n = [], []
    for k in range(250, 262):
        want, a, b = (c.step(state(k), ref).moments_nm[0] for c in ctrls)
        err_i.append(abs(a - want) / abs(want))
        err_n.append(abs(b - want) / abs(want))
    assert max(err_i) < 0.05 and min(err_n) > 0.15, (err_i, err_n)
