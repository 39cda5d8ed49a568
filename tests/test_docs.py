"""The documentation: the configuration reference is the parsers' own view and current; the site
builds with MkDocs in strict mode (every link and page resolves)."""

from __future__ import annotations

import ast
import dataclasses
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
ACCESSORS = {"number", "vector", "string", "boolean", "integer", "table", "tables", "raw", "has"}


def _code_keys() -> set[str]:
    """Every literal key the parsers read through a Section accessor (``sec.number("mass_kg", …)``)."""
    keys = set()
    for folder in ("sim", "hil", "controller"):
        for path in (ROOT / folder).rglob("*.py"):
            for node in ast.walk(ast.parse(path.read_text())):
                if (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)
                        and node.func.attr in ACCESSORS and node.args and isinstance(node.args[0], ast.Constant)
                        and isinstance(node.args[0].value, str)):  # fmt: skip
                    keys.add(node.args[0].value)
    return keys


def test_the_configuration_reference_is_current_and_names_every_field_the_code_reads():
    sys.path.insert(0, str(ROOT))
    from controller.config import ControllerConfig
    from hil.gains import _TABLES
    from hil.verdict import VerdictConfig
    from tools import config_reference

    kinds = config_reference.collect()
    text = config_reference.render(kinds)
    assert text == (ROOT / "docs" / "configuration.md").read_text(), "run python tools/config_reference.py"
    documented = {key for kind in ("vehicle", "sensors", "controller", "scenario") for _, key, *_ in kinds[kind]}
    documented |= {arg for _, arg, _ in kinds["reference"]}
    code = _code_keys() - {"kind"} | {"kind"}
    missing = code - documented
    assert not missing, f"read by the code, not in docs/configuration.md: {sorted(missing)}"
    fields = {f.name for cls in (ControllerConfig, VerdictConfig, *_TABLES.values()) for f in dataclasses.fields(cls)}
    refs = {arg for _, arg, _ in kinds["reference"]}
    extra = documented - code - fields - refs
    assert not extra, f"in docs/configuration.md, read by no parser: {sorted(extra)}"
    assert len(documented) > 120  # every file kind, every table


@pytest.mark.skipif(shutil.which("mkdocs") is None and not Path(sys.executable).with_name("mkdocs").exists(),
                    reason="mkdocs is not installed (pip install -e '.[test]' installs it)")
def test_the_documentation_site_builds_in_strict_mode(tmp_path):
    exe = shutil.which("mkdocs") or str(Path(sys.executable).with_name("mkdocs"))
    env = {**os.environ, "NO_MKDOCS_2_WARNING": "1"}
    out = subprocess.run([exe, "build", "--strict", "--site-dir", str(tmp_path / "site")], cwd=ROOT, env=env,
                         capture_output=True, text=True, timeout=300)  # fmt: skip
    assert out.returncode == 0, out.stderr[-3000:]
    pages = {p.relative_to(tmp_path / "site").as_posix() for p in (tmp_path / "site").rglob("index.html")}
    assert "index.html" in pages and "configuration/index.html" in pages
    assert not re.search(r"WARNING", out.stderr)
