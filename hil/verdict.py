"""The verdict on a flight: did it fly, and fly well enough to call it a success?

One judge for every runner (in-process, SITL, a real board): ``flight_ok`` and the exit
status of ``simulate``, ``sitl`` and ``fly`` follow it, and every failure says why. A flight
is a failure when any of these holds (bounds from the scenario's ``[verdict]`` table):

* ``never_took_off`` — the phases never reached the mission, or the reference asked for
  height and the vehicle was never ``min_climb_m`` above the ground in the mission;
* ``tracking`` — the mission's 3D position RMSE above ``tracking_rmse_m`` (default 10 cm);
* ``position_excursion`` — the 3D position error ever above ``max_error_m`` (a climb-away,
  a fly-away, a crash a long way off);
* ``altitude_control_lost`` — while the reference is above the ground, z more than
  ``altitude_error_m`` from it, or the vehicle on the ground;
* ``flipped`` / ``tilt`` — tilt past 90°, or past the controller's limit plus
  ``tilt_margin_deg``;
* ``not_finite`` — a non-finite state or command;
* any failsafe or phase failure reported by the runner (its name is the reason).

The figures come from the truth when the runner has it (a simulator) and from the estimate
otherwise (``source`` says which): a flight judged on its own estimate can only be as honest
as the estimate, and the report says so.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class VerdictConfig:
    tracking_rmse_m: float = 0.10
    max_error_m: float = 1.0
    altitude_error_m: float = 0.5
    tilt_margin_deg: float = 10.0
    min_climb_m: float = 0.1
    settle_band_m: float = 0.02  # a leg is "settled" inside max(2 % of its step, this)


def parse_verdict(table) -> VerdictConfig:
    """The verdict's bounds from a validated ``[verdict]`` table (:class:`hil.runner.VerdictTable`)."""
    return VerdictConfig(**{k: getattr(table, k) for k in table.given()})


def tilt_deg(euler: np.ndarray) -> np.ndarray:
    """The angle between body z and world z, from ZYX Euler angles (deg)."""
    return np.degrees(np.arccos(np.clip(np.cos(euler[:, 0]) * np.cos(euler[:, 1]), -1.0, 1.0)))


def judge(t, position, position_ref, euler, airborne, *, max_tilt_deg: float, reached_mission: bool,
          failures: list[str], cfg: VerdictConfig | None = None, source: str = "truth",
          land_height_m: float = 0.03) -> dict:  # fmt: skip
    """The verdict over a mission's record (arrays over its periods)."""
    cfg = cfg or VerdictConfig()
    reasons: list[str] = [f for f in failures if f]
    n = len(t)
    finite = bool(n and np.isfinite(position).all() and np.isfinite(euler).all())
    out: dict = {"source": source}
    if not finite:
        reasons.append("not_finite")
    if n and finite:
        err = np.linalg.norm(position - position_ref, axis=1)
        rmse = float(math.sqrt(float(np.mean(err**2))))
        tilt = tilt_deg(euler)
        climb = float(np.max(position[:, 2]))  # above the ground (z = 0 at home)
        above = position_ref[:, 2] > max(0.3, 2 * land_height_m)
        z_err = np.abs(position[:, 2] - position_ref[:, 2])
        grounded = above & ~np.asarray(airborne, dtype=bool) if airborne is not None else np.zeros(n, dtype=bool)
        out.update({"position_rmse_m": rmse, "position_max_error_m": float(err.max()),
                    "tilt_max_deg": float(tilt.max()), "climb_m": climb,
                    "altitude_max_error_m": float(z_err[above].max()) if above.any() else 0.0})  # fmt: skip
        if not reached_mission or (np.max(position_ref[:, 2]) > cfg.min_climb_m and climb < cfg.min_climb_m):
            reasons.append("never_took_off")
        else:
            if rmse > cfg.tracking_rmse_m:
                reasons.append(f"tracking: position RMSE {rmse:.3f} m > {cfg.tracking_rmse_m} m")
            if err.max() > cfg.max_error_m:
                reasons.append(f"position_excursion: {err.max():.2f} m > {cfg.max_error_m} m")
            if above.any() and (z_err[above].max() > cfg.altitude_error_m or grounded.any()):
                reasons.append(f"altitude_control_lost: z error {z_err[above].max():.2f} m"
                               + (", on the ground in flight" if grounded.any() else ""))  # fmt: skip
            if tilt.max() >= 90.0:
                reasons.append(f"flipped: tilt {tilt.max():.0f} deg")
            elif tilt.max() > max_tilt_deg + cfg.tilt_margin_deg:
                reasons.append(f"tilt: {tilt.max():.1f} deg > {max_tilt_deg + cfg.tilt_margin_deg:.0f} deg")
    elif not n:
        reasons.append("never_took_off" if not reached_mission else "no_record")
    out["flight_ok"] = not reasons
    out["reasons"] = reasons
    return out
