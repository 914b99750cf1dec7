"""Added mass as minus the rate of change of the fluid impulse, against potential flow."""

import math

import numpy as np
import pytest

from fwavsim.aero import blade_element as B
from fwavsim.aero.isolated_wing import RHO, strip_forces
from fwavsim.aero.planform import Planform
from fwavsim.config import ConfigError, load_vehicle, vehicle_with
from fwavsim.diagnostics import validation as V


def test_plate_pitching_and_plunging_matches_kirchhoff():
    for check in V.check_added_mass_plate():
        assert check.passed, check


def test_kernel_derivative_is_centred_half_a_step_back():
    """The backward difference of the impulse is the derivative half a step before the
    step's start (RMS error ~5e-5 there); against the step start it is off by about
    1.5 % at 25 Hz and dt = 1e-4 s (of order omega dt, the motion has harmonics), as
    docs/aerodynamics.md says."""
    centred, _ = V.plate_added_mass_error(lag=0.5)
    start, _ = V.plate_added_mass_error(lag=0.0)
    assert centred < 1e-4
    assert 0.01 < start < 0.02


def test_pitching_about_mid_chord_is_the_rotational_inertia():
    """A plate pitching about its mid-chord with constant angular acceleration, not
    translating: no linear impulse (no force) and the moment -pi rho b^4/8 R alpha, the
    ~c^4 term the normal-only form leaves out."""
    p = Planform(0.08, 0.02)
    dt, omega0, alpha = 1e-4, 5.0, 900.0
    span = np.array([0.0, 1.0, 0.0])
    theta0 = 0.2
    _, prev = strip_forces(
        p,
        6,
        V.rot_y(theta0),
        omega0 * span,
        np.zeros(3),
        np.zeros(3),
        added_mass="impulse",
        pitch_axis=0.5,
        dt=dt,
    )
    theta1 = theta0 + (omega0 + 0.5 * alpha * dt) * dt
    out, _ = strip_forces(
        p,
        6,
        V.rot_y(theta1),
        (omega0 + alpha * dt) * span,
        np.zeros(3),
        np.zeros(3),
        added_mass="impulse",
        prev=prev,
        pitch_axis=0.5,
        dt=dt,
    )
    b = 0.01
    expected = -math.pi * RHO * b**4 / 8 * 0.08 * alpha
    assert np.abs(out[B.OUT_ADDED_MASS : B.OUT_ADDED_MASS + 3]).max() < 1e-15
    assert out[B.OUT_AM_TORQUE + 1] == pytest.approx(expected, rel=1e-9)
    # The normal-only form has no such moment.
    _, prev = strip_forces(
        p,
        6,
        V.rot_y(theta0),
        omega0 * span,
        np.zeros(3),
        np.zeros(3),
        added_mass="normal-only",
        pitch_axis=0.5,
        dt=dt,
    )
    old, _ = strip_forces(
        p,
        6,
        V.rot_y(theta1),
        (omega0 + alpha * dt) * span,
        np.zeros(3),
        np.zeros(3),
        added_mass="normal-only",
        prev=prev,
        pitch_axis=0.5,
        dt=dt,
    )
    assert abs(old[B.OUT_AM_TORQUE + 1]) < 1e-15


def test_zero_cycle_mean_over_periodic_wingbeats():
    """Several waveforms, split-cycle, bias, elevation, differential stroke, passive pitch,
    periods that are not whole numbers of steps: mean force and hinge moment < 1e-4."""
    checks = V.check_added_mass_zero_mean()
    assert len(checks) == 14
    for check in checks:
        assert check.passed, check


def test_normal_only_form_has_a_cycle_mean(default_vehicle):
    """The check above can fail: the normal-only form, kept as an option, puts about a
    quarter of the default vehicle's weight into its mean vertical force."""
    old = vehicle_with(default_vehicle, {"aero": {"added_mass_model": "normal-only"}})
    force, moment = V.added_mass_means(old)
    assert force > 0.05 and moment > 1e-3
    new_force, _ = V.added_mass_means(default_vehicle)
    assert new_force < 1e-4


def test_added_mass_model_is_checked_at_load(default_vehicle):
    with pytest.raises(ConfigError, match=r"aero\.added_mass_model"):
        vehicle_with(default_vehicle, {"aero": {"added_mass_model": "both"}})
    assert load_vehicle("fwavsim-default").aero.added_mass_model == "impulse"


def test_a_wing_too_light_for_its_added_inertia_is_refused(tmp_path):
    """The added-mass loads are applied a step late (explicitly), which diverges once the
    air's added inertia exceeds the wing's own: refused with the fields to change, before
    anything is written."""
    from typer.testing import CliRunner

    from fwavsim.cli import app

    config = tmp_path / "light.toml"
    config.write_text(
        'name = "light"\nduration_s = 0.2\n[vehicle]\n'
        'preset = "purdue-hummingbird-passive"\n[vehicle.wing]\nmass_kg = 2e-5\n'
    )
    result = CliRunner().invoke(app, ["run", str(config), "--out", str(tmp_path / "out")])
    assert result.exit_code == 2
    message = " ".join(result.output.split())
    assert "added inertia about the pitch axis is 1.38" in message and "wing.mass_kg" in message
    assert not (tmp_path / "out").exists()


def _rotation(axis: int, angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    m = np.eye(3)
    m[i, i], m[i, j], m[j, i], m[j, j] = c, -s, s, c
    return m


def test_three_dimensional_motion_matches_the_impulse_derivative():
    """A tapered wing flapping in stroke, elevation and pitch on a translating hinge, with a
    different wind at every strip: the kernel against M_A = -dL_A/dt - sum (v_A - w_j) x P_j
    and F = -dP/dt computed here strip by strip and differentiated numerically (centred,
    half a step back as the kernel's differences are)."""
    rho, n, x0, f, dt = RHO, 7, 0.15, 25.0, 1e-4
    w = 2 * math.pi * f
    r = np.linspace(0.01, 0.07, n)
    width = np.full(n, 0.06 / (n - 1))
    chord = 0.02 * (1.2 - 0.8 * (r / 0.08) ** 2)
    s_l, c_l = np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, -1.0])
    n_l = np.cross(s_l, c_l)
    mid = np.vstack([r[:, None] * s_l + ((0.5 - x0) * chord)[:, None] * c_l, [0.0, 0.07, 0.0]])
    cp = mid.copy()
    wind = np.random.default_rng(1).normal(0.0, 0.5, (n + 1, 3))
    m_a = rho * math.pi / 4 * chord**2 * width
    i_a = rho * math.pi / 128 * chord**4 * width

    def motion(t):
        phi, theta, psi = (
            math.sin(w * t),
            0.2 * math.sin(2 * w * t + 0.3),
            0.2 + 0.8 * math.sin(w * t + 1.1),
        )
        dphi, dtheta, dpsi = (
            w * math.cos(w * t),
            0.4 * w * math.cos(2 * w * t + 0.3),
            0.8 * w * (math.cos(w * t + 1.1)),
        )
        rz, rx = _rotation(2, phi), _rotation(0, theta)
        rot = rz @ rx @ _rotation(1, psi)
        omega = dphi * np.array([0, 0, 1.0]) + dtheta * rz[:, 0] + dpsi * (rz @ rx)[:, 1]
        x_a = np.array([0.01 * math.sin(w * t), 0.3 * t, 0.005 * math.cos(3 * w * t)])
        v_a = np.array([0.01 * w * math.cos(w * t), 0.3, -0.015 * w * math.sin(3 * w * t)])
        return rot, omega, x_a, v_a

    def impulse(t):
        rot, omega, _, v_a = motion(t)
        normal, span = rot @ n_l, rot @ s_l
        p, l_a, munk = np.zeros(3), np.zeros(3), np.zeros(3)
        for j in range(n):
            x = rot @ mid[j]
            p_j = m_a[j] * ((v_a + np.cross(omega, x) - wind[j]) @ normal) * normal
            p += p_j
            l_a += np.cross(x, p_j) + i_a[j] * (omega @ span) * span
            munk -= np.cross(v_a - wind[j], p_j)
        return p, l_a, munk

    params = np.array([rho, 0.0, 1.8, 0.4, 3.4, 0.0, -1.0, x0, float(B.AM_IMPULSE)])
    axes = np.array([s_l, c_l, n_l])
    history, out = np.zeros(B.history_size(n)), np.zeros(B.WING_OUT_SIZE)
    errors, scale = [], []
    h = 1e-7
    for k in range(int(round(1 / (f * dt))) + 1):
        rot, omega, x_a, v_a = motion(k * dt)
        B.wing_forces(
            x_a,
            np.ascontiguousarray(rot).reshape(9),
            v_a,
            omega,
            x_a,
            axes,
            cp,
            mid,
            chord,
            chord * width,
            wind,
            params,
            history,
            k > 0,
            dt,
            x_a,
            out,
        )
        if k == 0:
            continue
        t = (k - 0.5) * dt
        (p1, l1, _), (p0, l0, _), (_, _, munk) = impulse(t + h), impulse(t - h), impulse(t)
        ref = np.concatenate([-(p1 - p0) / (2 * h), -(l1 - l0) / (2 * h) + munk])
        got = np.concatenate(
            [
                out[B.OUT_ADDED_MASS : B.OUT_ADDED_MASS + 3],
                out[B.OUT_AM_TORQUE : B.OUT_AM_TORQUE + 3],
            ]
        )
        errors.append(got - ref)
        scale.append(ref)
    errors, scale = np.array(errors), np.array(scale)
    for part in (slice(0, 3), slice(3, 6)):
        rel = np.sqrt(np.mean(errors[:, part] ** 2)) / np.sqrt(np.mean(scale[:, part] ** 2))
        assert rel < 5e-4, rel


def test_steady_translation_has_only_the_munk_couple():
    """A plate translating steadily at angle of attack a: no added-mass force, and the
    potential-flow Munk couple pi rho b^2 U^2 sin a cos a R about the span, turning the
    plate broadside. With the circulatory force at mid-chord (the default with this model)
    the resultant then acts ahead of mid-chord, moving aft with a to mid-chord at 90 deg."""
    p = Planform(0.08, 0.02)
    speed, b = 3.0, 0.01
    centres = []
    for deg in (10.0, 20.0, 45.0, 60.0, 89.9):
        a = math.radians(deg)
        # The plate moves along -chord and -normal (air from the leading edge, below).
        velocity = -speed * (
            math.cos(a) * np.array([0, 0, -1.0]) + math.sin(a) * np.array([-1.0, 0, 0])
        )
        kwargs = dict(added_mass="impulse", pitch_axis=0.0, cp_fraction=0.5)
        _, prev = strip_forces(p, 6, np.eye(3), np.zeros(3), velocity, np.zeros(3), **kwargs)
        out, _ = strip_forces(
            p, 6, np.eye(3), np.zeros(3), velocity, np.zeros(3), prev=prev, **kwargs
        )
        assert np.abs(out[B.OUT_ADDED_MASS : B.OUT_ADDED_MASS + 3]).max() < 1e-15
        munk = math.pi * RHO * b**2 * speed**2 * math.sin(a) * math.cos(a) * 0.08
        # Negative about the span (+y): it turns the chord away from the flow (broadside).
        assert out[B.OUT_AM_TORQUE + 1] == pytest.approx(-munk, rel=1e-9)
        normal = out[B.OUT_FORCE : B.OUT_FORCE + 3] @ np.array([-1.0, 0.0, 0.0])
        pitch_moment = out[B.OUT_TORQUE + 1]  # about the hinge on the leading edge
        centres.append(pitch_moment / (normal * 0.02))  # distance aft of the LE / chord
    assert all(0.05 < x < 0.5 + 1e-6 for x in centres), centres
    assert centres == sorted(centres) and centres[-1] == pytest.approx(0.5, abs=2e-3)


def test_the_explicit_added_mass_does_net_work_of_first_order_in_dt(default_vehicle):
    """Potential flow returns the fluid's energy every wingbeat; the one-step-late loads do
    not quite: 0.7 % of the aerodynamic power at dt = 1e-4 s, a quarter of that at dt/4
    (docs/aerodynamics.md)."""
    coarse = V.added_mass_work_share(default_vehicle, dt_s=1e-4)
    fine = V.added_mass_work_share(default_vehicle, dt_s=2.5e-5)
    assert 0.0 < coarse < 0.015
    assert 3.0 < coarse / fine < 5.0
