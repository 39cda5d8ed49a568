"""A fan-bench run's report: the Markdown table and the figure (:mod:`hil.bench`)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hil.bench_plan import BenchPlan, Window


def _fmt(v, spec: str = ".3f") -> str:
    return "-" if v is None else format(v, spec)


def bench_markdown(r: dict) -> str:
    where = "SITL (the bundled plant)" if r.get("where", "sitl") == "sitl" else f"{r['where']} ({r.get('clock')})"
    lines = [f"# Bench {r['plan']}: {'passed' if r['passed'] else 'FAILED'}", "",
             f"Flown on {where}, judged on {r.get('judged_on', 'truth')}. Fan switched by {r['switch']}; the flight "
             f"itself {'flew' if r['flight_ok'] else 'failed: '}"
             f"{'' if r['flight_ok'] else '; '.join(r['flight_failures'])}.", "",
             "| run | rep | passed | deviation max (m) | recovery (s) | tilt max (deg) | effort | wind force max (N): "
             "the plant's / implied by the estimate | failed |",
             "|---|---:|---|---:|---:|---:|---:|---:|---|"]  # fmt: skip
    for x in r["runs"]:
        if not x.get("flown"):
            lines.append(f"| {x['run']} | {x['repetition']} | no | - | - | - | - | - | {'; '.join(x['failed'])} |")
            continue
        rec = "never" if x["recovery_s"] is None else f"{x['recovery_s']:.2f}"
        force = (f"{_fmt(x.get('wind_force_horizontal_max_n'), '.2f')} / {x['implied_force_max_n']:.2f}"
                 if "implied_force_max_n" in x else "-")
        lines.append(f"| {x['run']} | {x['repetition']} | {'yes' if x['passed'] else 'no'} | "
                     f"{x['max_deviation_m']:.3f} | {rec} | {x['max_tilt_deg']:.1f} | {x['effort']:.3g} | {force} | "
                     f"{'; '.join(x['failed'])} |")  # fmt: skip
    if "twin" in r:
        t = r["twin"]
        lines += ["", f"Beside it, the simulated twin (the same plan in SITL at the times the fan switched here; "
                  f"{t['folder']}): {'passed' if t['passed'] else 'FAILED'}.", "",
                  "| run | rep | deviation max (m): here / twin | recovery (s) | tilt max (deg) | effort | "
                  "implied force max (N) | passed |", "|---|---:|---:|---:|---:|---:|---:|---|"]  # fmt: skip
        for x in t["runs"]:
            cells = []
            for f, spec in (("max_deviation_m", ".3f"), ("recovery_s", ".2f"), ("max_tilt_deg", ".1f"),
                            ("effort", ".3g"), ("implied_force_max_n", ".2f")):  # fmt: skip
                cells.append(f"{_fmt(x[f + '_real'], spec)} / {_fmt(x[f + '_twin'], spec)}")
            passed = f"{'yes' if x['passed_real'] else 'no'} / {'yes' if x['passed_twin'] else 'no'}"
            lines.append(f"| {x['run']} | {x['repetition']} | {' | '.join(cells)} | {passed} |")
    done = "switched_s" if r.get("where", "sitl") == "sitl" else "confirmed_s"
    word = done[:-2]
    lines += ["", "Fan commands per run (mission clock, s; every one in bench.json):", "",
              f"| run | commands | first commanded → {word} | last commanded → {word} | largest delay (ms) |",
              "|---:|---:|---|---|---:|"]  # fmt: skip
    by: dict = {}
    for f in r["fan"]:
        by.setdefault(f["window"], []).append(f)

    def pair(f) -> str:
        return f"{f['commanded_s']:.3f} → " + ("never" if f[done] is None else f"{f[done]:.3f}")

    for k, fs in by.items():
        delays = [f[done] - f["commanded_s"] for f in fs if f[done] is not None]
        worst = f"{1000 * max(delays):.1f}" if len(delays) == len(fs) else f"not {word}"
        lines.append(f"| {k} | {len(fs)} | {pair(fs[0])} | {pair(fs[-1])} | {worst} |")
    return "\n".join(lines) + "\n"


def figure(plan: BenchPlan, windows: list[Window], rec, path: Path, implied: np.ndarray | None = None,
           twin_rec=None) -> None:  # fmt: skip
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, af) = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    if rec is not None and len(rec.t) and implied is not None:
        if rec.disturbance.any():
            af.plot(rec.t, np.linalg.norm(rec.disturbance[:, :2], axis=1), lw=0.8, color="tab:green",
                    label="wind force (the plant's)")  # fmt: skip
        af.plot(rec.t, np.linalg.norm(implied[:, :2], axis=1), lw=0.8, color="tab:purple", alpha=0.8,
                label="implied by the estimate")  # fmt: skip
        af.set_ylabel("horizontal force (N)")
        af.legend(loc="upper right", fontsize=8)
    af.set_xlabel("mission time (s)")
    if rec is not None and len(rec.t):
        dev = np.linalg.norm(rec.position - np.asarray(plan.hover_m), axis=1)
        ax.plot(rec.t, 100 * dev, lw=0.8, color="tab:blue", label="distance from the hover point")
    if twin_rec is not None and len(twin_rec.t):
        dev = np.linalg.norm(twin_rec.position - np.asarray(plan.hover_m), axis=1)
        ax.plot(twin_rec.t, 100 * dev, lw=0.8, color="tab:gray", ls="--", label="its simulated twin")
    for k, w in enumerate(windows):
        ax.axvspan(w.on_s, w.off_s, color="tab:orange", alpha=0.2, label="fan on" if k == 0 else None)
        c = plan.runs[w.run].criteria
        ax.hlines(100 * c.max_deviation_m, w.on_s, w.end_s, colors="tab:red", lw=0.8, linestyles="dashed",
                  label="max deviation" if k == 0 else None)  # fmt: skip
        af.axvspan(w.on_s, w.off_s, color="tab:orange", alpha=0.2)
    ax.set_ylabel("cm")
    ax.set_title(f"bench {plan.name}")
    ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
