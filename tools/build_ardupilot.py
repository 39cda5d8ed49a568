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

import argparse
import os
import subprocess
import sys
from pathlib import Path

SUBMODULES = ("modules/waf", "modules/mavlink", "modules/mavlink/pymavlink", "modules/littlefs", "modules/lwip",
              "modules/DroneCAN/DSDL", "modules/DroneCAN/dronecan_dsdlc", "modules/DroneCAN/libcanard",
              "modules/DroneCAN/pydronecan")  # fmt: skip


def _git(git_dir: Path, *args: str) -> str:
    return subprocess.run(["git", "--git-dir", str(git_dir), *args], check=True, capture_output=True,
                          text=True).stdout  # fmt: skip


def pinned(git_dir: Path, commit: str, path: str) -> str | None:
    """The commit ``commit``'s tree pins at ``path`` (a gitlink), or None."""
    out = _git(git_dir, "ls-tree", commit, path).split()
    return out[2] if len(out) >= 3 and out[1] == "commit" else None


def extract(git_dir: Path, commit: str, out: Path) -> tuple[int, int]:
    """Write ``commit``'s tree under ``out``, one blob at a time: (files written, blobs missing)."""
    listing = _git(git_dir, "ls-tree", "-r", "-z", "--full-tree", commit).split("\0")
    entries = []
    for line in filter(None, listing):
        meta, path = line.split("\t", 1)
        mode, kind, sha = meta.split()
        if kind == "blob":
            entries.append((mode, sha, path))
    cat = subprocess.Popen(["git", "--git-dir", str(git_dir), "cat-file", "--batch"], stdin=subprocess.PIPE,
                           stdout=subprocess.PIPE)  # fmt: skip
    written = missing = 0
    for mode, sha, path in entries:
        cat.stdin.write(sha.encode() + b"\n")
        cat.stdin.flush()
        header = cat.stdout.readline().split()
        if len(header) < 3 or header[1] == b"missing":
            missing += 1
            continue
        data = cat.stdout.read(int(header[2]))
        cat.stdout.read(1)  # the newline after each object
        target = out / path
        target.parent.mkdir(parents=True, exist_ok=True)
        if mode == "120000":
            if target.is_symlink() or target.exists():
                target.unlink()
            os.symlink(data.decode(), target)
        else:
            target.write_bytes(data)
            if mode == "100755":
                target.chmod(0o755)
        written += 1
    cat.stdin.close()
    cat.wait()
    return written, missing


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("source", type=Path, help="ArduPilot's git directory")
    ap.add_argument("out", type=Path, help="where the tree is written and built")
    ap.add_argument("--module", action="append", default=[], metavar="PATH=GIT",
                    help="a submodule's git directory (repeat: " + ", ".join(SUBMODULES) + ")")
    ap.add_argument("--commit", default="HEAD")
    ap.add_argument("--jobs", type=int, default=os.cpu_count() or 2)
    ap.add_argument("--no-build", action="store_true", help="only write the tree")
    args = ap.parse_args(argv)
    modules = dict(m.split("=", 1) for m in args.module)
    unknown = set(modules) - set(SUBMODULES)
    if unknown:
        ap.error(f"--module: unknown submodule path(s) {sorted(unknown)}; expected some of {SUBMODULES}")
    commit = _git(args.source, "rev-parse", args.commit).strip()
    n, miss = extract(args.source, commit, args.out)
    print(f"ardupilot {commit[:10]}: {n} files, {miss} blobs not in the snapshot", flush=True)
    commits = {"": (args.source, commit)}
    for path in SUBMODULES:  # parents before children: mavlink before its pymavlink
        if path not in modules:
            print(f"{path}: no --module given: left empty", flush=True)
            continue
        parent = max((p for p in commits if p == "" or path.startswith(p + "/")), key=len)
        parent_git, parent_commit = commits[parent]
        rel = path[len(parent) + 1 :] if parent else path
        git_dir = Path(modules[path])
        want = pinned(parent_git, parent_commit, rel)
        have = want and subprocess.run(["git", "--git-dir", str(git_dir), "cat-file", "-e", want + "^{commit}"],
                                       capture_output=True).returncode == 0  # fmt: skip
        use = want if have else _git(git_dir, "rev-parse", "HEAD").strip()
        if not have:
            print(f"{path}: pinned {want} not in its snapshot: its HEAD {use[:10]} instead", flush=True)
        n, miss = extract(git_dir, use, args.out / path)
        commits[path] = (git_dir, use)
        print(f"{path} {use[:10]}: {n} files, {miss} missing", flush=True)
    if args.no_build:
        return 0
    run = dict(cwd=args.out, check=True)
    if not (args.out / ".git").exists():
        subprocess.run(["git", "init", "-q"], **run)
        subprocess.run(["git", "add", "-A"], **run)
        subprocess.run(["git", "-c", "user.name=build", "-c", "user.email=build@localhost", "commit", "-qm",
                        f"snapshot {commit}"], **run)  # fmt: skip
    waf = [sys.executable, "waf"]
    subprocess.run([*waf, "configure", "--board", "sitl", "--no-submodule-update"], **run)
    subprocess.run([*waf, "copter", "-j", str(args.jobs)], **run)
    print(args.out / "build" / "sitl" / "bin" / "arducopter")
    return 0


if __name__ == "__main__":
    sys.exit(main())
