"""The configuration files' schema: one pydantic model per file kind, and their errors in our words.

Every TOML file (vehicle, sensor profile, controller, scenario) is validated by a model built
from the types here before anything is made of it: a value of the wrong type, out of range or
non-finite, a missing field and a key no model has (a typo: ``mas_kg``, ``[disturbance]``) are
each a :class:`firmware_link.files.ConfigError` naming the field by its path in the file
(``vehicle.inertia_kg_m2[1]: must be > 0.0, got -0.002``,
``scenario.plant.rate_hzz: unknown key; did you mean 'rate_hz'?``). The models are also the
documentation: ``tools/config_reference.py`` generates ``docs/configuration.md`` and the JSON
Schemas in ``docs/schemas/`` (for tools that check TOML against one) from them, so neither can drift.

Why pydantic rather than the hand-written reader this replaced: the schema is typed data (a JSON
Schema per file kind comes for free), and one library keeps the checks. What it costs: importing
it and building the models adds ~0.14 s to a command's start-up (measured: ``docs/development.md``).

Conventions: numbers are ``Number`` (an int or a float, never a bool or a string; finite);
vectors are fixed-length lists; a table that is one of several kinds is a union tagged by a
callable discriminator whose tags are written ``<tag>`` (dropped from error paths); a check
across fields raises :func:`field_error`, which names the field.
"""

from __future__ import annotations

import difflib
import re
import typing
from typing import Annotated, Any, Literal, Union

from pydantic import BaseModel, ConfigDict, Discriminator, Field, Strict, Tag, ValidationError

from firmware_link.files import ConfigError

#: A finite number: TOML's integer or float (a bool or a string is refused).
Number = Annotated[float, Strict()]
Integer = Annotated[int, Strict()]
Boolean = Annotated[bool, Strict()]
String = Annotated[str, Strict()]


def number(**bounds: float) -> Any:
    """A number within ``bounds`` (``gt``, ``ge``, ``lt``, ``le``)."""
    return Annotated[float, Strict(), Field(**bounds)]


def vector(size: int, **bounds: float) -> Any:
    """A list of ``size`` numbers, each within ``bounds``."""
    item = number(**bounds) if bounds else Number
    return tuple[(item,) * size]  # type: ignore[misc]


def choice(*values: str) -> Any:
    """One of ``values`` (a string)."""
    return Literal[values]  # type: ignore[valid-type]


def tagged(by, **variants: type) -> Any:
    """One of several table kinds, ``by(value)`` naming which (``<name>`` tags, see the module)."""
    members = tuple(Annotated[cls, Tag(f"<{name}>")] for name, cls in variants.items())
    return Annotated[Union[members], Discriminator(by)]  # type: ignore[valid-type]  # noqa: UP007 - a tuple of members


def by_kind(value: Any) -> str | None:
    """The tag of a table with a ``kind`` key (None: not a table)."""
    if not isinstance(value, dict):
        return None
    return f"<{value.get('kind')}>"


def table_or(other: str):
    """A discriminator for "a table, or a value of another type": ``<table>`` or ``<other>``."""

    def pick(value: Any) -> str:
        return "<table>" if isinstance(value, dict) else f"<{other}>"

    pick.__name__ = f"table_or_{other}"
    return pick


class Schema(BaseModel):
    """A TOML table: no key beyond its fields, every float finite, immutable once read."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    def given(self) -> set[str]:
        """The fields the file set (the others took their defaults)."""
        return set(self.model_fields_set)


def field_error(field: str, text: str) -> ValueError:
    """A check across fields failed: ``field`` is the one named in the error (``field: text``)."""
    return ValueError(f"{field}: {text}")


_FIELD_PREFIX = re.compile(r"^([A-Za-z_][A-Za-z0-9_]*(?:\[\d+\])?): ")


def validate(model: type[BaseModel], data: Any, path: str) -> Any:
    """``data`` (a parsed TOML table at ``path``) as ``model``, or a :class:`ConfigError` naming
    the first bad field (and how many more there are)."""
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        errors = exc.errors()
        text = describe(errors[0], data, path, model)
        if len(errors) > 1:
            text += f" (and {len(errors) - 1} more)"
        raise ConfigError(text) from None


def _join(path: str, loc) -> str:
    out = path
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        elif isinstance(part, str) and part.startswith("<") and part.endswith(">"):
            continue  # a union's tag, not a key of the file
        else:
            out = f"{out}.{part}" if out else part
    return out


def _at(data: Any, loc) -> Any:
    """The value in ``data`` at ``loc`` (tags skipped), or None."""
    for part in loc:
        if isinstance(part, str) and part.startswith("<"):
            continue
        try:
            data = data[part]
        except (KeyError, IndexError, TypeError):
            return None
    return data


def _model_at(model: type[BaseModel], data: Any, loc) -> type[BaseModel] | None:
    """The model class that validates the table at ``loc`` (for the keys it knows)."""
    current: Any = model
    for part in loc:
        if isinstance(part, str) and part.startswith("<"):
            # The union member this tag chose.
            name = part[1:-1]
            current = _members(current).get(name)
            continue
        if isinstance(part, int):
            current = _item_type(current)
            continue
        if not (isinstance(current, type) and issubclass(current, BaseModel)) or part not in current.model_fields:
            return None
        current = current.model_fields[part].annotation
    while True:
        if isinstance(current, type) and issubclass(current, BaseModel):
            return current
        args = [a for a in typing.get_args(current) if isinstance(a, type) and issubclass(a, BaseModel)]
        if len(args) == 1:
            return args[0]
        if typing.get_origin(current) is Annotated:
            current = typing.get_args(current)[0]
            continue
        return None


def _members(annotation: Any) -> dict[str, Any]:
    """A tagged union's members by tag name."""
    out: dict[str, Any] = {}
    stack = [annotation]
    while stack:
        a = stack.pop()
        for meta in getattr(a, "__metadata__", ()):
            if isinstance(meta, Tag):
                out[meta.tag[1:-1]] = typing.get_args(a)[0]
        stack += list(typing.get_args(a))
    return out


def _item_type(annotation: Any) -> Any:
    while typing.get_origin(annotation) is Annotated:
        annotation = typing.get_args(annotation)[0]
    args = typing.get_args(annotation)
    return args[0] if args else None


#: pydantic's type errors: what the value must be.
_MUST_BE = {"float_type": "a number", "float_parsing": "a number", "int_type": "an integer",
            "int_parsing": "an integer", "int_from_float": "an integer", "bool_type": "true or false",
            "bool_parsing": "true or false", "string_type": "a string", "tuple_type": "a list",
            "list_type": "a list"}  # fmt: skip


def describe(err: dict, data: Any, path: str, model: type[BaseModel]) -> str:
    """One pydantic error in the project's words (``name: what is wrong, got VALUE``)."""
    kind, loc, ctx = err["type"], tuple(err["loc"]), err.get("ctx") or {}
    value = err.get("input")
    name = _join(path, loc)
    if kind == "missing" and loc and isinstance(loc[-1], int):  # a fixed-length list, too short
        got = _at(data, loc[:-1])
        return f"{_join(path, loc[:-1])}: must be a list of {_length(model, data, loc[:-1])} values, got {got!r}"
    if kind == "missing":
        owner = _model_at(model, data, loc[:-1])
        table = _at(data, loc[:-1])
        what = "field"
        if owner is not None and _model_at(owner, {}, loc[-1:]) is not None:
            what = "table"
        hint = ""
        if isinstance(table, dict) and owner is not None:
            spare = [k for k in table if k not in owner.model_fields]
            near = difflib.get_close_matches(str(loc[-1]), spare, n=1, cutoff=0.6)
            if near:
                hint = f" ({_join(path, loc[:-1] + (near[0],))} is there: a typo?)"
        return f"{name}: missing {what}{hint}"
    if kind == "extra_forbidden":
        owner = _model_at(model, data, loc[:-1])
        known = sorted(owner.model_fields) if owner is not None else []
        near = difflib.get_close_matches(str(loc[-1]), known, n=1, cutoff=0.6)
        hint = f"; did you mean {near[0]!r}?" if near else f"; known here: {', '.join(known)}"
        return f"{name}: unknown key{hint}"
    if kind in ("greater_than", "greater_than_equal", "less_than", "less_than_equal"):
        op = {"greater_than": ">", "greater_than_equal": ">=", "less_than": "<", "less_than_equal": "<="}[kind]
        bound = next(iter(ctx.values()))
        return f"{name}: must be {op} {bound}, got {value!r}"
    if kind == "finite_number":
        return f"{name}: must be finite, got {value}"
    if kind in _MUST_BE:
        return f"{name}: must be {_MUST_BE[kind]}, got {value!r}"
    if kind == "literal_error":
        return f"{name}: unknown value {value!r}; expected one of {ctx.get('expected', '')}"
    if kind == "too_long":
        return f"{name}: must be a list of {ctx.get('max_length')} values, got {value!r}"
    if kind in ("model_type", "model_attributes_type", "dict_type", "union_tag_not_found"):
        return f"{name}: must be a table, got {type(value).__name__}"
    if kind == "union_tag_invalid":
        tag = str(ctx.get("tag", ""))[1:-1]
        expected = str(ctx.get("expected_tags", "")).replace("<", "").replace(">", "")
        if tag == "None":
            return f"{name}.kind: missing field; one of {expected}"
        return f"{name}.kind: unknown value {tag!r}; expected one of {expected}"
    if kind == "value_error":
        text = err["msg"].removeprefix("Value error, ")
        if _FIELD_PREFIX.match(text):  # field_error: the field is named in the text
            return f"{name}.{text}" if name else text
        return f"{name}: {text}" if name else text
    return f"{name}: {err['msg']}, got {value!r}"


def _length(model, data, loc) -> int | str:
    """The length of the fixed-length list field at ``loc``."""
    owner = _model_at(model, data, loc[:-1])
    if owner is None or not isinstance(loc[-1], str) or loc[-1] not in owner.model_fields:
        return "more"
    ann = owner.model_fields[loc[-1]].annotation
    while typing.get_origin(ann) is Annotated:
        ann = typing.get_args(ann)[0]
    return len(typing.get_args(ann)) or "more"
