"""Tracking and effort metrics of a recorded flight."""

from __future__ import annotations

import math

import numpy as np

AXES = ("x", "y", "z", "roll", "pitch", "yaw")
INPUTS = ("thrust", "roll", "pitch", "yaw")


def _nan_to_none(v):
    return None if v is None or (isinstance(v, float) and not math.isfinite(v)) else v


def settling_and_overshoot(t, q, q_ref_final, q_start, leg_start, leg_end, band=0.02):
    """2 % settling time (s after the leg start) and overshoot (fraction of the step) of one leg.

    The band is ``band · |step|`` around the leg's final reference. Settling time is
    None when the response is still outside the band at the end of the leg.
    """
    step_size = q_ref_final - q_start
    sel = (t >= leg_start) & (t < leg_end)
    tt, qq = t[sel], q[sel]
    if abs(step_size) < 1e-9 or tt.size == 0:
        return None, None
    outside = np.abs(qq - q_ref_final) > band * abs(step_size)
    if outside[-1]:
        settling = None
    else:
        idx = np.nonzero(outside)[0]
        settling = float(tt[idx[-1] + 1] - leg_start) if idx.size else 0.0
    beyond = (qq - q_ref_final) * math.copysign(1.0, step_size)
    overshoot = max(float(beyond.max()), 0.0) / abs(step_size)
    return settling, overshoot


def flight_metrics(rec, legs: list[float], duration_s: float, settle_band_m: float = 0.02) -> dict:
    """Metrics per axis and per input from a :class:`hil.runner.FlightRecord`.

    Attitude errors count only while airborne; position errors always. ``settling_time_s`` is
    the paper's 2 % band; ``settled`` says, per leg of a position axis, whether its RMS error over
    the leg's last second is inside ``max(2 % of the step, settle_band_m)`` — the 2 % of a 0.3 m step (6 mm) is
    below an estimator-fed flight's noise, so that band alone reads "never settled".
    """
    t = rec.t
    dt = float(t[1] - t[0]) if t.size > 1 else 0.0
    states = np.hstack([rec.position, rec.euler])
    refs = np.hstack([rec.position_ref, rec.attitude_ref])
    errors = states - refs
    errors[:, 5] = (errors[:, 5] + np.pi) % (2 * np.pi) - np.pi
    bounds = sorted(set(legs)) + [duration_s]
    axes = {}
    airborne = getattr(rec, "airborne", None)
    for k, name in enumerate(AXES):
        e = errors[:, k]
        if k >= 3 and airborne is not None and airborne.any():
            # A vehicle resting on its legs holds its touchdown attitude: not a tracking error.
            e = np.where(airborne, e, 0.0)
        settle, over, settled = [], [], []
        # Roll and pitch follow the outer loop's filtered demand, not a step schedule.
        stepped = name not in ("roll", "pitch")
        for a, b in zip(bounds[:-1], bounds[1:]) if stepped else ():
            # The leg's target and where the axis came from (its reference just before the leg).
            target = float(refs[np.searchsorted(t, b) - 1, k])
            i0 = max(np.searchsorted(t, a) - 1, 0)
            start = float(refs[i0, k]) if a > 0 else float(states[0, k])
            s, o = settling_and_overshoot(t, states[:, k], target, start, a, b)
            if s is not None or o is not None or abs(target - start) > 1e-9:
                settle.append(_nan_to_none(s))
                over.append(_nan_to_none(o))
                if k < 3:
                    # Settled: the RMS error over the leg's last second inside max(2 % of the step, the
                    # band): a steady state, not one sample that happens to be in (a 12 rad/s disturbance
                    # swings a slowed loop by ±2 cm).
                    band = max(0.02 * abs(target - start), settle_band_m)
                    tail = (t >= max(a, b - 1.0)) & (t < b)
                    rms = float(np.sqrt(np.mean((states[tail, k] - target) ** 2))) if tail.any() else math.inf
                    settled.append(rms <= band)
        axes[name] = {
            "rmse": float(np.sqrt(np.mean(e**2))),
            "iae": float(np.sum(np.abs(e)) * dt),
            "itae": float(np.sum(t * np.abs(e)) * dt),
            "max_abs_error": float(np.max(np.abs(e))),
            "settling_time_s": settle,
            "overshoot": over,
            **({"settled": settled} if k < 3 else {}),
        }
    u = rec.inputs
    effort = {n: float(np.sum(u[:, k] ** 2) * dt) for k, n in enumerate(INPUTS)}
    tv = {n: float(np.sum(np.abs(np.diff(u[:, k])))) for k, n in enumerate(INPUTS)}
    return {
        "axes": axes,
        "thrust_final_n": float(np.mean(u[-max(1, int(0.5 / dt)) :, 0])) if dt else float(u[-1, 0]),
        "control_effort": effort,
        "control_tv": tv,
        "finite": bool(np.isfinite(states).all() and np.isfinite(u).all()),
    }
