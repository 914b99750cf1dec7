"""A Markdown reference of every configuration field, generated from the pydantic schemas
(``docs/configuration.md`` is this output; a test keeps the two equal)."""

from __future__ import annotations

import types
import typing

from pydantic import BaseModel
from pydantic.fields import FieldInfo

from fwavsim.config.schema import EpisodeConfig, FlightEnvConfig, VehicleConfig

_HEADER = """# Configuration reference

Generated from `fwavsim.config.schema` by `python -m fwavsim.config.reference`; do not
edit by hand. An episode TOML has the top-level keys below; `vehicle` is a preset name,
a TOML path, a full table, or a table with `preset = "..."` whose other keys override
that preset. Units are SI (angles in degrees where the name says `_deg`). Unknown keys
are errors. Example: `src/fwavsim/config/presets/episodes/default.toml`.
"""


def _models(annotation) -> list[type[BaseModel]]:
    args = typing.get_args(annotation)
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return [annotation]
    found = []
    for arg in args:
        found.extend(_models(arg))
    return found


def _type_name(annotation) -> str:
    if isinstance(annotation, type):
        return annotation.__name__
    origin = typing.get_origin(annotation)
    if origin is typing.Annotated:
        return _type_name(typing.get_args(annotation)[0])
    if origin is typing.Literal:
        return " | ".join(repr(a) for a in typing.get_args(annotation))
    if origin in (types.UnionType, typing.Union):
        return " | ".join(_type_name(a) for a in typing.get_args(annotation))
    if origin is tuple:
        return "(" + ", ".join(_type_name(a) for a in typing.get_args(annotation)) + ")"
    if origin is list:
        return "list of " + _type_name(typing.get_args(annotation)[0])
    if origin is dict:
        return "table"
    return str(annotation).replace("typing.", "")


def _bounds(metadata) -> list[str]:
    parts = []
    for meta in metadata:
        for attr, sign in (("gt", ">"), ("ge", ">="), ("lt", "<"), ("le", "<=")):
            value = getattr(meta, attr, None)
            if value is not None:
                parts.append(f"{sign} {value:g}" if isinstance(value, float) else f"{sign} {value}")
        if getattr(meta, "min_length", None):
            parts.append(f"length >= {meta.min_length}")
        if getattr(meta, "max_length", None):
            parts.append(f"length <= {meta.max_length}")
        if getattr(meta, "pattern", None):
            parts.append(f"matches `{meta.pattern}`")
    return parts


def _element_bounds(annotation) -> list[str]:
    """The bounds of a tuple's or list's elements (or a table's values), if they share
    them: ``each >= a, <= b``."""
    origin = typing.get_origin(annotation)
    if origin in (types.UnionType, typing.Union):
        found = [_element_bounds(a) for a in typing.get_args(annotation) if a is not type(None)]
        return found[0] if len(found) == 1 else []
    if origin not in (tuple, list, dict):
        return []
    args = typing.get_args(annotation)[-1:] if origin is dict else typing.get_args(annotation)
    each = set()
    for arg in args:
        meta = typing.get_args(arg)[1:] if typing.get_origin(arg) is typing.Annotated else ()
        each.add(tuple(_bounds(m for info in meta for m in getattr(info, "metadata", [info]))))
    if len(each) != 1 or not next(iter(each)):
        return []
    return ["each " + ", ".join(next(iter(each)))]


def _range(info: FieldInfo) -> str:
    return ", ".join(_bounds(info.metadata) + _element_bounds(info.annotation))


def _default(info: FieldInfo) -> str:
    if info.is_required():
        return "required"
    value = info.get_default(call_default_factory=True)
    if isinstance(value, BaseModel):
        return "(table)"
    return f"`{value!r}`"


def _section(prefix: str, model: type[BaseModel], lines: list[str], seen: set) -> None:
    nested = []
    lines.append(f"\n## `{prefix or 'episode'}`" + (f" ({model.__name__})" if prefix else ""))
    doc = (model.__doc__ or "").strip().split("\n\n")[0].replace("\n", " ")
    if doc:
        lines.append(f"\n{doc}\n")
    lines.append("| field | type | default | allowed | meaning |")
    lines.append("|---|---|---|---|---|")
    for name, info in model.model_fields.items():
        subs = _models(info.annotation)
        kind = (
            " / ".join(f"table {m.__name__}" for m in subs) if subs else _type_name(info.annotation)
        )
        desc = (info.description or "").replace("|", r"\|")
        kind = kind.replace("|", r"\|")
        lines.append(f"| `{name}` | {kind} | {_default(info)} | {_range(info)} | {desc} |")
        for sub in subs:  # each model is documented once, at its first path (sums recurse)
            if sub not in seen:
                seen.add(sub)
                nested.append((f"{prefix}.{name}" if prefix else name, sub))
    for path, sub in nested:
        _section(path, sub, lines, seen)


def reference_markdown() -> str:
    """The Markdown reference of every episode and flight-environment field, as
    ``docs/configuration.md`` holds it."""
    lines = [_HEADER.rstrip()]
    seen: set = set()
    _section("", EpisodeConfig, lines, seen)
    if VehicleConfig not in seen:  # pragma: no cover - always nested
        _section("vehicle", VehicleConfig, lines, seen)
    lines.append(
        "\n# Flight environments\n\nThe gymnasium environments' configuration (docs/rl.md): "
        "`gymnasium.make` keyword arguments, or a TOML file (`config=`, `fwavsim train ppo "
        "--config`) with these top-level keys."
    )
    _section("env", FlightEnvConfig, lines, seen)
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    print(reference_markdown(), end="")
