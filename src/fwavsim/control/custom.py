"""Controllers of your own in configs, studies and datasets: ``controller.type =
"custom"`` with ``factory = "package.module:function"`` (or ``"path/to/file.py:function"``)
builds the controller by calling ``function(context)`` with a :class:`ControllerContext`
in each worker process, so a user's controller runs in ``fwavsim study control`` and
``fwavsim dataset generate`` like the built-in ones. ``examples/study_controller.py`` is a
complete example.
"""

from __future__ import annotations

import importlib
import importlib.util
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from fwavsim.config.schema import CustomControllerConfig, VehicleConfig
    from fwavsim.sim.simulator import Simulator
    from fwavsim.sim.trim import TrimResult


@dataclass
class ControllerContext:
    """What a factory gets: the hover trim (None with ``trim = false``; it has the
    control derivatives), the vehicle's configuration, the episode's simulator (read,
    don't step it), the whole vehicle's mass [kg] and principal inertia [kg m^2] (body
    axes), gravity [m/s^2], the configured rate [Hz] and the config's ``params``."""

    trim: TrimResult | None
    vehicle: VehicleConfig
    sim: Simulator
    mass_kg: float
    inertia_kgm2: Any
    gravity_m_s2: float
    rate_hz: float
    params: dict[str, Any] = field(default_factory=dict)


def load_factory(spec: str):
    """The function named by ``spec`` (``module:function`` or ``file.py:function``);
    ValueError naming what is missing."""
    where, _, name = spec.rpartition(":")
    if where.endswith(".py"):
        path = Path(where)
        if not path.is_file():
            raise ValueError(f"controller.factory {spec!r}: no file {path}")
        module_spec = importlib.util.spec_from_file_location(f"fwavsim_custom_{path.stem}", path)
        module = importlib.util.module_from_spec(module_spec)
        module_spec.loader.exec_module(module)
    else:
        try:
            module = importlib.import_module(where)
        except ImportError as exc:
            raise ValueError(f"controller.factory {spec!r}: cannot import {where}: {exc}") from None
    factory = getattr(module, name, None)
    if not callable(factory):
        raise ValueError(f"controller.factory {spec!r}: {where} has no function {name}")
    return factory


def custom_controller(config: CustomControllerConfig, context: ControllerContext):
    """Build the controller of ``config`` (ValueError if the factory's result lacks the
    Controller protocol: ``rate_hz`` and ``update``)."""
    controller = load_factory(config.factory)(context)
    if not (hasattr(controller, "rate_hz") and callable(getattr(controller, "update", None))):
        raise ValueError(
            f"controller.factory {config.factory!r} returned {controller!r}, "
            "which has no rate_hz and update(t_s, state, reference)"
        )
    return controller
