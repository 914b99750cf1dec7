"""Quasi-steady blade-element (strip) aerodynamics of one rigid flat wing.

For each strip ``j`` of a wing with world axes span ``s``, chord ``c`` (leading edge to
trailing edge) and normal ``n = s x c``:

* Relative air velocity at the strip's centre of pressure ``p_j``:
  ``u = v_wind(p_j) - v_point(p_j)`` with ``v_point`` the full inertial velocity of that
  point of the wing body (body translation and rotation and flapping). This is the
  corrected form of the seed paper's eqs. (1)-(2) (see ``docs/aerodynamics.md``).
* The spanwise component is discarded: ``u_p = u - (u.s) s``, ``U = |u_p|``.
* Angle of attack: the acute angle between the chord line and ``u_p``,
  ``alpha = atan2(|u_hat.n|, |u_hat.c|)`` in [0, pi/2]; flat-plate polars are symmetric
  so the flow may come from either edge.
* Translational force, ``dF = 0.5 rho U^2 dA (C_L e_L + C_D e_D)``: drag ``e_D = u_hat``
  along the relative air velocity, lift ``e_L`` normal to it in the plane normal to the
  span, on the side the air pushes the plate (``sign(u_hat.n) n``).
* Rotational circulation (Sane & Dickinson 2002, JEB 205:1087):
  ``dF_rot = C_rot rho U alpha_dot c^2 dr`` along the plate normal on the pushed side,
  with ``alpha_dot`` the rate of change of the acute angle of attack due to the plate's
  rotation about its span, ``alpha_dot = -(omega.s) sign(u_hat.n) sign(u_hat.c)``.
  ``C_rot`` is either fixed (e.g. the empirical 1.55) or the thin-airfoil value
  ``pi (0.75 - x0)``, ``x0`` the pitch-axis position from the edge that meets the flow
  as a fraction of chord (so a reversed flow sees ``1 - x0``).
* Added mass (Sane & Dickinson 2001, JEB 204:2607): ``dF_am = -rho pi/4 c^2 dr a_n n``
  at mid-chord, ``a_n`` the rate of change of the plate-normal velocity of the mid-chord
  point relative to the air, ``d/dt[(v_point - v_wind).n]`` (the flat-plate added mass
  of a strip translating normal to itself; in Sane & Dickinson's notation this is the
  ``phi_ddot sin a + phi_dot a_dot cos a`` term). It is a backward difference over one
  physics step; the pure-rotation added inertia ``~ c^4`` is neglected.

All quantities SI; arrays are float64 and C-contiguous. Rotation matrices map wing-local
vectors to world vectors (MuJoCo ``xmat``).
"""

from __future__ import annotations

import math

from numba import njit

from fwavsim.aero.coefficients import coefficients_kernel

# Layout of the per-wing output vector written by :func:`wing_forces`.
OUT_LIFT = 0  # translational lift, world frame [N] (3)
OUT_DRAG = 3  # translational drag, world frame [N] (3)
OUT_ROT = 6  # rotational-circulation force [N] (3)
OUT_ADDED_MASS = 9  # added-mass force [N] (3)
OUT_FORCE = 12  # total aerodynamic force on the wing [N] (3)
OUT_TORQUE = 15  # total torque about the given reference point [N m] (3)
OUT_AOA = 18  # angle of attack at the probe (centre of pressure) point [rad]
OUT_AIRSPEED = 19  # airspeed normal to the span at the probe point [m/s]
WING_OUT_SIZE = 20

# Fast-math without "nnan"/"ninf": NaNs must survive so that divergence is detected.
_FASTMATH = {"contract", "arcp", "nsz", "reassoc", "afn"}


@njit(cache=True, inline="always")
def _cross(a0, a1, a2, b0, b1, b2):
    return a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0


@njit(cache=True, inline="always")
def _rotate(rot, v):
    return (
        rot[0] * v[0] + rot[1] * v[1] + rot[2] * v[2],
        rot[3] * v[0] + rot[4] * v[1] + rot[5] * v[2],
        rot[6] * v[0] + rot[7] * v[1] + rot[8] * v[2],
    )


@njit(cache=True, inline="always")
def _sign(x):
    return 1.0 if x >= 0.0 else -1.0


@njit(cache=True, error_model="numpy", fastmath=_FASTMATH)
def wing_forces(
    origin,
    rot,
    lin_vel,
    ang_vel,
    vel_ref,
    axes_local,
    cp_local,
    mid_local,
    chord,
    area,
    wind,
    params,
    prev_vn,
    has_prev,
    dt,
    torque_ref,
    out,
):
    """Blade-element forces of one wing; writes ``out`` (layout ``OUT_*``), updates ``prev_vn``.

    Parameters
    ----------
    origin, rot : (3,), (9,)
        World position [m] and row-major world-from-local rotation of the wing frame.
    lin_vel, ang_vel, vel_ref : (3,)
        Rigid-body velocity of the wing: linear velocity [m/s] of the point ``vel_ref`` [m]
        and angular velocity [rad/s], world frame (MuJoCo ``cvel`` convention).
    axes_local : (3, 3)
        Rows: span, chord (LE to TE) and normal unit vectors in the wing frame.
    cp_local, mid_local : (N+1, 3)
        Strip centre-of-pressure and mid-chord points in the wing frame [m]; the last row
        is a probe point (the wing's single-element centre of pressure) for logging only.
    chord, area : (N,)
        Strip chord [m] and area [m^2].
    wind : (N+1, 3)
        Wind velocity [m/s] at the strip points and the probe point.
    params : (9,)
        rho [kg/m^3], model id, C_Lmax, C_Dmin, C_Dmax, rotational on (0/1), C_rot (< 0:
        thin-airfoil value), pitch-axis chord fraction x0, added mass on (0/1).
    prev_vn : (N,)
        Plate-normal relative velocity of each strip at the previous step [m/s] (updated).
    has_prev : bool
        Whether ``prev_vn`` holds a previous step; if not, added-mass acceleration is 0.
    dt : float
        Physics step [s] for the added-mass finite difference.
    torque_ref : (3,)
        Point about which the total torque is reported [m].
    """
    rho = params[0]
    model_id = int(params[1])
    cl_max, cd_min, cd_max = params[2], params[3], params[4]
    rot_on = params[5] > 0.5
    c_rot_fixed = params[6]
    x0 = params[7]
    am_on = params[8] > 0.5

    # World axes of the wing.
    s0, s1, s2 = _rotate(rot, axes_local[0])
    c0, c1, c2 = _rotate(rot, axes_local[1])
    n0, n1, n2 = _rotate(rot, axes_local[2])
    omega_s = ang_vel[0] * s0 + ang_vel[1] * s1 + ang_vel[2] * s2

    # Local accumulators (kept in registers; ``out`` is written once at the end).
    lift_x = lift_y = lift_z = drag_x = drag_y = drag_z = 0.0
    rot_x = rot_y = rot_z = am_x = am_y = am_z = 0.0
    tq_x = tq_y = tq_z = 0.0
    r0, r1, r2, r3, r4, r5, r6, r7, r8 = (
        rot[0],
        rot[1],
        rot[2],
        rot[3],
        rot[4],
        rot[5],
        rot[6],
        rot[7],
        rot[8],
    )
    o0, o1, o2 = origin[0], origin[1], origin[2]
    w0, w1, w2 = ang_vel[0], ang_vel[1], ang_vel[2]
    v0, v1, v2 = lin_vel[0], lin_vel[1], lin_vel[2]
    e0, e1, e2 = vel_ref[0], vel_ref[1], vel_ref[2]
    t0, t1, t2 = torque_ref[0], torque_ref[1], torque_ref[2]
    n_strips = chord.size
    for j in range(n_strips + 1):
        # Centre of pressure of the strip, world frame, and its inertial velocity.
        a, b, c = cp_local[j, 0], cp_local[j, 1], cp_local[j, 2]
        px = o0 + r0 * a + r1 * b + r2 * c
        py = o1 + r3 * a + r4 * b + r5 * c
        pz = o2 + r6 * a + r7 * b + r8 * c
        wx, wy, wz = _cross(w0, w1, w2, px - e0, py - e1, pz - e2)
        ux = wind[j, 0] - (v0 + wx)
        uy = wind[j, 1] - (v1 + wy)
        uz = wind[j, 2] - (v2 + wz)
        us = ux * s0 + uy * s1 + uz * s2
        ux -= us * s0
        uy -= us * s1
        uz -= us * s2
        speed = math.sqrt(ux * ux + uy * uy + uz * uz)
        if speed > 1e-12:
            inv = 1.0 / speed
            ux *= inv
            uy *= inv
            uz *= inv
        un = ux * n0 + uy * n1 + uz * n2
        uc = ux * c0 + uy * c1 + uz * c2
        if j == n_strips:  # probe point: angle of attack and airspeed only
            out[OUT_AOA] = math.atan2(abs(un), abs(uc))
            out[OUT_AIRSPEED] = speed
            break

        fx = fy = fz = 0.0
        if speed > 1e-12:
            cl, cd = coefficients_kernel(model_id, abs(un), abs(uc), cl_max, cd_min, cd_max)
            q = 0.5 * rho * speed * speed * area[j]
            # Lift direction: s x u_hat, turned to the pushed side of the plate.
            lx, ly, lz = _cross(s0, s1, s2, ux, uy, uz)
            if (lx * n0 + ly * n1 + lz * n2) * un < 0.0:
                lx, ly, lz = -lx, -ly, -lz
            ql, qd = q * cl, q * cd
            lift_x += ql * lx
            lift_y += ql * ly
            lift_z += ql * lz
            drag_x += qd * ux
            drag_y += qd * uy
            drag_z += qd * uz
            fx = ql * lx + qd * ux
            fy = ql * ly + qd * uy
            fz = ql * lz + qd * uz
            if rot_on:
                flow_from_le = uc >= 0.0
                if c_rot_fixed < 0.0:
                    c_rot = math.pi * (0.75 - (x0 if flow_from_le else 1.0 - x0))
                else:
                    c_rot = c_rot_fixed
                side = _sign(un)
                alpha_dot = -omega_s * side * (1.0 if flow_from_le else -1.0)
                f_rot = c_rot * rho * speed * alpha_dot * chord[j] * area[j] * side
                rot_x += f_rot * n0
                rot_y += f_rot * n1
                rot_z += f_rot * n2
                fx += f_rot * n0
                fy += f_rot * n1
                fz += f_rot * n2
        tx, ty, tz = _cross(px - t0, py - t1, pz - t2, fx, fy, fz)
        tq_x += tx
        tq_y += ty
        tq_z += tz

        # Added mass at mid-chord from the change of the plate-normal relative velocity.
        a, b, c = mid_local[j, 0], mid_local[j, 1], mid_local[j, 2]
        mx = o0 + r0 * a + r1 * b + r2 * c
        my = o1 + r3 * a + r4 * b + r5 * c
        mz = o2 + r6 * a + r7 * b + r8 * c
        wx, wy, wz = _cross(w0, w1, w2, mx - e0, my - e1, mz - e2)
        vn = (v0 + wx - wind[j, 0]) * n0 + (v1 + wy - wind[j, 1]) * n1 + (v2 + wz - wind[j, 2]) * n2
        if am_on and has_prev:
            f_am = -rho * 0.25 * math.pi * chord[j] * area[j] * (vn - prev_vn[j]) / dt
            fx, fy, fz = f_am * n0, f_am * n1, f_am * n2
            am_x += fx
            am_y += fy
            am_z += fz
            tx, ty, tz = _cross(mx - t0, my - t1, mz - t2, fx, fy, fz)
            tq_x += tx
            tq_y += ty
            tq_z += tz
        prev_vn[j] = vn

    out[OUT_LIFT], out[OUT_LIFT + 1], out[OUT_LIFT + 2] = lift_x, lift_y, lift_z
    out[OUT_DRAG], out[OUT_DRAG + 1], out[OUT_DRAG + 2] = drag_x, drag_y, drag_z
    out[OUT_ROT], out[OUT_ROT + 1], out[OUT_ROT + 2] = rot_x, rot_y, rot_z
    out[OUT_ADDED_MASS], out[OUT_ADDED_MASS + 1], out[OUT_ADDED_MASS + 2] = am_x, am_y, am_z
    out[OUT_FORCE] = lift_x + drag_x + rot_x + am_x
    out[OUT_FORCE + 1] = lift_y + drag_y + rot_y + am_y
    out[OUT_FORCE + 2] = lift_z + drag_z + rot_z + am_z
    out[OUT_TORQUE], out[OUT_TORQUE + 1], out[OUT_TORQUE + 2] = tq_x, tq_y, tq_z


@njit(cache=True)
def wing_points(origin, rot, cp_local, out):
    """World positions [m] of the wing-frame points ``cp_local`` (M, 3) into ``out`` (M, 3)."""
    for j in range(cp_local.shape[0]):
        for i in range(3):
            out[j, i] = (
                origin[i]
                + rot[3 * i] * cp_local[j, 0]
                + rot[3 * i + 1] * cp_local[j, 1]
                + rot[3 * i + 2] * cp_local[j, 2]
            )


@njit(cache=True)
def body_drag(vel, wind, rho, frontal_area, drag_coefficient, out):
    """Bluff-body drag (seed eq. 3), ``-0.5 rho S C_D |v_rel| v_rel``, into ``out`` [N].

    ``v_rel = vel - wind`` is the body's velocity relative to the air at its centre of mass.
    """
    vx, vy, vz = vel[0] - wind[0], vel[1] - wind[1], vel[2] - wind[2]
    k = -0.5 * rho * frontal_area * drag_coefficient * math.sqrt(vx * vx + vy * vy + vz * vz)
    out[0] = k * vx
    out[1] = k * vy
    out[2] = k * vz
