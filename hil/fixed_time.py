"""Settling time versus initial error on the ideal single-axis model, for the three laws.

The model is ``q̈ = u`` (b = 1, F = 0, no disturbance, no saturation), integrated with
the exact zero-order-hold update of a double integrator at 1 kHz, from ``q(0) = e0``,
``q̇(0) = 0`` to the reference 0. Settling time: the last time |e| is above 2 % of e0
(and above 1e-9). The Theorem 1–2 bound ``T1 + T2`` of Table 2 (24.3 s) is the line
FTFOSMC must stay under; it bounds the reaching of σ = 0 and then of e = 0.
"""

from __future__ import annotations

import numpy as np

from controller.laws import LAWS, FtfosmcGains


def settling_time(law_name: str, e0: float, duration_s: float = 30.0, dt_s: float = 1e-3, r: float | None = None):
    gains = FtfosmcGains(r=r) if (law_name == "ftfosmc" and r is not None) else None
    law = LAWS[law_name](1, dt_s, gains)
    q, v = e0, 0.0
    band = max(0.02 * abs(e0), 1e-9)
    last_out = 0.0
    zero, one = np.zeros(1), np.ones(1)
    n = int(duration_s / dt_s)
    for k in range(n):
        u = float(law.step(np.array([q]), np.array([v]), zero, zero, one, -np.inf, np.inf).u[0])
        q += dt_s * v + 0.5 * dt_s * dt_s * u
        v += dt_s * u
        if abs(q) > band:
            last_out = (k + 1) * dt_s
    return last_out if abs(q) <= band else float("inf")


def fixed_time_study(initial_errors=None, duration_s: float = 30.0, laws=("ftfosmc", "fosmc", "bsmc")) -> dict:
    if initial_errors is None:
        initial_errors = np.geomspace(0.01, 10.0, 7)
    t1, t2 = FtfosmcGains().settling_bound_s()
    rows = {law: [settling_time(law, float(e0), duration_s) for e0 in initial_errors] for law in laws}
    return {
        "initial_errors": [float(e) for e in initial_errors],
        "settling_time_s": rows,
        "bound_s": t1 + t2,
        "bound_t1_s": t1,
        "bound_t2_s": t2,
        "duration_s": duration_s,
    }


def write_fixed_time(study: dict, out_dir) -> list:
    from pathlib import Path

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from hil.reports import write_json

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "fixed_time.json", study)
    e0 = study["initial_errors"]
    lines = ["| e0 | " + " | ".join(study["settling_time_s"]) + " |", "|---|" + "---|" * len(study["settling_time_s"])]
    for i, e in enumerate(e0):
        lines.append(f"| {e:.3g} | " + " | ".join(f"{v[i]:.3f}" for v in study["settling_time_s"].values()) + " |")
    lines.append(f"\nTheorem 1-2 bound (Table 2): T1 + T2 = {study['bound_t1_s']:.2f} + {study['bound_t2_s']:.2f} "
                 f"= {study['bound_s']:.2f} s")  # fmt: skip
    (out / "fixed_time.md").write_text("\n".join(lines) + "\n")
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for law, ts in study["settling_time_s"].items():
        ax.semilogx(e0, ts, "o-", label=law)
    ax.axhline(study["bound_s"], color="k", ls="--", label=f"T1+T2 bound {study['bound_s']:.1f} s")
    ax.set_xlabel("initial error e0")
    ax.set_ylabel("2 % settling time (s)")
    ax.set_title("Settling time vs initial error, ideal single axis")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "fixed_time.png", dpi=110)
    plt.close(fig)
    return [out / "fixed_time.json", out / "fixed_time.md", out / "fixed_time.png"]
