import itertools
import math

import numpy as np
import pytest

from fwavsim.aero import blade_element as B
from fwavsim.aero.coefficients import force_coefficients
from fwavsim.aero.isolated_wing import RHO, strip_forces
from fwavsim.aero.planform import Planform
from fwavsim.diagnostics.validation import (
    check_added_mass,
    check_translating_wing,
    revolving_wing_lift,
    rot_y,
)


@pytest.mark.parametrize(
    "shape,extra",
    [("rectangular", {}), ("elliptic", {}), ("beta", {"r1_hat": 0.451, "r2_hat": 0.5331})],
)
@pytest.mark.parametrize("n", [1, 7, 40])
def test_strip_areas_exact(shape, extra, n):
    p = Planform(0.07, 0.02, shape, **extra)
    assert p.strips(n).area.sum() == pytest.approx(p.area_m2, rel=1e-10)


def test_beta_planform_recovers_its_radii():
    p = Planform(0.07, 0.0212, "beta", 0.451, 0.5331)
    assert p.r_hat_moment(1) == pytest.approx(0.451, rel=1e-9)
    assert p.r_hat_moment(2) ** 2 == pytest.approx(0.5331**2, rel=1e-9)
    assert p.moment_hat(0) == pytest.approx(1.0, rel=1e-9)


def test_elliptic_moments_exact():
    """Quarter ellipse c = (4/pi) c_mean sqrt(1 - r^2): r1_hat = 4/(3 pi), r2_hat^2 = 1/4."""
    p = Planform(0.07, 0.02, "elliptic")
    assert p.moment_hat(0) == pytest.approx(1.0, rel=1e-10)
    assert p.r_hat_moment(1) == pytest.approx(4 / (3 * math.pi), rel=1e-10)
    assert p.r_hat_moment(2) ** 2 == pytest.approx(0.25, rel=1e-10)


def test_rectangular_second_moment():
    p = Planform(0.1, 0.02, "rectangular")
    assert p.second_moment_m4() == pytest.approx(0.02 * 0.1**3 / 3, rel=1e-12)


@pytest.mark.parametrize("alpha", [10.0, 30.0, 45.0, 60.0, 80.0])
def test_translating_wing_matches_quasi_steady_formula(alpha):
    for check in check_translating_wing(alpha, speed=2.5):
        assert check.error < 0.01, check


def test_translating_wing_directions():
    p = Planform(0.08, 0.02)
    alpha = math.radians(30)
    wind = 3.0 * (
        math.cos(alpha) * np.array([0, 0, -1.0]) + math.sin(alpha) * np.array([-1.0, 0, 0])
    )
    out, _ = strip_forces(p, 10, np.eye(3), np.zeros(3), np.zeros(3), wind)
    lift, drag = out[B.OUT_LIFT : B.OUT_LIFT + 3], out[B.OUT_DRAG : B.OUT_DRAG + 3]
    assert abs(lift @ wind) < 1e-12 * np.linalg.norm(wind)  # lift normal to the flow
    assert drag @ wind > 0  # drag along the flow
    assert abs(lift[1]) < 1e-15 and abs(drag[1]) < 1e-15  # nothing spanwise
    assert lift @ np.array([-1.0, 0, 0]) > 0  # towards the side the air pushes


def test_spanwise_flow_makes_no_force():
    p = Planform(0.08, 0.02)
    out, _ = strip_forces(p, 10, np.eye(3), np.zeros(3), np.zeros(3), [0.0, 4.0, 0.0])
    assert np.allclose(out[B.OUT_FORCE : B.OUT_FORCE + 3], 0.0)


def test_revolving_wing_converges_with_strips():
    errors = []
    for n in (2, 5, 10, 20, 40):
        sim, ref = revolving_wing_lift(n)
        errors.append(abs(sim / ref - 1))
    assert all(b < a for a, b in itertools.pairwise(errors))
    # Centroid-placed strips of a rectangle: relative error 1 / (4 N^2), analytically.
    assert errors[-1] == pytest.approx(1 / (4 * 40**2), rel=1e-6)
    assert errors[2] < 0.01


def test_revolving_beta_wing_within_one_percent():
    p = Planform(0.07, 0.0212, "beta", 0.451, 0.5331)
    sim, ref = revolving_wing_lift(20, planform=p)
    assert sim == pytest.approx(ref, rel=0.01)


def test_single_element_equals_strip_limit_for_revolution():
    sim, ref = revolving_wing_lift(0, alpha_deg=35.0)
    assert sim == pytest.approx(ref, rel=1e-9)


def test_added_mass_in_pure_plunge_is_the_classical_one():
    check = check_added_mass()
    assert check.error < 1e-9, check


def test_rotational_force_adds_lift_when_pitching_up():
    """Rotation that increases the angle of attack adds normal force on the pushed side,
    |F_rot| = C_rot rho U alpha_dot c^2 R with C_rot = pi (0.75 - x0)."""
    p = Planform(0.08, 0.02)
    alpha = math.radians(30)
    speed = 3.0
    wind = speed * (
        math.cos(alpha) * np.array([0, 0, -1.0]) + math.sin(alpha) * np.array([-1.0, 0, 0])
    )
    # alpha_dot = -(omega . s) sign(u.n) sign(u.c): here u.n > 0, u.c > 0, s = +y.
    rate = 20.0
    out, _ = strip_forces(
        p,
        10,
        np.eye(3),
        np.array([0.0, -rate, 0.0]),
        np.zeros(3),
        wind,
        rotational=True,
        pitch_axis=0.25,
    )
    f_rot = out[B.OUT_ROT : B.OUT_ROT + 3]
    expected = math.pi * (0.75 - 0.25) * RHO * rate * 0.02**2 * 0.08
    # Flow speed varies along the span because of the rotation: compare at the root-free mean.
    assert f_rot @ np.array([-1.0, 0, 0]) > 0
    assert np.linalg.norm(f_rot) == pytest.approx(expected * speed, rel=0.02)
    out_down, _ = strip_forces(
        p,
        10,
        np.eye(3),
        np.array([0.0, rate, 0.0]),
        np.zeros(3),
        wind,
        rotational=True,
        pitch_axis=0.25,
    )
    assert out_down[B.OUT_ROT : B.OUT_ROT + 3] @ np.array([-1.0, 0, 0]) < 0


def test_angle_of_attack_probe():
    p = Planform(0.08, 0.02)
    for deg in (15.0, 50.0):
        a = math.radians(deg)
        wind = 2.0 * (math.cos(a) * np.array([0, 0, -1.0]) + math.sin(a) * np.array([-1.0, 0, 0]))
        out, _ = strip_forces(p, 5, np.eye(3), np.zeros(3), np.zeros(3), wind)
        assert out[B.OUT_AOA] == pytest.approx(a, abs=1e-12)
        assert out[B.OUT_AIRSPEED] == pytest.approx(2.0, rel=1e-12)


def test_reversed_flow_folds_angle_and_keeps_lift_side():
    """Flow from the trailing edge at 30 deg: the same acute angle and magnitudes."""
    p = Planform(0.08, 0.02)
    a = math.radians(30)
    wind = 2.0 * (-math.cos(a) * np.array([0, 0, -1.0]) + math.sin(a) * np.array([-1.0, 0, 0]))
    out, _ = strip_forces(p, 5, rot_y(0.0), np.zeros(3), np.zeros(3), wind)
    cl, _ = force_coefficients("fwavsim", a)
    q = 0.5 * RHO * p.area_m2 * 4.0
    assert np.linalg.norm(out[B.OUT_LIFT : B.OUT_LIFT + 3]) == pytest.approx(q * cl[0], rel=1e-9)
    assert out[B.OUT_LIFT : B.OUT_LIFT + 3] @ np.array([-1.0, 0, 0]) > 0


def test_normal_only_added_mass_of_a_plate_pitching_about_its_leading_edge():
    """The earlier model (``normal-only``), kept as an option: pitch acceleration about the
    leading edge gives the mid-chord normal velocity omega c/2, so
    F = -rho pi/4 c^2 R (c/2) d(omega)/dt along the normal, and nothing else."""
    p = Planform(0.08, 0.02)
    dt, omega0, accel = 1e-4, 3.0, 400.0
    span = np.array([0.0, 1.0, 0.0])
    _, prev = strip_forces(
        p,
        8,
        np.eye(3),
        omega0 * span,
        np.zeros(3),
        np.zeros(3),
        added_mass="normal-only",
        pitch_axis=0.0,
        dt=dt,
    )
    out, _ = strip_forces(
        p,
        8,
        np.eye(3),
        (omega0 + accel * dt) * span,
        np.zeros(3),
        np.zeros(3),
        added_mass="normal-only",
        prev=prev,
        pitch_axis=0.0,
        dt=dt,
    )
    normal = np.array([-1.0, 0.0, 0.0])
    # Mid-chord point (0, r, -c/2) moves with omega x r_mid = omega * (c/2) * (-x) for s = +y.
    expected = -RHO * math.pi / 4 * 0.02**2 * 0.08 * (0.02 / 2) * accel
    force = out[B.OUT_ADDED_MASS : B.OUT_ADDED_MASS + 3]
    assert force @ normal == pytest.approx(expected, rel=1e-9)
    assert np.linalg.norm(np.cross(force, normal)) < 1e-12 * abs(expected)
