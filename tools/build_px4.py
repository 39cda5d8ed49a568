"""Build PX4's SITL with its SIH quadrotor from a git snapshot of PX4's source, outside the project.

    python tools/build_px4.py SOURCE_GIT OUT_DIR [--module PATH=GIT ...] [--jobs N]

``SOURCE_GIT`` is a git directory holding PX4-Autopilot (or a fork that tracks its main, such
as ``dakejahl/PX4-Autopilot``); each ``--module src/modules/mavlink/mavlink=GIT`` names the git
directory of one of the submodules a SITL build reads (mavlink and its pymavlink,
libevents, heatshrink). The trees are written as ``tools/snapshot_tree.py``
does, each submodule made a one-commit repository (PX4 reads mavlink's commit); PX4's submodule
checks are skipped (``GIT_SUBMODULES_ARE_EVIL``). The build uses a board label of this script's
own, ``px4_sitl_ftfosmc``: PX4's ``default`` SITL with what needs software that is not here
(Gazebo, the DDS client, gyro_fft's CMSIS tables: a blob the snapshot lacks; the serial GPS
driver, whose PX4-GPSDrivers snapshot lags PX4's main — SIH's GPS is ``sensor_gps_sim``) or that a
multicopter never runs (fixed-wing, rover, UUV, VTOL, examples) left out. SIH
(``simulator_sih``) simulates the quadrotor inside PX4: no external simulator is needed.
Prints the path of the ``px4`` binary; ``PX4_SITL`` = that path runs ``tests/test_px4.py``.

Needs cmake, ninja, g++ and, for PX4's generators, a Python with
``pip install empy==3.3.4 future jinja2 jsonschema kconfiglib lark packaging pyros-genmsg pyyaml
numpy toml`` (run this script with that Python). Nothing of PX4 enters this repository."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from snapshot_tree import commit_tree, parse_build_args, place_tree  # noqa: E402

SUBMODULES = ("src/modules/mavlink/mavlink", "src/modules/mavlink/mavlink/pymavlink", "src/lib/events/libevents",
              "src/lib/heatshrink/heatshrink")  # fmt: skip

LABEL = "ftfosmc"
#: Kconfig lines over PX4's ``boards/px4/sitl/default.px4board`` (PX4 merges a label's file over it).
BOARD_OVERRIDES = """\
CONFIG_MODULES_SIMULATION_GZ_BRIDGE=n
CONFIG_MODULES_SIMULATION_GZ_MSGS=n
CONFIG_MODULES_SIMULATION_GZ_PLUGINS=n
CONFIG_MODULES_UXRCE_DDS_CLIENT=n
CONFIG_MODULES_GYRO_FFT=n
CONFIG_DRIVERS_GPS=n
CONFIG_GPS_SPARTN=n
CONFIG_MODULES_AIRSHIP_ATT_CONTROL=n
CONFIG_MODULES_FW_ATT_CONTROL=n
CONFIG_MODULES_FW_AUTOTUNE_ATTITUDE_CONTROL=n
CONFIG_MODULES_FW_MODE_MANAGER=n
CONFIG_MODULES_FW_LATERAL_LONGITUDINAL_CONTROL=n
CONFIG_MODULES_FW_RATE_CONTROL=n
CONFIG_MODULES_ROVER_ACKERMANN=n
CONFIG_MODULES_ROVER_DIFFERENTIAL=n
CONFIG_MODULES_ROVER_MECANUM=n
CONFIG_MODULES_UUV_ATT_CONTROL=n
CONFIG_MODULES_UUV_POS_CONTROL=n
CONFIG_MODULES_VTOL_ATT_CONTROL=n
CONFIG_MODULES_SPACECRAFT=n
CONFIG_EXAMPLES_DYN_HELLO=n
CONFIG_EXAMPLES_FAKE_GPS=n
CONFIG_EXAMPLES_FAKE_IMU=n
CONFIG_EXAMPLES_FAKE_MAGNETOMETER=n
CONFIG_EXAMPLES_HELLO=n
CONFIG_EXAMPLES_PX4_MAVLINK_DEBUG=n
CONFIG_EXAMPLES_PX4_SIMPLE_APP=n
CONFIG_EXAMPLES_WORK_ITEM=n
"""


def main(argv: list[str] | None = None) -> int:
    args, modules = parse_build_args(__doc__, "PX4-Autopilot", SUBMODULES, argv)
    for tool in ("cmake", "ninja", "g++"):
        if shutil.which(tool) is None:
            args.error(f"{tool} not found on PATH (PX4's build needs cmake, ninja and g++)")
    started = time.monotonic()
    commit = place_tree(args.source, args.commit, args.out, modules, SUBMODULES, "px4")
    (args.out / "boards" / "px4" / "sitl" / f"{LABEL}.px4board").write_text(BOARD_OVERRIDES)
    commit_tree(args.out, f"snapshot {commit}")
    for path in modules:  # PX4's build reads each submodule's .git (its targets, mavlink's version)
        if (args.out / path / ".git").is_file():
            (args.out / path / ".git").unlink()
        commit_tree(args.out / path, f"snapshot of {path}")
    if args.no_build:
        return 0
    env = dict(os.environ, GIT_SUBMODULES_ARE_EVIL="1")
    env["PATH"] = str(Path(sys.executable).parent) + os.pathsep + env.get("PATH", "")
    build = args.out / "build" / f"px4_sitl_{LABEL}"
    subprocess.run(["cmake", "-S", str(args.out), "-B", str(build), "-G", "Ninja", f"-DCONFIG=px4_sitl_{LABEL}",
                    f"-DPython3_EXECUTABLE={sys.executable}", "-DCMAKE_BUILD_TYPE=RelWithDebInfo"],
                   check=True, env=env)  # fmt: skip
    subprocess.run(["ninja", "-C", str(build), "-j", str(args.jobs), "px4"], check=True, env=env)
    print(f"built in {time.monotonic() - started:.0f} s", flush=True)
    print(build / "bin" / "px4")
    return 0


if __name__ == "__main__":
    sys.exit(main())
