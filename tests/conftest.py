"""Session-wide test setup: numba's on-disk cache in one temporary folder for the whole session
(compiled once, before the first test, shared by every test and every plant/companion process
they start), the commands' default run folders in another, and a check that the suite leaves the
working tree as it found it (tests write only to temporary folders)."""

from __future__ import annotations

import os
import subprocess
import tempfile
from pathlib import Path

os.environ.setdefault("NUMBA_CACHE_DIR", tempfile.mkdtemp(prefix="ftfosmc-numba-"))
os.environ["FTFOSMC_RUNS_DIR"] = tempfile.mkdtemp(prefix="ftfosmc-runs-")

ROOT = Path(__file__).resolve().parent.parent


def _tree_status() -> str | None:
    """``git status --porcelain`` of the project (untracked files included), or None outside git."""
    try:
        out = subprocess.run(["git", "status", "--porcelain", "--untracked-files=all"], cwd=ROOT,
                             capture_output=True, text=True, timeout=30)  # fmt: skip
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout if out.returncode == 0 else None


def pytest_sessionstart(session) -> None:
    session.config._tree_before = _tree_status()
    # Every kernel into the session's cache first, so that no test's flight depends on which test
    # ran before it: a cold cache compiles for about a minute on a slow machine, longer than a
    # plant waits for its companion (the plant and fly processes then load, in about a second).
    from hil import kernel_cache

    kernel_cache.ensure_compiled(lambda text: None)  # (its record too: the commands then say nothing of it)


def pytest_sessionfinish(session, exitstatus) -> None:
    before = getattr(session.config, "_tree_before", None)
    after = _tree_status()
    if before is None or after is None or after == before:
        return
    new = sorted(set(after.splitlines()) - set(before.splitlines()))
    if new:
        print("\nthe tests changed the working tree:\n  " + "\n  ".join(new[:20]))
        session.exitstatus = 1
