"""The compiled kernels' cache: one per user, filled once, said when it is being filled.

numba compiles the control step, the ESKF's IMU path, the plant's step and the wire's checksum the
first time they run and keeps them on disk. By default it keeps them beside the modules, where a
fresh install, a new checkout or the tests' temporary cache each start cold — a first hand-run
``fly`` after the tests spent 134 s compiling, silently, before it connected. So the commands
(and the Python API) point numba at one cache per user, ``$XDG_CACHE_HOME/ftfosmc/numba`` (else
``~/.cache/ftfosmc/numba``), unless ``NUMBA_CACHE_DIR`` is set (the tests set their own), and the
first command that needs the kernels compiles them all there at once, saying so before it starts
and how long it took (kept beside the cache: the next cold start — a new version — says how long
to expect). A warm cache says nothing and costs a second.

:func:`use_user_cache` must run before numba is imported.
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
import time
from pathlib import Path

#: The modules whose kernels are compiled (their source, with numba's and Python's versions, keys the record).
KERNEL_MODULES = ("controller/kernels.py", "controller/fractional.py", "controller/eskf_kernels.py",
                  "controller/eskf_compiled.py", "sim/kernels.py")  # fmt: skip
ROOT = Path(__file__).resolve().parent.parent
RECORD = "ftfosmc-kernels.json"


def cache_dir() -> Path:
    if os.environ.get("NUMBA_CACHE_DIR"):
        return Path(os.environ["NUMBA_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "ftfosmc" / "numba"


def use_user_cache() -> None:
    """numba's cache: ``NUMBA_CACHE_DIR`` if set, else the per-user one (made if it is not there).
    A cache that cannot be made leaves numba's own default (beside the modules)."""
    if os.environ.get("NUMBA_CACHE_DIR"):
        return
    path = cache_dir()
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError:
        return
    os.environ["NUMBA_CACHE_DIR"] = str(path)


def _stamp() -> str:
    h = hashlib.sha256(sys.version.encode())
    try:
        from importlib.metadata import version

        h.update(version("numba").encode())
    except Exception:  # noqa: BLE001 - no numba metadata: the sources alone key it
        pass
    for name in KERNEL_MODULES:
        path = ROOT / name
        h.update(name.encode())
        h.update(path.read_bytes() if path.exists() else b"")
    return h.hexdigest()[:16]


def _record_path() -> Path:
    return cache_dir() / RECORD


def _read_record() -> dict:
    try:
        return json.loads(_record_path().read_text())
    except (OSError, ValueError):
        return {}


def ensure_compiled(say=None) -> float | None:
    """Every kernel compiled (or loaded from the cache) now. A cold cache is said first — ``say``
    (default: a line on stderr) with how long it took the last time — and the time it took after;
    returns the seconds spent compiling, None for a warm cache (or no numba)."""
    from controller import kernels
    from hil import warmup

    if not kernels.available():
        return None
    say = say or (lambda text: print(f"ftfosmc: {text}", file=sys.stderr, flush=True))
    record, stamp = _read_record(), _stamp()
    if record.get("stamp") == stamp:
        warmup.companion_kernels()
        warmup.plant_kernels()
        return None
    last = record.get("seconds")
    expect = f"about {last:.0f} s last time" if last else "a minute or two on a small machine"
    say(f"compiling the kernels into {cache_dir()}, once ({expect})")
    t0 = time.perf_counter()
    warmup.companion_kernels()
    warmup.plant_kernels()
    seconds = time.perf_counter() - t0
    say(f"kernels compiled in {seconds:.0f} s")
    try:
        _record_path().write_text(json.dumps({"stamp": stamp, "seconds": seconds}))
    except OSError:
        pass
    return seconds
