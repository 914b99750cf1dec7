"""The compiled per-step work of the simulator: aerodynamic loads, servo commands from the
reference kinematics, cycle averaging and a divergence check (:func:`pre_step`), and
:func:`advance`, which runs whole physics steps, MuJoCo's included, in compiled code.

Physics only: no I/O. Arrays are MuJoCo ``MjData`` views (world frame) plus the packed
arrays built by :class:`fwavsim.sim.simulator.Simulator`.
"""

from __future__ import annotations

import math
from collections import namedtuple

import numpy as np
from numba import carray, njit, types
from numba.extending import intrinsic

from fwavsim.aero.blade_element import (
    OUT_FORCE,
    OUT_LIFT,
    OUT_TORQUE,
    WING_OUT_SIZE,
    body_drag,
    wing_loads,
    wing_points,
)
from fwavsim.sim.mjcall import call_model_data, read_cycles
from fwavsim.vehicle.kinematics import (
    CMD_FREQUENCY,
    advance_phase,
    filter_commands,
    wing_references,
)
from fwavsim.wind.noise import fractal_curl, fractal_plain

# Channel layout of the per-step output vector (world frame, SI units).
CH_WING = (0, WING_OUT_SIZE)  # per-wing blade-element outputs, see aero.blade_element.OUT_*
CH_BODY_DRAG = 2 * WING_OUT_SIZE  # (3)
CH_AERO_FORCE = CH_BODY_DRAG + 3  # total aerodynamic force on the vehicle (3)
CH_AERO_TORQUE = CH_AERO_FORCE + 3  # total aerodynamic torque about the vehicle CoM (3)
CH_SIGNED_LIFT = CH_AERO_TORQUE + 3  # lift projected on body z, left and right (2)
CH_WIND = CH_SIGNED_LIFT + 2  # wind at left probe, right probe, body (9)
CH_QREF = CH_WIND + 9  # reference joint angles l phi, theta, psi, r phi, theta, psi (6)
CH_WING_TORQUE = CH_QREF + 6  # each wing's aerodynamic torque about the vehicle CoM (2 x 3)
CH_COM = CH_WING_TORQUE + 6  # vehicle centre of mass (3) [m]
CH_JOINT_POWER = CH_COM + 3  # servo power per joint, l phi, theta, psi, r ... (6) [W]
CH_SIZE = CH_JOINT_POWER + 6

# Parameter vector layout.
P_AERO = 0  # 9 entries, see aero.blade_element.wing_forces
P_AERO_ON = 9
P_BODY_DRAG_ON = 10
P_FRONTAL_AREA = 11
P_BODY_CD = 12
P_DT = 13
P_TAU = 14
P_MAX_QVEL = 15
P_KP = 16  # 6
P_KD = 22  # 6
P_MAX_TORQUE = 28  # servo torque limit [N m] (<= 0: none)
P_PITCH_REST = 29  # rest angle of a passive pitch joint [rad] (logged as its reference)
P_SIZE = 30

# Rows of the joint table (int64, (3, 6), joints in the order l phi, theta, psi, r ...).
J_QPOS = 0  # qpos address
J_DOF = 1  # dof address
J_ACTUATOR = 2  # servo actuator id, -1 for a passive joint

# Wingbeat/step state vector layout.
S_PHASE = 0
S_CYCLE_TIME = 1  # time accumulated in the current wingbeat [s]
S_CYCLE_START = 2  # start time of the current wingbeat [s]
S_HAS_PREV = 3  # added-mass history available
S_CYCLE_DONE = 4  # set when a wingbeat completed during the last step (advance clears it)
S_DONE_START = 5  # completed wingbeat: start [s]
S_DONE_END = 6  # completed wingbeat: end [s]
S_DIVERGED = 7  # set when the state is non-finite or exploding
S_TIME = 8  # simulation time of the step start [s], set from the integer tick
S_PREV_RATE = 9  # joint rates at the previous step (6) [rad/s], for the servo power
S_QREF = 15  # reference joint angles of this step (6) [rad], l phi, theta, psi, r ...
S_QDREF = 21  # and their rates (6) [rad/s]
S_SIZE = 27


# Parts of a step timed by the profile (``I_PROFILE = 1``): CPU cycles summed per part in
# the int64 ``prof`` vector of :func:`advance`, whose last entry counts the steps.
PROFILE_PARTS = (
    "mj_step1",
    "wind sampling",
    "wing aerodynamics",
    "body drag, channels, checks",
    "servo references and power",
    "wingbeat averages, command filter",
    "state row",
    "mj_step2",
    "IMU truth",
    "wingbeat row, loop",
)
PR_STEP1, PR_WIND, PR_AERO, PR_BODY, PR_SERVO, PR_CYCLE, PR_RECORD, PR_STEP2, PR_IMU, PR_LOOP = (
    range(len(PROFILE_PARTS))
)
PR_STEPS = len(PROFILE_PARTS)
PR_SIZE = PR_STEPS + 1


@njit(cache=True, inline="always")
def _lap(on, prof, part, t0):
    """With the profile on, add the cycles since ``t0`` to ``prof[part]``; the new mark."""
    if on:
        t1 = read_cycles()
        prof[part] += t1 - t0
        return t1
    return t0


@njit(cache=True)
def strip_points(xpos, xmat, xipos, ids, cp, points):
    """World positions of every strip and probe point of both wings and the body CoM.

    ``points`` rows: left wing (N+1), right wing (N+1), body (1).
    """
    m = cp.shape[1]
    for w in range(2):
        b = ids[1 + w]
        wing_points(xpos[b], xmat[b], cp[w], points[w * m : (w + 1) * m])
    points[2 * m, :] = xipos[ids[0]]


@njit(cache=True)
def pre_step(
    xpos,
    xmat,
    xipos,
    cvel,
    subtree_com,
    qpos,
    qvel,
    ctrl,
    xfrc,
    ids,
    joints,
    axes,
    cp,
    tables,
    wind,
    params,
    shape,
    cmd,
    state,
    prev_am,
    ch,
    cycle,
    prof,
    profiling,
    mark,
):
    """Loads and servo commands for the step starting now; advance wingbeat and filters.

    Call between ``mj_step1`` and ``mj_step2``. ``cmd`` rows: filtered command, its rate,
    target. ``cycle`` rows: running integral of ``ch`` over the current wingbeat, mean of
    the last completed wingbeat. With ``profiling``, the parts' cycles since ``mark`` go
    to ``prof`` (:data:`PROFILE_PARTS`); returns the last mark.
    """
    dt = params[P_DT]
    has_prev = state[S_HAS_PREV] > 0.5
    m = cp.shape[1]
    root = ids[3]
    com = subtree_com[root]
    fus = ids[0]
    for k in range(CH_SIZE):
        ch[k] = 0.0
    for i in range(3):
        ch[CH_COM + i] = com[i]

    # Divergence: any non-finite or exploding generalised velocity.
    for i in range(qvel.size):
        if not (abs(qvel[i]) <= params[P_MAX_QVEL]):
            state[S_DIVERGED] = 1.0
    mark = _lap(profiling, prof, PR_BODY, mark)

    if params[P_AERO_ON] > 0.5:
        for w in range(2):
            b = ids[1 + w]
            out = ch[w * WING_OUT_SIZE : (w + 1) * WING_OUT_SIZE]
            wing_loads(
                xpos[b],
                xmat[b],
                cvel[b, 3:6],
                cvel[b, 0:3],
                com,
                axes[w],
                m - 1,
                tables[w],
                wind[w * m : (w + 1) * m],
                params[P_AERO : P_AERO + 9],
                prev_am[w],
                has_prev,
                dt,
                xipos[b],
                out,
            )
            for i in range(3):
                xfrc[b, i] = out[OUT_FORCE + i]
                xfrc[b, 3 + i] = out[OUT_TORQUE + i]
                ch[CH_AERO_FORCE + i] += out[OUT_FORCE + i]
            # Torque about the vehicle CoM: own torque plus lever arm of the force.
            rx, ry, rz = xipos[b, 0] - com[0], xipos[b, 1] - com[1], xipos[b, 2] - com[2]
            fx, fy, fz = out[OUT_FORCE], out[OUT_FORCE + 1], out[OUT_FORCE + 2]
            wt = CH_WING_TORQUE + 3 * w
            ch[wt] = out[OUT_TORQUE] + ry * fz - rz * fy
            ch[wt + 1] = out[OUT_TORQUE + 1] + rz * fx - rx * fz
            ch[wt + 2] = out[OUT_TORQUE + 2] + rx * fy - ry * fx
            for i in range(3):
                ch[CH_AERO_TORQUE + i] += ch[wt + i]
            ch[CH_SIGNED_LIFT + w] = (
                out[OUT_LIFT] * xmat[fus, 2]
                + out[OUT_LIFT + 1] * xmat[fus, 5]
                + out[OUT_LIFT + 2] * xmat[fus, 8]
            )
    mark = _lap(profiling, prof, PR_AERO, mark)
    if params[P_BODY_DRAG_ON] > 0.5:
        ang = cvel[fus, 0:3]
        rx, ry, rz = xipos[fus, 0] - com[0], xipos[fus, 1] - com[1], xipos[fus, 2] - com[2]
        drag = ch[CH_BODY_DRAG : CH_BODY_DRAG + 3]
        body_drag(
            cvel[fus, 3] + ang[1] * rz - ang[2] * ry,
            cvel[fus, 4] + ang[2] * rx - ang[0] * rz,
            cvel[fus, 5] + ang[0] * ry - ang[1] * rx,
            wind[2 * m],
            params[0],
            params[P_FRONTAL_AREA],
            params[P_BODY_CD],
            drag,
        )
        for i in range(3):
            xfrc[fus, i] = drag[i]
            xfrc[fus, 3 + i] = 0.0
            ch[CH_AERO_FORCE + i] += drag[i]
        ch[CH_AERO_TORQUE] += ry * drag[2] - rz * drag[1]
        ch[CH_AERO_TORQUE + 1] += rz * drag[0] - rx * drag[2]
        ch[CH_AERO_TORQUE + 2] += rx * drag[1] - ry * drag[0]
    for i in range(3):
        ch[CH_WIND + i] = wind[m - 1, i]
        ch[CH_WIND + 3 + i] = wind[2 * m - 1, i]
        ch[CH_WIND + 6 + i] = wind[2 * m, i]
    mark = _lap(profiling, prof, PR_BODY, mark)

    # Servo commands from the reference kinematics at the step start, and each servo's
    # power: its torque as MuJoCo will apply it (ctrl - kp q - kd qdot, within the limit)
    # times the joint rate at the middle of the step (extrapolated, as the wings' power).
    q = state[S_QREF : S_QREF + 6]
    qd = state[S_QDREF : S_QDREF + 6]
    wing_references(state[S_PHASE], cmd[0], cmd[1], shape, q, qd)
    max_torque = params[P_MAX_TORQUE]
    for j in range(6):
        a = joints[J_ACTUATOR, j]
        rate = qvel[joints[J_DOF, j]]
        mid_rate = 1.5 * rate - 0.5 * state[S_PREV_RATE + j] if has_prev else rate
        state[S_PREV_RATE + j] = rate
        if a < 0:  # passive joint: no servo
            ch[CH_QREF + j] = params[P_PITCH_REST]
            continue
        kp, kd = params[P_KP + j], params[P_KD + j]
        ctrl[a] = kp * q[j] + kd * qd[j]
        ch[CH_QREF + j] = q[j]
        tau = ctrl[a] - kp * qpos[joints[J_QPOS, j]] - kd * rate
        if max_torque > 0.0:
            tau = min(max(tau, -max_torque), max_torque)
        ch[CH_JOINT_POWER + j] = tau * mid_rate
    mark = _lap(profiling, prof, PR_SERVO, mark)

    # Wingbeat cycle averages: the loads computed now act over [t, t + dt].
    frequency = cmd[0, CMD_FREQUENCY]
    new_phase, wrapped = advance_phase(state[S_PHASE], frequency, dt)
    if wrapped:
        overshoot = new_phase / (2.0 * math.pi * frequency)
        before = dt - overshoot
        total = state[S_CYCLE_TIME] + before
        for k in range(CH_SIZE):
            cycle[1, k] = (cycle[0, k] + ch[k] * before) / total
            cycle[0, k] = ch[k] * overshoot
        state[S_DONE_START] = state[S_CYCLE_START]
        state[S_DONE_END] = state[S_TIME] + before
        state[S_CYCLE_START] = state[S_TIME] + before
        state[S_CYCLE_TIME] = overshoot
        state[S_CYCLE_DONE] = 1.0
    else:
        for k in range(CH_SIZE):
            cycle[0, k] += ch[k] * dt
        state[S_CYCLE_TIME] += dt
    state[S_PHASE] = new_phase
    filter_commands(cmd[0], cmd[1], cmd[2], dt, params[P_TAU])
    state[S_HAS_PREV] = 1.0
    return _lap(profiling, prof, PR_CYCLE, mark)


# Integer argument vector of :func:`advance`.
I_STEPS = 0  # physics steps to run
I_TICK0 = 1  # tick of the first step
I_RECORD_EVERY = 2  # record a state row when tick % this == 0 (0: never)
I_REC_START = 3  # first free row of the state buffer
I_CYC_START = 4  # first free row of the cycle buffer
I_SKIP_STEP1 = 5  # 1: the caller already ran mj_step1 for the first step (and set the wind)
I_FREE_BASE = 6  # 1: the fuselage has a free joint at qpos[0:7]
I_DT_US = 7  # physics step in whole microseconds
I_WIND_KIND = 8  # 0: the wind array as given; 1: fractal noise here; 2: uniform series;
# 3: fractal noise here plus the uniform series
I_WIND_CP = 9  # sampling: 0 every strip, 1 once per wing (CP probe), 2 root/CP/tip quadratic
I_IMU = 10  # 1: accumulate the IMU truth (imu_accumulate) every step
I_PROFILE = 11  # 1: time the parts of each step into ``prof`` (PROFILE_PARTS)
I_SIZE = 12

# IMU truth state (:func:`imu_start`, :func:`imu_accumulate`): sums over the steps since
# the last read, and the IMU frame's kinematics at the start of the coming step.
IMU_SUM = 0  # 6: specific force [m/s^2], angular rate [rad/s], IMU frame
IMU_COUNT = 6
IMU_LAST = 7  # 6: the last step's values
IMU_V = 13  # 3: velocity of the IMU point, world [m/s]
IMU_R = 16  # 9: IMU-to-world rotation, row-major
IMU_W = 25  # 3: angular rate in the IMU frame [rad/s]
# IMU configuration vector: mount in the fuselage frame, gravity.
IMUC_POS = 0  # 3: position in the fuselage frame [m]
IMUC_ROT = 3  # 9: IMU-to-fuselage rotation, row-major
IMUC_GRAVITY = 12  # 3: gravity, world [m/s^2]
IMUC_SIZE = 15

# Fractal-wind parameter vector (with I_WIND_KIND = 1).
W_GAIN = 0
W_MEAN = 1  # 3
W_CURL = 4
W_SIZE = 5


IMU_PREV = 28  # 15: scratch, the previous V, R and W
IMU_SIZE = IMU_PREV + 15


@njit(cache=True, inline="always")
def _imu_kinematics(qpos, qvel, xmat, fus, free, cfg, imu):
    """The IMU frame's velocity, rotation and rate now into ``imu[IMU_V:IMU_PREV]`` (from
    qpos and qvel, valid right after ``mj_step2``; a fixed base does not move). No heap
    allocation: this runs every step."""
    if free:
        qw, qx, qy, qz = qpos[3], qpos[4], qpos[5], qpos[6]
        n = 1.0 / math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
        qw, qx, qy, qz = qw * n, qx * n, qy * n, qz * n
        r00, r01, r02 = (
            1 - 2 * (qy * qy + qz * qz),
            2 * (qx * qy - qw * qz),
            2 * (qx * qz + qw * qy),
        )
        r10, r11, r12 = (
            2 * (qx * qy + qw * qz),
            1 - 2 * (qx * qx + qz * qz),
            2 * (qy * qz - qw * qx),
        )
        r20, r21, r22 = (
            2 * (qx * qz - qw * qy),
            2 * (qy * qz + qw * qx),
            1 - 2 * (qx * qx + qy * qy),
        )
        w0, w1, w2 = qvel[3], qvel[4], qvel[5]  # body frame
        px, py, pz = cfg[IMUC_POS], cfg[IMUC_POS + 1], cfg[IMUC_POS + 2]
        # v_imu = v_origin + R (w x p), the free joint's linear velocity being the origin's.
        c0, c1, c2 = w1 * pz - w2 * py, w2 * px - w0 * pz, w0 * py - w1 * px
        imu[IMU_V] = qvel[0] + r00 * c0 + r01 * c1 + r02 * c2
        imu[IMU_V + 1] = qvel[1] + r10 * c0 + r11 * c1 + r12 * c2
        imu[IMU_V + 2] = qvel[2] + r20 * c0 + r21 * c1 + r22 * c2
    else:
        r00, r01, r02 = xmat[fus, 0], xmat[fus, 1], xmat[fus, 2]
        r10, r11, r12 = xmat[fus, 3], xmat[fus, 4], xmat[fus, 5]
        r20, r21, r22 = xmat[fus, 6], xmat[fus, 7], xmat[fus, 8]
        w0 = w1 = w2 = 0.0
        imu[IMU_V] = imu[IMU_V + 1] = imu[IMU_V + 2] = 0.0
    for j in range(3):  # R_imu = R_fuselage R_mount
        a, b, c = cfg[IMUC_ROT + j], cfg[IMUC_ROT + 3 + j], cfg[IMUC_ROT + 6 + j]
        imu[IMU_R + j] = r00 * a + r01 * b + r02 * c
        imu[IMU_R + 3 + j] = r10 * a + r11 * b + r12 * c
        imu[IMU_R + 6 + j] = r20 * a + r21 * b + r22 * c
        imu[IMU_W + j] = a * w0 + b * w1 + c * w2


@njit(cache=True)
def imu_start(qpos, qvel, xmat, fus, free, cfg, imu):
    """Start the IMU truth at the present state (after a reset): empty window."""
    for i in range(IMU_V):
        imu[i] = 0.0
    _imu_kinematics(qpos, qvel, xmat, fus, free, cfg, imu)


@njit(cache=True)
def imu_accumulate(qpos, qvel, xmat, fus, free, cfg, dt, imu):
    """Add the step just integrated to the IMU window (call right after ``mj_step2``).

    Specific force of the step: ``R0^T ((v1 - v0) / dt - g)`` in the IMU frame, with the
    IMU point's velocities before and after the step as the integrator left them, so the
    window mean is exactly the delta-velocity over the window divided by its length (an
    accelerometer model from MuJoCo's explicit ``qacc`` would not match the implicit
    integrator's velocity change where the servos' damping acts). Rate: the IMU-frame
    angular velocity at the step's start.
    """
    for i in range(15):
        imu[IMU_PREV + i] = imu[IMU_V + i]
    _imu_kinematics(qpos, qvel, xmat, fus, free, cfg, imu)
    ax = (imu[IMU_V] - imu[IMU_PREV]) / dt - cfg[IMUC_GRAVITY]
    ay = (imu[IMU_V + 1] - imu[IMU_PREV + 1]) / dt - cfg[IMUC_GRAVITY + 1]
    az = (imu[IMU_V + 2] - imu[IMU_PREV + 2]) / dt - cfg[IMUC_GRAVITY + 2]
    r0 = IMU_PREV + 3
    for i in range(3):
        f = imu[r0 + i] * ax + imu[r0 + 3 + i] * ay + imu[r0 + 6 + i] * az
        w = imu[IMU_PREV + 12 + i]
        imu[IMU_SUM + i] += f
        imu[IMU_LAST + i] = f
        imu[IMU_SUM + 3 + i] += w
        imu[IMU_LAST + 3 + i] = w
    imu[IMU_COUNT] += 1.0


@njit(cache=True)
def _fill_state_row(row, phase, qpos, qvel, xpos, xquat, fus, free, joints, ch, channels):
    if free:
        for i in range(7):
            row[i] = qpos[i]
        for i in range(6):
            row[7 + i] = qvel[i]
    else:
        for i in range(3):
            row[i] = xpos[fus, i]
        for i in range(4):
            row[3 + i] = xquat[fus, i]
        for i in range(6):
            row[7 + i] = 0.0
    two_pi = 2.0 * math.pi
    for i in range(6):
        row[13 + i] = (qpos[joints[J_QPOS, i]] + math.pi) % two_pi - math.pi
        row[19 + i] = qvel[joints[J_DOF, i]]
    row[25] = phase
    for i in range(channels.size):
        row[26 + i] = ch[channels[i]]


@njit(cache=True)
def spread_wind(wind, cp, axes, mode):
    """Fill the rows that ``mode`` did not sample: 1 (once per wing) copies the wing's probe
    row to its strips; 2 interpolates the strips quadratically in radius through the
    wing's first strip, its probe (radius R r2_hat) and its last strip."""
    m = cp.shape[1]
    for w in range(2):
        o = w * m
        if mode == 1:
            for j in range(m - 1):
                for i in range(3):
                    wind[o + j, i] = wind[o + m - 1, i]
        elif mode == 2:
            # Quadratic in radius through the first strip, the probe and the last strip.
            s0, s1, s2 = axes[w, 0, 0], axes[w, 0, 1], axes[w, 0, 2]
            ra = cp[w, 0, 0] * s0 + cp[w, 0, 1] * s1 + cp[w, 0, 2] * s2
            rb = cp[w, m - 1, 0] * s0 + cp[w, m - 1, 1] * s1 + cp[w, m - 1, 2] * s2
            rc = cp[w, m - 2, 0] * s0 + cp[w, m - 2, 1] * s1 + cp[w, m - 2, 2] * s2
            for j in range(1, m - 2):
                r = cp[w, j, 0] * s0 + cp[w, j, 1] * s1 + cp[w, j, 2] * s2
                la = (r - rb) * (r - rc) / ((ra - rb) * (ra - rc))
                lb = (r - ra) * (r - rc) / ((rb - ra) * (rb - rc))
                lc = (r - ra) * (r - rb) / ((rc - ra) * (rc - rb))
                for i in range(3):
                    wind[o + j, i] = (
                        la * wind[o, i] + lb * wind[o + m - 1, i] + lc * wind[o + m - 2, i]
                    )


@njit(cache=True)
def sampled_rows(m, mode, j):
    """Whether sample-point row ``j`` is sampled in ``mode`` (see :func:`spread_wind`)."""
    if j == 2 * m or mode == 0:
        return True
    k = j % m
    if mode == 1:
        return k == m - 1
    return k == 0 or k == m - 2 or k == m - 1


@njit(cache=True)
def _sample_fractal(
    points, t, perm, grad, scales, amps, drift, offsets, wpar, wind, cp, axes, mode
):
    """Fractal wind at the sample points of ``mode`` into ``wind``, the rest spread."""
    m = cp.shape[1]
    gain = wpar[W_GAIN]
    curl = wpar[W_CURL] > 0.5
    for j in range(points.shape[0]):
        if not sampled_rows(m, mode, j):
            continue
        # The form is chosen per point, not inside the octave loop (40 % slower there).
        if curl:
            vx, vy, vz = fractal_curl(
                points[j, 0], points[j, 1], points[j, 2], t, perm, scales, amps, drift, offsets
            )
        else:
            vx, vy, vz = fractal_plain(
                points[j, 0],
                points[j, 1],
                points[j, 2],
                t,
                perm,
                grad,
                scales,
                amps,
                drift,
                offsets,
            )
        wind[j, 0] = wpar[W_MEAN] + gain * vx
        wind[j, 1] = wpar[W_MEAN + 1] + gain * vy
        wind[j, 2] = wpar[W_MEAN + 2] + gain * vz
    spread_wind(wind, cp, axes, mode)


# The arrays of :func:`advance` that live as long as their simulator, passed as one table
# of addresses and shapes (:func:`address_table`) instead of one argument each: numba
# unboxes every array argument (a MemInfo made and freed, ~150 ns), which for these 36 was
# 5-6 us a call, 0.3 us a step at one call per 500 Hz control period. Name, dtype, ndim.
ADVANCE_ARRAYS = (
    ("xpos", "f8", 2),
    ("xmat", "f8", 2),
    ("xipos", "f8", 2),
    ("xquat", "f8", 2),
    ("cvel", "f8", 2),
    ("subtree_com", "f8", 2),
    ("qpos", "f8", 1),
    ("qvel", "f8", 1),
    ("ctrl", "f8", 1),
    ("xfrc", "f8", 2),
    ("ids", "i8", 1),
    ("joints", "i8", 2),
    ("axes", "f8", 3),
    ("cp", "f8", 3),
    ("tables", "f8", 2),
    ("wind", "f8", 2),
    ("params", "f8", 1),
    ("shape", "f8", 1),
    ("cmd", "f8", 2),
    ("state", "f8", 1),
    ("prev_am", "f8", 2),
    ("ch", "f8", 1),
    ("cycle", "f8", 2),
    ("state_channels", "i8", 1),
    ("cycle_channels", "i8", 1),
    ("wpoints", "f8", 2),
    ("wperm", "u1", 2),
    ("wgrad", "f8", 3),
    ("wscales", "f8", 1),
    ("wamps", "f8", 1),
    ("wdrift", "f8", 2),
    ("woffsets", "f8", 2),
    ("wpar", "f8", 1),
    ("imu_cfg", "f8", 1),
    ("imu", "f8", 1),
    ("prof", "i8", 1),
)
# Entry numbers by name (a namedtuple, which compiled code reads as constants).
A = namedtuple("AdvanceArrays", [name for name, _, _ in ADVANCE_ARRAYS])(
    *range(len(ADVANCE_ARRAYS))
)


def address_table(arrays: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """(addresses, shapes) of :data:`ADVANCE_ARRAYS` for :func:`advance`. The caller keeps
    every array alive and in place (never rebinds or resizes one) while it calls
    :func:`advance` with the table; each must be C-contiguous with the declared type."""
    addr = np.zeros(len(ADVANCE_ARRAYS), dtype=np.int64)
    dims = np.zeros((len(ADVANCE_ARRAYS), 3), dtype=np.int64)
    for i, (name, dtype, ndim) in enumerate(ADVANCE_ARRAYS):
        a = arrays[name]
        if a.dtype != np.dtype(dtype) or a.ndim != ndim or not a.flags.c_contiguous:
            raise ValueError(
                f"advance array {name}: need a C-contiguous {dtype} array of "
                f"{ndim} dimensions, got {a.dtype} {a.shape}"
            )
        addr[i] = a.ctypes.data
        dims[i, :ndim] = a.shape
    return addr, dims


def _pointer_intrinsic(element):
    @intrinsic
    def to_pointer(typingctx, address):
        target = types.CPointer(element)

        def codegen(context, builder, signature, args):
            return builder.inttoptr(args[0], context.get_value_type(target))

        return target(types.int64), codegen

    return to_pointer


_f8_ptr = _pointer_intrinsic(types.float64)
_i8_ptr = _pointer_intrinsic(types.int64)
_u1_ptr = _pointer_intrinsic(types.uint8)


# Views of entry ``i`` of an address table, by element type and dimensions.
@njit(cache=True, inline="always")
def _f1(addr, dims, i):
    return carray(_f8_ptr(addr[i]), (dims[i, 0],))


@njit(cache=True, inline="always")
def _f2(addr, dims, i):
    return carray(_f8_ptr(addr[i]), (dims[i, 0], dims[i, 1]))


@njit(cache=True, inline="always")
def _f3(addr, dims, i):
    return carray(_f8_ptr(addr[i]), (dims[i, 0], dims[i, 1], dims[i, 2]))


@njit(cache=True, inline="always")
def _i1(addr, dims, i):
    return carray(_i8_ptr(addr[i]), (dims[i, 0],))


@njit(cache=True, inline="always")
def _i2(addr, dims, i):
    return carray(_i8_ptr(addr[i]), (dims[i, 0], dims[i, 1]))


@njit(cache=True, inline="always")
def _u2(addr, dims, i):
    return carray(_u1_ptr(addr[i]), (dims[i, 0], dims[i, 1]))


# nogil: the loop touches only its own arrays and MuJoCo's C API, so simulators on
# other threads (fwavsim.envs.vector) step while this one does.
@njit(cache=True, nogil=True)
def advance(
    fn_step1,
    fn_step2,
    model_ptr,
    data_ptr,
    iargs,
    iout,
    addr,
    dims,
    rec_t,
    rec_rows,
    cyc_t,
    cyc_rows,
    wseries,
):
    """Run ``iargs[I_STEPS]`` whole physics steps without returning to Python:
    ``mj_step1`` -> fractal wind (``I_WIND_KIND = 1``) -> :func:`pre_step` -> optional state
    row -> ``mj_step2`` -> IMU truth (``I_IMU = 1``, :func:`imu_accumulate`); completed
    wingbeats go to the cycle buffer (without one they are not kept). With
    ``I_PROFILE = 1`` each part's CPU cycles are added to ``prof`` (:data:`PROFILE_PARTS`).

    Stops early after a step that flagged divergence, and before a step whose state row
    or wingbeat would not fit its buffer (nothing is dropped: the caller flushes and calls
    again). ``iout`` receives the number of steps run and the next free state-row and
    cycle-row indices.
    """
    xpos, xmat, xipos = _f2(addr, dims, A.xpos), _f2(addr, dims, A.xmat), _f2(addr, dims, A.xipos)
    xquat, cvel = _f2(addr, dims, A.xquat), _f2(addr, dims, A.cvel)
    subtree_com = _f2(addr, dims, A.subtree_com)
    qpos, qvel, ctrl = _f1(addr, dims, A.qpos), _f1(addr, dims, A.qvel), _f1(addr, dims, A.ctrl)
    xfrc, ids, joints = _f2(addr, dims, A.xfrc), _i1(addr, dims, A.ids), _i2(addr, dims, A.joints)
    axes, cp, tables = _f3(addr, dims, A.axes), _f3(addr, dims, A.cp), _f2(addr, dims, A.tables)
    wind, params, shape = (
        _f2(addr, dims, A.wind),
        _f1(addr, dims, A.params),
        _f1(addr, dims, A.shape),
    )
    cmd, state, prev_am = (
        _f2(addr, dims, A.cmd),
        _f1(addr, dims, A.state),
        _f2(addr, dims, A.prev_am),
    )
    ch, cycle = _f1(addr, dims, A.ch), _f2(addr, dims, A.cycle)
    state_channels = _i1(addr, dims, A.state_channels)
    cycle_channels = _i1(addr, dims, A.cycle_channels)
    wpoints, wperm, wgrad = (
        _f2(addr, dims, A.wpoints),
        _u2(addr, dims, A.wperm),
        _f3(addr, dims, A.wgrad),
    )
    wscales, wamps = _f1(addr, dims, A.wscales), _f1(addr, dims, A.wamps)
    wdrift, woffsets = _f2(addr, dims, A.wdrift), _f2(addr, dims, A.woffsets)
    wpar, imu_cfg, imu = _f1(addr, dims, A.wpar), _f1(addr, dims, A.imu_cfg), _f1(addr, dims, A.imu)
    prof = _i1(addr, dims, A.prof)
    dt = params[P_DT]
    dt_us = iargs[I_DT_US]
    tick = iargs[I_TICK0]
    every = iargs[I_RECORD_EVERY]
    r = iargs[I_REC_START]
    c = iargs[I_CYC_START]
    fus = ids[0]
    free = iargs[I_FREE_BASE] == 1
    on = iargs[I_PROFILE] == 1
    mark = read_cycles() if on else 0
    done = 0
    for k in range(iargs[I_STEPS]):
        if every > 0 and tick % every == 0 and r >= rec_t.size:
            break
        if cyc_t.size > 0 and c >= cyc_t.size:
            break
        if k > 0 or iargs[I_SKIP_STEP1] == 0:
            call_model_data(fn_step1, model_ptr, data_ptr)
        mark = _lap(on, prof, PR_STEP1, mark)
        kind = iargs[I_WIND_KIND]
        if kind == 1 or kind == 3:
            strip_points(xpos, xmat, xipos, ids, cp, wpoints)
            _sample_fractal(
                wpoints,
                tick * dt,
                wperm,
                wgrad,
                wscales,
                wamps,
                wdrift,
                woffsets,
                wpar,
                wind,
                cp,
                axes,
                iargs[I_WIND_CP],
            )
            if kind == 3:  # plus spatially uniform fields, sampled ahead in time
                for j in range(wind.shape[0]):
                    for i in range(3):
                        wind[j, i] += wseries[k, i]
        elif kind == 2:  # spatially uniform field, sampled ahead in time
            for j in range(wind.shape[0]):
                for i in range(3):
                    wind[j, i] = wseries[k, i]
        state[S_TIME] = tick * dt
        phase = state[S_PHASE]
        mark = _lap(on, prof, PR_WIND, mark)
        mark = pre_step(
            xpos,
            xmat,
            xipos,
            cvel,
            subtree_com,
            qpos,
            qvel,
            ctrl,
            xfrc,
            ids,
            joints,
            axes,
            cp,
            tables,
            wind,
            params,
            shape,
            cmd,
            state,
            prev_am,
            ch,
            cycle,
            prof,
            on,
            mark,
        )
        if every > 0 and tick % every == 0:
            rec_t[r] = tick * dt_us
            _fill_state_row(
                rec_rows[r],
                phase,
                qpos,
                qvel,
                xpos,
                xquat,
                fus,
                free,
                joints,
                ch,
                state_channels,
            )
            r += 1
        mark = _lap(on, prof, PR_RECORD, mark)
        call_model_data(fn_step2, model_ptr, data_ptr)
        mark = _lap(on, prof, PR_STEP2, mark)
        if iargs[I_IMU] == 1:
            imu_accumulate(qpos, qvel, xmat, fus, free, imu_cfg, dt, imu)
        mark = _lap(on, prof, PR_IMU, mark)
        tick += 1
        done += 1
        if state[S_CYCLE_DONE] > 0.5 and cyc_t.size == 0:
            state[S_CYCLE_DONE] = 0.0  # no buffer: the wingbeat is not kept
        elif state[S_CYCLE_DONE] > 0.5:
            cyc_t[c] = np.int64(np.rint(state[S_DONE_START] * 1e6))
            cyc_rows[c, 0] = np.rint(state[S_DONE_END] * 1e6)
            cyc_rows[c, 1] = cmd[0, CMD_FREQUENCY]
            for i in range(cycle_channels.size):
                cyc_rows[c, 2 + i] = cycle[1, cycle_channels[i]]
            c += 1
            state[S_CYCLE_DONE] = 0.0
        mark = _lap(on, prof, PR_LOOP, mark)
        if on:
            prof[PR_STEPS] += 1
        if state[S_DIVERGED] > 0.5:
            break
    iout[0] = done
    iout[1] = r
    iout[2] = c
