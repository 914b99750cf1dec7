"""Quasi-steady blade-element (strip) aerodynamics of one rigid flat wing.

For each strip ``j`` of a wing with world axes span ``s``, chord ``c`` (leading edge to
trailing edge) and normal ``n = s x c``:

* Relative air velocity of the strip: ``u = v_wind(p_j) - v_point(a_j)``, the wind at the
  strip's centre of pressure ``p_j`` minus the full inertial velocity (body translation and
  rotation and flapping) of the strip's point ``a_j`` on the pitch axis. This is the
  corrected form of the seed paper's eqs. (1)-(2) (see ``docs/aerodynamics.md``). The
  velocity is taken on the pitch axis because the pitch rotation's own contribution is the
  rotational-circulation term below, whose thin-airfoil coefficient ``pi (0.75 - x0)``
  assumes exactly that; taking it at the centre of pressure would count it twice.
  Forces act at the centre of pressure.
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
* Added mass (non-circulatory force, potential flow): minus the rate of change of the
  fluid impulse. Each strip is a 2-D flat plate of chord ``c`` (half-chord ``b = c/2``)
  whose added-mass tensor about mid-chord is ``m_a = pi rho b^2 dr`` normal to the plate,
  ``I_a = pi rho b^4 / 8 dr`` in rotation about the span, zero chordwise and no coupling
  (symmetry). Its linear impulse is ``P_j = m_a v_n n``, with ``v_n = (v_mid - w).n`` the
  normal velocity of the mid-chord point relative to the air, and its angular impulse
  about mid-chord is ``H_j = I_a (omega.s) s``. Velocity at mid-chord is that of the pitch
  axis plus ``(1/2 - x0) c (omega.s) n``, so ``P`` and the impulse moment carry the
  ``~c^3`` pitch coupling and, with ``H``, the rotational inertia
  ``I_a + m_a ((1/2 - x0) c)^2`` about the pitch axis (parallel-axis shift). The loads
  (Kirchhoff's equations written in the inertial frame) are

  - force ``F = -dP/dt``, ``P = sum_j P_j``: the translational part ``m_a dv_n/dt n``
    and the part from the normal turning ``m_a v_n dn/dt`` in one derivative;
  - moment about the hinge ``A`` (the wing-frame origin)
    ``M_A = -dL_A/dt - sum_j (v_A - w_j) x P_j``, ``L_A = sum_j (x_j - x_A) x P_j + H_j``;
    the last term is the Munk moment of a plate moving obliquely through the air.

  The derivatives are backward differences of the world-frame ``P`` and ``L_A`` over one
  physics step, so that, summed over a periodic wingbeat of a tethered wing, they
  telescope: the mean added-mass force and hinge moment vanish, as potential flow says
  (``docs/aerodynamics.md``). The earlier form (Sane & Dickinson 2001, JEB 204:2607),
  ``-m_a d/dt[(v_mid - w).n] n`` at mid-chord with no rotational inertia, is kept as
  ``added_mass_model = "normal-only"``: it drops the turning of the normal and has a
  non-zero cycle mean.
* Power: ``-(F . v_A + M_A . omega)`` with the wing's whole aerodynamic force and its
  moment about the hinge, i.e. the rate of work the wing does on the air (inertial frame).
  The loads are held over the step ``[t, t + dt]``, so the velocities are those of its
  middle, extrapolated from this step's and the last (``v + (v - v_prev)/2``; second
  order, where the step-start velocity alone is first order: at dt = 1e-4 s that makes
  the servo power 6-8 % short of the aerodynamic one at hover, docs/aerodynamics.md).

All quantities SI; arrays are float64 and C-contiguous. Rotation matrices map wing-local
vectors to world vectors (MuJoCo ``xmat``).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from fwavsim.aero.coefficients import (
    coefficients_kernel,
    double_angle_form,
    has_double_angle_form,
)

# Layout of the per-wing output vector written by :func:`wing_forces`.
OUT_LIFT = 0  # translational lift, world frame [N] (3)
OUT_DRAG = 3  # translational drag, world frame [N] (3)
OUT_ROT = 6  # rotational-circulation force [N] (3)
OUT_ADDED_MASS = 9  # added-mass force [N] (3)
OUT_FORCE = 12  # total aerodynamic force on the wing [N] (3)
OUT_TORQUE = 15  # total torque about the given reference point [N m] (3)
OUT_AOA = 18  # angle of attack at the probe (centre of pressure) point [rad]
OUT_AIRSPEED = 19  # airspeed normal to the span at the probe point [m/s]
OUT_AM_TORQUE = 20  # added-mass moment about the hinge (wing-frame origin) [N m] (3)
OUT_POWER = 23  # aerodynamic power, the rate of work of the wing on the air [W]
WING_OUT_SIZE = 24

# Added-mass models (``params[8]``).
AM_OFF, AM_IMPULSE, AM_NORMAL_ONLY = 0, 1, 2
ADDED_MASS_MODELS = {"impulse": AM_IMPULSE, "normal-only": AM_NORMAL_ONLY}


def history_size(n_strips: int) -> int:
    """Length of one wing's history of the previous step (``prev`` of :func:`wing_forces`):
    the normal velocity of each strip (``normal-only`` added mass), the world-frame linear
    impulse (3), angular impulse about the hinge (3) and Munk moment (3) (``impulse``),
    then the hinge's velocity (3) and the wing's angular velocity (3) for the power."""
    return n_strips + 15


@njit(cache=True, inline="always")
def _cross(a0, a1, a2, b0, b1, b2):
    return a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0


@njit(cache=True, inline="always")
def _sign(x):
    return 1.0 if x >= 0.0 else -1.0


# The strip loop runs over a strip table: a flat float64 buffer of chunks of CHUNK points,
# each chunk T_ROWS rows of CHUNK values (structure of arrays). A row's stride is a
# compile-time constant and every row lies in the one buffer, so LLVM can prove the loops'
# reads and writes apart and vectorise them (AVX2: 4 points an instruction); with one array
# per quantity it needs a run-time alias check per pair of arrays and declines. The last
# chunk is padded with points of zero area. Rows:
CHUNK = 16
# constants of each point (wing frame): its point on the pitch axis, its centre of pressure,
# its mid-chord point, area, chord, and its added-mass impulse per unit normal velocity
T_AX, T_AY, T_AZ, T_PX, T_PY, T_PZ, T_MX, T_MY, T_MZ, T_AREA, T_CHORD, T_KAM = range(12)
# per step: wind (wing frame), unit relative air velocity normal to the span, its normal and
# chordwise components, airspeed, mid-chord normal velocity, the coefficients
T_G0, T_G1, T_G2, T_UX, T_UY, T_UZ, T_UN, T_UC, T_SPEED, T_VN, T_CL, T_CD = range(12, 24)
# per step, the strip's terms of the wing's sums: lift, drag, rotational force, torque about
# the hinge (each 3), and the impulse m_a v_n with its moments m_a v_n x_mid and m_a v_n w
T_LIFT, T_DRAG, T_ROT, T_TORQUE, T_IMP, T_IMP_X, T_IMP_G = 24, 27, 30, 33, 36, 37, 40
T_ROWS = 43


@njit(cache=True, inline="always")
def _slot(j):
    """Where point ``j``'s values start in a strip table (its row ``r`` at + r CHUNK)."""
    return (j // CHUNK) * T_ROWS * CHUNK + j % CHUNK


@njit(cache=True)
def strip_table_size(n_strips):
    """Length of a wing's strip table for ``n_strips`` strips and the probe point; its
    last entry holds the wing's rotational added inertia ``sum I_a`` [kg m^2]."""
    return -(-(n_strips + 1) // CHUNK) * T_ROWS * CHUNK + 1


@njit(cache=True)
def fill_strip_table(axes_local, cp_local, mid_local, chord, area, rho, table):
    """Write the constant rows of a wing's strip table (see :data:`CHUNK`) and its added
    inertia; the probe point (last row of ``cp_local``) gets zero chord and area."""
    table[:] = 0.0
    c0, c1, c2 = axes_local[1, 0], axes_local[1, 1], axes_local[1, 2]
    am_coeff = -rho * 0.25 * math.pi
    n = chord.size
    inertia_a = 0.0
    for j in range(n + 1):
        t = _slot(j)
        px, py, pz = cp_local[j, 0], cp_local[j, 1], cp_local[j, 2]
        off = px * c0 + py * c1 + pz * c2
        table[t + T_AX * CHUNK] = px - off * c0
        table[t + T_AY * CHUNK] = py - off * c1
        table[t + T_AZ * CHUNK] = pz - off * c2
        table[t + T_PX * CHUNK] = px
        table[t + T_PY * CHUNK] = py
        table[t + T_PZ * CHUNK] = pz
        for i in range(3):
            table[t + (T_MX + i) * CHUNK] = mid_local[j, i]
        if j < n:
            table[t + T_AREA * CHUNK] = area[j]
            table[t + T_CHORD * CHUNK] = chord[j]
            table[t + T_KAM * CHUNK] = -am_coeff * chord[j] * area[j]
            cj = chord[j]
            inertia_a += (math.pi / 128.0) * rho * cj * cj * cj * area[j]
    table[table.size - 1] = inertia_a


# No fast-math: with it, this function compiled inside the simulator's kernel and compiled
# on its own (a direct call, as the tests make) could round differently, and a process that
# had made both gave other last bits (seen in lift, 1e-17) than a fresh one; the step is
# not measurably faster with it (fwavsim bench, 2026-12-13). Without it LLVM neither
# reassociates nor contracts into FMAs, so the vectorised strip loops give the same bits
# as scalar code, on any x86-64.
@njit(cache=True, error_model="numpy")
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
    prev,
    has_prev,
    dt,
    torque_ref,
    out,
):
    """Blade-element loads of one wing; writes ``out`` (layout ``OUT_*``), updates ``prev``.

    Parameters
    ----------
    origin, rot : (3,), (9,)
        World position [m] of the wing frame's origin (the hinge) and the row-major
        world-from-local rotation of the wing frame.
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
        thin-airfoil value), pitch-axis chord fraction x0, added-mass model (``AM_*``).
    prev : (N + 15,)
        History of the previous step (updated; :func:`history_size`).
    has_prev : bool
        Whether ``prev`` holds a previous step; if not, the added-mass loads are 0.
    dt : float
        Physics step [s] for the added-mass differences.
    torque_ref : (3,)
        Point about which the total torque is reported [m].

    This builds the strip table on every call; the simulator keeps one per wing and calls
    :func:`wing_loads`.
    """
    table = np.empty(strip_table_size(chord.size))
    fill_strip_table(axes_local, cp_local, mid_local, chord, area, params[0], table)
    wing_loads(
        origin,
        rot,
        lin_vel,
        ang_vel,
        vel_ref,
        axes_local,
        chord.size,
        table,
        wind,
        params,
        prev,
        has_prev,
        dt,
        torque_ref,
        out,
    )


@njit(cache=True, error_model="numpy")
def wing_loads(
    origin,
    rot,
    lin_vel,
    ang_vel,
    vel_ref,
    axes_local,
    n_strips,
    table,
    wind,
    params,
    prev,
    has_prev,
    dt,
    torque_ref,
    out,
):
    """:func:`wing_forces` over the wing's strip table (:func:`fill_strip_table`, made with
    the same air density) of ``n_strips`` strips; the table's per-step rows are scratch."""
    rho = params[0]
    model_id = int(params[1])
    cl_max, cd_min, cd_max = params[2], params[3], params[4]
    rot_on = params[5] > 0.5
    c_rot_fixed = params[6]
    x0 = params[7]
    am_model = int(params[8])
    inv_dt = 1.0 / dt
    am_coeff = -rho * 0.25 * math.pi
    if c_rot_fixed < 0.0:  # thin-airfoil value, flow meeting the leading or trailing edge
        c_rot_le = math.pi * (0.75 - x0)
        c_rot_te = math.pi * (0.75 - (1.0 - x0))
    else:
        c_rot_le = c_rot_te = c_rot_fixed

    # Work in the wing frame: rotate the body motion in once, the loads out once.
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
    # Velocity of the wing-frame origin, world: v_ref + omega x (origin - ref).
    ox, oy, oz = _cross(
        ang_vel[0],
        ang_vel[1],
        ang_vel[2],
        origin[0] - vel_ref[0],
        origin[1] - vel_ref[1],
        origin[2] - vel_ref[2],
    )
    vwx, vwy, vwz = lin_vel[0] + ox, lin_vel[1] + oy, lin_vel[2] + oz
    # R^T v: local components.
    v0 = r0 * vwx + r3 * vwy + r6 * vwz
    v1 = r1 * vwx + r4 * vwy + r7 * vwz
    v2 = r2 * vwx + r5 * vwy + r8 * vwz
    w0 = r0 * ang_vel[0] + r3 * ang_vel[1] + r6 * ang_vel[2]
    w1 = r1 * ang_vel[0] + r4 * ang_vel[1] + r7 * ang_vel[2]
    w2 = r2 * ang_vel[0] + r5 * ang_vel[1] + r8 * ang_vel[2]
    s0, s1, s2 = axes_local[0, 0], axes_local[0, 1], axes_local[0, 2]
    c0, c1, c2 = axes_local[1, 0], axes_local[1, 1], axes_local[1, 2]
    n0, n1, n2 = axes_local[2, 0], axes_local[2, 1], axes_local[2, 2]
    omega_s = w0 * s0 + w1 * s1 + w2 * s2
    n_points = n_strips + 1
    n_chunks = -(-n_points // CHUNK)
    for j in range(n_points):  # the wind, row by row into the table's rows
        t = _slot(j)
        table[t + T_G0 * CHUNK] = wind[j, 0]
        table[t + T_G1 * CHUNK] = wind[j, 1]
        table[t + T_G2 * CHUNK] = wind[j, 2]

    for k in range(n_chunks):
        b = k * T_ROWS * CHUNK
        for j in range(CHUNK):
            t = b + j
            # Wind in the wing frame.
            gx, gy, gz = table[t + T_G0 * CHUNK], table[t + T_G1 * CHUNK], table[t + T_G2 * CHUNK]
            g0 = r0 * gx + r3 * gy + r6 * gz
            g1 = r1 * gx + r4 * gy + r7 * gz
            g2 = r2 * gx + r5 * gy + r8 * gz
            # Relative air velocity of the strip's point on the pitch axis (the centre of
            # pressure less its chordwise offset): the pitch rotation enters through the
            # rotational term only, as in Sane & Dickinson's quasi-steady model.
            ex, ey, ez = _cross(
                w0,
                w1,
                w2,
                table[t + T_AX * CHUNK],
                table[t + T_AY * CHUNK],
                table[t + T_AZ * CHUNK],
            )
            ux = g0 - (v0 + ex)
            uy = g1 - (v1 + ey)
            uz = g2 - (v2 + ez)
            us = ux * s0 + uy * s1 + uz * s2
            ux -= us * s0
            uy -= us * s1
            uz -= us * s2
            speed = math.sqrt(ux * ux + uy * uy + uz * uz)
            inv = 1.0 / speed if speed > 1e-12 else 1.0
            ux *= inv
            uy *= inv
            uz *= inv
            # Normal velocity of the mid-chord point relative to the air.
            mx, my, mz = table[t + T_MX * CHUNK], table[t + T_MY * CHUNK], table[t + T_MZ * CHUNK]
            ex, ey, ez = _cross(w0, w1, w2, mx, my, mz)
            table[t + T_VN * CHUNK] = (
                (v0 + ex - g0) * n0 + (v1 + ey - g1) * n1 + (v2 + ez - g2) * n2
            )
            table[t + T_G0 * CHUNK] = g0
            table[t + T_G1 * CHUNK] = g1
            table[t + T_G2 * CHUNK] = g2
            table[t + T_UX * CHUNK] = ux
            table[t + T_UY * CHUNK] = uy
            table[t + T_UZ * CHUNK] = uz
            table[t + T_UN * CHUNK] = ux * n0 + uy * n1 + uz * n2
            table[t + T_UC * CHUNK] = ux * c0 + uy * c1 + uz * c2
            table[t + T_SPEED * CHUNK] = speed
        _coefficient_rows(table, b, model_id, cl_max, cd_min, cd_max)
        for j in range(CHUNK):
            t = b + j
            ux, uy, uz = table[t + T_UX * CHUNK], table[t + T_UY * CHUNK], table[t + T_UZ * CHUNK]
            un, uc = table[t + T_UN * CHUNK], table[t + T_UC * CHUNK]
            speed = table[t + T_SPEED * CHUNK]
            area, chord = table[t + T_AREA * CHUNK], table[t + T_CHORD * CHUNK]
            moving = speed > 1e-12
            q = 0.5 * rho * speed * speed * area
            # Lift direction: s x u_hat, turned to the pushed side of the plate.
            lx, ly, lz = _cross(s0, s1, s2, ux, uy, uz)
            turn = -1.0 if (lx * n0 + ly * n1 + lz * n2) * un < 0.0 else 1.0
            lx, ly, lz = turn * lx, turn * ly, turn * lz
            ql = q * table[t + T_CL * CHUNK] if moving else 0.0
            qd = q * table[t + T_CD * CHUNK] if moving else 0.0
            flow_from_le = uc >= 0.0
            side = _sign(un)
            alpha_dot = -omega_s * side * (1.0 if flow_from_le else -1.0)
            c_rot = c_rot_le if flow_from_le else c_rot_te
            f_rot = c_rot * rho * speed * alpha_dot * chord * area * side
            f_rot = f_rot if moving and rot_on else 0.0
            table[t + T_LIFT * CHUNK] = ql * lx
            table[t + (T_LIFT + 1) * CHUNK] = ql * ly
            table[t + (T_LIFT + 2) * CHUNK] = ql * lz
            table[t + T_DRAG * CHUNK] = qd * ux
            table[t + (T_DRAG + 1) * CHUNK] = qd * uy
            table[t + (T_DRAG + 2) * CHUNK] = qd * uz
            table[t + T_ROT * CHUNK] = f_rot * n0
            table[t + (T_ROT + 1) * CHUNK] = f_rot * n1
            table[t + (T_ROT + 2) * CHUNK] = f_rot * n2
            fx = ql * lx + qd * ux if moving else 0.0
            fy = ql * ly + qd * uy if moving else 0.0
            fz = ql * lz + qd * uz if moving else 0.0
            if moving and rot_on:
                fx += f_rot * n0
                fy += f_rot * n1
                fz += f_rot * n2
            tx, ty, tz = _cross(
                table[t + T_PX * CHUNK],
                table[t + T_PY * CHUNK],
                table[t + T_PZ * CHUNK],
                fx,
                fy,
                fz,
            )
            table[t + T_TORQUE * CHUNK] = tx
            table[t + (T_TORQUE + 1) * CHUNK] = ty
            table[t + (T_TORQUE + 2) * CHUNK] = tz
            # This strip's impulse m_a v_n n (summed over the wing, differenced below).
            ma_vn = table[t + T_KAM * CHUNK] * table[t + T_VN * CHUNK]
            table[t + T_IMP * CHUNK] = ma_vn
            table[t + T_IMP_X * CHUNK] = ma_vn * table[t + T_MX * CHUNK]
            table[t + (T_IMP_X + 1) * CHUNK] = ma_vn * table[t + T_MY * CHUNK]
            table[t + (T_IMP_X + 2) * CHUNK] = ma_vn * table[t + T_MZ * CHUNK]
            table[t + T_IMP_G * CHUNK] = ma_vn * table[t + T_G0 * CHUNK]
            table[t + (T_IMP_G + 1) * CHUNK] = ma_vn * table[t + T_G1 * CHUNK]
            table[t + (T_IMP_G + 2) * CHUNK] = ma_vn * table[t + T_G2 * CHUNK]

    # The wing's sums, strip by strip in order (so they round as a plain loop would).
    lift_x = lift_y = lift_z = drag_x = drag_y = drag_z = 0.0
    rot_x = rot_y = rot_z = am_x = am_y = am_z = 0.0
    tq_x = tq_y = tq_z = 0.0
    amt_x = amt_y = amt_z = 0.0  # normal-only added-mass moment about the origin
    # Impulse sums (wing frame): sum m_a v_n, sum m_a v_n x_j, sum m_a v_n w_j.
    imp = 0.0
    imp_x = imp_y = imp_z = 0.0
    imp_gx = imp_gy = imp_gz = 0.0
    for j in range(n_strips):
        t = _slot(j)
        lift_x += table[t + T_LIFT * CHUNK]
        lift_y += table[t + (T_LIFT + 1) * CHUNK]
        lift_z += table[t + (T_LIFT + 2) * CHUNK]
        drag_x += table[t + T_DRAG * CHUNK]
        drag_y += table[t + (T_DRAG + 1) * CHUNK]
        drag_z += table[t + (T_DRAG + 2) * CHUNK]
        rot_x += table[t + T_ROT * CHUNK]
        rot_y += table[t + (T_ROT + 1) * CHUNK]
        rot_z += table[t + (T_ROT + 2) * CHUNK]
        tq_x += table[t + T_TORQUE * CHUNK]
        tq_y += table[t + (T_TORQUE + 1) * CHUNK]
        tq_z += table[t + (T_TORQUE + 2) * CHUNK]
        if am_model == AM_IMPULSE:
            imp += table[t + T_IMP * CHUNK]
            imp_x += table[t + T_IMP_X * CHUNK]
            imp_y += table[t + (T_IMP_X + 1) * CHUNK]
            imp_z += table[t + (T_IMP_X + 2) * CHUNK]
            imp_gx += table[t + T_IMP_G * CHUNK]
            imp_gy += table[t + (T_IMP_G + 1) * CHUNK]
            imp_gz += table[t + (T_IMP_G + 2) * CHUNK]
        elif am_model == AM_NORMAL_ONLY:
            vn = table[t + T_VN * CHUNK]
            if has_prev:
                f_am = (
                    am_coeff
                    * table[t + T_CHORD * CHUNK]
                    * table[t + T_AREA * CHUNK]
                    * (vn - prev[j])
                    * inv_dt
                )
                fx, fy, fz = f_am * n0, f_am * n1, f_am * n2
                am_x += fx
                am_y += fy
                am_z += fz
                tx, ty, tz = _cross(
                    table[t + T_MX * CHUNK],
                    table[t + T_MY * CHUNK],
                    table[t + T_MZ * CHUNK],
                    fx,
                    fy,
                    fz,
                )
                amt_x += tx
                amt_y += ty
                amt_z += tz
            prev[j] = vn
    # The probe point: angle of attack and airspeed only.
    t = _slot(n_strips)
    out[OUT_AOA] = math.atan2(abs(table[t + T_UN * CHUNK]), abs(table[t + T_UC * CHUNK]))
    out[OUT_AIRSPEED] = table[t + T_SPEED * CHUNK]

    # Back to the world frame; torque moved from the origin to ``torque_ref``.
    _store_rotated(out, OUT_LIFT, rot, lift_x, lift_y, lift_z)
    _store_rotated(out, OUT_DRAG, rot, drag_x, drag_y, drag_z)
    _store_rotated(out, OUT_ROT, rot, rot_x, rot_y, rot_z)
    if am_model == AM_IMPULSE:
        _store_rotated(out, OUT_TORQUE, rot, tq_x, tq_y, tq_z)
        inertia_a = table[table.size - 1]
        _impulse_loads(
            out,
            rot,
            prev,
            n_strips,
            has_prev,
            inv_dt,
            imp,
            imp_x,
            imp_y,
            imp_z,
            imp_gx,
            imp_gy,
            imp_gz,
            inertia_a * omega_s,
            v0,
            v1,
            v2,
            s0,
            s1,
            s2,
            n0,
            n1,
            n2,
        )
    else:
        _store_rotated(out, OUT_ADDED_MASS, rot, am_x, am_y, am_z)
        _store_rotated(out, OUT_AM_TORQUE, rot, amt_x, amt_y, amt_z)
        _store_rotated(out, OUT_TORQUE, rot, tq_x + amt_x, tq_y + amt_y, tq_z + amt_z)
    for i in range(3):
        out[OUT_FORCE + i] = (
            out[OUT_LIFT + i] + out[OUT_DRAG + i] + out[OUT_ROT + i] + out[OUT_ADDED_MASS + i]
        )
    # Power of the whole wrench about the hinge, with the hinge's velocity and the angular
    # velocity at the middle of the step (world frame).
    h = n_strips + 9
    vel = (vwx, vwy, vwz, ang_vel[0], ang_vel[1], ang_vel[2])
    power = 0.0
    for i in range(6):
        mid_vel = 1.5 * vel[i] - 0.5 * prev[h + i] if has_prev else vel[i]
        power -= out[OUT_FORCE + i] * mid_vel  # OUT_TORQUE follows OUT_FORCE
        prev[h + i] = vel[i]
    out[OUT_POWER] = power
    dx, dy, dz = _cross(
        origin[0] - torque_ref[0],
        origin[1] - torque_ref[1],
        origin[2] - torque_ref[2],
        out[OUT_FORCE],
        out[OUT_FORCE + 1],
        out[OUT_FORCE + 2],
    )
    out[OUT_TORQUE] += dx
    out[OUT_TORQUE + 1] += dy
    out[OUT_TORQUE + 2] += dz


@njit(cache=True, inline="always")
def _coefficient_rows(table, b, model_id, cl_max, cd_min, cd_max):
    """C_L and C_D rows of the chunk at ``b`` from its |u.n| and |u.c| rows: a vectorised
    loop for the models of the sin 2a / cos 2a form, a loop of calls for the others."""
    if has_double_angle_form(model_id):
        a, b0, k, one_minus = double_angle_form(model_id, cl_max, cd_min, cd_max)
        for j in range(CHUNK):
            t = b + j
            sin_a, cos_a = abs(table[t + T_UN * CHUNK]), abs(table[t + T_UC * CHUNK])
            sin2 = 2.0 * sin_a * cos_a
            cos2 = cos_a * cos_a - sin_a * sin_a
            table[t + T_CL * CHUNK] = a * sin2
            table[t + T_CD * CHUNK] = b0 + k * (1.0 - cos2) if one_minus else b0 - k * cos2
    else:
        for j in range(CHUNK):
            t = b + j
            cl, cd = coefficients_kernel(
                model_id,
                abs(table[t + T_UN * CHUNK]),
                abs(table[t + T_UC * CHUNK]),
                cl_max,
                cd_min,
                cd_max,
            )
            table[t + T_CL * CHUNK] = cl
            table[t + T_CD * CHUNK] = cd


@njit(cache=True, inline="always")
def _impulse_loads(
    out,
    rot,
    prev,
    n,
    has_prev,
    inv_dt,
    imp,
    imp_x,
    imp_y,
    imp_z,
    imp_gx,
    imp_gy,
    imp_gz,
    h,
    v0,
    v1,
    v2,
    s0,
    s1,
    s2,
    n0,
    n1,
    n2,
):
    """Added-mass force and hinge moment from the wing's impulse (see the module
    docstring), added to ``out``'s force and torque; ``prev[n:n+9]`` keeps the world-frame
    linear impulse P, angular impulse L about the hinge and Munk moment K for the next
    step. The differences are centred half a step back, so the Munk moment is taken there
    too, as the mean of this step's and the last.

    ``imp = sum m_a v_n``, ``imp_x.. = sum m_a v_n x_j``, ``imp_g.. = sum m_a v_n w_j``
    (wing frame), ``h = sum I_a (omega.s)``; the velocity of the hinge (v0, v1, v2)."""
    # P = imp n; L_A = (sum m_a v_n x_j) x n + h s; Munk: (sum m_a v_n w_j - imp v_A) x n.
    lx, ly, lz = _cross(imp_x, imp_y, imp_z, n0, n1, n2)
    lx, ly, lz = lx + h * s0, ly + h * s1, lz + h * s2
    kx, ky, kz = _cross(imp_gx - imp * v0, imp_gy - imp * v1, imp_gz - imp * v2, n0, n1, n2)
    pw = _rotated(rot, n0, n1, n2)
    lw = _rotated(rot, lx, ly, lz)
    kw = _rotated(rot, kx, ky, kz)
    for i in range(3):
        p = imp * pw[i]
        if has_prev:
            f = -(p - prev[n + i]) * inv_dt
            m = -(lw[i] - prev[n + 3 + i]) * inv_dt + 0.5 * (kw[i] + prev[n + 6 + i])
        else:
            f = m = 0.0
        out[OUT_ADDED_MASS + i] = f
        out[OUT_AM_TORQUE + i] = m
        out[OUT_TORQUE + i] += m
        prev[n + i] = p
        prev[n + 3 + i] = lw[i]
        prev[n + 6 + i] = kw[i]


@njit(cache=True, inline="always")
def _rotated(rot, x, y, z):
    """R (x, y, z) for the row-major rotation ``rot``."""
    return (
        rot[0] * x + rot[1] * y + rot[2] * z,
        rot[3] * x + rot[4] * y + rot[5] * z,
        rot[6] * x + rot[7] * y + rot[8] * z,
    )


@njit(cache=True, inline="always")
def _store_rotated(out, at, rot, x, y, z):
    """out[at:at+3] = R (x, y, z)."""
    out[at], out[at + 1], out[at + 2] = _rotated(rot, x, y, z)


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
def body_drag(vx, vy, vz, wind, rho, frontal_area, drag_coefficient, out):
    """Bluff-body drag (seed eq. 3), ``-0.5 rho S C_D |v_rel| v_rel``, into ``out`` [N].

    ``v_rel = (vx, vy, vz) - wind`` is the body's velocity [m/s] relative to the air at its
    centre of mass.
    """
    vx, vy, vz = vx - wind[0], vy - wind[1], vz - wind[2]
    k = -0.5 * rho * frontal_area * drag_coefficient * math.sqrt(vx * vx + vy * vy + vz * vz)
    out[0] = k * vx
    out[1] = k * vy
    out[2] = k * vz
