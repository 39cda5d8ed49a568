"""Write a git snapshot's tree and its submodules' trees to a folder, for building other stacks.

Shared by ``tools/build_ardupilot.py`` and ``tools/build_px4.py``. Each tree is written at the
commit its parent pins (the submodule's HEAD if the snapshot lacks that commit, said so), blob by
blob: a snapshot may omit large files that a SITL build never reads, which ``git archive`` would
refuse. Nothing of the other stack enters this repository."""

from __future__ import annotations

import argparse
import os
import subprocess
from pathlib import Path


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
        elif not (target.is_file() and target.stat().st_size == len(data) and target.read_bytes() == data):
            target.write_bytes(data)  # (an unchanged file keeps its time: a rebuild redoes only what changed)
            if mode == "100755":
                target.chmod(0o755)
        written += 1
    cat.stdin.close()
    cat.wait()
    return written, missing


def place_tree(source: Path, commit: str, out: Path, modules: dict[str, str], order: tuple[str, ...],
               name: str) -> str:  # fmt: skip
    """Write ``source`` at ``commit`` and each submodule of ``order`` given in ``modules`` (path →
    git directory) under ``out``; parents before children. Returns the full commit written."""
    commit = _git(source, "rev-parse", commit).strip()
    n, miss = extract(source, commit, out)
    print(f"{name} {commit[:10]}: {n} files, {miss} blobs not in the snapshot", flush=True)
    commits = {"": (source, commit)}
    for path in order:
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
        n, miss = extract(git_dir, use, out / path)
        commits[path] = (git_dir, use)
        print(f"{path} {use[:10]}: {n} files, {miss} missing", flush=True)
    return commit


def commit_tree(out: Path, message: str) -> None:
    """Make ``out`` a one-commit git repository (waf and PX4's cmake read ``git describe``)."""
    run = dict(cwd=out, check=True)
    if (out / ".git").exists():
        return
    subprocess.run(["git", "init", "-q"], **run)
    subprocess.run(["git", "add", "-A"], **run)
    subprocess.run(["git", "-c", "user.name=build", "-c", "user.email=build@localhost", "commit", "-qm", message],
                   **run)  # fmt: skip


def parse_build_args(doc: str, stack: str, submodules: tuple[str, ...], argv: list[str] | None = None):
    """A build script's command line: the source's git directory, where to build, one ``--module
    PATH=GIT`` per submodule (checked against ``submodules``), the commit, the jobs. Returns (the
    arguments, path → git directory)."""
    ap = argparse.ArgumentParser(description=doc.split("\n\n")[0])
    ap.add_argument("source", type=Path, help=f"{stack}'s git directory")
    ap.add_argument("out", type=Path, help="where the tree is written and built")
    ap.add_argument("--module", action="append", default=[], metavar="PATH=GIT",
                    help="a submodule's git directory (repeat: " + ", ".join(submodules) + ")")
    ap.add_argument("--commit", default="HEAD")
    ap.add_argument("--jobs", type=int, default=os.cpu_count() or 2)
    ap.add_argument("--no-build", action="store_true", help="only write the tree")
    args = ap.parse_args(argv)
    modules = dict(m.split("=", 1) for m in args.module)
    unknown = set(modules) - set(submodules)
    if unknown:
        ap.error(f"--module: unknown submodule path(s) {sorted(unknown)}; expected some of {submodules}")
    args.error = ap.error
    return args, modules
