"""Build the MuJoCo model of a flapping-wing vehicle with MjSpec.

Bodies: ``fuselage`` (a free joint, or welded to the world for tethered studies) and two
wings, ``wing_left`` and ``wing_right``, each attached at its base by three hinges applied
in order: stroke ``phi``, elevation ``theta``, pitch ``psi`` (MuJoCo composes the joints
of a body in order, so this is the Euler sequence stroke -> elevation -> pitch). A wing with
a root link (``wing.root_link_mass_kg > 0``, e.g. a leading-edge spar and its mount) hangs
from a body ``wing_<side>_root`` at the same point, which carries that mass and the stroke
and elevation hinges; the wing body below it keeps the pitch hinge (the same sequence).

Wing frame (origin at the wing base, on the pitch axis; equal to the body frame when all
joint angles are 0): span ``s`` = +y (left) / -y (right), chord ``c`` (leading to trailing
edge) = -z, normal ``n = s x c``. Joint axes: left stroke -z, elevation +x, pitch +y;
right stroke +z, elevation -x, pitch +y: the mirror image, so equal angles give
mirror-symmetric motion (conventions in :mod:`fwavsim.vehicle.kinematics`).

Each driven joint has a servo actuator, a general actuator with
``force = ctrl - kp q - kd qdot``; the simulator sets ``ctrl = kp q_ref + kd qdot_ref``, a PD
servo with rate feed-forward. Gains come from the joint's own inertia
(``kp = I w^2, kd = 2 zeta I w``). A passive pitch joint (``joints.pitch = "passive"``) has
no actuator: MuJoCo's joint spring (``stiffness``, ``springref``) and ``damping`` act on
it, and its range is the stops, enforced as a limit constraint whose ``solreflimit`` time
constant is ``joints.pitch_stop_time_constant_s``.

MuJoCo's default arena (14 MiB) is about 1000 times the peak use measured here with the
vehicle flapping on the ground (6-14 KiB, 1-4 contacts), which matters because arena
overflows cannot be caught in the compiled step loop (:mod:`fwavsim.sim.mjcall`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from fwavsim.aero.planform import Planform, StripSet, wing_planform
from fwavsim.config.schema import VehicleConfig
from fwavsim.world.build import SCENE_CONTYPE, SCENE_GROUP, SceneModel, add_scene, has_lights

WING_SIDES = ("left", "right")
JOINT_KINDS = ("stroke", "elevation", "pitch")
# Each wing's hinge axes (stroke, elevation, pitch) in the frame the previous joints leave,
# and the span and chord directions of the wing in its own frame (viewers reuse them).
JOINT_AXES = {
    "left": ((0.0, 0.0, -1.0), (1.0, 0.0, 0.0), (0.0, 1.0, 0.0)),
    "right": ((0.0, 0.0, 1.0), (-1.0, 0.0, 0.0), (0.0, 1.0, 0.0)),
}
SPAN_AXIS = {"left": np.array([0.0, 1.0, 0.0]), "right": np.array([0.0, -1.0, 0.0])}
CHORD_AXIS = np.array([0.0, 0.0, -1.0])
_INERTIA_STRIPS = 400
_VISUAL_STRIPS = 12


@dataclass
class WingGeometry:
    """Wing-frame geometry of one wing for the aerodynamic kernel (SI units).

    ``axes``: rows span, chord, normal. ``cp`` / ``mid``: (N+1, 3) strip centre-of-pressure
    and mid-chord points, last row the probe point at the single-element centre of
    pressure (radius R r2_hat). ``chord``, ``area``: (N,).
    """

    axes: np.ndarray
    cp: np.ndarray
    mid: np.ndarray
    chord: np.ndarray
    area: np.ndarray


@dataclass
class VehicleModel:
    """A compiled vehicle: the MuJoCo model and everything the simulator needs about it."""

    config: VehicleConfig
    model: mujoco.MjModel
    planform: Planform
    strips: StripSet
    wings: dict[str, WingGeometry]
    fixed_base: bool
    body_fuselage: int
    body_wing: dict[str, int]
    joint_qpos: np.ndarray  # (6,) qpos addresses: left phi, theta, psi, right phi, theta, psi
    joint_dof: np.ndarray  # (6,) dof addresses, same order
    joint_actuator: np.ndarray  # (6,) actuator ids, same order; -1: a passive joint
    joint_inertia: np.ndarray  # (6,) joint-space inertia at the rest pose [kg m^2]
    kp: np.ndarray  # (6,) servo stiffness [N m/rad]
    kd: np.ndarray  # (6,) servo damping [N m s/rad]
    scene: SceneModel | None = None  # the scene's registry in this model
    spec: mujoco.MjSpec | None = None  # what was compiled (``spec.to_xml()``: MJCF)


def _wing_geometry(cfg: VehicleConfig, side: str, planform: Planform, strips: StripSet):
    w = cfg.wing
    span = SPAN_AXIS[side]
    x0 = w.pitch_axis_chord_fraction
    r_probe = w.length_m * planform.r_hat_moment(2)
    chord_probe = float(planform.chord(np.array(r_probe)))
    radii = np.append(strips.r, r_probe)
    chords = np.append(strips.chord, chord_probe)
    cp = radii[:, None] * span + ((cfg.cp_chord_fraction - x0) * chords)[:, None] * CHORD_AXIS
    mid = radii[:, None] * span + ((0.5 - x0) * chords)[:, None] * CHORD_AXIS
    axes = np.array([span, CHORD_AXIS, np.cross(span, CHORD_AXIS)])
    return WingGeometry(
        axes=np.ascontiguousarray(axes),
        cp=np.ascontiguousarray(cp),
        mid=np.ascontiguousarray(mid),
        chord=np.ascontiguousarray(strips.chord),
        area=np.ascontiguousarray(strips.area),
    )


def wing_inertia(cfg: VehicleConfig, side: str, planform: Planform):
    """Mass [kg], centre of mass [m] and inertia about it (6-vector, MuJoCo ``fullinertia``
    order) of a wing of uniform areal density, in its wing frame."""
    w = cfg.wing
    fine = planform.strips(_INERTIA_STRIPS)
    span = SPAN_AXIS[side]
    x0 = w.pitch_axis_chord_fraction
    masses = w.mass_kg * fine.area / fine.area.sum()
    centres = fine.r[:, None] * span + ((0.5 - x0) * fine.chord)[:, None] * CHORD_AXIS
    com = masses @ centres / masses.sum()
    inertia = np.zeros((3, 3))
    normal = np.cross(span, CHORD_AXIS)
    t = w.thickness_m
    for m, p, c, dr in zip(masses, centres, fine.chord, fine.width):
        # Plate dr x c x thickness: moments about its own span, chord and normal axes.
        own = (
            m * (c**2 + t**2) / 12.0 * np.outer(span, span)
            + m * (dr**2 + t**2) / 12.0 * np.outer(CHORD_AXIS, CHORD_AXIS)
            + m * (c**2 + dr**2) / 12.0 * np.outer(normal, normal)
        )
        d = p - com
        inertia += own + m * (d @ d * np.eye(3) - np.outer(d, d))
    full = [
        inertia[0, 0],
        inertia[1, 1],
        inertia[2, 2],
        inertia[0, 1],
        inertia[0, 2],
        inertia[1, 2],
    ]
    return float(masses.sum()), com, full


def camera_quaternion(rpy_deg) -> np.ndarray:
    """Quaternion (w, x, y, z) of a MuJoCo camera (looking along its -z, y up) mounted on
    the fuselage: with zero roll-pitch-yaw [deg] it looks along body +x with its image
    up along body +z; the angles then rotate the mount in the body frame."""
    look_x = np.zeros(4)  # camera axes in the body: x_cam = -y_b, y_cam = +z_b, z_cam = -x_b
    mujoco.mju_mat2Quat(
        look_x, np.array([[0.0, 0.0, -1.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]).reshape(-1)
    )
    out = np.zeros(4)
    mujoco.mju_mulQuat(out, _quat_from_rpy_deg(rpy_deg), look_x)
    return out


def _quat_from_rpy_deg(rpy_deg) -> np.ndarray:
    quat = np.zeros(4)
    mujoco.mju_euler2Quat(quat, np.radians(np.asarray(rpy_deg, dtype=float)), "XYZ")
    return quat


def build_vehicle(
    cfg: VehicleConfig,
    *,
    dt_s: float = 1e-4,
    gravity_m_s2: float = 9.81,
    fixed_base: bool = False,
    ground: bool = True,
    ground_height_m: float = 0.0,
    base_position_m=(0.0, 0.0, 1.0),
    base_rpy_deg=(0.0, 0.0, 0.0),
    imu_mount=None,
    scene=None,
    camera_mount=None,
) -> VehicleModel:
    """Compile the MuJoCo model of vehicle ``cfg``.

    ``fixed_base`` welds the fuselage to the world at ``base_position_m``/``base_rpy_deg``
    (tethered: for trim and force studies); otherwise it has a free joint.
    ``imu_mount`` = (position [m], roll-pitch-yaw [deg]) of the ``imu`` site in the
    fuselage frame (default: the fuselage CoM, level); the simulator's IMU truth is taken
    there (:meth:`fwavsim.sim.simulator.Simulator.read_imu`). ``scene`` (a
    :class:`fwavsim.world.Scene`) adds its objects; ``VehicleModel.scene`` is then their
    registry in the compiled model. ``camera_mount`` = (position [m], roll-pitch-yaw
    [deg], vertical FOV [deg], (width, height)) adds a camera ``camera`` on the fuselage
    looking along body +x when the angles are zero (see :func:`camera_quaternion`).
    """
    planform = wing_planform(cfg.wing)
    strips = (
        planform.single_element()
        if cfg.aero.mode == "single-element"
        else planform.strips(cfg.aero.n_strips)
    )

    spec = mujoco.MjSpec()
    spec.modelname = cfg.name
    spec.option.timestep = dt_s
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.option.gravity = [0.0, 0.0, -gravity_m_s2]
    spec.compiler.autolimits = True
    spec.compiler.degree = False  # every angle given to the spec is in radians
    spec.visual.global_.offwidth = 1280
    spec.visual.global_.offheight = 720
    if ground:
        spec.worldbody.add_geom(
            name="ground",
            type=mujoco.mjtGeom.mjGEOM_PLANE,
            size=[50.0, 50.0, 0.1],
            pos=[0.0, 0.0, ground_height_m],
            rgba=[0.55, 0.6, 0.55, 1.0],
            group=SCENE_GROUP,
        )
    if scene is not None:
        add_scene(spec, scene)
    if not has_lights(scene):
        spec.worldbody.add_light(
            pos=[0.0, 0.0, 10.0],
            dir=[0.0, 0.0, -1.0],
            type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL,
        )

    fus_cfg = cfg.fuselage
    fuselage = spec.worldbody.add_body(
        name="fuselage", pos=list(base_position_m), quat=list(_quat_from_rpy_deg(base_rpy_deg))
    )
    if not fixed_base:
        fuselage.add_freejoint(name="root")
    fuselage.explicitinertial = True
    fuselage.mass = fus_cfg.mass_kg
    fuselage.ipos = list(fus_cfg.com_m)
    fuselage.fullinertia = list(fus_cfg.inertia_kgm2)
    geom_type = {
        "ellipsoid": mujoco.mjtGeom.mjGEOM_ELLIPSOID,
        "box": mujoco.mjtGeom.mjGEOM_BOX,
        "capsule": mujoco.mjtGeom.mjGEOM_CAPSULE,
    }[fus_cfg.shape]
    fuselage.add_geom(
        name="fuselage",
        type=geom_type,
        size=list(fus_cfg.size_m),
        rgba=[0.3, 0.3, 0.35, 1.0],
        conaffinity=1 | SCENE_CONTYPE,  # the ground and scene objects
    )
    imu_pos, imu_rpy = imu_mount if imu_mount is not None else (None, (0.0, 0.0, 0.0))
    fuselage.add_site(
        name="imu",
        pos=list(fus_cfg.com_m if imu_pos is None else imu_pos),
        quat=list(_quat_from_rpy_deg(imu_rpy)),
    )

    if camera_mount is not None:
        cam_pos, cam_rpy, fovy_deg, (cam_w, cam_h) = camera_mount
        fuselage.add_camera(
            name="camera", pos=list(cam_pos), quat=list(camera_quaternion(cam_rpy)), fovy=fovy_deg
        )
        spec.visual.global_.offwidth = max(spec.visual.global_.offwidth, int(cam_w))
        spec.visual.global_.offheight = max(spec.visual.global_.offheight, int(cam_h))
    wing_cfg, limits = cfg.wing, cfg.joints
    passive_pitch = limits.pitch == "passive"
    limits.check_stop_time_constant(dt_s, "dt")
    ranges = [
        (-math.radians(x), math.radians(x))
        for x in (limits.stroke_limit_deg, limits.elevation_limit_deg, limits.pitch_limit_deg)
    ]
    if passive_pitch:
        ranges[2] = tuple(math.radians(x) for x in limits.pitch_stops)
    visual = planform.strips(_VISUAL_STRIPS)
    wings = {}
    for side in WING_SIDES:
        mirror = np.array([1.0, 1.0 if side == "left" else -1.0, 1.0])
        root_pos = list(mirror * wing_cfg.root_position_m)
        if wing_cfg.root_link_mass_kg > 0.0:
            # The root link carries stroke and elevation; the wing, its child at the same
            # point, the pitch hinge.
            root = fuselage.add_body(name=f"wing_{side}_root", pos=root_pos)
            root.explicitinertial = True
            root.mass = wing_cfg.root_link_mass_kg
            root.ipos = list(mirror * wing_cfg.root_link_com_m)
            ixx, iyy, izz, ixy, ixz, iyz = wing_cfg.root_link_inertia_kgm2
            flip = 1.0 if side == "left" else -1.0  # mirror image in the x-z plane
            root.fullinertia = [ixx, iyy, izz, flip * ixy, ixz, flip * iyz]
            body = root.add_body(name=f"wing_{side}", pos=[0.0, 0.0, 0.0])
        else:
            root = body = fuselage.add_body(name=f"wing_{side}", pos=root_pos)
        mass, com, full = wing_inertia(cfg, side, planform)
        body.explicitinertial = True
        body.mass = mass
        body.ipos = list(com)
        body.fullinertia = full
        for kind, axis, limit in zip(JOINT_KINDS, JOINT_AXES[side], ranges):
            joint = (body if kind == "pitch" else root).add_joint(
                name=f"{side}_{kind}",
                type=mujoco.mjtJoint.mjJNT_HINGE,
                axis=list(axis),
                range=list(limit),
            )
            if kind == "pitch" and passive_pitch:
                # MuJoCo 4 takes a polynomial here: the linear coefficient, no higher terms.
                joint.stiffness = [limits.pitch_stiffness_nm_per_rad, 0.0, 0.0]
                joint.springref = math.radians(limits.pitch_rest_deg)
                joint.damping = [limits.pitch_damping_nms_per_rad, 0.0, 0.0]
                joint.solref_limit = [limits.pitch_stop_time_constant_s, 1.0]
        x0 = wing_cfg.pitch_axis_chord_fraction
        for i in range(visual.n):
            centre = visual.r[i] * SPAN_AXIS[side] + (0.5 - x0) * visual.chord[i] * CHORD_AXIS
            body.add_geom(
                name=f"wing_{side}_{i}",
                type=mujoco.mjtGeom.mjGEOM_BOX,
                size=[wing_cfg.thickness_m / 2, visual.width[i] / 2, visual.chord[i] / 2],
                pos=list(centre),
                contype=0,
                conaffinity=0,
                group=1,
                rgba=[0.85, 0.75, 0.55, 0.8],
            )
        wings[side] = _wing_geometry(cfg, side, planform, strips)

    for side in WING_SIDES:
        for kind in JOINT_KINDS:
            if kind == "pitch" and passive_pitch:
                continue
            act = spec.add_actuator(
                name=f"{side}_{kind}", target=f"{side}_{kind}", trntype=mujoco.mjtTrn.mjTRN_JOINT
            )
            act.gainprm[0] = 1.0
            act.biastype = mujoco.mjtBias.mjBIAS_AFFINE
            act.ctrllimited = mujoco.mjtLimited.mjLIMITED_FALSE
            if cfg.servo.max_torque_nm is not None:
                act.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
                act.forcerange = [-cfg.servo.max_torque_nm, cfg.servo.max_torque_nm]

    model = spec.compile()
    joint_ids = [model.joint(f"{s}_{k}").id for s in WING_SIDES for k in JOINT_KINDS]
    joint_qpos = np.array([model.jnt_qposadr[j] for j in joint_ids])
    joint_dof = np.array([model.jnt_dofadr[j] for j in joint_ids])
    joint_actuator = np.full(6, -1, dtype=np.int64)
    for a in range(model.nu):
        joint_actuator[joint_ids.index(model.actuator_trnid[a, 0])] = a

    # Servo gains from each joint's inertia at the rest pose (mass matrix diagonal).
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    mass_matrix = np.zeros((model.nv, model.nv))
    mujoco.mj_fullM(model, data, mass_matrix)
    inertia = np.diag(mass_matrix)[joint_dof]
    omega = 2.0 * math.pi * cfg.servo.natural_frequency_hz
    driven = joint_actuator >= 0
    kp = np.where(driven, inertia * omega**2, 0.0)
    kd = np.where(driven, 2.0 * cfg.servo.damping_ratio * inertia * omega, 0.0)
    for j in np.flatnonzero(driven):  # the spec (MJCF export) says the same
        a = joint_actuator[j]
        model.actuator_biasprm[a, 1], model.actuator_biasprm[a, 2] = -kp[j], -kd[j]
        spec.actuators[a].biasprm[1], spec.actuators[a].biasprm[2] = -kp[j], -kd[j]

    return VehicleModel(
        config=cfg,
        model=model,
        planform=planform,
        strips=strips,
        wings=wings,
        fixed_base=fixed_base,
        body_fuselage=model.body("fuselage").id,
        body_wing={s: model.body(f"wing_{s}").id for s in WING_SIDES},
        joint_qpos=joint_qpos,
        joint_dof=joint_dof,
        joint_actuator=joint_actuator,
        joint_inertia=inertia,
        kp=kp,
        kd=kd,
        scene=None if scene is None else SceneModel.from_model(model, scene),
        spec=spec,
    )
