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
* ``takeoff: …`` / ``landing: …`` — over the whole flight's record (``full``), the take-off and the
  landing judged as the mission is: tilt past the limit plus the margin, or farther than
  ``max_error_m`` from the phase's own reference (a landing that swung out, a take-off that leapt);
* ``attitude_error`` / ``attitude_oscillation`` / ``tilt_command_at_limit`` — over the whole
  flight's airborne periods (take-off, mission, hold, return, landing; a recovery is the upsets'),
  the attitude against the attitude the position loop asked for: its RMS above
  ``attitude_error_rms_deg``; the largest component of its spectrum (roll or pitch, 0.2–25 Hz, a
  Hann window) above ``attitude_oscillation_deg`` in amplitude, named with its frequency; the tilt
  command at the controller's limit in more than ``tilt_at_limit_share`` of the periods. A limit
  cycle that stays inside the tilt limit and the tracking bound is a failure too: a stack's
  attitude loop 150 ms behind the position loop's target swung a hover ±25° at 1.2 Hz with 70 % of
  its commands at the limit and 6 cm of RMSE (ArduCopter, docs/ardupilot.md). Measured on flights
  that fly (the paper's scenarios truth- and ESKF-fed at 250 Hz and 1 kHz with the three laws,
  ``compact``, 16 generated airframes): error RMS 0.0–5.9°, the largest component 0.0–6.1°, the
  command at its limit in at most 0.1 % of the periods.
* any failsafe or phase failure reported by the runner (its name is the reason).

Each phase of the flight is reported (``phases``: take-off, mission, recovery, landing, each
with its length, largest tilt and largest error and their times), so that a failed flight says
where it went wrong and a good one how close it came. With the mission's own reference
(``mission_ref``: before the governor) the error against it is reported too: after an upset the
governor restarts at the vehicle, and the error against its shaped reference alone read a 0.575 m
overshoot as 12.9 mm RMSE.

The figures come from the truth when the runner has it (a simulator) and from the estimate
otherwise (``source`` says which): a flight judged on its own estimate can only be as honest
as the estimate, and the report says so.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from controller.phase_types import PHASES

#: The phases of the record grouped as the verdict reports them.
PHASE_GROUPS = {"takeoff": ("spool_up", "takeoff"), "mission": ("mission", "hold", "return"),
                "recovery": ("recover",), "landing": ("landing",)}  # fmt: skip
_GROUP_INDEX = {g: [PHASES.index(p) for p in ps] for g, ps in PHASE_GROUPS.items()}
#: The groups judged beside the mission (their tilt and error bounds are the mission's).
JUDGED_GROUPS = ("takeoff", "landing")


@dataclass(frozen=True)
class VerdictConfig:
    tracking_rmse_m: float = 0.10
    max_error_m: float = 1.0
    altitude_error_m: float = 0.5
    tilt_margin_deg: float = 10.0
    min_climb_m: float = 0.1
    settle_band_m: float = 0.02  # a leg is "settled" inside max(2 % of its step, this)
    attitude_error_rms_deg: float = 10.0  # the attitude against the position loop's, airborne
    attitude_oscillation_deg: float = 10.0  # the amplitude of its largest spectral component
    tilt_at_limit_share: float = 0.05  # of the airborne periods with the tilt command at the limit


def parse_verdict(table) -> VerdictConfig:
    """The verdict's bounds from a validated ``[verdict]`` table (:class:`hil.runner.VerdictTable`)."""
    return VerdictConfig(**{k: getattr(table, k) for k in table.given()})


def tilt_deg(euler: np.ndarray) -> np.ndarray:
    """The angle between body z and world z, from ZYX Euler angles (deg)."""
    return np.degrees(np.arccos(np.clip(np.cos(euler[:, 0]) * np.cos(euler[:, 1]), -1.0, 1.0)))


def phase_figures(full) -> dict:
    """Per phase group of a whole flight's record (a :class:`hil.results.FlightRecord` with its
    ``phase`` series): its length, the largest tilt and the largest error from its reference
    (and their times), None for a group the flight never entered."""
    out: dict = {}
    if full is None or full.phase is None or not len(full.t):
        return out
    for group, idx in _GROUP_INDEX.items():
        sel = np.isin(full.phase, idx)
        if not sel.any():
            out[group] = None
            continue
        t = full.t[sel]
        tilt = tilt_deg(full.euler[sel])
        err = np.linalg.norm(full.position[sel] - full.position_ref[sel], axis=1)
        finite = bool(np.isfinite(tilt).all() and np.isfinite(err).all())
        k, j = (int(np.nanargmax(tilt)), int(np.nanargmax(err))) if finite else (0, 0)
        out[group] = {"duration_s": float(np.sum(sel)) * (float(t[1] - t[0]) if len(t) > 1 else 0.0),
                      "start_s": float(t[0]), "tilt_max_deg": float(tilt[k]) if finite else None,
                      "tilt_max_at_s": float(t[k]), "error_max_m": float(err[j]) if finite else None,
                      "error_max_at_s": float(t[j])}  # fmt: skip
    return out


#: The phases whose attitude is judged (a recovery levels the vehicle on its own law: the upsets').
ATTITUDE_PHASES = ("takeoff", "mission", "hold", "return", "landing")
_ATTITUDE_INDEX = [PHASES.index(p) for p in ATTITUDE_PHASES]
#: Hz. The band the oscillation is looked for in.
OSCILLATION_BAND_HZ = (0.2, 25.0)


def attitude_figures(full, max_tilt_deg: float) -> dict | None:
    """The attitude over a whole flight's airborne periods against the attitude the position loop
    asked for (the record's ``attitude_ref``): the error's RMS (deg), its largest spectral component
    (roll or pitch: amplitude in deg, frequency in Hz), the share of periods with the tilt command
    within 1° of ``max_tilt_deg``. None without a record of at least a second in the air."""
    if full is None or full.phase is None or len(full.t) < 2:
        return None
    sel = np.isin(full.phase, _ATTITUDE_INDEX)
    if full.airborne is not None:
        sel &= np.asarray(full.airborne, dtype=bool)
    dt = float(full.t[1] - full.t[0])
    n = int(np.sum(sel))
    if dt <= 0.0 or n * dt < 1.0:
        return None
    e, r = full.euler[sel, :2], full.attitude_ref[sel, :2]
    if not (np.isfinite(e).all() and np.isfinite(r).all()):
        return None
    err = np.degrees(e - r)
    rms = float(np.sqrt(np.mean(np.sum(err**2, axis=1))))
    window = np.hanning(n)
    freq = np.fft.rfftfreq(n, dt)
    band = (freq >= OSCILLATION_BAND_HZ[0]) & (freq <= OSCILLATION_BAND_HZ[1])
    amp_deg, at_hz, axis = 0.0, 0.0, "roll"
    if band.any():
        for k, name in enumerate(("roll", "pitch")):
            x = err[:, k] - err[:, k].mean()
            amp = 2.0 * np.abs(np.fft.rfft(x * window)) / window.sum()
            j = int(np.argmax(np.where(band, amp, 0.0)))
            if amp[j] > amp_deg:
                amp_deg, at_hz, axis = float(amp[j]), float(freq[j]), name
    tilt_cmd = tilt_deg(full.attitude_ref[sel])
    return {"error_rms_deg": rms, "oscillation_deg": amp_deg, "oscillation_hz": at_hz, "oscillation_axis": axis,
            "tilt_at_limit_share": float(np.mean(tilt_cmd >= max_tilt_deg - 1.0)), "duration_s": n * dt}


def _attitude_reasons(f: dict, cfg: VerdictConfig) -> list[str]:
    """Each attitude figure past its bound, in words: (figure, bound, reason)."""
    share, limit = 100 * f["tilt_at_limit_share"], 100 * cfg.tilt_at_limit_share
    rules = ((f["error_rms_deg"], cfg.attitude_error_rms_deg,
              f"attitude_error: RMS {f['error_rms_deg']:.1f} deg > {cfg.attitude_error_rms_deg:g} deg"),
             (f["oscillation_deg"], cfg.attitude_oscillation_deg,
              f"attitude_oscillation: ±{f['oscillation_deg']:.1f} deg in {f['oscillation_axis']} at "
              f"{f['oscillation_hz']:.2f} Hz > {cfg.attitude_oscillation_deg:g} deg"),
             (share, limit, f"tilt_command_at_limit: {share:.0f} % of the flight > {limit:g} %"))  # fmt: skip
    return [why for value, bound, why in rules if value > bound]


def _phase_reasons(figures: dict, max_tilt_deg: float, cfg: VerdictConfig) -> list[str]:
    out = []
    for group in JUDGED_GROUPS:
        f = figures.get(group)
        if not f or f["tilt_max_deg"] is None:
            continue
        if f["tilt_max_deg"] >= 90.0:
            out.append(f"{group}: flipped, tilt {f['tilt_max_deg']:.0f} deg at t = {f['tilt_max_at_s']:.1f} s")
        elif f["tilt_max_deg"] > max_tilt_deg + cfg.tilt_margin_deg:
            out.append(f"{group}: tilt {f['tilt_max_deg']:.1f} deg > {max_tilt_deg + cfg.tilt_margin_deg:.0f} deg "
                       f"at t = {f['tilt_max_at_s']:.1f} s")  # fmt: skip
        if f["error_max_m"] > cfg.max_error_m:
            out.append(f"{group}: {f['error_max_m']:.2f} m from its reference > {cfg.max_error_m} m "
                       f"at t = {f['error_max_at_s']:.1f} s")  # fmt: skip
    return out


def judge(t, position, position_ref, euler, airborne, *, max_tilt_deg: float, reached_mission: bool,
          failures: list[str], cfg: VerdictConfig | None = None, source: str = "truth",
          land_height_m: float = 0.03, full=None, mission_ref=None) -> dict:  # fmt: skip
    """The verdict over a mission's record (arrays over its periods); ``full``: the whole flight's
    record (its phases judged too), ``mission_ref``: the mission's own reference over its periods."""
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
        if mission_ref is not None and len(mission_ref) == n:
            raw = np.linalg.norm(position - mission_ref, axis=1)
            out.update({"mission_ref_rmse_m": float(math.sqrt(float(np.mean(raw**2)))),
                        "mission_ref_max_error_m": float(raw.max())})  # fmt: skip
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
    figures = phase_figures(full)
    if figures:
        out["phases"] = figures
        reasons += [r for r in _phase_reasons(figures, max_tilt_deg, cfg) if r not in reasons]
    attitude = attitude_figures(full, max_tilt_deg)
    if attitude is not None:
        out["attitude"] = attitude
        reasons += _attitude_reasons(attitude, cfg)
    out["flight_ok"] = not reasons
    out["reasons"] = reasons
    return out
