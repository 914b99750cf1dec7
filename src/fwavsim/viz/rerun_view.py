"""An episode as a Rerun recording (``.rrd``): scene, vehicle and wings, trajectory,
LiDAR, camera, forces, wind and time series, on the timeline ``sim_time``.

:func:`write_recording` reads an episode directory (:func:`fwavsim.io.open_episode`) and
writes one ``.rrd`` file; :func:`open_viewer` opens it in the Rerun viewer.

Entity paths (world z-up, metres, seconds of simulated time from the integer ``t_us``):

* ``world``: view coordinates (right-handed, z up) and the semantic classes (ids, names,
  colours: everything with class ids below is coloured by class).
* ``world/scene/<object>/{box,cylinder,sphere,capsule}``: the objects of ``scene.json``,
  static ones at their poses (static), moving ones on their paths at the logged state
  rows' times.
* ``world/trajectory`` (the logged fuselage positions) and
  ``world/reference/{waypoints,path}`` (``config.reference``), static.
* ``world/vehicle``: fuselage pose (body FLU) per logged state row; ``.../fuselage`` its
  collision shape, static; ``.../wing_{left,right}`` each wing's pose in the body per row,
  ``.../wing_{left,right}/planform`` its strips, static.
* ``world/forces/wing_{left,right}``: each wing's whole aerodynamic force;
  ``world/wind/{wing_left,wing_right,body}``: the local wind at each wing's centre of
  pressure and at the fuselage CoM; per row.
* ``world/lidar``: the LiDAR pose at each scan's ``t_us``; ``world/lidar/points`` (class ids)
  and ``world/lidar/boxes`` (ground truth: class ids, labels ``<class> <instance>``) in
  that frame.
* ``world/camera``: the camera pose at each frame's mid-exposure, OpenCV axes;
  ``world/camera/image``: pinhole (K of ``camera_info.json``), static;
  ``world/camera/image/{rgb,depth,class,instance}``: the frame's images (instance ids
  annotated with the scene objects' names).
* ``plots/force/{aero,signed_lift}`` (``aero_force_*``, ``signed_lift_*`` [N]),
  ``plots/joints/{left,right}`` (phi, theta, psi [rad]), ``plots/wind/{left,right,body}``
  (``wind_*`` [m/s]): time series per row.

Arrows are drawn at :data:`FORCE_SCALE_M_PER_N` and :data:`WIND_SCALE_M_PER_M_S`; the
plots carry the values in SI units.

What is approximated:

* State rows are point samples every ``state_stride`` rows (default about
  :data:`STATE_RATE_HZ`): wing motion, arrows and plots alias the wingbeat harmonics above
  half that rate (use ``cycles`` for wingbeat means).
* Each wing is drawn as the builder's visual geoms: :data:`WING_STRIPS` equal-width
  rectangular strips of the exact strip areas, a rigid flat plate. Its rotation is exact:
  the joint angles of the row composed as the MuJoCo hinges are (stroke, then elevation,
  then pitch about the axes of :mod:`fwavsim.vehicle.builder`, each in the frame the
  previous joints left), at the wing root of ``config.vehicle.wing.root_position_m``.
* A wing's force arrow (its whole aerodynamic force: translational, rotational and
  added-mass terms) starts at its single-element centre of pressure (radius R r2_hat, ``cp_chord_fraction``),
  not at the strips' resultant point of action.
* Sweep-mode LiDAR points are moved into the sensor frame of the scan start with the pose
  of the state row nearest each point's time (exact where a row exists at that tick, as at
  the default 2 kHz state rate and 1 ms slices): motion distortion of the static scene is
  removed; moving objects' own motion is not (their boxes are at the scan start).
  Instantaneous-mode points are logged as they are in the files.
* Moving scene objects are posed exactly on their paths at the logged rows' times (the
  simulator re-poses them every few physics steps, so they lag it by at most that). The
  ground plane is not drawn.
* Camera frames are logged at mid-exposure (``camera.csv``'s ``t_us`` is the frame
  start), where their pose, depth and segmentation are from; the RGB image integrates the
  whole exposure (and rolling-shutter bands) but is shown under that one pose.
"""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import rerun as rr
from scipy.spatial.transform import Rotation

from fwavsim.aero.planform import Planform
from fwavsim.config.schema import VehicleConfig
from fwavsim.io import open_episode
from fwavsim.io.reader import Episode
from fwavsim.vehicle.builder import CHORD_AXIS, JOINT_AXES, SPAN_AXIS
from fwavsim.world.scene import Scene
from fwavsim.world.semantics import CLASSES

APPLICATION_ID = "fwavsim"
TIMELINE = "sim_time"
STATE_RATE_HZ = 200.0  # default rate of the logged state rows
FORCE_SCALE_M_PER_N = 0.5  # arrow length per newton
WIND_SCALE_M_PER_M_S = 0.05  # arrow length per m/s
WING_STRIPS = 12  # as the builder's visual geoms
WING_RGBA = (0.85, 0.75, 0.55, 0.8)
FUSELAGE_RGBA = (0.3, 0.3, 0.35, 1.0)
SIDES = (("left", "l"), ("right", "r"))
# OpenCV camera axes in MuJoCo's camera frame (x right, y up, looking along -z).
_CV_IN_MUJOCO = Rotation.from_rotvec([np.pi, 0.0, 0.0])


def recording_id(meta: dict) -> str:
    """The recording id of an episode: config name, seed, episode index and a digest of the
    resolved config (two runs with the same seed but other configs get different ids, so
    the viewer does not merge them)."""
    cfg = meta["config"]
    digest = hashlib.sha256(json.dumps(cfg, sort_keys=True).encode()).hexdigest()[:12]
    return f"{cfg['name']}-seed{meta['seed']}-episode{meta['episode_index']:04d}-{digest}"


def write_recording(
    episode_path: str | Path,
    out_path: str | Path,
    *,
    max_scans: int | None = None,
    max_frames: int | None = None,
    state_stride: int | None = None,
) -> dict:
    """Write the episode at ``episode_path`` as a Rerun recording ``out_path`` (``.rrd``).

    ``max_scans`` / ``max_frames``: log only the first LiDAR scans / camera frames (None:
    all); ``state_stride``: log every n-th state row (None: the stride closest to
    :data:`STATE_RATE_HZ`). Returns what was logged: ``scene_objects``, ``scene_parts``,
    ``state_stride``, ``state_rows``, ``scalar_series``, ``reference_points``,
    ``lidar_scans``, ``lidar_points``, ``lidar_boxes``, ``camera_frames`` and the file size
    ``bytes``. Application id :data:`APPLICATION_ID`, recording id
    :func:`recording_id`; no wall-clock time is logged (the file's row and chunk ids are
    Rerun's time-based ids, so its bytes differ between runs, its data does not).
    """
    if state_stride is not None and state_stride < 1:
        raise ValueError(f"state_stride must be >= 1, got {state_stride}")
    ep = open_episode(episode_path)
    meta, out_path = ep.meta, Path(out_path)
    rec = rr.RecordingStream(APPLICATION_ID, recording_id=recording_id(meta), send_properties=False)
    rec.set_log_time_enabled(False)
    # A binary stream, written here in one piece, not rec.save(): Rerun's file sink only
    # logs a write error (a full disk) and leaves a truncated file that looks complete, or
    # waits for ever in flush() when the disk was full from the start. (One piece: the
    # recording's manifest does not survive the stream being read in parts.) The
    # recording is held in memory until then.
    stream = rec.binary_stream()
    try:
        rec.send_recording_name(f"{meta['config']['name']} episode {meta['episode_index']}")
        context = rr.AnnotationContext([(c.id, c.name, _rgb8(c.rgb)) for c in CLASSES])
        rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, context, static=True)
        scene = ep.scene()
        state = ep.table("state")
        stride = _auto_stride(state["t_us"]) if state_stride is None else state_stride
        summary = (
            {"scene_objects": 0, "moving_objects": 0, "scene_parts": 0}
            if scene is None
            else _log_scene(rec, scene, state["t_us"][::stride])
        )
        summary["state_stride"] = stride
        summary.update(_log_state(rec, {k: v[::stride] for k, v in state.items()}, meta["config"]))
        summary["reference_points"] = _log_reference(rec, meta["config"]["reference"])
        rows = meta["rows"]
        n_scans = (
            rows.get("lidar", 0) if max_scans is None else min(max_scans, rows.get("lidar", 0))
        )
        summary.update(_log_lidar(rec, ep, state, n_scans))
        n_frames = (
            rows.get("camera", 0) if max_frames is None else min(max_frames, rows.get("camera", 0))
        )
        summary["camera_frames"] = _log_camera(rec, ep, scene, n_frames)
        rec.flush()
    finally:
        rec.disconnect()
    data = stream.read() or b""
    with out_path.open("wb") as fh:  # an OSError (a full disk) reaches the caller
        fh.write(data)
        fh.flush()
        os.fsync(fh.fileno())
    summary["bytes"] = len(data)
    return summary


def open_viewer(path: str | Path) -> subprocess.Popen:
    """Open the Rerun viewer on the recording ``path`` (a separate process)."""
    return subprocess.Popen([sys.executable, "-m", "rerun_cli", str(path)])


# ----------------------------------------------------------------------------- helpers
def _rgb8(rgb) -> tuple[int, ...]:
    return tuple(round(255 * v) for v in rgb)


def _times(t_us: np.ndarray) -> rr.TimeColumn:
    return rr.TimeColumn(TIMELINE, duration=np.asarray(t_us, dtype="timedelta64[us]"))


def _set_time(rec: rr.RecordingStream, t_us: int) -> None:
    rec.set_time(TIMELINE, duration=np.timedelta64(int(t_us), "us"))


def _auto_stride(t_us: np.ndarray) -> int:
    """The stride of state rows closest to :data:`STATE_RATE_HZ` (at least 1)."""
    if len(t_us) < 2:
        return 1
    period_us = float(np.median(np.diff(t_us)))
    return max(1, round(1e6 / (STATE_RATE_HZ * period_us)))


def _xyz(table: dict, name: str) -> np.ndarray:
    return np.column_stack([table[f"{name}_{a}"] for a in "xyz"])


def _pose(table: dict, rows=slice(None)) -> tuple[np.ndarray, Rotation]:
    """(positions (n, 3) [m], rotations) from the columns ``px..pz``, ``qw..qz`` of
    ``rows``."""
    pos = np.column_stack([table[k][rows] for k in ("px", "py", "pz")])
    return pos, Rotation.from_quat(
        np.column_stack([table[k][rows] for k in ("qx", "qy", "qz", "qw")])
    )


def _log_parts(rec: rr.RecordingStream, path: str, parts: list[dict], **style) -> int:
    """Log primitive parts (``scene.json`` layout: kind, MuJoCo size, pos, extrinsic x-y-z
    Euler angles) as one static batch per kind under ``path/<kind>``; returns their count."""
    for kind in ("box", "cylinder", "sphere", "capsule"):
        group = [p for p in parts if p["kind"] == kind]
        if not group:
            continue
        size = [p["size_m"] for p in group]
        centre = np.array([p["pos_m"] for p in group])
        rot = Rotation.from_euler("xyz", [p["euler_rad"] for p in group])
        n = {k: [v] * len(group) for k, v in style.items()}
        if kind == "box":
            shape = rr.Boxes3D(half_sizes=size, centers=centre, quaternions=rot.as_quat(), **n)
        elif kind == "sphere":
            shape = rr.Ellipsoids3D(half_sizes=[[s[0]] * 3 for s in size], centers=centre, **n)
        elif kind == "cylinder":
            shape = rr.Cylinders3D(
                lengths=[2 * s[1] for s in size],
                radii=[s[0] for s in size],
                centers=centre,
                quaternions=rot.as_quat(),
                **n,
            )
        else:  # Rerun's capsule starts at its translation and runs along +z
            half = np.array([[0.0, 0.0, s[1]] for s in size])
            shape = rr.Capsules3D(
                lengths=[2 * s[1] for s in size],
                radii=[s[0] for s in size],
                translations=centre - rot.apply(half),
                quaternions=rot.as_quat(),
                **n,
            )
        rec.log(f"{path}/{kind}", shape, static=True)
    return len(parts)


# ----------------------------------------------------------------------------- streams
def _log_scene(rec: rr.RecordingStream, scene: dict, t_us: np.ndarray) -> dict:
    """The objects of ``scene.json``: static ones at their pose (position, yaw about z),
    moving ones on their paths at the times ``t_us`` [us] (the logged state rows)."""
    moving = {o.instance_id: o for o in Scene.from_record(scene).objects if o.path is not None}
    parts = 0
    for o in scene["objects"]:
        path = f"world/scene/{rr.escape_entity_path_part(o['name'])}"
        if o["instance"] in moving:
            poses = [moving[o["instance"]].pose_at(t / 1e6) for t in t_us]
            rec.send_columns(
                path,
                [_times(t_us)],
                rr.Transform3D.columns(
                    translation=np.array([p for p, _ in poses]),
                    quaternion=Rotation.from_matrix(np.array([r for _, r in poses])).as_quat(),
                ),
            )
        else:
            yaw = rr.RotationAxisAngle(axis=(0.0, 0.0, 1.0), radians=o["yaw_rad"])
            rec.log(path, rr.Transform3D(translation=o["position_m"], rotation=yaw), static=True)
        parts += _log_parts(
            rec, path, o["parts"], class_ids=o["class_id"], labels=o["name"], show_labels=False
        )
    return {
        "scene_objects": len(scene["objects"]),
        "moving_objects": len(moving),
        "scene_parts": parts,
    }


def _wing_rotations(state: dict, side: str, s: str) -> Rotation:
    """Wing-to-body rotations of the rows: the hinges stroke, elevation, pitch composed in
    order (each about its axis in the frame the previous ones left, as MuJoCo does)."""
    rot = Rotation.identity(len(state["t_us"]))
    for axis, angle in zip(JOINT_AXES[side], ("phi", "theta", "psi")):
        rot = rot * Rotation.from_rotvec(np.outer(state[f"{angle}_{s}"], axis))
    return rot


def _log_state(rec: rr.RecordingStream, state: dict, cfg: dict) -> dict:
    """Vehicle and wing poses, trajectory, force and wind arrows and the plots of the
    (decimated) state rows."""
    times = _times(state["t_us"])
    vehicle, wing = cfg["vehicle"], cfg["vehicle"]["wing"]
    pos, rot = _pose(state)
    n = len(pos)
    rec.send_columns(
        "world/vehicle", [times], rr.Transform3D.columns(translation=pos, quaternion=rot.as_quat())
    )
    rec.log("world/vehicle", rr.TransformAxes3D(0.03), static=True)
    rec.log("world/trajectory", rr.LineStrips3D([pos], radii=rr.Radius.ui_points(1.0)), static=True)

    fus = vehicle["fuselage"]
    if fus["shape"] == "ellipsoid":  # half-sizes along body x, y, z
        rec.log(
            "world/vehicle/fuselage/ellipsoid",
            rr.Ellipsoids3D(half_sizes=[fus["size_m"]], colors=[FUSELAGE_RGBA], fill_mode="solid"),
            static=True,
        )
    else:  # box or capsule, MuJoCo sizes
        shape = {
            "kind": fus["shape"],
            "size_m": fus["size_m"],
            "pos_m": [0.0] * 3,
            "euler_rad": [0.0] * 3,
        }
        _log_parts(rec, "world/vehicle/fuselage", [shape], colors=FUSELAGE_RGBA, fill_mode="solid")

    planform = Planform(
        wing["length_m"], wing["mean_chord_m"], wing["planform"], wing["r1_hat"], wing["r2_hat"]
    )
    strips = planform.strips(WING_STRIPS)
    x0 = wing["pitch_axis_chord_fraction"]
    cp_fraction = VehicleConfig.model_validate(vehicle).cp_chord_fraction  # None resolved
    r_cp = wing["length_m"] * planform.r_hat_moment(2)
    cp_chord = float(planform.chord(np.array(r_cp)))
    com = np.asarray(fus["com_m"])
    for side, s in SIDES:
        span, path = SPAN_AXIS[side], f"world/vehicle/wing_{side}"
        root = np.asarray(wing["root_position_m"]) * (1.0, 1.0 if side == "left" else -1.0, 1.0)
        wrot = _wing_rotations(state, side, s)
        rec.send_columns(
            path,
            [times],
            rr.Transform3D.columns(translation=np.tile(root, (n, 1)), quaternion=wrot.as_quat()),
        )
        centres = strips.r[:, None] * span + ((0.5 - x0) * strips.chord)[:, None] * CHORD_AXIS
        halves = np.column_stack(
            [np.full(strips.n, wing["thickness_m"] / 2), strips.width / 2, strips.chord / 2]
        )
        rec.log(
            f"{path}/planform",
            rr.Boxes3D(half_sizes=halves, centers=centres, colors=[WING_RGBA], fill_mode="solid"),
            static=True,
        )
        cp = r_cp * span + (cp_fraction - x0) * cp_chord * CHORD_AXIS
        cp_world = pos + rot.apply(root + wrot.apply(cp))
        force = _xyz(state, f"force_{s}")
        rec.send_columns(
            f"world/forces/wing_{side}",
            [times],
            rr.Arrows3D.columns(vectors=FORCE_SCALE_M_PER_N * force, origins=cp_world),
        )
        rec.send_columns(
            f"world/wind/wing_{side}",
            [times],
            rr.Arrows3D.columns(
                vectors=WIND_SCALE_M_PER_M_S * _xyz(state, f"wind_{s}"), origins=cp_world
            ),
        )
    rec.send_columns(
        "world/wind/body",
        [times],
        rr.Arrows3D.columns(
            vectors=WIND_SCALE_M_PER_M_S * _xyz(state, "wind_body"), origins=pos + rot.apply(com)
        ),
    )

    series = {
        "plots/force/aero": (["x", "y", "z"], _xyz(state, "aero_force")),
        "plots/force/signed_lift": (
            ["left", "right"],
            np.column_stack([state["signed_lift_l"], state["signed_lift_r"]]),
        ),
        **{
            f"plots/joints/{side}": (
                ["phi", "theta", "psi"],
                np.column_stack([state[f"{a}_{s}"] for a in ("phi", "theta", "psi")]),
            )
            for side, s in SIDES
        },
        **{
            f"plots/wind/{side}": (["x", "y", "z"], _xyz(state, f"wind_{s}"))
            for side, s in (*SIDES, ("body", "body"))
        },
    }
    for path, (names, values) in series.items():
        rec.log(path, rr.SeriesLines(names=names), static=True)
        rec.send_columns(path, [times], rr.Scalars.columns(scalars=values))
    return {"state_rows": n, "scalar_series": sum(len(v[0]) for v in series.values())}


def _log_reference(rec: rr.RecordingStream, ref: dict) -> int:
    """The reference: its waypoints (labelled with their times) and the path through
    them, or the hover point."""
    if ref["type"] == "waypoints":
        points = [w["position_m"] for w in ref["waypoints"]]
        labels = [f"t = {w['t_s']:g} s" for w in ref["waypoints"]]
        rec.log("world/reference/path", rr.LineStrips3D([points]), static=True)
    else:
        points, labels = [ref["position_m"]], ["hover"]
    rec.log("world/reference/waypoints", rr.Points3D(points, labels=labels), static=True)
    return len(points)


def _log_lidar(rec: rr.RecordingStream, ep: Episode, state: dict, n_scans: int) -> dict:
    """The first ``n_scans`` scans: sensor pose at the scan start, points (sweep mode:
    motion-compensated, see the module notes) and ground-truth boxes in that frame."""
    counts = {"lidar_scans": n_scans, "lidar_points": 0, "lidar_boxes": 0}
    if n_scans == 0:
        return counts
    index = ep.table("lidar")
    scan_pos, scan_rot = _pose(index)
    lidar = ep.meta["config"]["sensors"]["lidar"]
    mount_pos = np.asarray(lidar["position_m"])
    mount_rot = Rotation.from_euler("xyz", lidar["rpy_deg"], degrees=True)
    for i in range(n_scans):
        t_us = int(index["t_us"][i])
        scan = ep.scan(i)
        xyz = scan["points"][:, :3]
        offset_us = np.rint(scan["time_offset_s"].astype(float) * 1e6).astype(np.int64)
        if offset_us.any():
            ticks, inverse = np.unique(t_us + offset_us, return_inverse=True)
            rows = _nearest(state["t_us"], ticks)
            body_pos, body_rot = _pose(state, rows)
            sensor_rot = (scan_rot[i].inv() * body_rot * mount_rot).as_matrix()
            sensor_pos = scan_rot[i].inv().apply(body_pos + body_rot.apply(mount_pos) - scan_pos[i])
            xyz = np.einsum("nij,nj->ni", sensor_rot[inverse], xyz) + sensor_pos[inverse]
        _set_time(rec, t_us)
        rec.log(
            "world/lidar", rr.Transform3D(translation=scan_pos[i], quaternion=scan_rot[i].as_quat())
        )
        rec.log(
            "world/lidar/points", rr.Points3D(xyz.astype(np.float32), class_ids=scan["class_id"])
        )
        boxes = scan["boxes"]
        rec.log(
            "world/lidar/boxes",
            rr.Boxes3D(
                centers=[[float(b[k]) for k in ("cx", "cy", "cz")] for b in boxes],
                sizes=[[float(b[k]) for k in ("sx", "sy", "sz")] for b in boxes],
                quaternions=[[float(b[k]) for k in ("qx", "qy", "qz", "qw")] for b in boxes],
                class_ids=[int(b["class_id"]) for b in boxes],
                labels=[f"{b['class']} {b['instance']}" for b in boxes],
            ),
        )
        counts["lidar_points"] += len(xyz)
        counts["lidar_boxes"] += len(boxes)
    return counts


def _nearest(t_us: np.ndarray, ticks: np.ndarray) -> np.ndarray:
    """Indices of the entries of the sorted ``t_us`` nearest to each of ``ticks``."""
    j = np.clip(np.searchsorted(t_us, ticks), 1, len(t_us) - 1)
    return np.where(np.abs(t_us[j - 1] - ticks) <= np.abs(t_us[j] - ticks), j - 1, j)


def _log_camera(rec: rr.RecordingStream, ep: Episode, scene: dict | None, n_frames: int) -> int:
    """The first ``n_frames`` frames at mid-exposure (where their pose, depth and
    segmentation are from): camera pose (OpenCV axes), RGB (the PNG as stored), depth,
    class and instance images."""
    if n_frames == 0:
        return 0
    info = json.loads((ep.path / "camera" / "camera_info.json").read_text())
    index = ep.table("camera")
    pos, rot = _pose(index)
    quat = (rot * _CV_IN_MUJOCO).as_quat()
    png16 = ep.meta["config"]["sensors"]["camera"]["depth_format"] == "png16"
    mid_us = index["t_mid_us"].astype(np.int64)
    rec.log(
        "world/camera/image",
        rr.Pinhole(image_from_camera=info["K"], resolution=[info["width"], info["height"]]),
        static=True,
    )
    if scene is not None:
        rec.log(
            "world/camera/image/instance",
            rr.AnnotationContext([(o["instance"], o["name"]) for o in scene["objects"]]),
            static=True,
        )
    for i in range(n_frames):
        frame = ep.frame(i)
        _set_time(rec, mid_us[i])
        rec.log("world/camera", rr.Transform3D(translation=pos[i], quaternion=quat[i]))
        rec.log(
            "world/camera/image/rgb",
            rr.EncodedImage(
                path=ep.path / "camera" / "rgb" / f"{i:06d}.png", media_type="image/png"
            ),
        )
        if "depth_m" in frame:
            depth = frame["depth_m"]
            rec.log(
                "world/camera/image/depth",
                rr.DepthImage(np.rint(depth * 1000).astype(np.uint16), meter=1000.0)
                if png16
                else rr.DepthImage(depth, meter=1.0),
            )
        for key, path in (("class_id", "class"), ("instance", "instance")):
            if key in frame:
                rec.log(f"world/camera/image/{path}", rr.SegmentationImage(frame[key]))
    return n_frames
