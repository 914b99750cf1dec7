"""The controller and reference protocols.

Adding a controller: a class with ``rate_hz`` and
``update(t_s, state, reference) -> WingbeatCommand``; the episode runner calls it every
``1 / rate_hz`` seconds of simulated time with the true fuselage state
(:class:`fwavsim.sim.simulator.VehicleState`) and the reference sample at that time.
:class:`fwavsim.control.hover.OpenLoop` is the smallest complete example;
:mod:`fwavsim.control.controller_template` and :mod:`fwavsim.control.reference_template`
are templates to copy.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol

import numpy as np

if TYPE_CHECKING:
    from fwavsim.sim.simulator import VehicleState
    from fwavsim.vehicle.kinematics import WingbeatCommand


@dataclass(frozen=True)
class ReferenceSample:
    """Desired position [m], velocity [m/s], acceleration [m/s^2] (world) and yaw [rad];
    ``jerk`` [m/s^3] (world) where the reference gives it, else None."""

    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    yaw_rad: float
    jerk: np.ndarray | None = None


class Reference(Protocol):
    def sample(self, t_s: float) -> ReferenceSample: ...


class Controller(Protocol):
    rate_hz: float

    def update(
        self, t_s: float, state: VehicleState, reference: ReferenceSample
    ) -> WingbeatCommand: ...
