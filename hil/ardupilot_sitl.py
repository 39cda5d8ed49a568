"""ArduCopter's own SITL as the board, for tests and bench runs (built by tools/build_ardupilot.py).

    with ArduPilotSitl(os.environ["ARDUPILOT_SITL"], workdir) as sitl:
        ... fly --autopilot ardupilot --connect sitl.url ...

Runs ``arducopter --model quad`` (its default plus-layout quad, 3.0 kg) in ``workdir`` (its
eeprom and logs go there), with the copter defaults from the source tree it was built in
(``Tools/autotest/default_params/copter.parm``, found from the binary's path, or given), on
instance ``instance`` (TCP 5760 + 10 × instance: SERIAL0, the companion's link). ``params``:
more parameters at boot (``SIM_WIND_SPD`` and the like), written to a file beside the defaults.
Nothing of ArduPilot is in this repository: the binary is the caller's."""

from __future__ import annotations

import os
from pathlib import Path

from firmware_link.boards.ardupilot import SITL_HOME
from hil.stack_process import StackProcess

#: ArduPilot's SITL home (CMAC, Canberra): lat, lon, alt AMSL m, heading deg.
HOME = (*SITL_HOME[:3], 0.0)  # the profile's (firmware_link.boards.ardupilot.SITL_HOME), heading 0


def defaults_for(binary: str | Path) -> Path | None:
    """The copter defaults of the source tree ``binary`` was built in (build/sitl/bin/arducopter)."""
    root = Path(binary).resolve().parents[3]
    parm = root / "Tools" / "autotest" / "default_params" / "copter.parm"
    return parm if parm.is_file() else None


class ArduPilotSitl(StackProcess):
    """One ArduCopter SITL process (module docstring). ``url`` is the companion's connection."""

    name = "arducopter"

    def __init__(self, binary: str | Path, workdir: str | Path, *, instance: int = 0, speedup: float = 1.0,
                 home=HOME, defaults: str | Path | None = None, params: dict | None = None,
                 ready_timeout_s: float = 60.0) -> None:  # fmt: skip
        self.binary = Path(binary)
        if not os.access(self.binary, os.X_OK):
            raise FileNotFoundError(f"ARDUPILOT_SITL: {binary} is not an executable (tools/build_ardupilot.py)")
        self.workdir = Path(workdir)
        self.workdir.mkdir(parents=True, exist_ok=True)
        self.port = 5760 + 10 * instance
        self.url = f"tcp:127.0.0.1:{self.port}"
        files = [str(p) for p in [defaults or defaults_for(binary)] if p]
        if params:
            extra = self.workdir / "extra.parm"
            extra.write_text("".join(f"{k} {v}\n" for k, v in params.items()))
            files.append(str(extra))
        self.cmd = [str(self.binary), "--model", "quad", "--speedup", str(speedup), f"-I{instance}",
                    "--home", ",".join(str(v) for v in home), "--wipe"]  # fmt: skip
        if files:
            self.cmd += ["--defaults", ",".join(files)]
        self.start(self.cmd, self.workdir, "arducopter.log")
        # until SITL says it waits for SERIAL0's client (a probe connection would be taken as it)
        self.wait_for("Waiting for connection", ready_timeout_s, f"listen on {self.port}")
