"""Build ArduCopter's SITL from a git snapshot of ArduPilot's source, outside the project.

    python tools/build_ardupilot.py SOURCE_GIT OUT_DIR [--module PATH=GIT ...] [--jobs N]

``SOURCE_GIT`` is a git directory holding ArduPilot (or a fork that tracks it, such as
``skybrush-io/ardupilot``); each ``--module modules/waf=GIT`` names the git directory of one of
its submodules (waf, mavlink, its pymavlink as ``modules/mavlink/pymavlink``, littlefs, lwip,
the DroneCAN ones). Each tree is written out at the commit its parent pins (the submodule's HEAD
if the snapshot lacks that commit, said so), blob by blob: a snapshot may omit large files that
SITL never reads, which ``git archive`` would refuse. waf wants a git repository, so the tree
is committed; then ``./waf configure --board sitl --no-submodule-update && ./waf copter``.
Prints the path of ``arducopter``; ARDUPILOT_SITL=that path runs ``tests/test_ardupilot.py``.

Needs g++ and, for ArduPilot's code generators, ``pip install empy==3.3.4 pexpect future
dronecan``. Nothing of ArduPilot enters this repository."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from snapshot_tree import commit_tree, parse_build_args, place_tree  # noqa: E402

SUBMODULES = ("modules/waf", "modules/mavlink", "modules/mavlink/pymavlink", "modules/littlefs", "modules/lwip",
              "modules/DroneCAN/DSDL", "modules/DroneCAN/dronecan_dsdlc", "modules/DroneCAN/libcanard",
              "modules/DroneCAN/pydronecan")  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    args, modules = parse_build_args(__doc__, "ArduPilot", SUBMODULES, argv)
    commit = place_tree(args.source, args.commit, args.out, modules, SUBMODULES, "ardupilot")
    if args.no_build:
        return 0
    run = dict(cwd=args.out, check=True)
    commit_tree(args.out, f"snapshot {commit}")
    waf = [sys.executable, "waf"]
    subprocess.run([*waf, "configure", "--board", "sitl", "--no-submodule-update"], **run)
    subprocess.run([*waf, "copter", "-j", str(args.jobs)], **run)
    print(args.out / "build" / "sitl" / "bin" / "arducopter")
    return 0


if __name__ == "__main__":
    sys.exit(main())
