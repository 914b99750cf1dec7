"""Loading configurations from TOML and presets, with errors that name the field.

A vehicle is given as a preset name (``vehicle = "purdue-hummingbird"``), as a whole
table, or as a table with ``preset = "..."`` whose other keys override the preset's
(deep merge): ``[vehicle] preset = "colibri"`` + ``[vehicle.aero] model = "wang2004"``.
"""

from __future__ import annotations

import copy
import datetime
import hashlib
import importlib.util
import json
import numbers
import tomllib
from importlib import resources
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ValidationError

from fwavsim.config.schema import EpisodeConfig, FlightEnvConfig, VehicleConfig

DEFAULT_EPISODE = "default"
# Sections that are tagged unions: their ``type`` when a table leaves it out.
DEFAULT_TYPES = {"wind": "constant", "controller": "hover-pid"}


class ConfigError(ValueError):
    """A configuration value is invalid; the message names the field and allowed range."""


def _preset_dir(kind: str) -> Path:
    return Path(str(resources.files("fwavsim.config") / "presets" / kind))


def list_presets(kind: str) -> list[str]:
    """Names of the shipped presets of ``kind`` (``vehicles`` or ``episodes``)."""
    return sorted(p.stem for p in _preset_dir(kind).glob("*.toml"))


def _read_toml(path: Path) -> dict[str, Any]:
    """The table of the TOML file ``path``; ConfigError naming it and the cause for a
    missing, unreadable (permissions, a directory), non-UTF-8 or invalid file."""
    try:
        text = path.read_bytes().decode("utf-8")
        data = tomllib.loads(text)
    except RecursionError:  # tomllib recurses per nested array or inline table
        raise ConfigError(
            f"{path}: nested too deeply to read (a config nests {MAX_DEPTH} levels at most)"
        ) from None
    except FileNotFoundError:
        raise ConfigError(f"config file not found: {path}") from None
    except IsADirectoryError:
        raise ConfigError(f"{path}: is a directory, not a config file") from None
    except PermissionError:
        raise ConfigError(f"{path}: cannot read the config file: permission denied") from None
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read the config file: {exc.strerror or exc}") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(
            f"{path}: not a text (UTF-8) TOML file: byte {exc.start} is {exc.object[exc.start]:#04x}"
        ) from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None
    if _depth(data) > MAX_DEPTH:  # before anything walks it recursively
        raise ConfigError(f"{path}: nested too deeply (a config nests {MAX_DEPTH} levels at most)")
    return data


# Tables and arrays within each other: the shipped presets nest 5 at most.
MAX_DEPTH = 32


def _depth(value: Any) -> int:
    """How deeply tables and arrays nest in ``value``, walked without recursion."""
    deepest, stack = 0, [(value, 0)]
    while stack:
        item, level = stack.pop()
        children = (
            item.values() if isinstance(item, dict) else item if isinstance(item, list) else ()
        )
        if isinstance(item, (dict, list)):
            level += 1
            deepest = max(deepest, level)
            if level > MAX_DEPTH:
                return level
        stack.extend((c, level) for c in children if isinstance(c, (dict, list)))
    return deepest


_PLAIN = frozenset({str, bool, int, float, type(None)})  # JSON's own scalar types, exactly


def _json_ready(value: Any, path: str) -> Any:
    """``value`` (a TOML-parsed table, or a dict built in code) as plain JSON types, for
    strict validation: TOML dates and times, and any other object, are refused with their
    path (a date would otherwise pass as a string)."""
    # Plain values pass as they are, without building their path (a whole episode holds
    # hundreds, and this runs for every episode and section validated).
    if isinstance(value, dict):
        out = {}
        for key, item in value.items():
            if not isinstance(key, str):
                raise ConfigError(f"{path or 'config'}: key {key!r} is not a string")
            out[key] = (
                item
                if type(item) in _PLAIN
                else (_json_ready(item, f"{path}.{key}" if path else key))
            )
        return out
    if isinstance(value, list | tuple):
        return [
            item if type(item) in _PLAIN else _json_ready(item, f"{path}.{i}")
            for i, item in enumerate(value)
        ]
    if value is None or isinstance(value, str | bool):
        return value
    if isinstance(value, datetime.date | datetime.time):  # datetime is a date
        raise ConfigError(f"{path}: a TOML date/time ({value.isoformat()}) is not allowed here")
    if isinstance(value, numbers.Integral):  # int, numpy integers
        return int(value)
    if isinstance(value, numbers.Real):  # float, numpy floats
        return float(value)
    if isinstance(value, BaseModel):  # a validated section built in code
        return _json_ready(value.model_dump(mode="json"), path)
    raise ConfigError(f"{path}: {type(value).__name__} is not a configuration value")


def _validate(model: type[BaseModel], data: Any, prefix: str = "") -> Any:
    """``model`` validated from ``data`` strictly: no bool or string for a number, no
    float for an integer, NaN and infinity refused (by the fields); through JSON, so that
    TOML arrays are accepted for tuples."""
    text = json.dumps(_json_ready(data, prefix.rstrip(".")), allow_nan=True)
    try:
        return model.model_validate_json(text, strict=True)
    except ValidationError as exc:
        raise ConfigError(_format_validation_error(exc, prefix)) from None


def _short(value: Any, limit: int = 80) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 5] + " ...)"


def _format_validation_error(exc: ValidationError, prefix: str = "") -> str:
    lines = []
    for err in exc.errors():
        loc = ".".join(str(p) for p in err["loc"] if not str(p).startswith("function-"))
        field = f"{prefix}{loc}" if loc else prefix.rstrip(".") or "config"
        got = "" if isinstance(err.get("input"), dict) else f" (got {_short(err.get('input'))})"
        lines.append(f"{field}: {err['msg']}{got}")
    return "invalid configuration:\n  " + "\n  ".join(lines)


def _deep_merge(base: dict[str, Any], override: dict[str, Any]) -> dict[str, Any]:
    merged = copy.deepcopy(base)
    for key, value in override.items():
        if isinstance(value, dict) and isinstance(merged.get(key), dict):
            merged[key] = _deep_merge(merged[key], value)
        else:
            merged[key] = value
    return merged


def vehicle_preset_data(name: str) -> dict[str, Any]:
    """The raw table of the vehicle preset ``name``; ConfigError lists the known ones."""
    path = _preset_dir("vehicles") / f"{name}.toml"
    if name not in list_presets("vehicles"):  # not a path test: any text is a name here
        raise ConfigError(f"unknown vehicle preset {name!r}; known: {list_presets('vehicles')}")
    return _read_toml(path)


def _resolve_vehicle(value: Any) -> Any:
    if isinstance(value, str):
        if value.endswith(".toml") or "/" in value:
            return _read_toml(Path(value))
        return vehicle_preset_data(value)
    if isinstance(value, dict) and "preset" in value:
        overrides = {k: v for k, v in value.items() if k != "preset"}
        return _deep_merge(vehicle_preset_data(str(value["preset"])), overrides)
    return value


def load_vehicle(name_or_path: str) -> VehicleConfig:
    """A validated vehicle from a preset name or a TOML file path."""
    return _validate(VehicleConfig, _resolve_vehicle(name_or_path), "vehicle.")


def vehicle_with(vehicle: VehicleConfig, overrides: dict[str, Any]) -> VehicleConfig:
    """``vehicle`` with ``overrides`` (nested tables, as in TOML) merged in, validated."""
    return _validate(
        VehicleConfig, _deep_merge(vehicle.model_dump(mode="json"), overrides), "vehicle."
    )


def episode_from_dict(data: dict[str, Any]) -> EpisodeConfig:
    """A validated episode from a plain dict (as parsed from TOML)."""
    data = dict(data)
    if "vehicle" not in data:
        raise ConfigError("vehicle: field required (a preset name or a table)")
    for section, default in DEFAULT_TYPES.items():
        if isinstance(data.get(section), dict) and "type" not in data[section]:
            data[section] = {"type": default, **data[section]}
    data["vehicle"] = _resolve_vehicle(data["vehicle"])
    return _validate(EpisodeConfig, data)


def load_episode(path: str | Path | None = None) -> EpisodeConfig:
    """A validated episode from a TOML file, or the embedded default episode if None.

    A bare name (no suffix, not a file) is looked up among the episode presets.
    """
    if path is None:
        path = _preset_dir("episodes") / f"{DEFAULT_EPISODE}.toml"
    path = Path(path)
    if path.suffix == "" and path.name in list_presets("episodes") and not _exists(path):
        path = _preset_dir("episodes") / f"{path.name}.toml"
    return episode_from_dict(_read_toml(path))


def _exists(path: Path) -> bool:
    """``path.exists()``, False for a name the OS refuses (too long, say)."""
    try:
        return path.exists()
    except OSError:
        return False


def load_env_config(source: Any = None, overrides: dict[str, Any] | None = None) -> FlightEnvConfig:
    """A validated :class:`~fwavsim.config.schema.FlightEnvConfig` from ``source`` (None:
    the defaults; a config object, a dict, or a TOML path) with ``overrides`` (keyword
    arguments of ``gymnasium.make``) deep-merged on top; ConfigError naming the field."""
    if isinstance(source, FlightEnvConfig):
        data = source.model_dump(mode="json")
    elif isinstance(source, str | Path):
        data = _read_toml(Path(source))
    elif source is None or isinstance(source, dict):
        data = dict(source or {})
    else:
        raise ConfigError(f"env config: a FlightEnvConfig, dict or TOML path, not {source!r}")
    return _validate(FlightEnvConfig, _deep_merge(data, dict(overrides or {})))


def factory_source_hash(spec: str) -> str | None:
    """SHA-256 of the source file that defines the factory ``spec`` (``file.py:function``,
    or the module file of ``module:function``), or None where it has none to read. Only
    that file: an edit to a module it imports is not seen."""
    where = spec.rpartition(":")[0]
    if where.endswith(".py"):
        path = Path(where)
    else:
        try:
            found = importlib.util.find_spec(where)
        except (ImportError, ValueError):
            return None
        if found is None or not found.origin or not Path(found.origin).is_file():
            return None
        path = Path(found.origin)
    try:
        return hashlib.sha256(path.read_bytes()).hexdigest()
    except OSError:
        return None
