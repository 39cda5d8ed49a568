"""The configuration reference (docs/configuration.md), generated from the parsers themselves.

    python tools/config_reference.py [--check]

Every file kind is parsed with :func:`sim.config.recording` on: a vehicle file (both actuator
kinds), a sensor profile, a controller file (the bundled default, which lists every key) and a
scenario with every table (``docs/examples/scenario-full.toml``); every field the parsers ask for
is listed with its type, default, range or choices and the unit its name carries. The reference
arguments come from the reference functions' signatures. ``--check`` exits 1 when the committed
file differs from what the parsers say now (the test suite runs it).
"""

from __future__ import annotations

import argparse
import inspect
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "docs" / "configuration.md"
FULL_SCENARIO = ROOT / "docs" / "examples" / "scenario-full.toml"

#: Units from the names' suffixes (longest first).
UNITS = [("_nm_per_rad2_s2", "N·m/(rad/s)²"), ("_n_per_rad2_s2", "N/(rad/s)²"), ("_nms_rad", "N·m·s/rad"),
         ("_kg_m2", "kg·m²"), ("_kg_m3", "kg/m³"), ("_ns_m", "N·s/m"), ("_rad_s2", "rad/s²"), ("_m_s2", "m/s²"),
         ("_rad_s", "rad/s"), ("_m_s", "m/s"), ("_m2", "m²"), ("_m3", "m³"), ("_deg", "°"), ("_rad", "rad"),
         ("_hz", "Hz"), ("_kg", "kg"), ("_pa", "Pa"), ("_gauss", "gauss"), ("_n", "N"), ("_s", "s"),
         ("_m", "m")]  # fmt: skip


#: Fields whose unit is not in their name.
NAMED_UNITS = {"accel_noise_density": "m/s²/√Hz", "accel_bias_random_walk": "m/s³/√Hz",
               "gyro_noise_density": "rad/s/√Hz", "gyro_bias_random_walk": "rad/s²/√Hz",
               "accel_bias_initial": "m/s² (FRD)", "gyro_bias_initial": "rad/s (FRD)", "noise_pa": "Pa",
               "horizontal_noise_m": "m", "vertical_noise_m": "m"}  # fmt: skip


def unit(key: str) -> str:
    if key in NAMED_UNITS:
        return NAMED_UNITS[key]
    for suffix, u in UNITS:
        if key.endswith(suffix):
            return u
    return ""


def _fmt(v) -> str:
    if v is None:
        return "required"
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return f'"{v}"' if v not in ("optional", "none") else v
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    return f"{v:g}" if isinstance(v, float) else str(v)


def _allowed(details: dict) -> str:
    if details.get("choices"):
        return " \\| ".join(details["choices"])
    parts = []
    for op, sym in (("gt", ">"), ("ge", "≥"), ("lt", "<"), ("le", "≤")):
        if details.get(op) is not None:
            parts.append(f"{sym} {details[op]:g}")
    return ", ".join(parts)


def collect() -> dict[str, list[tuple]]:
    """Per file kind, the fields in the order the parsers read them, each once."""
    from controller.reference import REFERENCES
    from hil.gains import load_controller_config
    from hil.runner import load_scenario
    from sim.config import recording
    from sim.sensors import load_sensor_profile
    from sim.vehicle import VEHICLE_DIR, load_vehicle

    kinds: dict[str, list[tuple]] = {}
    jobs = [("vehicle", lambda: [load_vehicle(VEHICLE_DIR / f) for f in ("paper.toml", "paper-linear.toml")]),
            ("sensors", lambda: [load_sensor_profile(n) for n in ("rtk", "jmavsim")]),
            ("controller", lambda: load_controller_config("default")),
            ("scenario", lambda: load_scenario(FULL_SCENARIO))]  # fmt: skip
    for kind, job in jobs:
        with recording() as rec:
            job()
        seen, rows = set(), []
        for path, key, what, default, details in rec:
            if not path.startswith(kind) or path.startswith(("scenario.plant.vehicle", "scenario.controller")):
                continue  # the files a scenario names (its vehicle, its sensors) have their own tables
            if (path, key) in seen:
                continue
            seen.add((path, key))
            rows.append((path, key, what, default, details))
        # Grouped by table (the file's top level first), in the order the parser reads each table.
        order = {}
        for row in rows:
            order.setdefault(row[0], len(order))
        kinds[kind] = sorted(rows, key=lambda r: (r[0].count("."), order[r[0]]))
    refs = []
    for name, fn in REFERENCES.items():
        for p in inspect.signature(fn).parameters.values():
            default = None if p.default is inspect.Parameter.empty else p.default
            refs.append((name, p.name, default))
    kinds["reference"] = refs
    return kinds


TITLES = {
    "vehicle": ("Vehicle files", "`--vehicle FILE`, `[plant] vehicle = \"FILE\"` or an inline `[plant.vehicle]` "
                "table; bundled: `paper`, `compact`, `paper-linear` (`sim/vehicles/`)."),
    "sensors": ("Sensor profiles", "`[sensors] profile = \"FILE\"` or `--sensors FILE`; bundled: `rtk`, `standard`, "
                "`jmavsim` (`sim/sensor_profiles/`)."),
    "controller": ("Controller files", "`--gains FILE` or a scenario's `[controller]` table; the bundled "
                   "`hil/controllers/default.toml` lists every key with its default."),
    "scenario": ("Scenario files", "`--scenario FILE`; bundled: `paper-1`, `paper-2`, `hover`, `circle`, `fan-gust` "
                 "(`hil/scenarios/`); every table at once: `docs/examples/scenario-full.toml`. An inline "
                 "`[plant.vehicle]` is a vehicle file's tables, `[controller]` a controller file's."),
}  # fmt: skip


def render(kinds: dict[str, list[tuple]]) -> str:
    out = ["# Configuration reference", "",
           "Generated by `python tools/config_reference.py` from the parsers themselves (the test suite checks it",
           "is current). Every file is TOML. A key that no parser reads is an error naming it and the nearest",
           "known key (`scenario.plant.rate_hzz: unknown key; did you mean 'rate_hz'?`); a value out of range is",
           "an error naming the field. *required*: no default; units are those the field's name carries.",
           ""]  # fmt: skip
    for kind in ("vehicle", "sensors", "controller", "scenario"):
        title, where = TITLES[kind]
        out += [f"## {title}", "", where, "", "| field | type | default | allowed | unit |", "|---|---|---|---|---|"]
        for path, key, what, default, details in kinds[kind]:
            table = path.split(".", 1)[1] + "." if "." in path else ""
            name = f"`{table}{key}`"
            out.append(f"| {name} | {what} | {_fmt(default)} | {_allowed(details)} | {unit(key)} |")
        out.append("")
        if kind == "scenario":
            out += ["### `[reference]`", "", "`kind` picks the reference; its other keys are that reference's "
                    "arguments:", "", "| kind | argument | default | unit |", "|---|---|---|---|"]  # fmt: skip
            for name, arg, default in kinds["reference"]:
                out.append(f"| `{name}` | `{arg}` | {_fmt(default)} | {unit(arg)} |")
            out.append("")
    return "\n".join(out)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--check", action="store_true", help="exit 1 if docs/configuration.md is out of date")
    args = parser.parse_args()
    text = render(collect())
    if args.check:
        current = OUT.read_text() if OUT.exists() else ""
        if current != text:
            print(f"{OUT} is out of date: run python tools/config_reference.py", file=sys.stderr)
            return 1
        return 0
    OUT.write_text(text)
    print("wrote", OUT)
    return 0


if __name__ == "__main__":
    sys.exit(main())
