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


def test_a_board_holding_the_last_motor_command_does_not_tip_the_1khz_hover(tmp_path):
    """0.1 s holds every 1.5–4 s: at Table 2's full time scale (ceiling 1) the cascade falls into
    its large limit cycle (tilt target between the ±35° limits); under the 0.7 ceiling it rides
    them out within a few degrees."""
    held, _, euler = _hover(tmp_path, "", holds=True, duration_s=30.0)
    tilt = np.degrees(np.max(np.abs(euler[:, :2]), axis=1))
    assert held.verdict()["flight_ok"], held.verdict()["reasons"]
    assert tilt.max() < 15.0, tilt.max()
    _, _, euler_full = _hover(tmp_path, "position_scale_max = 1.0\n", holds=True, duration_s=30.0)
    tilt_full = np.degrees(np.max(np.abs(euler_full[:, :2]), axis=1))
    assert tilt_full.max() > 30.0, tilt_full.max()
