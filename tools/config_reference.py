"""The configuration reference (docs/configuration.md) and the JSON Schemas (docs/schemas/), both
generated from the files' pydantic models (:mod:`firmware_link.schema`).

    python tools/config_reference.py [--check]

Every field of every model — a vehicle file, a sensor profile, a controller file, a scenario with
every table — is listed with its type, default, range or choices and the unit its name carries;
the reference arguments come from the reference functions' signatures. The JSON Schemas are the
models' own (``model_json_schema``, draft 2020-12), for tools that check or complete a TOML file
against a JSON Schema (the tests validate every bundled file with them). ``--check`` exits 1 when a
committed file differs from what the models say now (the test suite runs it).
"""

from __future__ import annotations

import argparse
import inspect
import json
import sys
import typing
from pathlib import Path

import annotated_types
from pydantic import BaseModel

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "docs" / "configuration.md"
SCHEMA_DIR = ROOT / "docs" / "schemas"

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


def models() -> dict[str, type[BaseModel]]:
    """The schema of each file kind."""
    from firmware_link.controller_file import ControllerFile
    from hil.bench_plan import BenchPlan
    from hil.campaign import CampaignFile
    from hil.scenario_file import ScenarioFile
    from hil.tune import TuneFile
    from sim.sensors import SensorFile
    from sim.vehicle import VehicleFile

    return {"vehicle": VehicleFile, "sensors": SensorFile, "controller": ControllerFile, "scenario": ScenarioFile,
            "campaign": CampaignFile, "tune": TuneFile, "bench": BenchPlan}


#: Small tables described in their field's type, not row by row (a campaign axis's range).
INLINE = {"RangeTable": "{min, max}", "SearchRange": "{min, max, log}"}
#: Tables of another file kind inside a scenario or a tuning file: documented with that kind, not again.
ELSEWHERE = {("plant", "vehicle"): "vehicle", ("", "controller"): "controller", ("", "train"): "campaign",
             ("", "test"): "campaign"}


def _strip(annotation):
    """The annotation without Annotated and Optional; its metadata; whether None is allowed."""
    meta, optional = [], False
    while True:
        if typing.get_origin(annotation) is typing.Annotated:
            meta += list(getattr(annotation, "__metadata__", ()))
            annotation = typing.get_args(annotation)[0]
            continue
        args = typing.get_args(annotation)
        if typing.get_origin(annotation) in (typing.Union, __import__("types").UnionType) and \
                type(None) in args:  # fmt: skip
            optional = True
            rest = [a for a in args if a is not type(None)]
            annotation = rest[0] if len(rest) == 1 else typing.Union[tuple(rest)]  # noqa: UP007 - a tuple of members
            continue
        return annotation, meta, optional


def _is_model(t) -> bool:
    return isinstance(t, type) and issubclass(t, BaseModel)


def _members(annotation) -> list:
    """A union's member types (tagged or not), each stripped."""
    t, _, _ = _strip(annotation)
    if typing.get_origin(t) is typing.Union:
        return [_strip(a)[0] for a in typing.get_args(t)]
    return [t]


def _bounds(meta) -> dict:
    out = {}
    for m in meta:
        for mm in [m, *getattr(m, "metadata", ())]:  # a constraint, or a Field's
            for op in ("gt", "ge", "lt", "le"):
                if isinstance(mm, getattr(annotated_types, op.capitalize())):
                    out[op] = getattr(mm, op)
    return out


def describe_type(annotation, field_meta=()) -> tuple[str, dict]:
    """(what the field is, its bounds or choices) for the reference (``field_meta``: the
    constraints pydantic moved from the field's annotation into its FieldInfo)."""
    t, meta, _ = _strip(annotation)
    details: dict = _bounds([*field_meta, *meta])
    origin = typing.get_origin(t)
    if origin is typing.Literal:
        details["choices"] = tuple(typing.get_args(t))
        return "string", details
    if origin is typing.Union:
        if all(_is_model(m) for m in _members(t)):
            return "table", details
        kinds = []
        for a in _members(t):
            if typing.get_origin(a) is typing.Literal:
                kinds += [f'"{v}"' for v in typing.get_args(a)]
            elif _is_model(a) and a.__name__ in INLINE:
                kinds.append(INLINE[a.__name__])
            else:
                what, inner = describe_type(a)
                details.update(inner)
                kinds.append(what)
        return " or ".join(dict.fromkeys(kinds)), details
    if origin is tuple:
        items = typing.get_args(t)
        what, inner = describe_type(items[0])
        details.update(inner)
        return f"{len(items)} {what}s", details
    if origin is dict:
        item = _strip(typing.get_args(t)[1])[0]
        what = INLINE.get(item.__name__, "table") if _is_model(item) else describe_type(item)[0]
        return f"table of name = {what}", details
    if origin is list:
        item = _strip(typing.get_args(t)[0])[0]
        if _is_model(item):
            return "array of tables", details
        what, inner = describe_type(typing.get_args(t)[0])
        details.update(inner)
        return f"list of {what}s", details
    if _is_model(t):
        return "table", details
    return {float: "number", int: "integer", bool: "boolean", str: "string"}.get(t, str(t)), details


def _default(field):
    if field.is_required():
        return None
    d = field.get_default(call_default_factory=True)
    if d is None:
        return "none"
    if isinstance(d, BaseModel):
        return "optional"
    if isinstance(d, list) and not d:
        return "none"
    return d


def rows(model: type[BaseModel], path: str, variant: str = "") -> list[tuple]:
    """(table, key, type, default, details) of every field, breadth first: a table's own fields,
    then its tables' (``path``: the table's, the file kind first)."""
    out, nested = [], []
    for key, field in model.model_fields.items():
        what, details = describe_type(field.annotation, field.metadata)
        if variant:
            what += f" ({variant} only)" if key != "kind" else ""
        out.append((path, key, what, _default(field), details))
        if (path.partition(".")[2], key) in ELSEWHERE:
            continue
        sub = [m for m in _members(field.annotation) if _is_model(m) and m.__name__ not in INLINE]
        t, _, _ = _strip(field.annotation)
        child = f"{path}.{key}"
        if typing.get_origin(t) is list:
            item = _strip(typing.get_args(t)[0])[0]
            sub = [item] if _is_model(item) else []
            child += "[]"
        if len(sub) == 1:
            nested.append((sub[0], child, ""))
        else:
            for m in sub:
                tag = m.model_fields["kind"].annotation if "kind" in m.model_fields else None
                name = typing.get_args(_strip(tag)[0])[0] if tag is not None else m.__name__
                nested.append((m, child, str(name)))
    for m, child, var in nested:
        out += rows(m, child, var)
    return _merge_variants(out)


def _merge_variants(out: list[tuple]) -> list[tuple]:
    """A field both variants of a table have is listed once, without "(… only)"."""
    by_key: dict = {}
    for r in out:
        by_key.setdefault((r[0], r[1]), []).append(r)
    merged, done = [], set()
    for r in out:
        k = (r[0], r[1])
        if k in done:
            continue
        done.add(k)
        group = by_key[k]
        if len(group) > 1:  # in every variant (kind: its choices together)
            what = group[0][2].split(" (")[0]
            details = dict(r[4])
            if "choices" in details:
                details["choices"] = tuple(c for g in group for c in g[4]["choices"])
            merged.append((r[0], r[1], what, r[3], details))
        else:
            merged.append(r)
    return merged


def collect() -> dict[str, list[tuple]]:
    """Per file kind, its fields; and the references' arguments."""
    from controller.reference import REFERENCES

    kinds = {kind: rows(model, kind) for kind, model in models().items()}
    refs = []
    for name, fn in REFERENCES.items():
        for p in inspect.signature(fn).parameters.values():
            default = None if p.default is inspect.Parameter.empty else p.default
            refs.append((name, p.name, default))
    kinds["reference"] = refs
    return kinds


def schemas() -> dict[Path, str]:
    """The JSON Schema of each file kind, as the files to write."""
    return {SCHEMA_DIR / f"{kind}.schema.json": json.dumps(m.model_json_schema(), indent=1) + "\n"
            for kind, m in models().items()}  # fmt: skip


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
    "campaign": ("Campaign files", "`ftfosmc campaign FILE`; bundled: `paper-seeds`, `paper-comparison` "
                 "(`hil/campaigns/`); what each axis varies: [campaigns.md](campaigns.md)."),
    "tune": ("Tuning files", "`ftfosmc tune FILE`; bundled: `fan-gusts` (`hil/tuning/`). `[train]` and `[test]` "
             "are a campaign's `[axes]`; `[search]` maps controller-file fields (`\"ftfosmc.gamma\"`) to "
             "`{min, max, log}`: [campaigns.md](campaigns.md#tuning)."),
    "bench": ("Bench plans", "`ftfosmc bench FILE`; bundled: `fan-bench` (`hil/bench/`); how a plan is flown and "
              "judged: [bench.md](bench.md)."),
}  # fmt: skip


def render(kinds: dict[str, list[tuple]]) -> str:
    out = ["# Configuration reference", "",
           "Generated by `python tools/config_reference.py` from the files' schema (the pydantic models of",
           "`firmware_link/schema.py` and the modules that read each file; the test suite checks it is current). Every",
           "file is TOML. A key that no model has is an error naming it and the nearest known key",
           "(`scenario.plant.rate_hzz: unknown key; did you mean 'rate_hz'?`); a value of the wrong type, out of",
           "range or not finite is an error naming the field (`vehicle.inertia_kg_m2[1]: must be > 0.0, got",
           "-0.002`). *required*: no default; *optional*/*none*: absent is off or the profile's; units are those",
           "the field's name carries. The same schema as JSON Schema (draft 2020-12, as pydantic writes it),",
           "for tools that check or complete a TOML file against one (the tests validate every bundled file):",
           "[vehicle](schemas/vehicle.schema.json), [sensors](schemas/sensors.schema.json),",
           "[controller](schemas/controller.schema.json), [scenario](schemas/scenario.schema.json),",
           "[campaign](schemas/campaign.schema.json), [tune](schemas/tune.schema.json),",
           "[bench](schemas/bench.schema.json).",
           ""]  # fmt: skip
    for kind in ("vehicle", "sensors", "controller", "scenario", "campaign", "tune", "bench"):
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


PARAMS_OUT = ROOT / "docs" / "parameters.md"


def parameters(kinds: dict[str, list[tuple]]) -> str:
    """docs/parameters.md: the ground station's parameter table (firmware_link.params), each with
    the controller file's key, default and range where it has one."""
    from controller.config import ControllerConfig
    from controller.estimator import EstimatorConfig
    from controller.flight import FailsafeConfig
    from firmware_link.params import ParamTable

    allowed = {(f"{path}.{key}" if path != "controller" else key).removeprefix("controller."): _allowed(d)
               for path, key, _t, _default, d in kinds["controller"]}  # fmt: skip
    table = ParamTable(ControllerConfig(), FailsafeConfig(), EstimatorConfig())
    when = {"flight": "in flight", "ground": "on the ground", "read-only": "read only"}
    out = ["# Parameters", "",
           "<!-- generated by tools/config_reference.py from firmware_link/params.py: do not edit -->", "",
           f"The {len(table)} parameters a ground station reads and sets over the MAVLink parameter protocol "
           "(`ftfosmc fly|sitl --gcs URL`; [the ground-station link](ground-station.md)): every number of the "
           "controller file (its key here; [configuration](configuration.md#controller-files)), the "
           "companion's failsafe timeouts and, read only, the estimator's noise settings. Values in the "
           "key's SI unit, as `MAV_PARAM_TYPE_REAL32`; NaN for an optional value left to its automatic one "
           "(`FT_SIG_CLIP`), 0/1 for a switch. *When*: a gain of a law may be set in flight (applied between "
           "two cycles); the rest before arming (refused in the air with the reason).", "",
           "| name | key | default | allowed | unit | when |", "|---|---|---:|---|---|---|"]  # fmt: skip
    for prm in table.params:
        key = prm.path
        v = table.value(prm)
        default = "none" if v != v else f"{v:g}"
        leaf = key.split(".")[-1].split("[")[0]
        out.append(f"| `{prm.name}` | `{key}` | {default} | {allowed.get(key, '')} | {unit(leaf)} | "
                   f"{when[prm.when]} |")  # fmt: skip
    return "\n".join(out) + "\n"


def outputs() -> dict[Path, str]:
    """Every generated file and its text."""
    kinds = collect()
    return {OUT: render(kinds), PARAMS_OUT: parameters(kinds), **schemas()}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--check", action="store_true", help="exit 1 if a generated file is out of date")
    args = parser.parse_args()
    files = outputs()
    if args.check:
        stale = [p for p, text in files.items() if not p.exists() or p.read_text() != text]
        for p in stale:
            print(f"{p} is out of date: run python tools/config_reference.py", file=sys.stderr)
        return 1 if stale else 0
    SCHEMA_DIR.mkdir(exist_ok=True)
    for p, text in files.items():
        p.write_text(text)
        print("wrote", p.relative_to(ROOT))
    return 0


if __name__ == "__main__":
    sys.exit(main())
