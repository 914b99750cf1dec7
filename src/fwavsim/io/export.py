"""Exports of an episode to formats other tools read.

* TUM RGB-D trajectory (for ``evo``): ``timestamp tx ty tz qx qy qz qw`` per line, time in
  seconds, the fuselage ground truth (world frame, z up) at every state row.
* EuRoC/ASL layout (for visual-inertial pipelines: VINS-Fusion, OpenVINS): ``mav0/imu0``,
  ``mav0/cam0``, ``mav0/state_groundtruth_estimate0`` (:func:`fwavsim.io.euroc.export_euroc`,
  beside its reader).
* KITTI odometry layout (for LiDAR odometry such as KISS-ICP; :func:`export_kitti`), with
  KITTI's meaning: ``sequences/SS/velodyne/NNNNNN.bin`` (float32 x, y, z, intensity: our
  scans as they are, in the LiDAR frame), ``sequences/SS/times.txt`` (each scan's ``t_us``
  in seconds), ``sequences/SS/calib.txt`` (``P0:`` .. ``P3:``, the 3 x 4 projections
  ``K [I | 0]`` of camera 0, all four equal: one camera, no stereo baseline; ``Tr:``, the
  3 x 4 LiDAR -> camera-0 transform of the configured mounts) and ``poses/SS.txt``: per scan
  the 3 x 4 row-major pose of camera 0 (x right, y down, z forward) at the scan's ``t_us``
  in its pose at the first scan, ``Tr T_0^-1 T_i Tr^-1`` (``T_i`` the LiDAR's pose of
  ``lidar.csv``), so that ``Tr^-1 P_i Tr`` (KISS-ICP's conversion) is the LiDAR's
  ``T_0^-1 T_i``. Without a camera, camera 0 is a virtual one at the LiDAR with OpenCV axes
  (``Tr`` a pure rotation) and ``K`` the identity (``P0`` = ``[I | 0]``: normalised image
  coordinates, not a real camera).
"""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Callable
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from fwavsim.io.outlock import missing_folders, remove_empty
from fwavsim.io.reader import Episode, EpisodeError


def write_atomically(
    out: str | Path,
    write: Callable[[Path], Path],
    replaces: Callable[[Path], bool] | None = None,
) -> Path:
    """Run ``write(path)`` (an export into a file or directory ``path``) on a hidden
    temporary path beside ``out`` and rename the result to ``out`` once complete, so an
    interrupted export leaves no complete-looking output; returns what ``write`` returned,
    moved under ``out``. An existing ``out`` is refused unless ``replaces(out)`` says it
    is an earlier output of the same kind, which is then replaced. A failed export leaves
    no folder it made."""
    out = Path(out)
    if out.exists() and not (replaces is not None and replaces(out)):
        raise ValueError(f"{out} exists: remove it or choose another --out")
    staging = out.parent / f".{out.name}.partial"
    old = out.parent / f".{out.name}.old"
    for leftover in (staging, old):
        shutil.rmtree(leftover, ignore_errors=True)
    made = missing_folders(out.parent)
    staging.mkdir(parents=True)
    try:
        result = write(staging / out.name)  # the same name, so files named after it match
        if out.is_dir():
            os.replace(out, old)
        try:
            os.replace(staging / out.name, out)
        except OSError:
            if old.exists():  # put the earlier output back
                os.replace(old, out)
            raise
    finally:
        shutil.rmtree(staging, ignore_errors=True)
        shutil.rmtree(old, ignore_errors=True)
        remove_empty(made)  # a failed export's folders; after a success `out` fills them
    return out / Path(result).relative_to(staging / out.name)


def write_tum(path: str | Path, t_ns, positions_m, quat_xyzw) -> Path:
    """Write a trajectory as TUM lines ``timestamp tx ty tz qx qy qz qw`` to ``path``
    (after one ``#`` header line) and return it. ``t_ns``: integer nanoseconds, written
    exactly as seconds with 9 decimals (a float would lose nanoseconds past about 10^7 s,
    and EuRoC's stamps are near 1.7e9 s); ``positions_m`` (N, 3) [m]; ``quat_xyzw`` (N, 4),
    scalar last. The one TUM writer of the package: the ground-truth export and the
    odometry estimates go through it."""
    t_ns = np.asarray(t_ns, dtype=np.int64).reshape(-1)
    values = np.column_stack([np.reshape(positions_m, (-1, 3)), np.reshape(quat_xyzw, (-1, 4))])
    if len(values) != len(t_ns):
        raise ValueError(f"{len(t_ns)} timestamps for {len(values)} poses")
    if len(t_ns) and t_ns.min() < 0:
        raise ValueError(f"negative timestamp {int(t_ns.min())} ns")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w") as f:
        f.write("# timestamp tx ty tz qx qy qz qw\n")
        for t, row in zip(t_ns.tolist(), values.tolist()):
            f.write(
                f"{t // 1_000_000_000}.{t % 1_000_000_000:09d} "
                + " ".join(f"{x:.9f}" for x in row)
                + "\n"
            )
    return path


def export_tum(episode: Episode, path: str | Path) -> Path:
    """Write the ground-truth trajectory of ``episode`` as a TUM file at ``path``."""
    s = episode.table("state")
    return write_tum(
        path,
        s["t_us"].astype(np.int64) * 1000,
        np.column_stack([s["px"], s["py"], s["pz"]]),
        np.column_stack([s["qx"], s["qy"], s["qz"], s["qw"]]),
    )


def _pose(row: dict, i: int) -> np.ndarray:
    t = np.eye(4)
    t[:3, :3] = Rotation.from_quat(
        [row["qx"][i], row["qy"][i], row["qz"][i], row["qw"][i]]
    ).as_matrix()
    t[:3, 3] = [row["px"][i], row["py"][i], row["pz"][i]]
    return t


def _kitti_row(m: np.ndarray) -> str:
    """A 3 x 4 matrix as one KITTI line's numbers: row-major, single spaces."""
    return " ".join(f"{v:.12e}" for v in np.asarray(m, float)[:3, :4].reshape(-1))


def export_kitti(episode: Episode, out_dir: str | Path, sequence: int = 0) -> Path:
    """Write the LiDAR scans of ``episode`` in the KITTI odometry layout under ``out_dir``
    as sequence ``sequence`` (the module docstring gives the files and frames); returns the
    sequence directory. KISS-ICP's KITTI loader reads ground-truth poses only for
    sequences below 11."""
    if "lidar" not in episode.meta.get("rows", {}):
        raise ValueError(f"{episode.path}: no LiDAR stream to export")
    mounts = sensor_mounts(episode.meta)
    if "camera_optical" in mounts:
        info_path = episode.path / "camera" / "camera_info.json"
        if not info_path.is_file():
            raise EpisodeError(f"{info_path}: missing (the episode has a camera)")
        k = np.array(json.loads(info_path.read_text())["K"], float)  # [px]
        # Tr maps LiDAR coordinates to camera-0 coordinates: T_cam^-1 T_lidar (fuselage).
        tr = np.linalg.inv(mounts["camera_optical"]) @ mounts["lidar"]
    else:  # a virtual camera 0 at the LiDAR, OpenCV axes (the LiDAR is FLU like the body)
        k = np.eye(3)
        tr = _transform(_CV_IN_BODY.T, np.zeros(3))
    idx = episode.table("lidar")
    seq = Path(out_dir) / "sequences" / f"{sequence:02d}"
    (seq / "velodyne").mkdir(parents=True, exist_ok=True)
    (Path(out_dir) / "poses").mkdir(parents=True, exist_ok=True)
    n = len(idx["t_us"])
    first = np.linalg.inv(_pose(idx, 0)) if n else np.eye(4)
    tr_inv = np.linalg.inv(tr)
    poses = []
    for i in range(n):
        episode.scan(i)  # checks the files first
        shutil.copyfile(episode.path / "lidar" / f"{i:06d}.bin", seq / "velodyne" / f"{i:06d}.bin")
        poses.append((tr @ first @ _pose(idx, i) @ tr_inv)[:3].reshape(-1))  # camera 0
    # 1 us resolution up to 1000 s (KITTI's own %e would round to 10 us beyond 10 s).
    np.savetxt(seq / "times.txt", idx["t_us"] / 1e6, fmt="%.9e")
    np.savetxt(
        Path(out_dir) / "poses" / f"{sequence:02d}.txt",
        np.array(poses).reshape(-1, 12),
        fmt="%.12e",
    )
    p0 = k @ np.eye(4)[:3]  # K [I | 0]
    lines = [f"P{c}: {_kitti_row(p0)}" for c in range(4)] + [f"Tr: {_kitti_row(tr)}"]
    (seq / "calib.txt").write_text("\n".join(lines) + "\n")
    return seq


def _rpy_matrix(rpy_deg) -> np.ndarray:
    return Rotation.from_euler("xyz", rpy_deg, degrees=True).as_matrix()


# OpenCV camera axes (x right, y down, z forward) in the fuselage frame at zero mount angles.
_CV_IN_BODY = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def sensor_mounts(meta: dict) -> dict[str, np.ndarray]:
    """The configured sensors' frames in the fuselage frame (``base_link``) as 4 x 4
    transforms [m]: ``imu`` (at the fuselage CoM unless its position is set), ``lidar``
    (x forward, y left, z up) and ``camera_optical`` (OpenCV axes). Nominal mounts: the
    camera's per-frame vibration (camera.csv) is not in them."""
    sensors, out = meta["config"]["sensors"], {}
    if sensors.get("imu") is not None:
        imu = sensors["imu"]
        com = meta["config"]["vehicle"]["fuselage"]["com_m"]
        out["imu"] = _transform(
            _rpy_matrix(imu["rpy_deg"]), imu["position_m"] if imu["position_m"] is not None else com
        )
    if sensors.get("lidar") is not None:
        lidar = sensors["lidar"]
        out["lidar"] = _transform(_rpy_matrix(lidar["rpy_deg"]), lidar["position_m"])
    if sensors.get("camera") is not None:
        cam = sensors["camera"]
        out["camera_optical"] = _transform(
            _rpy_matrix(cam["rpy_deg"]) @ _CV_IN_BODY, cam["position_m"]
        )
    return out


def _transform(rot: np.ndarray, pos) -> np.ndarray:
    t = np.eye(4)
    t[:3, :3], t[:3, 3] = rot, pos
    return t
