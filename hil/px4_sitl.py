"""PX4's own SITL with its SIH quadrotor as the board, for tests and bench runs (built by
tools/build_px4.py).

    with Px4Sitl(os.environ["PX4_SITL"], workdir) as sitl:
        ... fly --autopilot px4 --connect sitl.url ...

Runs ``px4 -d -w WORKDIR BUILD/etc`` with ``PX4_SIM_MODEL=sihsim_quadx`` (airframe 10040: SIH
simulates the quadrotor inside PX4, in its lockstep clock at ``speedup`` × the wall clock) on
instance ``instance``; its parameters and logs go to ``workdir`` (a fresh one: stock
parameters). PX4's onboard/API link sends to UDP 14540 + instance and listens on 14580 +
instance: the companion's ``url`` is ``udpin:127.0.0.1:14540``; its ground-station link listens on
UDP 18570 + instance (``gcs_url``: a second connection, a mode change from outside). Parameters
are the companion's to set over MAVLink (read, set, put back). Nothing of PX4 is in this
repository: the binary is the caller's."""

from __future__ import annotations

import os
from pathlib import Path

from hil.stack_process import StackProcess


class Px4Sitl(StackProcess):
    """One PX4 SITL process (module docstring)."""

    name = "px4"

    def __init__(self, binary: str | Path, workdir: str | Path, *, instance: int = 0, speedup: float = 1.0,
                 model: str = "sihsim_quadx", ready_timeout_s: float = 60.0) -> None:
        self.binary = Path(binary)
        if not os.access(self.binary, os.X_OK):
            raise FileNotFoundError(f"PX4_SITL: {binary} is not an executable (tools/build_px4.py)")
        etc = self.binary.resolve().parent.parent / "etc"
        if not etc.is_dir():
            raise FileNotFoundError(f"PX4_SITL: no etc/ beside {binary} ({etc}): not a PX4 SITL build")
        self.workdir = Path(workdir)
        self.workdir.mkdir(parents=True, exist_ok=True)
        self.port = 14540 + instance
        self.url = f"udpin:127.0.0.1:{self.port}"
        self.gcs_url = f"udpout:127.0.0.1:{18570 + instance}"
        env = dict(os.environ, PX4_SIM_MODEL=model, PX4_SIMULATOR="sihsim", PX4_SIM_SPEED_FACTOR=f"{speedup:g}")
        self.cmd = [str(self.binary), "-d", "-i", str(instance), "-w", str(self.workdir), str(etc)]
        self.start(self.cmd, self.workdir, "px4.log", env)
        self.wait_for("Startup script returned successfully", ready_timeout_s, "finish its startup")
