"""Where a command writes: its run folder (``runs/<command>-<name>-<UTC time>/``, ``runs/latest``),
its files checked before anything flies, the recording's settings, the exit status of a verdict."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from firmware_link.files import ConfigError

#: Where a command writes: checked (folder made, writable) before anything flies, so that a flight
#: never ends in a traceback over its output path.
OUTPUT_FILES = ("json", "rrd", "tlog", "report")


def check_viewer(args: argparse.Namespace) -> None:
    """``--viewer`` where no native viewer can open: one line, exit 2, before anything flies."""
    if getattr(args, "viewer", False):
        from hil.telemetry import display_problem

        why = display_problem()
        if why:
            raise ConfigError(f"--viewer: {why}")


def check_outputs(args: argparse.Namespace) -> None:
    import os

    paths = [(f"--{name}", Path(getattr(args, name))) for name in OUTPUT_FILES if getattr(args, name, None)]
    if args.command in ("simulate", "sitl", "fly", "compare") and not getattr(args, "json", None):
        paths.append(("the metrics", outputs(args, args.command)))
    folders = [("--out", Path(args.out))] if getattr(args, "out", None) else []
    for what, path in paths:
        if path.is_dir():
            raise ConfigError(f"{what}: {path} is a folder; expected a file")
        folders.append((what, path.parent))
    for what, folder in folders:
        try:
            folder.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ConfigError(f"{what}: cannot make {folder}: {exc.strerror or exc}") from None
        if not os.access(folder, os.W_OK):
            raise ConfigError(f"{what}: {folder} is not writable")
    if getattr(args, "run_folder", None) is not None:
        link_latest(args.run_folder)


def runs_dir() -> Path:
    """Where runs go by default: ``runs/`` in the working folder (``FTFOSMC_RUNS_DIR`` to move it;
    the tests point it at a temporary folder)."""
    import os

    return Path(os.environ.get("FTFOSMC_RUNS_DIR") or "runs")


def run_folder(command: str, stem: str) -> Path:
    """A new folder name ``<command>-<scenario>-<UTC time>`` under :func:`runs_dir`, never one that
    exists (a second run in the same second gets ``-2``)."""
    import time

    base = runs_dir() / f"{command}-{stem}-{time.strftime('%Y%m%dT%H%M%SZ', time.gmtime())}"
    path, n = base, 1
    while path.exists():
        n += 1
        path = base.with_name(f"{base.name}-{n}")
    return path


def link_latest(folder: Path) -> None:
    """``runs/latest`` → the run just started (where the file system allows a link)."""
    import os

    link = folder.parent / "latest"
    tmp = folder.parent / f".latest-{os.getpid()}"
    try:
        if tmp.is_symlink():
            tmp.unlink()
        tmp.symlink_to(folder.name, target_is_directory=True)
        os.replace(tmp, link)
    except OSError:
        pass


def outputs(args, command: str) -> Path:
    """The metrics path: ``--json``; else ``metrics.json`` in ``--out`` or in a new run folder,
    ``runs/<command>-<scenario>-<UTC time>/`` (never one that exists). The recording (``.rrd``) and
    the tlog go beside it unless told otherwise."""
    if getattr(args, "json", None):
        return Path(args.json)
    if getattr(args, "out", None):
        return Path(args.out) / "metrics.json"
    folder = getattr(args, "run_folder", None)
    if folder is None:
        stem = "paper" if getattr(args, "paper", False) else Path(str(args.scenario)).stem
        folder = args.run_folder = run_folder(command, stem)
    return folder / "metrics.json"


def telemetry_config(args, metrics_path: Path, name: str, scenario=None):
    from hil.telemetry import TelemetryConfig

    rrd = None if args.no_rrd else (args.rrd or str(metrics_path.with_suffix(".rrd")))
    if rrd:
        Path(rrd).parent.mkdir(parents=True, exist_ok=True)
    frame = None
    if scenario is not None:
        from hil.telemetry import path_frame

        frame = path_frame(scenario.build_reference(), scenario.duration_s)
    return TelemetryConfig(rrd=rrd, spawn=args.viewer, serve=args.serve, connect=args.viewer_connect, name=name,
                           full_rate=args.rrd_full, frame=frame)  # fmt: skip


def hold_viewer(tel) -> None:
    """With ``--serve``: keep the web viewer up after the flight until Ctrl-C."""
    if tel is None or tel.viewer is None:
        return
    print(f"serving the recording at {tel.viewer.url}; Ctrl-C to stop", flush=True)
    try:
        tel.viewer.proc.wait()
    except KeyboardInterrupt:
        pass
    finally:
        tel.viewer.stop()


def verdict_status(m: dict) -> int:
    """0 for a flight the verdict calls good; 1, with the reasons on stderr, otherwise."""
    if m.get("flight_ok"):
        return 0
    reasons = m.get("verdict", {}).get("reasons") or ["flight_ok is false"]
    print(f"ftfosmc: flight failed: {'; '.join(reasons)}", file=sys.stderr)
    return 1


def run_out(args: argparse.Namespace, command: str, name: str, spec: Path, extra: dict | None = None) -> Path:
    """The folder of a campaign, tuning or bench run: ``--out`` (an existing one resumes, if the copy
    of the file the run wrote there, ``<command>.toml``, is ``spec``'s and its ``<command>.json``, if
    any, holds the same ``extra`` settings), else a new run folder linked as ``runs/latest``."""
    import json

    out = Path(args.out) if args.out else run_folder(command, name)
    copy, kept = out / f"{command}.toml", out / f"{command}.json"
    if copy.exists() and (copy.read_bytes() != spec.read_bytes()
                          or (kept.exists() and json.loads(kept.read_text()) != (extra or {}))):  # fmt: skip
        raise ConfigError(f"--out: {out} holds another {command} run (its {copy.name} or its settings differ); "
                          "resume it with its own")  # fmt: skip
    out.mkdir(parents=True, exist_ok=True)
    if not args.out:
        link_latest(out)
    return out
