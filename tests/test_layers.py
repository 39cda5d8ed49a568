"""The rooms' layers: no module imports a layer above its own (docs/architecture.md).

From the bottom: ``controller`` (the math: laws, cascade, estimators, the flight core; pure),
``firmware_link`` (MAVLink, the companion, the board profiles, the configuration files' shared
pieces), ``sim`` (the plant and its board face, which speaks MAVLink through firmware_link), ``hil``
(scenarios, runners, sessions, reports, the command line), ``ftfosmc`` (the Python API). And the plant
never imports the controller: it is the independent check of it. Every import counts, a function's
own included: a lazy import is still an arrow.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
LAYERS = {"controller": 0, "firmware_link": 1, "sim": 2, "hil": 3, "ftfosmc": 4}
#: (importer, imported) pairs refused whatever the layers say.
FORBIDDEN = {("sim", "controller")}


def _imports(path: Path) -> list[tuple[int, str]]:
    tree = ast.parse(path.read_text(), str(path))
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out.append((node.lineno, node.module))
    return out


def test_no_module_imports_a_layer_above_its_own():
    wrong = []
    for room, rank in LAYERS.items():
        for path in sorted((ROOT / room).rglob("*.py")):
            for line, module in _imports(path):
                top = module.split(".")[0]
                if top not in LAYERS:
                    continue
                if LAYERS[top] > rank or (room, top) in FORBIDDEN:
                    wrong.append(f"{path.relative_to(ROOT)}:{line} imports {module}")
    assert not wrong, "\n".join(wrong)


def test_the_rule_sees_a_lazy_import(tmp_path):
    """The check itself: an import inside a function is found."""
    f = tmp_path / "m.py"
    f.write_text("def f():\n    from hil.runner import run_flight\n    return run_flight\n")
    assert _imports(f) == [(2, "hil.runner")]


def test_no_module_is_over_600_lines_and_the_companion_stays_thin():
    """Small modules, one concern each: a module past 600 lines is doing more than one thing; the
    companion's loop (the transport only: the flight is the core's) under 450."""
    sizes = {p.relative_to(ROOT).as_posix(): len(p.read_text().splitlines())
             for room in LAYERS for p in (ROOT / room).rglob("*.py")}  # fmt: skip
    assert not {k: n for k, n in sizes.items() if n > 600}
    assert sizes["firmware_link/companion.py"] < 450


def test_every_package_is_installed_with_its_data():
    """A package left out of pyproject's list works from the checkout (editable) and is missing
    from a wheel: the companion's install (a non-editable one) would fail on its first import."""
    import tomllib

    setup = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    listed, data = set(setup["packages"]), setup.get("package-data", {})
    found = {
        ".".join(p.parent.relative_to(ROOT).parts)
        for room in LAYERS
        for p in (ROOT / room).rglob("*")
        if p.name == "__init__.py" or (p.suffix == ".toml" and p.parent != ROOT / room)
    }
    assert found - listed == set(), "packages (or folders of data files) missing from pyproject's list"
    for pkg in sorted(listed):
        if any((ROOT / pkg.replace(".", "/")).glob("*.toml")):
            assert "*.toml" in data.get(pkg, []), f"{pkg}'s TOML files are not package data"
