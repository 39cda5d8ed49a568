"""Scenario files: a mission (the reference, its duration), the plant it flies in (vehicle,
sensors, disturbances, timing) and the verdict's bounds — one TOML file, validated whole.

The plant's part is :mod:`sim.scenario`'s (the plant process reads the same file); here the
rest: the reference (checked against its signature), the verdict's table, a ``[controller]``
table. The bundled scenarios are in ``hil/scenarios/``.
"""

from __future__ import annotations

import dataclasses
import difflib
import inspect
from dataclasses import dataclass, field
from pathlib import Path

from pydantic import ConfigDict, create_model

from controller.config import ControllerConfig
from controller.reference import REFERENCES
from firmware_link.controller_file import ControllerFile, parse_controller_config
from firmware_link.files import ConfigError, bundled_path, load_toml
from firmware_link.schema import Schema, choice, number, validate
from hil.verdict import VerdictConfig, parse_verdict
from sim.scenario import PlantScenario, PlantScenarioFile, parse_plant_scenario


@dataclass
class FlightScenario:
    plant: PlantScenario
    reference_kind: str
    reference_args: dict = field(default_factory=dict)
    verdict: VerdictConfig = field(default_factory=VerdictConfig)
    controller: ControllerConfig | None = None  # the scenario's [controller] table, if any
    bundled: bool = False  # one of hil/scenarios/ (a board profile may replace its plant's defaults)

    @property
    def name(self) -> str:
        return self.plant.name

    @property
    def duration_s(self) -> float:
        return self.plant.duration_s

    def build_reference(self):
        return REFERENCES[self.reference_kind](**self.reference_args)


SCENARIO_DIR = Path(__file__).parent / "scenarios"


def load_scenario(name_or_path: str | Path, *, model: str | None = None, duration_s: float | None = None,
                  vehicle: str | None = None):  # fmt: skip
    """A bundled scenario (``paper-1``, ``paper-2``, ``hover``, ``circle``, ``fan-gust``) or a TOML path;
    ``vehicle``: a bundled vehicle name or a TOML path in place of the scenario's."""
    path = bundled_path(name_or_path, SCENARIO_DIR, "scenario")
    bundled = path.parent == SCENARIO_DIR
    data = load_toml(path)
    if model is not None:
        data.setdefault("plant", {})["model"] = model
    if vehicle is not None:
        data.setdefault("plant", {})["vehicle"] = str(Path(vehicle).resolve()) if vehicle.endswith(".toml") else vehicle
    if duration_s is not None:
        data["duration_s"] = duration_s
    scenario = parse_scenario(data, path)
    scenario.bundled = bundled
    return scenario


class ReferenceTable(Schema):
    """``[reference]``: ``kind`` and that reference's arguments (checked against its signature)."""

    model_config = ConfigDict(extra="allow", frozen=True, allow_inf_nan=False)

    kind: choice(*REFERENCES)


#: ``[verdict]``: the bounds of :class:`hil.verdict.VerdictConfig`, each > 0.
VerdictTable = create_model("VerdictTable", __base__=Schema, __doc__="``[verdict]`` (VerdictConfig)",
                            **{f.name: (number(gt=0.0), f.default)
                               for f in dataclasses.fields(VerdictConfig)})  # fmt: skip


class ScenarioFile(PlantScenarioFile):
    """A whole scenario file: the plant's part, the reference, the verdict's bounds, the controller."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    reference: ReferenceTable
    verdict: VerdictTable = VerdictTable()
    controller: ControllerFile | None = None


def parse_scenario(data: dict, path: Path) -> FlightScenario:
    """A whole scenario file's data (``path``: where relative files are found), validated: a key
    no part of the scenario reads is an error naming it and the nearest known one."""
    f = validate(ScenarioFile, data, "scenario")
    plant = parse_plant_scenario(f, base_dir=path.parent)
    kind = f.reference.kind
    args = dict(f.reference.model_extra or {})
    params = inspect.signature(REFERENCES[kind]).parameters
    if not any(q.kind is q.VAR_KEYWORD for q in params.values()):
        for key in args:
            if key not in params:
                near = difflib.get_close_matches(key, list(params), n=1, cutoff=0.6)
                hint = f"did you mean {near[0]!r}?" if near else f"{kind!r} takes {', '.join(params)}"
                raise ConfigError(f"scenario.reference.{key}: unknown key; {hint}")
    verdict = parse_verdict(f.verdict)
    ctrl = parse_controller_config(f.controller, path="scenario.controller") if f.controller is not None else None
    scenario = FlightScenario(plant, kind, args, verdict, ctrl)
    try:
        scenario.build_reference()
    except TypeError as exc:
        raise ConfigError(f"scenario.reference: bad arguments for {kind!r}: {exc}") from exc
    return scenario


