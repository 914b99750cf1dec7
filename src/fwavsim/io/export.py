"""Exports of an episode to formats other tools read.

* TUM RGB-D trajectory (for ``evo``): ``timestamp tx ty tz qx qy qz qw`` per line, time in
  seconds, the fuselage ground truth (world frame, z up) at every state row.
* KITTI odometry layout (for LiDAR odometry such as KISS-ICP):
  ``sequences/SS/velodyne/NNNNNN.bin`` (float32 x, y, z, intensity: our scans as they
  are), ``sequences/SS/times.txt`` (seconds of each scan), ``sequences/SS/calib.txt``
  (``Tr`` = identity: the poses are of the LiDAR itself) and ``poses/SS.txt``: per scan
  the 3 x 4 row-major pose of the LiDAR at the scan's time in the first scan's frame
  (``T_0^-1 T_i``).
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from fwavsim.io.reader import Episode


def export_tum(episode: Episode, path: str | Path) -> Path:
    """Write the ground-truth trajectory of ``episode`` as a TUM file at ``path``."""
    s = episode.table("state")
    rows = np.column_stack([s["t_us"] / 1e6, s["px"], s["py"], s["pz"],
                            s["qx"], s["qy"], s["qz"], s["qw"]])  # fmt: skip
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savetxt(path, rows, fmt="%.9f", header="timestamp tx ty tz qx qy qz qw")
    return path


def _pose(row: dict, i: int) -> np.ndarray:
    t = np.eye(4)
    t[:3, :3] = Rotation.from_quat([row["qx"][i], row["qy"][i], row["qz"][i],
                                    row["qw"][i]]).as_matrix()  # fmt: skip
    t[:3, 3] = [row["px"][i], row["py"][i], row["pz"][i]]
    return t


def export_kitti(episode: Episode, out_dir: str | Path, sequence: int = 0) -> Path:
    """Write the LiDAR scans of ``episode`` in the KITTI odometry layout under
    ``out_dir`` as sequence ``sequence``; returns the sequence directory."""
    if "lidar" not in episode.meta.get("rows", {}):
        raise ValueError(f"{episode.path}: no LiDAR stream to export")
    idx = episode.table("lidar")
    seq = Path(out_dir) / "sequences" / f"{sequence:02d}"
    (seq / "velodyne").mkdir(parents=True, exist_ok=True)
    (Path(out_dir) / "poses").mkdir(parents=True, exist_ok=True)
    n = len(idx["t_us"])
    first = np.linalg.inv(_pose(idx, 0)) if n else np.eye(4)
    poses = []
    for i in range(n):
        episode.scan(i)  # checks the files first
        shutil.copyfile(episode.path / "lidar" / f"{i:06d}.bin", seq / "velodyne" / f"{i:06d}.bin")
        poses.append((first @ _pose(idx, i))[:3].reshape(-1))
    np.savetxt(seq / "times.txt", idx["t_us"] / 1e6, fmt="%.6e")
    np.savetxt(Path(out_dir) / "poses" / f"{sequence:02d}.txt", np.array(poses).reshape(-1, 12),
               fmt="%.9e")  # fmt: skip
    identity = " ".join(f"{v:.1f}" for v in np.eye(4)[:3].reshape(-1))
    (seq / "calib.txt").write_text(f"Tr: {identity}\n")
    return seq
