"""A real-time flight whose companion the machine keeps pausing: ``ftfosmc plant --realtime`` and
``ftfosmc fly`` as two processes, the companion SIGSTOPped for a random 20–120 ms every 0.3–1.2 s.

    python tools/stall_storm.py [--seconds 200] [--seed 1] [--out DIR] [--rate HZ]
                                [--min-ms 20] [--max-ms 120] [--every 0.3 1.2] [--gains FILE]

What a loaded or paused machine does to a real-time loop, many times a minute (an hour's soak on
this VM saw 37 board-held setpoints of 20 ms or more, and one ended in a fly-away:
docs/link-trust.md). Prints the flight's verdict, failsafes and loop counters; the companion's
tlog (``fly.tlog``: ``ftfosmc replay`` rebuilds its estimate) and both reports stay in ``--out``.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=200.0)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--out", help="folder for the reports and the tlog (default: a new temporary one)")
    ap.add_argument("--rate", type=float, help="loop rate, Hz (default: the scenario's)")
    ap.add_argument("--min-ms", type=float, default=20.0)
    ap.add_argument("--max-ms", type=float, default=120.0)
    ap.add_argument("--every", type=float, nargs=2, default=(0.3, 1.2), metavar=("MIN_S", "MAX_S"))
    ap.add_argument("--port", type=int, default=14581)
    ap.add_argument("--gains", help="the companion's controller file (default: the bundled one)")
    args = ap.parse_args()
    rng = random.Random(args.seed)
    out = Path(args.out or tempfile.mkdtemp(prefix="stall-storm-"))
    out.mkdir(parents=True, exist_ok=True)
    env = {**os.environ, "FTFOSMC_PROGRESS": "0"}
    cli = [sys.executable, "-m", "hil.cli"]
    rate = ["--rate", str(args.rate)] if args.rate else []
    gains = ["--gains", args.gains] if args.gains else []
    subprocess.run([*cli, "keygen", str(out / "key"), "--force"], env=env, check=True, capture_output=True)
    url = f"127.0.0.1:{args.port}"
    plant = subprocess.Popen([*cli, "plant", "--scenario", "hover", "--listen", f"udpin:{url}", "--realtime",
                              "--key", str(out / "key"), "--report", str(out / "plant.json"),
                              "--duration", str(args.seconds), *rate], env=env,
                             stdout=open(out / "plant.out", "w"), stderr=subprocess.STDOUT)  # fmt: skip
    time.sleep(2.0)
    fly = subprocess.Popen([*cli, "fly", "--connect", f"udpout:{url}", "--scenario", "hover", "--duration",
                            str(args.seconds), "--mode", "motors", "--key", str(out / "key"), "--json",
                            str(out / "fly.json"), "--tlog", str(out / "fly.tlog"), "--no-rrd", *rate, *gains], env=env,
                           stdout=open(out / "fly.out", "w"), stderr=subprocess.STDOUT)  # fmt: skip
    time.sleep(15.0)  # in the mission
    stalls = []
    end = time.time() + args.seconds - 20.0
    while time.time() < end and fly.poll() is None:
        time.sleep(rng.uniform(*args.every))
        s = rng.uniform(args.min_ms, args.max_ms) / 1000.0
        fly.send_signal(signal.SIGSTOP)
        time.sleep(s)
        fly.send_signal(signal.SIGCONT)
        stalls.append(s)
    fly.wait(timeout=args.seconds + 120)
    plant.wait(timeout=120)
    r = json.loads((out / "fly.json").read_text())
    loop = r.get("loop", {})
    print(f"stalls: {len(stalls)}, {1000 * min(stalls, default=0):.0f}-{1000 * max(stalls, default=0):.0f} ms")
    print(json.dumps({"flight_ok": r.get("flight_ok"), "outcome": r.get("outcome"),
                      "failsafes": [f"{f['reason']} at {f.get('at_s')}" for f in r.get("failsafes", [])],
                      "reasons": r.get("verdict", {}).get("reasons"),
                      "loop": {k: loop.get(k) for k in ("cycles", "deadline_misses", "superseded_samples", "long_gaps",
                                                        "catch_up_steps")}}, indent=1))  # fmt: skip
    print("reports and tlog in", out)
    return 0 if r.get("flight_ok") else 1


if __name__ == "__main__":
    sys.exit(main())
