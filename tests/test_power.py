"""Aerodynamic and servo power (state/cycle columns, fwavsim trim)."""

import math

import numpy as np
import pytest

from fwavsim.aero import blade_element as B
from fwavsim.aero.coefficients import force_coefficients
from fwavsim.aero.isolated_wing import RHO, strip_forces
from fwavsim.diagnostics import validation as V
from fwavsim.sim.simulator import Simulator
from fwavsim.vehicle.builder import build_vehicle


def test_servo_power_is_mujocos_actuator_torque_times_the_mid_step_rate(default_vehicle):
    sim = Simulator(build_vehicle(default_vehicle, fixed_base=True))
    vm = sim.vehicle
    sim.run(200)
    rate_prev = sim.data.qvel[vm.joint_dof].copy()
    sim.step()
    for _ in range(50):
        rate = sim.data.qvel[vm.joint_dof].copy()
        sim.step()
        torque = sim.data.actuator_force[vm.joint_actuator]  # what MuJoCo applied
        expected = torque * (1.5 * rate - 0.5 * rate_prev)
        np.testing.assert_allclose(sim.loads().joint_power_w, expected, rtol=1e-9, atol=1e-12)
        rate_prev = rate


def test_aerodynamic_power_of_a_revolving_wing_is_its_drag_power():
    """Steady revolution at rate w and angle of attack a: lift is normal to each strip's
    velocity, so the power is the strip sum of 0.5 rho C_D (w r)^3 dA."""
    planform, _ = V._rectangular_wing()
    alpha, rate = math.radians(40.0), 90.0
    out, prev = strip_forces(
        planform,
        10,
        V.rot_y(math.radians(50.0)),
        np.array([0.0, 0.0, rate]),
        np.zeros(3),
        np.zeros(3),
    )
    out, _ = strip_forces(
        planform,
        10,
        V.rot_y(math.radians(50.0)),
        np.array([0.0, 0.0, rate]),
        np.zeros(3),
        np.zeros(3),
        prev=prev,
    )
    strips = planform.strips(10)
    _, cd = force_coefficients("fwavsim", alpha)
    expected = float(np.sum(0.5 * RHO * cd[0] * (rate * strips.r) ** 3 * strips.area))
    assert out[B.OUT_POWER] == pytest.approx(expected, rel=1e-9)


def test_hover_power_balances():
    """servo = aero (+ what a passive joint's stops dissipate) within 1 %."""
    for check in V.check_power_balance():
        assert check.passed, check
