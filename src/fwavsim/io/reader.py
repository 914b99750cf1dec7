"""Reading episodes and datasets back: tables as numpy columns, LiDAR scans and camera
frames on demand, with checks that name the file and what is wrong.

``open_episode(path)`` -> :class:`Episode`; ``open_dataset(path)`` -> :class:`Dataset`.
Layouts: docs/data.md and docs/sensors.md.
"""

from __future__ import annotations

import csv
import hashlib
import json
from pathlib import Path

import numpy as np
import pyarrow.csv as pacsv
import pyarrow.parquet as pq
from PIL import Image

from fwavsim.io.deskew import POSE_COLUMNS


def file_table(directory: Path) -> dict[str, dict]:
    """Size and SHA-256 of every file under ``directory`` (relative POSIX paths)."""
    out = {}
    for path in sorted(p for p in Path(directory).rglob("*") if p.is_file()):
        digest = hashlib.sha256(path.read_bytes()).hexdigest()
        out[path.relative_to(directory).as_posix()] = {
            "bytes": path.stat().st_size,
            "sha256": digest,
        }
    return out


def scan_dict(
    points: np.ndarray,
    extra: np.ndarray,
    label: np.ndarray,
    boxes: list[dict],
    poses: np.ndarray | None,
) -> dict:
    """A scan's arrays (its ``.bin``, ``.extra.bin`` and ``.label`` files as (n, 4), (n, 4)
    float32 and (n,) uint32, its ``.boxes.csv`` rows and its ``.poses.bin`` as (k, 8)
    float64, None for an episode written before it) as :meth:`Episode.scan` gives them."""
    return {
        "points": points,
        "time_offset_s": extra[:, 0],
        "ring": extra[:, 1].astype(int),
        "instance": extra[:, 2].astype(int),
        "class_id": extra[:, 3].astype(int),
        "label": label,
        "boxes": boxes,
        "poses": poses,
    }


class EpisodeError(ValueError):
    """A missing, truncated or inconsistent episode file (the message names it)."""


def png_array(path: Path) -> np.ndarray:
    """A PNG image file as an array (EpisodeError naming it if it cannot be read)."""
    try:
        with Image.open(path) as img:
            return np.array(img)
    except Exception as exc:
        raise EpisodeError(f"{path}: unreadable image ({exc})") from exc


def depth_png_m(img: np.ndarray) -> np.ndarray:
    """A depth PNG's uint16 millimetres as float32 metres (0: nothing; docs/sensors.md)."""
    return img.astype(np.float32) / 1000.0


class Episode:
    """One episode directory: ``meta`` (meta.json), ``streams`` (names of its tables),
    ``table(name)`` -> {column: array} (``t_us`` int64 [us], the rest float64, SI),
    ``scan(i)`` and ``frame(i)`` for sensor files."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        meta = self.path / "meta.json"
        if not self.path.is_dir():
            raise EpisodeError(f"{self.path}: not an episode directory")
        if not meta.is_file():
            episodes = sorted(p.name for p in self.path.glob("episode_*") if p.is_dir())
            if episodes or (self.path / "manifest.json").is_file():
                shown = ", ".join(episodes[:5]) + (", ..." if len(episodes) > 5 else "")
                raise EpisodeError(
                    f"{self.path}: a run or dataset folder, not an episode: name one of its "
                    f"{len(episodes)} episodes ({shown or 'none complete yet'})"
                )
            raise EpisodeError(f"{meta}: missing (the episode is incomplete)")
        try:
            self.meta = json.loads(meta.read_text())
        except json.JSONDecodeError as exc:
            raise EpisodeError(f"{meta}: not valid JSON ({exc})") from exc
        rows = self.meta.get("rows", {})
        self.streams = [n for n in rows if (self.path / f"{n}.csv").is_file()]
        for name, expected in rows.items():
            csv_path = self.path / f"{name}.csv"
            if not csv_path.is_file():
                raise EpisodeError(f"{csv_path}: missing (meta.json lists {expected} rows)")
        self._tables: dict[str, dict[str, np.ndarray]] = {}

    def table(self, name: str) -> dict[str, np.ndarray]:
        """The columns of stream ``name`` (from Parquet if present, else CSV), checked
        against the row count in meta.json."""
        if name in self._tables:
            return self._tables[name]
        parquet, csv_path = self.path / f"{name}.parquet", self.path / f"{name}.csv"
        try:
            table = pq.read_table(parquet) if parquet.is_file() else pacsv.read_csv(csv_path)
        except Exception as exc:
            source = parquet if parquet.is_file() else csv_path
            raise EpisodeError(f"{source}: unreadable ({exc})") from exc
        expected = self.meta["rows"].get(name)
        if expected is not None and table.num_rows != expected:
            raise EpisodeError(
                f"{csv_path if not parquet.is_file() else parquet}: "
                f"{table.num_rows} rows, meta.json says {expected} (truncated?)"
            )
        cols = {c: table.column(c).to_numpy() for c in table.column_names}
        self._tables[name] = cols
        return cols

    def require(self, name: str, columns) -> dict[str, np.ndarray]:
        """The table of stream ``name`` (:meth:`table`), raising EpisodeError if it lacks any
        of ``columns`` (an episode written by an older fwavsim)."""
        table = self.table(name)
        missing = [c for c in columns if c not in table]
        if missing:
            raise EpisodeError(
                f"{self.path / (name + '.csv')}: no column {', '.join(missing)} "
                "(written by an older fwavsim? run the episode again)"
            )
        return table

    def check(self) -> None:
        """Read every table and CSV, the scene and every sensor file's size: raise
        EpisodeError on the first problem."""
        self.scene()
        for name in self.meta.get("rows", {}):
            self.table(name)
            with (self.path / f"{name}.csv").open() as fh:
                n = sum(1 for _ in csv.reader(fh)) - 1
            if n != self.meta["rows"][name]:
                raise EpisodeError(
                    f"{self.path / (name + '.csv')}: {n} rows, meta.json says "
                    f"{self.meta['rows'][name]} (truncated?)"
                )
        if "lidar" in self.meta.get("rows", {}):
            for i in range(self.meta["rows"]["lidar"]):
                self.scan(i)
        if "camera" in self.meta.get("rows", {}):
            for i in range(self.meta["rows"]["camera"]):
                self.frame(i)

    def scene(self) -> dict | None:
        """The scene record of ``scene.json`` (docs/data.md; ``fwavsim.world.Scene.
        from_record`` rebuilds its geometry), or None for an episode without objects."""
        path = self.path / "scene.json"
        if not path.is_file():
            return None
        try:
            record = json.loads(path.read_text())
        except json.JSONDecodeError as exc:
            raise EpisodeError(f"{path}: not valid JSON ({exc})") from exc
        missing = {"kind", "bounds_m", "classes", "objects"} - set(record)
        if missing:
            raise EpisodeError(f"{path}: missing {', '.join(sorted(missing))}")
        return record

    def scan(self, i: int) -> dict:
        """LiDAR scan ``i``: ``points`` (n, 4) float32 x, y, z [m] (sensor frame at each
        point's time), intensity; ``time_offset_s``, ``ring``, ``instance``, ``class_id``
        (n,); ``label`` (n,) uint32; ``boxes`` (list of dicts); ``poses`` (k, 8) float64,
        the sensor pose of each cast (:data:`fwavsim.io.deskew.POSE_COLUMNS`; for
        :func:`fwavsim.io.deskew.deskew`), or None for an episode written before
        fwavsim recorded them (no ``.poses.bin``: its sweep scans cannot be de-skewed)."""
        stem = self.path / "lidar" / f"{i:06d}"
        n = int(self.table("lidar")["points"][i])
        pts = self._binary(stem.with_suffix(".bin"), np.float32, (n, 4))
        extra = self._binary(Path(f"{stem}.extra.bin"), np.float32, (n, 4))
        label = self._binary(stem.with_suffix(".label"), np.uint32, (n,))
        boxes_path = Path(f"{stem}.boxes.csv")
        if not boxes_path.is_file():
            raise EpisodeError(f"{boxes_path}: missing")
        with boxes_path.open() as fh:
            boxes = list(csv.DictReader(fh))
        poses_path = Path(f"{stem}.poses.bin")
        poses = None
        if poses_path.is_file():
            poses = np.fromfile(poses_path, dtype="<f8")
            if not poses.size or poses.size % len(POSE_COLUMNS):
                raise EpisodeError(
                    f"{poses_path}: {poses.size} values, expected a multiple of "
                    f"{len(POSE_COLUMNS)} and at least one row (truncated?)"
                )
            poses = poses.reshape(-1, len(POSE_COLUMNS))
        return scan_dict(pts, extra, label, boxes, poses)

    def frame(self, i: int) -> dict:
        """Camera frame ``i``: ``rgb`` (h, w, 3) uint8 and, where written, ``depth_m``
        (h, w) float32 [m, 0 = none], ``class_id`` and ``instance`` (h, w)."""
        out = {}
        base = self.path / "camera"
        for kind, key in (("rgb", "rgb"), ("class", "class_id"), ("instance", "instance")):
            path = base / kind / f"{i:06d}.png"
            if path.is_file():
                out[key] = self._png(path)
            elif kind == "rgb":
                raise EpisodeError(f"{path}: missing (camera.csv lists frame {i})")
        png, raw = base / "depth" / f"{i:06d}.png", base / "depth" / f"{i:06d}.f32"
        if png.is_file():
            out["depth_m"] = depth_png_m(self._png(png))
        elif raw.is_file():
            h, w = out["rgb"].shape[:2]
            out["depth_m"] = self._binary(raw, "<f4", (h, w))
        return out

    @staticmethod
    def _binary(path: Path, dtype, shape) -> np.ndarray:
        if not path.is_file():
            raise EpisodeError(f"{path}: missing")
        data = np.fromfile(path, dtype=dtype)
        if data.size != int(np.prod(shape)):
            raise EpisodeError(
                f"{path}: {data.size} values, expected {int(np.prod(shape))} (truncated?)"
            )
        return data.reshape(shape)

    @staticmethod
    def _png(path: Path) -> np.ndarray:
        return png_array(path)


class Dataset:
    """A generated dataset: ``manifest`` and its complete ``episodes`` (:class:`Episode`,
    opened on access); ``verify()`` checks every file against its checksum."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        manifest = self.path / "manifest.json"
        if not manifest.is_file():
            raise EpisodeError(f"{manifest}: missing (not a dataset directory)")
        self.manifest = json.loads(manifest.read_text())
        self.entries = [e for e in self.manifest["episodes"] if e["status"] == "complete"]

    def __len__(self) -> int:
        return len(self.entries)

    def episode(self, k: int) -> Episode:
        """The ``k``-th complete episode of the manifest, opened as an :class:`Episode`."""
        return Episode(self.path / self.entries[k]["directory"])

    def verify(self) -> None:
        """Check every file of every complete episode against the manifest's size and SHA-256:
        raise EpisodeError naming the first missing or differing file."""
        for e in self.entries:
            directory = self.path / e["directory"]
            found = file_table(directory) if directory.is_dir() else {}
            for name, info in e["files"].items():
                got = found.get(name)
                if got is None:
                    raise EpisodeError(f"{directory / name}: missing")
                if got != info:
                    raise EpisodeError(
                        f"{directory / name}: checksum or size differs from the manifest"
                    )


def open_episode(path: str | Path) -> Episode:
    """The episode directory ``path`` as an :class:`Episode` (EpisodeError if incomplete)."""
    return Episode(path)


def open_dataset(path: str | Path) -> Dataset:
    """The dataset directory ``path`` (with its manifest.json) as a :class:`Dataset`."""
    return Dataset(path)
