"""An episode's LiDAR scans as a KITTI 3-D object dataset (the layout of KITTI's object
benchmark, read by OpenPCDet, mmdetection3d and the KITTI devkit):

``training/velodyne/NNNNNN.bin`` (float32 x, y, z, intensity), ``training/label_2/
NNNNNN.txt`` (one line per object: type, truncated, occluded, alpha, 2-D box [px],
dimensions h w l [m], location x y z [m] of the bottom centre in the rectified camera
frame, rotation_y [rad]), ``training/calib/NNNNNN.txt`` (P0-P3, R0_rect, Tr_velo_to_cam,
Tr_imu_to_velo, then ``Tr_sensor_to_velo``), ``training/image_2/NNNNNN.png`` with a camera,
``training/times.txt``, ``ImageSets/train.txt`` and ``meta.json`` (what the points and
boxes are, in words: :data:`EXPORT_NOTES`). One frame per LiDAR scan.

Points. The velodyne points are de-skewed: each point moved, with the recorded sensor pose
of the cast that made it (:func:`fwavsim.io.deskew.deskew`, exact), from the sensor frame
at its own time to the sensor frame at the scan's ``t_us`` (``times.txt``), so that the
boxes, taken at one instant, agree with them under the wingbeat's rocking; an
instantaneous scan is at ``t_us`` already. The raw sweep, each point at its own time,
stays in the episode's files and in the KITTI odometry export
(:func:`fwavsim.io.export.export_kitti`) for odometry.

Frames. KITTI's boxes turn about the vertical only, and its loaders take the LiDAR as
upright; a flapping vehicle's LiDAR rolls and pitches. So the "velo" frame of this export
is the LiDAR at the scan's ``t_us`` with its roll and pitch removed (its heading kept, z up): the
de-skewed scan is rotated into it (``Tr_sensor_to_velo`` gives that rotation, so the
de-skewed scan in the sensor frame at ``t_us`` is recoverable). The rectified camera frame
is that frame in camera axes (``Tr_velo_to_cam`` is the fixed axis change, ``R0_rect`` the
identity), and ``P2`` projects from it into the real camera's image of the frame nearest in
time, at that frame's pose (vehicle motion and mount vibration included), ``P0 = P1 = P3 =
P2``; so ``P2 = K [R | t]`` with a rotation in it, and tools that read the intrinsics off
``P2`` must take K from ``camera_info.json`` instead. Without a camera the P matrices are
zero and the 2-D boxes ``0 0 0 0``; without an IMU ``Tr_imu_to_velo`` is zero.

Labels: every object with LiDAR points in the scan, type its semantic class (capitalised),
its box from the scan's ``.boxes.csv`` (in the sensor frame at ``t_us``): a static object
where it stands, a moving object posed as at the cast nearest the mean time of its
points (its de-skewed points still spread along its own motion during the sweep).
Upright boxes are exact; a box tilted out of the vertical (a swinging object) is labelled
with the upright box enclosing it. ``truncated`` is the fraction of the object's
silhouette outside the image, ``occluded`` 0/1/2 when at least 90 % / 50 % / less of the
silhouette's pixels inside the image show the object in the instance image, 3 (unknown)
without an instance image or for objects outside the image. Silhouettes are the union of
the projected convex hulls of the object's parts (scene.json), posed at the image's
mid-exposure (moving objects on their paths), as the instance image was rendered.
"""

from __future__ import annotations

import itertools
import json
import math
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw
from scipy.spatial import ConvexHull, QhullError
from scipy.spatial.transform import Rotation

from fwavsim._json import dumps as strict_json
from fwavsim.io.deskew import deskew
from fwavsim.io.export import sensor_mounts
from fwavsim.io.reader import Episode, EpisodeError
from fwavsim.world.scene import Scene

# Velodyne (x forward, y left, z up) to KITTI camera axes (x right, y down, z forward).
VELO_TO_CAM = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
NEAR_M = 0.05  # points nearer the camera plane are dropped from silhouettes [m]
PAD = 1  # silhouettes are rasterised over the image and PAD image sizes around it
_UPRIGHT_COS = math.cos(math.radians(0.5))  # a box within 0.5 deg of upright is upright
# Bumped when what the files hold changes (2: de-skewed points), so a reader that keeps
# an earlier export, such as the detection study, knows to write it again.
FORMAT_VERSION = 2
EXPORT_NOTES = {
    "points": "training/velodyne: de-skewed to the scan's t_us (training/times.txt): each "
    "point moved with the recorded LiDAR pose of its own cast (lidar/NNNNNN.poses.bin) to "
    "the sensor frame at t_us, then rotated into the velo frame; not the raw sweep, which "
    "the episode's lidar/NNNNNN.bin and the KITTI odometry export keep",
    "velo_frame": "the LiDAR at the scan's t_us levelled: roll and pitch removed, heading "
    "kept, z up; calib Tr_sensor_to_velo rotates the de-skewed sensor frame into it",
    "boxes": "label_2: static objects where they stand; moving objects posed as at the "
    "LiDAR cast nearest the mean time of their points, in the velo frame at t_us",
    "image": "image_2 and P2: the camera frame nearest in time, at its pose; 2-D boxes and "
    "silhouettes at its mid-exposure",
}


def _rotation(q_wxyz) -> np.ndarray:
    w, x, y, z = (float(v) for v in q_wxyz)
    return Rotation.from_quat([x, y, z, w]).as_matrix()


def _rz(yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def _part_points(part) -> np.ndarray:
    """Points of a part (its frame) whose hull is the part: a box's corners, 32-gon rings
    for round parts."""
    size = np.asarray(part.size, float)
    if part.kind == "box":
        return np.array(list(itertools.product((-1.0, 1.0), repeat=3))) * size[:3]
    a = np.linspace(0.0, 2 * math.pi, 32, endpoint=False)
    ring = np.column_stack([np.cos(a), np.sin(a), np.zeros_like(a)])
    if part.kind == "sphere":
        u = np.linspace(-1.0, 1.0, 9)[:, None, None]
        return (np.sqrt(1 - u**2) * ring[None] + u * np.array([0, 0, 1.0])).reshape(-1, 3) * size[0]
    r, half = size[0], size[1]
    if part.kind == "cylinder":
        return np.vstack([ring * r + [0, 0, z] for z in np.linspace(-half, half, 5)])
    u = np.linspace(-1.0, 1.0, 7)[:, None, None]  # capsule: a cylinder and two hemispheres
    sphere = (np.sqrt(1 - u**2) * ring[None] + u * np.array([0, 0, 1.0])).reshape(-1, 3) * r
    offset = np.array([0.0, 0.0, half])
    return np.vstack([sphere + offset, sphere - offset])


def _clip_near(pts: np.ndarray) -> np.ndarray:
    """The points of a convex part (camera frame) in front of the plane z = NEAR_M, plus
    where the segments between points in front and behind cross it: their hull is the
    part cut by the plane (dropping the points behind would shrink a part that reaches
    past the camera)."""
    front, back = pts[pts[:, 2] > NEAR_M], pts[pts[:, 2] <= NEAR_M]
    if not len(back) or not len(front):
        return front
    a, b = front[:, None, :], back[None, :, :]
    u = (a[..., 2] - NEAR_M) / (a[..., 2] - b[..., 2])  # in (0, 1]
    return np.vstack([front, (a + u[..., None] * (b - a)).reshape(-1, 3)])


class _Silhouettes:
    """Rasterises objects' silhouettes into a camera image (padded by :data:`PAD`)."""

    def __init__(self, scene: Scene):
        self.objects = {o.instance_id: o for o in scene.objects}
        # Per object, per part: surface points in the object's frame.
        self.points = {
            o.instance_id: [_part_points(p) @ p.rotation().T + p.pos for p in o.parts]
            for o in scene.objects
        }

    def mask(
        self,
        instance: int,
        t_s: float,
        rot_wc: np.ndarray,
        cam_w: np.ndarray,
        k: np.ndarray,
        shape: tuple[int, int],
    ) -> np.ndarray | None:
        """Silhouette of ``instance`` at time ``t_s`` [s] seen by a camera at ``cam_w`` [m]
        with axes ``rot_wc`` (OpenCV, in the world): a bool mask over the padded image,
        None if it is behind the camera."""
        h, w = shape
        origin_w, rot_wo = self.objects[instance].pose_at(t_s)
        rot_co, origin_c = rot_wc.T @ rot_wo, rot_wc.T @ (origin_w - cam_w)
        mask = Image.new("1", ((1 + 2 * PAD) * w, (1 + 2 * PAD) * h), 0)
        draw = ImageDraw.Draw(mask)
        drawn = False
        for pts in self.points[instance]:
            cam = _clip_near(pts @ rot_co.T + origin_c)
            if len(cam) < 3:
                continue
            uv = (cam[:, :2] / cam[:, 2:3]) @ k[:2, :2].T + k[:2, 2] + [PAD * w, PAD * h]
            try:
                hull = np.clip(uv[ConvexHull(uv).vertices], -1e5, 1e5)
            except QhullError:  # degenerate: seen edge-on
                continue
            draw.polygon([tuple(p) for p in hull], fill=1)
            drawn = True
        return np.array(mask, dtype=bool) if drawn else None


def _calib_line(name: str, m: np.ndarray) -> str:
    return f"{name}: " + " ".join(f"{v:.12e}" for v in np.asarray(m).reshape(-1))


def _upright_box(rot_lb: np.ndarray, size: np.ndarray) -> tuple[float, np.ndarray]:
    """(yaw [rad], l w h [m]) of the upright box enclosing a box of full ``size`` and
    box-to-level rotation ``rot_lb`` (the box itself when it is upright)."""
    yaw = math.atan2(rot_lb[1, 0], rot_lb[0, 0])
    if abs(rot_lb[2, 2]) >= _UPRIGHT_COS:
        return yaw, size
    in_yaw = _rz(yaw).T @ rot_lb  # the box's axes in the yawed frame
    return yaw, np.abs(in_yaw) @ size


def export_kitti_object(episode: Episode, out_dir: str | Path) -> Path:
    """Write ``episode`` as a KITTI 3-D object dataset under ``out_dir`` (see the module
    docstring for frames and fields); returns the ``training`` directory."""
    rows = episode.meta.get("rows", {})
    if "lidar" not in rows:
        raise ValueError(f"{episode.path}: no LiDAR stream to export")
    scene_path = episode.path / "scene.json"
    scene = Scene.from_record(json.loads(scene_path.read_text())) if scene_path.is_file() else None
    root = Path(out_dir)
    train = root / "training"
    for sub in ("velodyne", "label_2", "calib") + (("image_2",) if rows.get("camera", 0) else ()):
        (train / sub).mkdir(parents=True, exist_ok=True)
    (root / "ImageSets").mkdir(parents=True, exist_ok=True)
    idx = episode.table("lidar")
    mounts = sensor_mounts(episode.meta)
    camera = episode.require("camera", ["t_mid_us"]) if rows.get("camera", 0) else None
    if camera is not None:
        info = json.loads((episode.path / "camera" / "camera_info.json").read_text())
        k = np.array(info["K"])
        shape = (info["height"], info["width"])
        silhouettes = _Silhouettes(scene) if scene is not None else None
    times = []
    for i in range(len(idx["t_us"])):
        scan = episode.scan(i)
        xyz = _deskewed(episode, i, scan)
        rot_ws = _rotation([idx["qw"][i], idx["qx"][i], idx["qy"][i], idx["qz"][i]])
        pos_w = np.array([idx["px"][i], idx["py"][i], idx["pz"][i]])
        heading = math.atan2(rot_ws[1, 0], rot_ws[0, 0])
        rot_wl = _rz(heading)  # the levelled LiDAR frame in the world
        rot_ls = rot_wl.T @ rot_ws
        pts = scan["points"].copy()
        pts[:, :3] = (xyz @ rot_ls.T).astype(np.float32)
        pts.tofile(train / "velodyne" / f"{i:06d}.bin")

        t_cam = np.zeros((3, 4))  # level camera-axes frame -> image, P2
        frame = None
        if camera is not None:
            j = int(np.argmin(np.abs(camera["t_us"] - idx["t_us"][i])))
            frame = episode.frame(j)
            Image.fromarray(frame["rgb"]).save(train / "image_2" / f"{i:06d}.png")
            rot_wc = _rotation(
                [camera["qw"][j], camera["qx"][j], camera["qy"][j], camera["qz"][j]]
            ) * np.array([1.0, -1.0, -1.0])
            cam_w = np.array([camera["px"][j], camera["py"][j], camera["pz"][j]])
            # rect (level, camera axes) -> world -> real camera (OpenCV axes)
            rot_cr = rot_wc.T @ rot_wl @ VELO_TO_CAM.T
            t_cr = rot_wc.T @ (pos_w - cam_w)
            t_cam = k @ np.hstack([rot_cr, t_cr[:, None]])
            t_image_s = camera["t_mid_us"][j] / 1e6
            times.append((idx["t_us"][i], camera["t_us"][j]))
        else:
            times.append((idx["t_us"][i], -1))

        lines = []
        for b in scan["boxes"]:
            if int(b["points"]) == 0:
                continue
            size = np.array([float(b["sx"]), float(b["sy"]), float(b["sz"])])
            rot_sb = _rotation([b["qw"], b["qx"], b["qy"], b["qz"]])
            centre_l = rot_ls @ np.array([float(b["cx"]), float(b["cy"]), float(b["cz"])])
            yaw, (length, width, height) = _upright_box(rot_ls @ rot_sb, size)
            centre_c = VELO_TO_CAM @ centre_l
            location = centre_c + np.array([0.0, height / 2, 0.0])  # KITTI: bottom centre, y down
            ry = _wrap(-yaw - math.pi / 2)
            alpha = _wrap(ry - math.atan2(location[0], location[2]))
            bbox, truncated, occluded = (0.0, 0.0, 0.0, 0.0), 0.0, 3
            if camera is not None and silhouettes is not None:
                mask = silhouettes.mask(int(b["instance"]), t_image_s, rot_wc, cam_w, k, shape)
                bbox, truncated, occluded = _image_fields(
                    mask, shape, frame.get("instance"), int(b["instance"])
                )
            lines.append(
                f"{b['class'].capitalize()} {truncated:.2f} {occluded:d} {alpha:.6f} "
                + " ".join(f"{v:.2f}" for v in bbox)
                + f" {height:.6f} {width:.6f} {length:.6f} "
                + " ".join(f"{v:.6f}" for v in location)
                + f" {ry:.6f}"
            )
        (train / "label_2" / f"{i:06d}.txt").write_text("".join(x + "\n" for x in lines))

        # IMU -> velo: the fuselage pose at the scan's t_us from the LiDAR's and its mount.
        t_imu_velo = np.zeros((3, 4))
        if "imu" in mounts:
            lidar_in_body, imu_in_body = mounts["lidar"], mounts["imu"]
            t_level_sensor = np.eye(4)
            t_level_sensor[:3, :3] = rot_ls
            t_imu_velo = (t_level_sensor @ np.linalg.inv(lidar_in_body) @ imu_in_body)[:3]
        calib = [_calib_line(f"P{c}", t_cam) for c in range(4)] + [
            _calib_line("R0_rect", np.eye(3)),
            _calib_line("Tr_velo_to_cam", np.hstack([VELO_TO_CAM, np.zeros((3, 1))])),
            _calib_line("Tr_imu_to_velo", t_imu_velo),
            _calib_line("Tr_sensor_to_velo", np.hstack([rot_ls, np.zeros((3, 1))])),
        ]
        (train / "calib" / f"{i:06d}.txt").write_text("\n".join(calib) + "\n")
    with (train / "times.txt").open("w") as fh:
        fh.write(
            "# frame scan_time_s image_time_s (scan: its t_us, the time of the de-skewed "
            "points and of the boxes' frame; image: frame start, -1: no camera)\n"
        )
        for i, (ts, ti) in enumerate(times):
            fh.write(f"{i:06d} {ts / 1e6:.6f} {ti / 1e6 if ti >= 0 else -1:.6f}\n")
    (root / "ImageSets" / "train.txt").write_text("".join(f"{i:06d}\n" for i in range(len(times))))
    lidar = episode.meta.get("config", {}).get("sensors", {}).get("lidar") or {}
    notes = {"format_version": FORMAT_VERSION, "lidar_mode": lidar.get("mode"), **EXPORT_NOTES}
    (root / "meta.json").write_text(strict_json(notes, indent=2) + "\n")
    return train


def _deskewed(episode: Episode, i: int, scan: dict) -> np.ndarray:
    """Scan ``i``'s points (n, 3) [m] in the sensor frame at its ``t_us`` (float64): de-skewed
    with its casts' poses; an older episode's scan without them only if all its points
    are at ``t_us`` (instantaneous)."""
    raw = scan["points"][:, :3].astype(np.float64)
    path = episode.path / "lidar" / f"{i:06d}.poses.bin"
    if scan["poses"] is not None:
        try:
            return deskew(raw, scan["time_offset_s"], scan["poses"])
        except ValueError as exc:
            raise EpisodeError(f"{path}: {exc}") from exc
    if np.any(scan["time_offset_s"] != 0.0):
        raise EpisodeError(
            f"{path}: missing, and the scan is a "
            "sweep: its points cannot be moved to one instant (written by an older fwavsim? "
            "run the episode again)"
        )
    return raw


def _image_fields(mask, shape, instance_image, instance: int):
    """(2-D box [px], truncated, occluded) of an object from its padded silhouette."""
    h, w = shape
    if mask is None:
        return (0.0, 0.0, 0.0, 0.0), 1.0, 3
    inside = mask[PAD * h : (PAD + 1) * h, PAD * w : (PAD + 1) * w]
    total, seen = int(mask.sum()), int(inside.sum())
    if seen == 0:
        return (0.0, 0.0, 0.0, 0.0), 1.0, 3
    rows, cols = np.nonzero(inside.any(axis=1))[0], np.nonzero(inside.any(axis=0))[0]
    bbox = (float(cols[0]), float(rows[0]), float(cols[-1]), float(rows[-1]))  # KITTI: last pixel
    truncated = 1.0 - seen / total
    if instance_image is None:
        return bbox, truncated, 3
    visible = int(np.count_nonzero(instance_image[inside] == instance)) / seen
    return bbox, truncated, 0 if visible >= 0.9 else 1 if visible >= 0.5 else 2
