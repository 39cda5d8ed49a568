"""Tables and figures of flights: the paper's Figures 3-9, one line per controller."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from hil.metrics import AXES, INPUTS


def hover_thrust_legs(result, mass_kg: float, gravity: float, legs) -> list[dict]:
    """Mean Γ1 over the second half of each leg whose altitude reference is held above ground.

    Beside m g it gives the mean thrust the disturbance *requires* of any controller,
    ``|m g e_z − F_dist|`` (F_dist the recorded external force): rejecting an oscillating
    force takes a thrust vector that swings with it, whose mean magnitude exceeds m g
    (by 2 % for the paper's 2 sin(10 t) on three axes).
    """
    rec = result.record
    bounds = sorted(set(legs)) + [result.duration_s]
    weight = mass_kg * gravity
    out = []
    for a, b in zip(bounds[:-1], bounds[1:]):
        sel = (rec.t >= 0.5 * (a + b)) & (rec.t < b)
        if not sel.any() or rec.position_ref[sel, 2].min() <= 0.05:
            continue
        mean = float(np.mean(rec.inputs[sel, 0]))
        f = rec.disturbance[sel, :3]
        required = float(np.mean(np.linalg.norm(np.array([0.0, 0.0, weight]) - f, axis=1)))
        out.append({"leg_start_s": a, "mean_thrust_n": mean, "relative_error": mean / weight - 1.0,
                    "required_thrust_n": required, "relative_to_required": mean / required - 1.0})  # fmt: skip
    return out


def conditions(m: dict) -> str:
    """What a flight's figures were measured under, in one sentence."""
    where = f"{m['scenario']}, {m['duration_s']:.0f} s at {m['rate_hz']:.0f} Hz on the {m['model']} model"
    if m.get("estimator", "truth") == "truth":
        fed = ("controllers fed the true state (the paper's conditions; `--estimator eskf` flies them on "
               "simulated sensors)")  # fmt: skip
    else:
        fed = (f"controllers fed the {m['estimator']} estimate from the {m.get('sensors')} sensors (not the paper's "
               "conditions: there the controllers see the true state; `--estimator truth`)")  # fmt: skip
    return f"{where}; {fed}."


UNITS = ("Errors in m (x, y, z) and rad (roll, pitch, yaw); IAE ∫|e| dt in m·s and rad·s. {legs}"
         "Effort ∫Γ² dt in N²·s (Γ1) and N²·m²·s (Γ2..Γ4); TV Σ|ΔΓ| (chattering) in N and N·m.")  # fmt: skip
LEG_UNITS = ("Per leg (a step of the reference): settling time in s, from the leg's start until the axis stays "
             "within 2 % of the step — '-' where it never did before the leg ended; overshoot in % of the step; "
             "n/a for an axis that has no steps (roll and pitch follow the position loop's demand). ")


def format_table(metrics_list: list[dict]) -> str:
    """The comparison's Markdown table: the conditions, the units, tracking per axis (leg metrics
    only for a reference with legs), then effort and chattering per input."""
    has_legs = any(m["axes"][a]["settling_time_s"] for m in metrics_list for a in AXES)
    lines = [conditions(metrics_list[0]), "", UNITS.format(legs=LEG_UNITS if has_legs else ""), ""]
    head = "| controller | axis | RMSE | IAE | max abs err |" + (" settling (s) per leg | overshoot per leg |"
                                                                 if has_legs else "")  # fmt: skip
    lines += [head, "|" + "---|" * (7 if has_legs else 5)]
    for m in metrics_list:
        for axis in AXES:
            a = m["axes"][axis]
            row = f"| {m['controller']} | {axis} | {a['rmse']:.4f} | {a['iae']:.4f} | {a['max_abs_error']:.4f} |"
            if has_legs:
                settle = ", ".join("-" if s is None else f"{s:.2f}" for s in a["settling_time_s"]) or "n/a"
                over = ", ".join("-" if o is None else f"{100 * o:.1f}%" for o in a["overshoot"]) or "n/a"
                row += f" {settle} | {over} |"
            lines.append(row)
    gammas = [f"Γ{i + 1} ({u})" for i, u in enumerate(INPUTS)]
    lines += ["", "| controller | " + " | ".join(f"∫{g}² dt" for g in gammas) + " | "
              + " | ".join(f"TV {g}" for g in gammas) + " | wall (s) | × real time |",
              "|" + "---|" * 11]  # fmt: skip
    for m in metrics_list:
        eff = " | ".join(f"{m['control_effort'][u]:.4g}" for u in INPUTS)
        tv = " | ".join(f"{m['control_tv'][u]:.4g}" for u in INPUTS)
        lines.append(f"| {m['controller']} | {eff} | {tv} | {m['wall_s']:.1f} | {m['realtime_factor']:.1f} |")
    return "\n".join(lines) + "\n"


def print_table(m: dict) -> str:
    lines = [f"{m['scenario']} · {m['controller']} · model {m['model']} · "
             f"{m['duration_s']:.0f} s at {m['rate_hz']:.0f} Hz"]
    has_legs = any(m["axes"][a]["settling_time_s"] for a in AXES)
    lines.append(f"{'axis':<6} {'rmse':>9} {'iae':>9} {'max|e|':>9}" + ("  settling (s) per leg ('-': never)"
                                                                         if has_legs else ""))  # fmt: skip
    for axis in AXES:
        a = m["axes"][axis]
        settle = " ".join("-" if s is None else f"{s:.2f}" for s in a["settling_time_s"]) if has_legs else ""
        lines.append(f"{axis:<6} {a['rmse']:>9.4f} {a['iae']:>9.4f} {a['max_abs_error']:>9.4f}  {settle}".rstrip())
    lines.append("errors in m and rad, IAE in m·s and rad·s")
    lines.append("effort ∫u²: " + ", ".join(f"{u} {m['control_effort'][u]:.4g}" for u in INPUTS))
    lines.append("chattering Σ|Δu|: " + ", ".join(f"{u} {m['control_tv'][u]:.4g}" for u in INPUTS))
    for leg in m.get("hover_thrust", []):
        lines.append(f"hover leg at {leg['leg_start_s']:.0f} s: Γ1 = {leg['mean_thrust_n']:.4f} N "
                     f"({100 * leg['relative_error']:+.2f} % of m g, "
                     f"{100 * leg['relative_to_required']:+.2f} % of the {leg['required_thrust_n']:.4f} N "
                     "the disturbance requires)")  # fmt: skip
    if "estimation" in m:
        e = m["estimation"]
        lines.append(f"estimator {m['estimator']} on {m['sensors']} sensors: "
                     f"attitude RMSE {e['attitude_rmse_deg']:.3f} deg, position RMSE {e['position_rmse_m']:.4f} m, "
                     f"velocity RMSE {e['velocity_rmse_m_s']:.4f} m/s")  # fmt: skip
        h = m["estimator_health"]
        lines.append(f"  fused {h['fused']}, gated {h['gated']}, rejected {h['rejected'] or 'none'}")
    else:
        lines.append("controller fed the true state (--estimator truth)")
    lines.append(f"wall {m['wall_s']:.2f} s, {m['realtime_factor']:.1f}x real time, finite: {m['finite']}")
    if "verdict" in m:
        v = m["verdict"]
        lines.append(f"verdict ({v.get('source', 'truth')}): " + ("flight_ok" if v["flight_ok"] else
                     "FAILED — " + "; ".join(v["reasons"])))  # fmt: skip
    return "\n".join(lines)


def write_json(path: Path, obj) -> None:
    def clean(o):
        if isinstance(o, float) and not math.isfinite(o):
            return None
        if isinstance(o, dict):
            return {k: clean(v) for k, v in o.items()}
        if isinstance(o, (list, tuple)):
            return [clean(v) for v in o]
        return o

    Path(path).write_text(json.dumps(clean(obj), indent=2) + "\n")


COLOURS = {"ftfosmc": "tab:blue", "fosmc": "tab:orange", "bsmc": "tab:green"}


def _moving_mean(u: np.ndarray, t: np.ndarray, window_s: float = 0.05) -> np.ndarray:
    dt = float(t[1] - t[0]) if len(t) > 1 else 1.0
    n = max(1, int(round(window_s / dt)))
    if n == 1 or len(u) < n:
        return u
    c = np.cumsum(np.insert(u, 0, 0.0))
    out = np.empty_like(u)
    out[n - 1 :] = (c[n:] - c[:-n]) / n
    out[: n - 1] = c[1:n] / np.arange(1, n)
    return out


def write_figures(results, out_dir: Path, scenario: str) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir = Path(out_dir)
    paths = []
    ref = results[0].record

    def save(fig, name):
        p = out_dir / f"{scenario}-{name}.png"
        fig.tight_layout()
        fig.savefig(p, dpi=110)
        plt.close(fig)
        paths.append(p)

    # FTFOSMC drawn last and on top (the others under it), each law its own fixed colour.
    ordered = sorted(results, key=lambda r: r.controller.startswith("ftfosmc"))
    style = {r.controller: {"color": COLOURS.get(r.controller.split("(")[0], None),
                            "lw": 1.4 if r.controller.startswith("ftfosmc") else 0.9,
                            "zorder": 3 if r.controller.startswith("ftfosmc") else 2} for r in results}  # fmt: skip

    fig, axs = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    legs = sorted(t for t in (getattr(results[0], "legs", None) or []) if t > 0)
    for k, lab in enumerate("xyz"):
        axs[k].plot(ref.t, ref.position_ref[:, k], "--", color="0.45", lw=1, label="reference")
        for r in ordered:
            axs[k].plot(r.record.t, r.record.position[:, k], label=r.controller, **style[r.controller])
        axs[k].set_ylabel(f"{lab} (m)")
    if legs:  # one leg's start, zoomed: where the laws differ
        t0 = legs[0]
        ins = axs[0].inset_axes([0.58, 0.12, 0.3, 0.5])
        sel = (ref.t >= t0 - 0.5) & (ref.t <= t0 + 4.0)
        ins.plot(ref.t[sel], ref.position_ref[sel, 0], "--", color="0.45", lw=1)
        for r in ordered:
            w = (r.record.t >= t0 - 0.5) & (r.record.t <= t0 + 4.0)
            ins.plot(r.record.t[w], r.record.position[w, 0], **style[r.controller])
        ins.set_title(f"x from {t0:.0f} s", fontsize=7)
        ins.tick_params(labelsize=6)
    axs[0].legend(loc="upper left", fontsize=8)
    axs[-1].set_xlabel("time (s)")
    axs[0].set_title(f"{scenario}: positions (paper Figs. 3/6)")
    save(fig, "positions")

    fig, axs = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    for k, lab in enumerate(("roll φ", "pitch θ", "yaw ψ")):
        for r in ordered:
            # Only while airborne: on the ground the legs hold the touchdown attitude.
            air = getattr(r.record, "airborne", None)
            y = r.record.euler[:, k] if air is None else np.where(air, r.record.euler[:, k], np.nan)
            axs[k].plot(r.record.t, y, label=r.controller, **style[r.controller])
        axs[k].plot(ref.t, ref.attitude_ref[:, k], "--", color="0.45", lw=0.8,
                    label=f"reference ({results[0].controller})")  # fmt: skip
        axs[k].set_ylabel(f"{lab} (rad)")
    axs[0].legend(loc="upper right", fontsize=8)
    axs[-1].set_xlabel("time (s)")
    axs[0].set_title(f"{scenario}: attitudes while airborne (paper Figs. 4/7)")
    save(fig, "attitudes")

    fig, axs = plt.subplots(4, 1, figsize=(8, 9), sharex=True)
    for k, lab in enumerate(("Γ1 (N)", "Γ2 (N·m)", "Γ3 (N·m)", "Γ4 (N·m)")):
        for r in ordered:
            u = r.record.inputs[:, k]
            st = style[r.controller]
            if k == 0:
                axs[k].plot(r.record.t, u, label=r.controller, **st)
                continue
            # The raw moment chatters (faint); its 50 ms mean is what the airframe feels.
            axs[k].plot(r.record.t, u, color=st["color"], lw=0.5, alpha=0.25, zorder=1)
            axs[k].plot(r.record.t, _moving_mean(u, r.record.t), label=f"{r.controller} (50 ms mean)", **st)
        axs[k].set_ylabel(lab)
    axs[0].legend(loc="upper right", fontsize=8)
    axs[1].legend(loc="upper right", fontsize=7)
    axs[-1].set_xlabel("time (s)")
    axs[0].set_title(f"{scenario}: control inputs (paper Figs. 5/8; moments raw and 50 ms mean)")
    save(fig, "inputs")

    fig = plt.figure(figsize=(7, 6))
    ax = fig.add_subplot(projection="3d")
    ax.plot(*ref.position_ref.T, "--", color="0.45", lw=1, label="reference")
    for r in ordered:
        ax.plot(*r.record.position.T, label=r.controller, **style[r.controller])
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.legend(fontsize=8)
    ax.set_title(f"{scenario}: 3D path (paper Fig. 9)")
    save(fig, "path3d")
    return paths
