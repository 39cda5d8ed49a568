"""Another flight stack's SITL as a child process, for tests and bench runs: started with its
output to a log in its working folder, ready when the log says so, stopped (terminated, then
killed) on close. :class:`hil.ardupilot_sitl.ArduPilotSitl` and :class:`hil.px4_sitl.Px4Sitl`
are its two users; nothing of either stack is in this repository."""

from __future__ import annotations

import subprocess
import time
from pathlib import Path


class StackProcess:
    """One stack process (module docstring): ``start`` it, then ``wait_for`` its ready line."""

    name = "stack"

    def start(self, cmd: list[str], workdir: Path, log_name: str, env: dict | None = None) -> None:
        self.cmd, self.workdir = cmd, workdir
        self.log_path = workdir / log_name
        self.log = open(self.log_path, "w")  # noqa: SIM115 - closed in close()
        self.proc = subprocess.Popen(cmd, cwd=workdir, env=env, stdout=self.log, stderr=subprocess.STDOUT,
                                     stdin=subprocess.DEVNULL)  # fmt: skip

    def wait_for(self, marker: str, timeout_s: float, what: str) -> None:
        """Until the log holds ``marker``; a RuntimeError naming ``what`` it did not do in time (or
        the stack's exit) otherwise."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"{self.name} exited ({self.proc.returncode}): see {self.log_path}")
            self.log.flush()
            if marker in self.log_path.read_text(errors="replace"):
                return
            time.sleep(0.1)
        raise RuntimeError(f"{self.name} did not {what} within {timeout_s:.0f} s (see {self.log_path})")

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.log.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()
