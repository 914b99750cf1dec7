"""Property tests of the configuration schema: every numeric field, reached by walking the
pydantic models from valid base episodes (the embedded default and variants that switch
on each optional section), is given values at, inside and outside its bounds (read from
the field's ``annotated_types`` metadata, so the test follows the schema), NaN, +-inf,
bools, strings, None and floats for integers. Each must give an EpisodeConfig or a
ConfigError naming the field; values outside the bounds or of the wrong type must be
refused. Any other exception fails."""

from __future__ import annotations

import copy
import functools
import math
import re
import types
import typing
from dataclasses import dataclass

import annotated_types as at
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pydantic import BaseModel

from fwavsim.config.loader import ConfigError, episode_from_dict, load_episode
from fwavsim.config.schema import EpisodeConfig

SETTINGS = settings(
    max_examples=25,
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.too_slow],
)


# ---------------------------------------------------------------------- base episodes
def _default() -> dict:
    return load_episode(None).model_dump(mode="json")


def _variants() -> dict[str, dict]:
    """Valid episodes (JSON-like dicts) that between them switch on every optional
    section, so that the walk reaches its fields."""
    base = _default()
    sensors = load_episode("room-sensors").model_dump(mode="json")
    out = {"default": base, "room-sensors": sensors}

    def variant(**sections) -> dict:
        data = copy.deepcopy(base)
        data.update(sections)
        return data

    out["sensors-overrides"] = variant(
        sensors={
            "imu": {"rate_hz": 1000.0, "preset": "paper", "position_m": [0.0, 0.0, 0.0]},
            "lidar": {
                "preset": "livox-avia",
                "rate_hz": 10.0,
                "points_per_s": 100_000,
                "rosette_fov_deg": 60.0,
                "max_range_m": 50.0,
                "range_noise_m": 0.01,
                "returns": {"enabled": True, "k_rate": 0.1},
            },
            "camera": {
                "preset": "custom",
                "rate_hz": 10.0,
                "width": 160,
                "height": 120,
                "hfov_deg": 90.0,
                "readout_s": 0.01,
                "bands": 4,
                "max_subframes": 2,
            },
        }
    )
    out["lidar-spinning"] = variant(
        sensors={
            "lidar": {
                "preset": "vlp-16",
                "channels": 8,
                "columns": 360,
                "vertical_fov_deg": [-10.0, 10.0],
            }
        }
    )
    out["lidar-user"] = variant(
        sensors={
            "lidar": {
                "preset": "user",
                "azimuth_deg": [0.0, 90.0, 180.0],
                "elevation_deg": [0.0, 5.0, -5.0],
                "time_offset_s": [0.0, 0.01, 0.02],
            }
        }
    )
    out["wind-constant"] = variant(wind={"type": "constant", "velocity_m_s": [1.0, 0.5, 0.0]})
    out["wind-range"] = variant(
        wind={
            "type": "constant",
            "speed_range_m_s": [0.0, 3.0],
            "direction_range_deg": [-30.0, 30.0],
        }
    )
    out["wind-fractal"] = variant(
        wind={
            "type": "fractal",
            "speed_m_s": 1.0,
            "intensity": 0.2,
            "drift_m_s": [0.5, 0.0, 0.0],
        }
    )
    out["wind-dryden"] = variant(
        wind={
            "type": "dryden",
            "speed_m_s": 2.0,
            "length_m": [50.0, 25.0, 5.0],
            "sigma_m_s": [0.5, 0.5, 0.3],
            "airspeed_m_s": 2.0,
        }
    )
    out["wind-von-karman"] = variant(
        wind={"type": "von_karman", "speed_m_s": 2.0, "altitude_m": 10.0, "wind20_m_s": 3.0}
    )
    gusts = [
        {"start_s": 1.0, "amplitude_m_s": 2.0, "duration_s": 0.5},
        {
            "start_s": 2.0,
            "amplitude_m_s": -1.0,
            "length_m": 2.0,
            "sweep_speed_m_s": 4.0,
            "direction": [0.0, 1.0, 0.0],
        },
    ]
    out["wind-gusts"] = variant(wind={"type": "gusts", "gusts": gusts})
    out["wind-sum"] = variant(
        wind={
            "type": "sum",
            "fields": [
                {"type": "constant", "speed_m_s": 1.0},
                {"type": "gusts", "gusts": gusts[:1]},
            ],
        }
    )
    out["open-loop-hover"] = variant(
        controller={"type": "open-loop", "rate_hz": 100.0},
        reference={"type": "hover", "position_m": [0.0, 0.0, 1.0], "yaw_deg": 10.0},
        randomize={"wingbeat_frequency_hz": [18.0, 22.0]},
        logging={"state_rate_hz": None},
    )
    passive = load_episode(None).model_dump(mode="json")
    passive["vehicle"] = "purdue-hummingbird-passive"
    passive = episode_from_dict(passive).model_dump(mode="json")
    passive["vehicle"]["joints"]["pitch_stops_deg"] = [-40.0, 44.0]
    passive["vehicle"]["servo"]["max_torque_nm"] = 0.01
    out["vehicle-passive"] = passive
    beta = copy.deepcopy(base)
    beta["vehicle"]["wing"].update(planform="beta", r1_hat=0.5, r2_hat=0.55, cp_chord_fraction=0.25)
    beta["vehicle"]["aero"]["rotational_coefficient"] = 1.5
    out["vehicle-beta"] = beta
    return out


@functools.cache
def bases() -> dict[str, dict]:
    # Each must be valid, or the walk would not start; dumped, every field is in the dict.
    return {
        name: episode_from_dict(data).model_dump(mode="json") for name, data in _variants().items()
    }


# ---------------------------------------------------------------------- the walk
@dataclass(frozen=True)
class Leaf:
    """One numeric value of the schema: where it is in the data (``path``), the field's
    dotted location as pydantic reports it (``loc``; union tags included), its type,
    bounds, and the container it sits in (``template``: the container to put it in when
    the base has None there)."""

    base: str
    path: tuple
    loc: str
    field: str
    kind: type  # float or int
    optional: bool
    gt: float | None = None
    ge: float | None = None
    lt: float | None = None
    le: float | None = None
    template: tuple | None = None  # (index, full list) for a None tuple field

    @property
    def lower(self) -> float | None:
        return self.ge if self.ge is not None else self.gt

    @property
    def upper(self) -> float | None:
        return self.le if self.le is not None else self.lt


def _strip_optional(annotation):
    if typing.get_origin(annotation) in (types.UnionType, typing.Union):
        args = [a for a in typing.get_args(annotation) if a is not type(None)]
        if len(args) == 1:
            return args[0], True
    return annotation, False


def _scalar(annotation) -> tuple[type | None, list]:
    """(float or int, metadata) for a numeric (possibly Annotated) type, else (None, [])."""
    meta: list = []
    if typing.get_origin(annotation) is typing.Annotated:
        annotation, *infos = typing.get_args(annotation)
        for info in infos:
            meta.extend(getattr(info, "metadata", [info]))
    if annotation in (float, int):
        return annotation, meta
    return None, []


def _bounds(meta: list) -> dict:
    out = {}
    for m in meta:
        for cls, key in ((at.Gt, "gt"), (at.Ge, "ge"), (at.Lt, "lt"), (at.Le, "le")):
            if isinstance(m, cls):
                out[key] = getattr(m, key)
    return out


def _models_in(annotation) -> list[type[BaseModel]]:
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return [annotation]
    return [m for arg in typing.get_args(annotation) for m in _models_in(arg)]


def _fill(kind: type, bounds: dict) -> float:
    """A value inside ``bounds`` for the other elements of a tuple that was None."""
    lo = bounds.get("ge", bounds.get("gt"))
    hi = bounds.get("le", bounds.get("lt"))
    value = 1.0 if lo is None or lo < 1.0 else lo + 1.0
    if hi is not None and value >= hi:
        value = (hi + (lo if lo is not None else hi - 2.0)) / 2.0
    return kind(value)


def walk(model: BaseModel, base: str, path: tuple = (), loc: tuple = ()) -> list[Leaf]:
    leaves: list[Leaf] = []
    for name, info in type(model).model_fields.items():
        value = getattr(model, name)
        tagged = len(_models_in(info.annotation)) > 1  # a tagged union: pydantic adds the tag
        if isinstance(value, BaseModel):
            tag = (value.type,) if tagged else ()
            leaves += walk(value, base, (*path, name), (*loc, name, *tag))
            continue
        if isinstance(value, list) and value and isinstance(value[0], BaseModel):
            for i, item in enumerate(value):
                tag = (item.type,) if tagged else ()
                leaves += walk(item, base, (*path, name, i), (*loc, name, str(i), *tag))
            continue
        annotation, optional = _strip_optional(info.annotation)
        here = dict(base=base, field=name, optional=optional)
        kind, meta = _scalar(annotation)
        if kind is not None:
            b = _bounds(list(info.metadata) + meta)
            leaves.append(
                Leaf(path=(*path, name), loc=".".join((*loc, name)), kind=kind, **here, **b)
            )
            continue
        origin = typing.get_origin(annotation)
        if origin is tuple:
            elems = [_scalar(a) for a in typing.get_args(annotation)]
            if not elems or any(k is None for k, _ in elems):
                continue
            full = [_fill(k, _bounds(m)) for k, m in elems] if value is None else list(value)
            for i, (k, m) in enumerate(elems):
                leaves.append(
                    Leaf(
                        path=(*path, name, i),
                        loc=".".join((*loc, name, str(i))),
                        kind=k,
                        template=(i, tuple(full)) if value is None else None,
                        **{**here, "optional": False},
                        **_bounds(m),
                    )
                )
        elif origin is list and value:
            k, m = _scalar(typing.get_args(annotation)[0])
            if k is not None:
                leaves.append(
                    Leaf(
                        path=(*path, name, 0),
                        loc=".".join((*loc, name, "0")),
                        kind=k,
                        **{**here, "optional": False},
                        **_bounds(m),
                    )
                )
        elif origin is dict and value:
            k, m = _scalar(typing.get_args(annotation)[1])
            if k is not None:
                key = next(iter(value))
                leaves.append(
                    Leaf(
                        path=(*path, name, key),
                        loc=".".join((*loc, name, key)),
                        kind=k,
                        **{**here, "optional": False},
                        **_bounds(m),
                    )
                )
    return leaves


@functools.cache
def all_leaves() -> list[Leaf]:
    """The numeric leaves of every base, each location once (the first base reaching it)."""
    seen: dict[str, Leaf] = {}
    for name, data in bases().items():
        for leaf in walk(episode_from_dict(data), name):
            seen.setdefault(leaf.loc, leaf)
    return list(seen.values())


LEAVES = all_leaves()


# ---------------------------------------------------------------------- the check
def with_value(leaf: Leaf, value) -> dict:
    """The base with ``value`` at the leaf: the containers on its path are copied, the rest
    shared with the base (validation does not change its input)."""
    data = dict(bases()[leaf.base])
    node = data
    keys = leaf.path if leaf.template is None else leaf.path[:-1]
    for key in keys[:-1]:
        child = node[key]
        node[key] = child = list(child) if isinstance(child, list) else dict(child)
        node = child
    if leaf.template is not None:
        i, full = leaf.template
        value = [value if j == i else v for j, v in enumerate(full)]
    node[keys[-1]] = value
    return data


def _untagged(loc: str) -> str:
    """The location as the TOML spells it: without pydantic's union tags."""
    tags = {"constant", "fractal", "dryden", "von_karman", "gusts", "sum", "hover-pid", "open-loop"}
    return ".".join(p for p in loc.split(".") if p not in tags)


def _mentions(text: str, name: str) -> bool:
    return re.search(rf"(?<![\w-]){re.escape(name)}(?![\w-])", text) is not None


def names_field(message: str, leaf: Leaf) -> bool:
    """Whether the ConfigError ``message`` names ``leaf``'s field: its dotted path (with
    or without the union tags and the element index), or, on a line about an enclosing
    section (a cross-field check), its path from that section."""
    candidates = {leaf.loc, _untagged(leaf.loc)}
    trimmed = {re.sub(r"\.\d+$", "", c) for c in candidates}
    if any(_mentions(message, c) for c in candidates | trimmed):
        return True
    for line in message.splitlines():
        where, _, text = line.strip().partition(": ")
        where = "" if where == "config" else where
        for full in trimmed:
            for loc in {where, _untagged(where)}:
                if loc == "" or full.startswith(loc + "."):
                    rest = full[len(loc) + 1 :] if loc else full
                    if _mentions(text, rest) or (loc and _mentions(text, rest.split(".")[-1])):
                        return True
    return False


def must_refuse(leaf: Leaf, value) -> bool:
    """Values the field's own type and bounds refuse."""
    if value is None:
        return not leaf.optional
    if isinstance(value, bool | str):
        return True
    if leaf.kind is int and not isinstance(value, int):
        return True
    if isinstance(value, float) and not math.isfinite(value):
        return True
    return (
        (leaf.gt is not None and value <= leaf.gt)
        or (leaf.ge is not None and value < leaf.ge)
        or (leaf.lt is not None and value >= leaf.lt)
        or (leaf.le is not None and value > leaf.le)
    )


def check(leaf: Leaf, value) -> None:
    data = with_value(leaf, value)
    try:
        cfg = episode_from_dict(data)
    except ConfigError as exc:
        assert names_field(str(exc), leaf), (
            f"{leaf.loc}={value!r}: the error does not name it:\n{exc}"
        )
        return
    assert isinstance(cfg, EpisodeConfig)
    assert not must_refuse(leaf, value), f"{leaf.loc}={value!r} accepted, outside its type/range"


def edge_values(leaf: Leaf) -> list:
    lo, hi = leaf.lower, leaf.upper
    values: list = [
        math.nan,
        math.inf,
        -math.inf,
        True,
        False,
        "1",
        "0.5",
        None,
        1e300,
        -1e300,
        5e-324,
        0,
        1,
    ]
    for bound in (lo, hi):
        if bound is not None:
            values += [bound, bound - 1, bound + 1, float(bound)]
            if leaf.kind is float:
                values += [math.nextafter(bound, -math.inf), math.nextafter(bound, math.inf)]
    if lo is not None and hi is not None:
        values += [(lo + hi) / 2, hi * 10 + 1]
    elif lo is not None:
        values += [lo + 1e6, lo * 10 + 1]
    elif hi is not None:
        values += [hi - 1e6]
    if leaf.kind is int:
        values += [1.5, 12.0, 2**63, -(2**63), 2**64]
    return values


def test_the_walk_reaches_every_section():
    locs = {leaf.loc for leaf in LEAVES}
    for expected in (
        "duration_s",
        "vehicle.fuselage.inertia_kgm2.0",
        "vehicle.aero.n_strips",
        "vehicle.wing.r1_hat",
        "vehicle.joints.pitch_stops_deg.1",
        "initial.position_m.2",
        "reference.waypoints.0.position_m.2",
        "sensors.imu.gyro_sigma",
        "sensors.lidar.columns",
        "sensors.lidar.points_per_s",
        "sensors.lidar.azimuth_deg.0",
        "sensors.camera.max_subframes",
        "sensors.camera.width",
        "scene.furniture.table",
        "wind.fractal.sigma_m_s",
        "wind.constant.velocity_m_s.0",
        "wind.dryden.length_m.0",
        "wind.von_karman.altitude_m",
        "wind.gusts.gusts.0.amplitude_m_s",
        "wind.sum.fields.1.gusts.gusts.0.start_s",
        "controller.open-loop.rate_hz",
        "randomize.wingbeat_frequency_hz.0",
        "termination.max_speed_m_s",
    ):
        assert expected in locs
    assert len(LEAVES) > 250


def test_checks_leave_the_bases_as_they_were():
    """with_value shares the base's untouched containers: validation must not change them."""
    before = copy.deepcopy(bases())
    for leaf in LEAVES[::7]:
        for value in (math.nan, None, "1", leaf.lower, leaf.upper):
            check(leaf, value)
    assert bases() == before


@pytest.mark.parametrize("leaf", LEAVES, ids=lambda leaf: leaf.loc)
def test_edges(leaf):
    for value in edge_values(leaf):
        check(leaf, value)


def _values(leaf: Leaf) -> st.SearchStrategy:
    lo = leaf.lower if leaf.lower is not None else -1e6
    hi = leaf.upper if leaf.upper is not None else 1e6
    span = max(hi - lo, 1.0)
    if leaf.kind is int:
        near = st.integers(int(lo - span) - 2, int(hi + span) + 2)
        return st.one_of(
            near, st.integers(), st.floats(allow_nan=True), st.booleans(), st.text(max_size=4)
        )
    near = st.floats(lo - span, hi + span, allow_nan=False)
    return st.one_of(
        near, st.floats(), st.integers(int(lo) - 2, int(hi) + 2), st.booleans(), st.text(max_size=4)
    )


@pytest.mark.parametrize("leaf", LEAVES, ids=lambda leaf: leaf.loc)
def test_random_values(leaf):
    @SETTINGS
    @given(_values(leaf))
    def run(value):
        check(leaf, value)

    run()
