"""Template: a controller of your own. Copy this file, rename the class, change ``update``.

The protocol (:class:`fwavsim.control.base.Controller`): ``rate_hz`` and
``update(t_s, state, reference) -> WingbeatCommand``. The episode runner calls it every
``1 / rate_hz`` s of simulated time with the true fuselage state
(:class:`fwavsim.sim.simulator.VehicleState`: world position [m], quaternion (w, x, y, z),
world velocity [m/s], body (FLU) angular velocity [rad/s]) and the reference sample at that
time, and expects the wingbeat of both wings back
(:class:`fwavsim.vehicle.kinematics.WingbeatCommand`: angles in rad, frequency in Hz),
which the kinematics take up phase-continuously.

Name a factory to use it in configs, studies and datasets:
``controller = {type = "custom", factory = "fwavsim.control.controller_template:make",
params = {kp = 25.0, kd = 9.0}}``. The factory gets a
:class:`fwavsim.control.custom.ControllerContext` (the hover trim with its control
derivatives, mass, inertia, gravity, the configured rate and ``params``) in each worker
process. ``examples/study_controller.py`` runs this one in the control benchmark.

The controller here keeps the cascaded PID's attitude loop and wingbeat allocation
(:class:`fwavsim.control.hover.HoverPID`) and puts its own outer loop on top: a position PD
with the reference's velocity and acceleration fed forward, no integral.
"""

from __future__ import annotations

import numpy as np

from fwavsim.config.schema import HoverControllerConfig
from fwavsim.control.base import ReferenceSample
from fwavsim.control.custom import ControllerContext
from fwavsim.control.hover import HoverPID
from fwavsim.sim.simulator import VehicleState
from fwavsim.vehicle.kinematics import WingbeatCommand


class PositionPD:
    """Position PD (gains ``kp`` [1/s^2], ``kd`` [1/s]) on the cascaded PID's attitude loop
    and allocation."""

    def __init__(self, context: ControllerContext, kp: float = 25.0, kd: float = 9.0):
        gains = HoverControllerConfig(
            rate_hz=context.rate_hz,
            position_kp=(kp,) * 3,
            position_kd=(kd,) * 3,
            position_ki=(0.0, 0.0, 0.0),
        )
        self.inner = HoverPID(
            context.trim,
            mass_kg=context.mass_kg,
            inertia_kgm2=context.inertia_kgm2,
            stroke_limit_rad=np.radians(context.vehicle.joints.stroke_limit_deg),
            gravity_m_s2=context.gravity_m_s2,
            gains=gains,
        )
        self.rate_hz = context.rate_hz

    def update(
        self, t_s: float, state: VehicleState, reference: ReferenceSample
    ) -> WingbeatCommand:
        """The wingbeat at ``t_s`` [s]: the thrust vector [N] and body moment [N m] the
        loops ask for, through the trim's control derivatives."""
        velocity, rate = self.inner.filtered(state)
        thrust, moment = self.inner.wrench(state, reference, velocity, rate)
        return self.inner.command(thrust, moment, state.rotation)


def make(context: ControllerContext) -> PositionPD:
    """The factory a config names; ``params`` may set ``kp`` and ``kd``."""
    return PositionPD(context, **context.params)
