"""Template: a sink of your own. Copy this file, rename the class, change what it keeps.

The protocol (:class:`fwavsim.io.sinks.Sink`): ``open_stream(name, columns)`` once per
stream (``t_us`` [us] first), ``write(name, t_us, rows)`` with int64 stamps and float64
rows (n, len(columns) - 1), ``write_sample(sample)`` for each camera frame, camera info or
LiDAR scan a sensor hands over (:mod:`fwavsim.sensors.samples`: arrays, in the order made;
don't modify them), then ``close(meta)`` once at the end, or ``abort()`` when the run
failed. A sink never imports the simulator: it sees only records. Write its output
atomically (a temporary name, renamed once complete) so that a failed run leaves nothing
that looks whole.

Pass instances to ``fwavsim.sim.episode.run_episode(cfg, sim, controller, reference,
[sink, ...])``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from fwavsim._json import dumps
from fwavsim.sensors.samples import LidarScan, Sample


class NpzSink:
    """One ``.npz`` file per episode: every stream's columns (``<stream>/<column>``,
    ``t_us`` [us] as int64), each LiDAR scan's points (``lidar/<index>/xyz`` [m] in the
    sensor frame, ``lidar/<index>/time_s`` after the scan's start) and ``meta`` (the
    meta.json content as a JSON string), written on ``close``."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.columns: dict[str, list[str]] = {}
        self.chunks: dict[str, list[np.ndarray]] = {}
        self.scans: dict[str, np.ndarray] = {}

    def open_stream(self, name: str, columns: list[str]) -> None:
        """Start stream ``name`` of ``columns`` (``t_us`` [us] first)."""
        self.columns[name], self.chunks[name] = list(columns), []

    def write(self, name: str, t_us: np.ndarray, rows: np.ndarray) -> None:
        """Keep rows (n, len(columns) - 1) of stream ``name`` stamped ``t_us`` [us]."""
        self.chunks[name].append(np.column_stack([t_us.astype(np.float64), rows]))

    def write_sample(self, sample: Sample) -> None:
        """Keep a LiDAR scan's points (sensor frame [m]) and their time offsets [s]."""
        if isinstance(sample, LidarScan):
            self.scans[f"lidar/{sample.index:06d}/xyz"] = sample.points[:, :3].copy()
            self.scans[f"lidar/{sample.index:06d}/time_s"] = sample.time_offset_s.copy()

    def close(self, meta: dict[str, Any]) -> None:
        """Write ``path`` (through a temporary file renamed into place)."""
        arrays = dict(self.scans)
        for name, columns in self.columns.items():
            chunks = self.chunks[name]
            table = np.concatenate(chunks) if chunks else np.zeros((0, len(columns)))
            for j, column in enumerate(columns):
                values = table[:, j]
                arrays[f"{name}/{column}"] = values.astype(np.int64) if j == 0 else values
        arrays["meta"] = np.array(dumps(meta))
        tmp = self.path.with_name(f".{self.path.name}.partial.npz")
        np.savez_compressed(tmp, **arrays)
        tmp.replace(self.path)

    def abort(self) -> None:
        """Drop what was kept: a failed run writes nothing."""
        self.chunks.clear()
        self.scans.clear()
