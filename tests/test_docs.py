"""The documentation: the configuration reference and the JSON Schemas are the schema's own and
current; the site builds with MkDocs in strict mode (every link and page resolves)."""

from __future__ import annotations

import ast
import dataclasses
import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def _schema_fields(schema: dict, inline=()) -> set[tuple[str, str]]:
    """(table path, key) of every property in a JSON Schema, ``$ref`` and unions followed (but
    into the ``inline`` definitions, which the reference describes in their field's type): the
    fields as pydantic's own schema generator sees them (independent of the reference's walk)."""
    defs = schema.get("$defs", {})
    out: set = set()

    def walk(node: dict, path: str, depth: int = 0) -> None:
        if depth > 12:
            return
        if "$ref" in node:
            name = node["$ref"].rsplit("/", 1)[1]
            if name not in inline:
                walk(defs[name], path, depth + 1)
            return
        for key in ("oneOf", "anyOf", "allOf"):
            for sub in node.get(key, ()):
                walk(sub, path, depth + 1)
        if node.get("type") == "array" and isinstance(node.get("items"), dict):
            walk(node["items"], path + "[]", depth + 1)
        for name, sub in node.get("properties", {}).items():
            out.add((path, name))
            walk(sub, f"{path}.{name}", depth + 1)

    walk(schema, "")
    return out


def _attributes_read() -> set[str]:
    """Every attribute name the code reads (``f.mass_kg``), and every name it uses as a string
    (``params.get("rotor_lag_s")``): where a table's fields are used."""
    names = set()
    for folder in ("sim", "hil", "controller"):
        for path in (ROOT / folder).rglob("*.py"):
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, ast.Attribute):
                    names.add(node.attr)
                elif isinstance(node, ast.Constant) and isinstance(node.value, str) and node.value.isidentifier():
                    names.add(node.value)
    return names


def test_the_configuration_reference_is_current_and_names_every_field_of_the_schema():
    """The reference and the JSON Schemas are what the models generate now; every field pydantic's
    schema has is in the reference (and nothing else is), and every field is read by some code (a
    field validated and then dropped is a value silently lost, the failure a schema exists for)."""
    sys.path.insert(0, str(ROOT))
    from controller.config import ControllerConfig
    from firmware_link.controller_file import _TABLES
    from hil.verdict import VerdictConfig
    from sim.sensors import BaroConfig, GpsConfig, ImuConfig
    from tools import config_reference

    for path, text in config_reference.outputs().items():
        assert path.read_text() == text, f"{path.name} is out of date: run python tools/config_reference.py"
    kinds = config_reference.collect()
    models = config_reference.models()
    for kind, model in models.items():
        # Another kind's tables inside this one (a scenario's inline vehicle) are documented there.
        skip = {f"{kind}.{a}.{b}" if a else f"{kind}.{b}" for a, b in config_reference.ELSEWHERE}
        documented = {(path, key) for path, key, *_ in kinds[kind]}
        fields = {(kind + p, k) for p, k in _schema_fields(model.model_json_schema(), config_reference.INLINE)}
        fields = {f for f in fields if not any(f[0] == s or f[0].startswith(s + ".") for s in skip)}
        assert fields - documented == set(), f"{kind}: in the schema, not in docs/configuration.md"
        assert documented - fields == set(), f"{kind}: in docs/configuration.md, not in the schema"
    # Read by the code: by name (f.mass_kg), or whole into a dataclass of the same fields.
    whole = {f.name for cls in (ControllerConfig, VerdictConfig, ImuConfig, BaroConfig, GpsConfig, *_TABLES.values())
             for f in dataclasses.fields(cls)}  # fmt: skip
    read = _attributes_read() | whole
    unread = {key for kind in models for _, key, *_ in kinds[kind]} - read
    assert not unread, f"fields the schema accepts and no code reads: {sorted(unread)}"
    assert sum(len(kinds[k]) for k in models) > 150  # every file kind, every table


@pytest.mark.skipif(shutil.which("mkdocs") is None and not Path(sys.executable).with_name("mkdocs").exists(),
                    reason="mkdocs is not installed (pip install -e '.[test]' installs it)")
@pytest.mark.flight
def test_the_documentation_site_builds_in_strict_mode(tmp_path):
    exe = shutil.which("mkdocs") or str(Path(sys.executable).with_name("mkdocs"))
    env = {**os.environ, "NO_MKDOCS_2_WARNING": "1"}
    out = subprocess.run([exe, "build", "--strict", "--site-dir", str(tmp_path / "site")], cwd=ROOT, env=env,
                         capture_output=True, text=True, timeout=300)  # fmt: skip
    assert out.returncode == 0, out.stderr[-3000:]
    pages = {p.relative_to(tmp_path / "site").as_posix() for p in (tmp_path / "site").rglob("index.html")}
    assert "index.html" in pages and "configuration/index.html" in pages
    assert not re.search(r"WARNING", out.stderr)


def test_every_bundled_file_validates_against_its_json_schema_and_a_typo_does_not():
    """The published JSON Schemas say what the readers say: each bundled file passes its kind's
    schema under an independent validator (jsonschema, draft 2020-12), and the same file with a
    misspelt key or a value out of range fails it, as the reader refuses it."""
    jsonschema = pytest.importorskip("jsonschema")
    import tomllib

    bundled = {"vehicle": sorted((ROOT / "sim" / "vehicles").glob("*.toml")),
               "sensors": sorted((ROOT / "sim" / "sensor_profiles").glob("*.toml")),
               "controller": sorted((ROOT / "hil" / "controllers").glob("*.toml")),
               "scenario": [*sorted((ROOT / "hil" / "scenarios").glob("*.toml")),
                            ROOT / "docs" / "examples" / "scenario-full.toml"],
               "campaign": sorted((ROOT / "hil" / "campaigns").glob("*.toml")),
               "tune": sorted((ROOT / "hil" / "tuning").glob("*.toml")),
               "bench": sorted((ROOT / "hil" / "bench").glob("*.toml"))}  # fmt: skip
    for kind, files in bundled.items():
        schema = json.loads((ROOT / "docs" / "schemas" / f"{kind}.schema.json").read_text())
        validator = jsonschema.Draft202012Validator(schema)
        assert files, kind
        for path in files:
            data = tomllib.loads(path.read_text())
            errors = [e.message for e in validator.iter_errors(data)]
            assert not errors, f"{path.name}: {errors[:3]}"
            typo = {**data, "nmae": 1}
            assert list(validator.iter_errors(typo)), f"{kind}: an unknown key passed the JSON Schema"
    vehicle = tomllib.loads((ROOT / "sim" / "vehicles" / "paper.toml").read_text())
    schema = json.loads((ROOT / "docs" / "schemas" / "vehicle.schema.json").read_text())
    bad = {**vehicle, "inertia_kg_m2": [2.24e-3, -2.98e-3, 4.8e-3]}
    assert not jsonschema.Draft202012Validator(schema).is_valid(bad)
    bad = {**vehicle, "actuator": {**vehicle["actuator"], "kind": "turbine"}}
    assert not jsonschema.Draft202012Validator(schema).is_valid(bad)
