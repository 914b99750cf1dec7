"""The in-box check of tests/test_kitti_export.py over a whole detection study's KITTI
export: for every label line, the fraction of its object's labelled LiDAR points inside
its exported 3-D box (5 cm margin), read back as the devkit reads it; pooled per class
and the worst box, static and moving objects apart. ``--raw``: the same for the raw
sweeps levelled with the scan-start attitude (what the export wrote before de-skewing).

    python tools/kitti-inbox.py runs/full/table2/kitti/test [--raw]
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from fwavsim.io.reader import Episode
from tests.test_kitti_export import _inside_fractions


def _raw(ep: Episode, training: Path):
    """Scan ``i``'s raw sweep in the export's velo frame (calib's Tr_sensor_to_velo)."""

    def velodyne(i: int) -> np.ndarray:
        calib = (training / "calib" / f"{i:06d}.txt").read_text().splitlines()
        level = np.array(calib[-1].split(":")[1].split(), float).reshape(3, 4)[:, :3]
        pts = ep.scan(i)["points"].copy()
        pts[:, :3] = pts[:, :3] @ level.T
        return pts

    return velodyne


def main(root: Path, raw: bool) -> None:
    rows: dict[str, list[tuple]] = {"static": [], "moving": []}
    classes = {}
    for ep_dir in sorted(p for p in root.iterdir() if (p / "source.json").is_file()):
        ep = Episode(json.loads((ep_dir / "source.json").read_text())["episode"])
        for o in ep.scene()["objects"]:
            classes[ep_dir.name, o["instance"]] = o["class"]
        training = ep_dir / "training"
        velodyne = _raw(ep, training) if raw else None
        for group, found in _inside_fractions(ep, training, velodyne).items():
            rows[group] += [(ep_dir.name, *r) for r in found]
    for group, found in rows.items():
        if not found:
            continue
        by: dict[str, list[tuple[int, float]]] = {"all": []}
        for room, _, instance, n, inside in found:
            by.setdefault(classes[room, instance], []).append((n, inside))
            by["all"].append((n, inside))
        print(f"{group}: {len(found)} boxes")
        for name, v in by.items():
            a = np.array(v)
            pooled = (a[:, 0] * a[:, 1]).sum() / a[:, 0].sum()
            share = (a[:, 1] >= 0.97).mean()
            print(
                f"  {name:10s} boxes {len(a):5d}  points in box {pooled:.4f}  "
                f"worst box {a[:, 1].min():.4f}  boxes >= 0.97: {share:.4f}"
            )


if __name__ == "__main__":
    main(Path(sys.argv[1]), "--raw" in sys.argv[2:])
