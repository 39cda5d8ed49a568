"""Soak: a long real-time SITL flight, with both processes' resident memory sampled as it goes.

    python tools/soak.py [--minutes 60] [--rate 250] [--every 10] [--json soak.json]

The companion flies in this process (as ``ftfosmc sitl`` flies it), the plant in its own; the
resident set size (``/proc/PID/statm``) of both is sampled every ``--every`` seconds of wall time.
Reported: each side's RSS at the start of the mission and at its end, the growth and its rate
(MB per hour), the flight's failsafes and verdict. The goal (issue 13): one hour, growth ≤ 5 MB,
no failsafe.
"""

from __future__ import annotations

import argparse
import json
import os
import threading
import time
from pathlib import Path

PAGE = os.sysconf("SC_PAGE_SIZE")


def rss_mb(pid: int) -> float | None:
    try:
        return int(Path(f"/proc/{pid}/statm").read_text().split()[1]) * PAGE / 2**20
    except (OSError, ValueError, IndexError):
        return None


def plant_pid() -> int | None:
    """The plant process this one started (``python -m hil.cli plant``, a child of this pid)."""
    me = str(os.getpid())
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            cmd = (d / "cmdline").read_bytes().split(b"\0")
            ppid = (d / "stat").read_text().rsplit(")", 1)[1].split()[1]
        except (OSError, IndexError):
            continue
        if ppid == me and b"hil.cli" in cmd and b"plant" in cmd:
            return int(d.name)
    return None


def soak(minutes: float, rate_hz: float = 250.0, every_s: float = 10.0) -> dict:
    from hil.scenario_file import load_scenario
    from hil.sitl import run_sitl

    seconds = minutes * 60.0
    samples: list[tuple[float, float | None, float | None, str]] = []
    stop = threading.Event()
    phase = {"now": "start"}

    def sampler():
        t0 = time.monotonic()
        pid = None
        while not stop.wait(every_s):
            pid = pid or plant_pid()
            samples.append((time.monotonic() - t0, rss_mb(os.getpid()), rss_mb(pid) if pid else None, phase["now"]))

    def hook(companion):
        def after_cycle(t, companion, state):
            phase["now"] = companion.core.director.phase

        companion.tasks.append(after_cycle)

    th = threading.Thread(target=sampler, daemon=True)
    th.start()
    try:
        m, _ = run_sitl(load_scenario("hover", duration_s=seconds), "hover", duration=seconds, rate=rate_hz,
                        realtime=True, companion_hook=hook)  # fmt: skip
    finally:
        stop.set()
        th.join(every_s + 1.0)
    mission = [s for s in samples if s[3] == "mission"]
    out = {"minutes": minutes, "rate_hz": rate_hz, "flight_ok": m["flight_ok"], "reasons": m["verdict"]["reasons"],
           "failsafes": m["companion"]["failsafes"], "board_failsafe": m["plant"]["failsafe"],
           "deadline_misses": m["loop"]["deadline_misses"], "cycles": m["loop"]["cycles"],
           "loop": m["loop"], "plant_report": {k: v for k, v in m["plant"].items() if k != "link"},
           "samples": samples}  # fmt: skip
    if len(mission) >= 2:
        (t0, c0, p0, _), (t1, c1, p1, _) = mission[0], mission[-1]
        hours = (t1 - t0) / 3600.0
        for name, a, b in (("companion", c0, c1), ("plant", p0, p1)):
            if a is not None and b is not None:
                out[name] = {"rss_start_mb": a, "rss_end_mb": b, "growth_mb": b - a,
                             "growth_mb_per_hour": (b - a) / hours if hours > 0 else None}  # fmt: skip
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--minutes", type=float, default=60.0)
    ap.add_argument("--rate", type=float, default=250.0)
    ap.add_argument("--every", type=float, default=10.0, help="s of wall time between memory samples")
    ap.add_argument("--json", help="write the result here too")
    args = ap.parse_args()
    out = soak(args.minutes, args.rate, args.every)
    text = json.dumps({k: v for k, v in out.items() if k != "samples"}, indent=1)
    print(text)
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
