"""In-process hover with the controller skipping ``--hold-s`` every 1.5–4 s while its last output
stands — what a board does with a paused companion's last motor command — on the ESKF.

    python tools/held_commands.py [--seeds 8] [--rate 1000] [--hold-s 0.1] [--seconds 40]
                                  [--gains FILE] [--no-holds]

Prints one JSON line per seed (largest tilt, its 99th percentile, the verdict) and a summary
line. The table of docs/controller.md ("The position loop's ceiling") is this script with
``--gains`` files setting ``bandwidth``/``position_scale``; ``tests/test_cascade_robustness.py``
flies the same function. Deterministic: the seed sets the sensors' noise and the holds' times.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys

import numpy as np


def fly_with_holds(gains: str | None = None, seed: int = 1, rate_hz: float = 1000.0, hold_s: float = 0.1,
                   duration_s: float = 40.0, holds: bool = True, first_hold_s: float = 6.0):  # fmt: skip
    """Fly the hover scenario; returns ``(result, rotor-command spread per step, Euler angles)``
    after ``first_hold_s`` (rad/s across the four rotors; rad)."""
    from controller.cascade import CascadeController
    from hil.runner import run_flight
    from hil.scenario_file import load_scenario

    sc = load_scenario("hover", duration_s=duration_s)
    sc = dataclasses.replace(sc, plant=dataclasses.replace(sc.plant, rate_hz=rate_hz, seed=seed))
    step = CascadeController.step
    rng = np.random.default_rng(seed)
    period = 1.0 / rate_hz

    def held(self, state, ref):
        n = getattr(self, "_held_n", 0)
        self._held_n = n + 1
        t = n * period
        nxt = getattr(self, "_held_next", first_hold_s)
        last = getattr(self, "_held_last", None)
        if holds and t >= nxt and last is not None:
            if t < nxt + hold_s:
                return last
            self._held_next = t + rng.uniform(1.5, 4.0)
            self.resume()  # as the companion does after a gap it did not step through
        self._held_last = step(self, state, ref)
        return self._held_last

    CascadeController.step = held  # every controller of this flight (the runner builds its own)
    try:
        result = run_flight(sc, estimator="eskf", gains=gains)
    finally:
        CascadeController.step = step
    rec = result.full_record
    m = np.asarray(rec.t) > first_hold_s
    levels = np.asarray(rec.levels)[m]
    return result, levels.max(axis=1) - levels.min(axis=1), np.asarray(rec.euler)[m]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, default=8)
    ap.add_argument("--rate", type=float, default=1000.0)
    ap.add_argument("--hold-s", type=float, default=0.1)
    ap.add_argument("--seconds", type=float, default=40.0)
    ap.add_argument("--gains", help="controller TOML (default: the bundled one)")
    ap.add_argument("--no-holds", action="store_true", help="the same flights without the holds")
    args = ap.parse_args()
    ok, tilts = 0, []
    for seed in range(1, args.seeds + 1):
        result, _, euler = fly_with_holds(args.gains, seed, args.rate, args.hold_s, args.seconds, not args.no_holds)
        tilt = np.degrees(np.max(np.abs(euler[:, :2]), axis=1))
        verdict = result.verdict()
        ok += bool(verdict["flight_ok"])
        tilts.append(float(tilt.max()))
        print(json.dumps({"seed": seed, "max_tilt_deg": round(tilts[-1], 1),
                          "p99_tilt_deg": round(float(np.percentile(tilt, 99)), 1),
                          "flight_ok": verdict["flight_ok"]}), flush=True)  # fmt: skip
    print(f"{ok} of {args.seeds} flights ok; largest tilt {min(tilts):.1f}-{max(tilts):.1f} deg")
    return 0 if ok == args.seeds else 1


if __name__ == "__main__":
    sys.exit(main())
