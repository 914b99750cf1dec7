"""Sinks receive timestamped tabular records, stream by stream, and the sensors' samples.

Protocol: ``open_stream(name, columns)`` once per stream (the first column is ``t_us``,
integer microseconds), ``write(name, t_us, rows)`` with an int64 array and a float64
``(n, len(columns) - 1)`` array, ``write_sample(sample)`` for each sample a sensor hands
over besides its rows (:mod:`fwavsim.sensors.samples`: a camera frame, a LiDAR scan; in
the order made), ``close(meta)`` once at the end (``abort()`` instead when the run
failed). Adding a sink: implement these five; :class:`MemorySink` is the smallest
example, :mod:`fwavsim.io.sink_template` a template to copy.

:class:`EpisodeDirectorySink` writes one episode directory: ``<stream>.csv`` and
``<stream>.parquet`` per stream, each sample's files (:mod:`fwavsim.io.encode`), the
run's other files (``write_file``: ``scene.json``, ``bridge.json``) and ``meta.json``,
into a hidden temporary directory that is renamed into place only when complete, so an
interrupted run never leaves a directory that looks whole.
"""

from __future__ import annotations

import errno
import os
import shutil
from pathlib import Path, PurePosixPath
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
import pyarrow as pa
import pyarrow.csv as pacsv
import pyarrow.parquet as pq

from fwavsim import _json

if TYPE_CHECKING:  # fwavsim.sensors brings numba, which reading episodes does not need
    from fwavsim.sensors.samples import Sample

# Arrow's CSV writer prints every float as its shortest decimal that reads back exactly, so
# the CSV and Parquet files hold the same values; it is about five times faster than
# numpy.savetxt, which took a quarter of a default episode's wall time.
CSV_OPTIONS = pacsv.WriteOptions(quoting_style="none", quoting_header="none")


def _fsync_path(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


class ForeignFilesError(FileExistsError):
    """An episode directory to be replaced holds files the new episode does not write."""


def os_error_cause(exc: OSError) -> str:
    """The cause of a failed write, for a one-line message: the OS's words, or what a
    path component that is a file means."""
    if exc.errno in (errno.EEXIST, errno.ENOTDIR):
        return "a component of the path is a file, not a directory"
    return exc.strerror or str(exc) or type(exc).__name__


def partial_dir(directory: Path) -> Path:
    """Where :class:`EpisodeDirectorySink` writes ``directory`` until it is complete."""
    return directory.parent / f".{directory.name}.partial"


class Sink(Protocol):
    """Where an episode's records go (the module docstring)."""

    def open_stream(self, name: str, columns: list[str]) -> None:
        """Start stream ``name`` of ``columns`` (``t_us`` [us] first)."""

    def write(self, name: str, t_us: np.ndarray, rows: np.ndarray) -> None:
        """Rows (n, len(columns) - 1) float64 of stream ``name``, stamped ``t_us`` [us]."""

    def write_sample(self, sample: Sample) -> None:
        """A sensor's sample (:mod:`fwavsim.sensors.samples`; arrays not to be modified)."""

    def close(self, meta: dict[str, Any]) -> None:
        """The run is complete: ``meta`` (meta.json's content) ends it."""

    def abort(self) -> None:
        """The run failed: drop what is incomplete."""


class MemorySink:
    """Keeps every stream in memory (:meth:`table`, :meth:`column`) and every sample, in
    the order received (``samples``; :meth:`samples_of`)."""

    def __init__(self) -> None:
        self.columns: dict[str, list[str]] = {}
        self._chunks: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {}
        self.meta: dict[str, Any] | None = None
        self.samples: list[Sample] = []

    def open_stream(self, name: str, columns: list[str]) -> None:
        """Start stream ``name`` of ``columns`` (``t_us`` [us] first)."""
        self.columns[name] = list(columns)
        self._chunks[name] = []

    def write_sample(self, sample: Sample) -> None:
        """Keep ``sample`` (its arrays, not copied: a sensor never reuses them)."""
        self.samples.append(sample)

    def write(self, name: str, t_us: np.ndarray, rows: np.ndarray) -> None:
        """Keep a copy of rows ``rows`` stamped ``t_us`` [us] of stream ``name``."""
        self._chunks[name].append((t_us.copy(), rows.copy()))

    def close(self, meta: dict[str, Any]) -> None:
        """Keep ``meta``."""
        self.meta = meta

    def abort(self) -> None:
        """Forget the meta (the run failed)."""
        self.meta = None

    def samples_of(self, kind: type) -> list:
        """The samples of type ``kind`` (e.g. :class:`fwavsim.sensors.samples.LidarScan`),
        in order."""
        return [s for s in self.samples if isinstance(s, kind)]

    def table(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """(t_us, rows) of stream ``name``."""
        chunks = self._chunks[name]
        if not chunks:
            return np.zeros(0, dtype=np.int64), np.zeros((0, len(self.columns[name]) - 1))
        return np.concatenate([c[0] for c in chunks]), np.concatenate([c[1] for c in chunks])

    def column(self, stream: str, name: str) -> np.ndarray:
        """Column ``name`` of stream ``stream`` (``t_us``: int64 [us])."""
        t_us, rows = self.table(stream)
        if name == "t_us":
            return t_us
        return rows[:, self.columns[stream].index(name) - 1]


class EpisodeDirectorySink:
    """Writes CSV (and Parquet) files, the samples' files (camera depth as
    ``depth_format``: ``png16`` or ``float32``) plus ``meta.json`` into ``directory``
    atomically.

    An existing ``directory`` is replaced only once the new one is complete.
    """

    def __init__(self, directory: str | Path, *, parquet: bool = True, depth_format: str = "png16"):
        # Here, not at the top: the encoder's kernels bring numba (as above).
        from fwavsim.io.encode import SampleEncoder

        self.directory = Path(directory)
        self.parquet = parquet
        self.directory.parent.mkdir(parents=True, exist_ok=True)
        self._tmp = partial_dir(self.directory)
        self._old = self.directory.parent / f".{self.directory.name}.old"
        if self._old.exists() and not self.directory.exists():
            # A swap was interrupted between its two renames: put the old episode back.
            os.replace(self._old, self.directory)
        if self._tmp.exists():
            shutil.rmtree(self._tmp)
        self._tmp.mkdir()
        self._csv: dict[str, Any] = {}
        self._parquet: dict[str, pq.ParquetWriter] = {}
        self._schemas: dict[str, pa.Schema] = {}
        self._columns: dict[str, list[str]] = {}
        self._files: list[Path] = []
        self._encoder = SampleEncoder(depth_format)

    def write_sample(self, sample: Sample) -> None:
        """Queue the files of ``sample`` (made on the encoder's threads) and write those
        made since the last call."""
        self._encoder.submit(sample)
        for path, data in self._encoder.ready():
            self.write_file(path, data)

    def write_file(self, path: str, data: bytes) -> None:
        """Write ``data`` to ``path`` (relative, with ``/``) in the episode directory."""
        rel = PurePosixPath(path)
        if rel.is_absolute() or ".." in rel.parts:
            raise ValueError(f"file path {path!r} must stay inside the episode directory")
        target = self._tmp / rel
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_bytes(data)
        self._files.append(target)

    def open_stream(self, name: str, columns: list[str]) -> None:
        """Open ``<name>.csv`` (and ``.parquet``) of ``columns`` (``t_us`` [us] first)."""
        self._columns[name] = list(columns)
        schema = pa.schema(
            [pa.field("t_us", pa.int64())] + [pa.field(c, pa.float64()) for c in columns[1:]]
        )
        self._schemas[name] = schema
        self._csv[name] = pacsv.CSVWriter(
            self._tmp / f"{name}.csv", schema, write_options=CSV_OPTIONS
        )
        if self.parquet:
            self._parquet[name] = pq.ParquetWriter(self._tmp / f"{name}.parquet", schema)

    def write(self, name: str, t_us: np.ndarray, rows: np.ndarray) -> None:
        """Append rows ``rows`` stamped ``t_us`` [us] to stream ``name``'s files."""
        if len(t_us) == 0:
            return
        arrays = [pa.array(t_us, pa.int64())] + [pa.array(rows[:, i]) for i in range(rows.shape[1])]
        table = pa.Table.from_arrays(arrays, schema=self._schemas[name])
        self._csv[name].write_table(table)
        if self.parquet:
            self._parquet[name].write_table(table)

    def _close_files(self, sync: bool = False) -> None:
        for kind, writers in (("csv", self._csv), ("parquet", self._parquet)):
            for name, writer in writers.items():
                writer.close()
                if sync:
                    _fsync_path(self._tmp / f"{name}.{kind}")
        self._csv.clear()
        self._parquet.clear()

    def close(self, meta: dict[str, Any]) -> None:
        """Publish the episode directory. An existing one is replaced only if it holds no
        file this episode does not write (FileExistsError otherwise: a user's file is never
        deleted); on any error the partial directory is removed."""
        try:
            for path, data in self._encoder.ready(final=True):
                self.write_file(path, data)
            self._encoder.close()
            self._close_files(sync=True)
            for path in self._files:
                _fsync_path(path)
            with (self._tmp / "meta.json").open("w") as fh:
                fh.write(_json.dumps(meta, indent=2, sort_keys=True) + "\n")
                fh.flush()
                os.fsync(fh.fileno())
            _fsync_path(self._tmp)  # the directory entries, before the rename publishes them
            if self.directory.exists():
                extra = sorted(relative_files(self.directory) - relative_files(self._tmp))
                if extra:
                    raise ForeignFilesError(
                        f"{self.directory} holds files this episode does not write "
                        f"({', '.join(extra)}): not replacing it; move them away or choose "
                        "another output directory"
                    )
        except BaseException:
            self.abort()
            raise
        old = None
        if self.directory.exists():
            old = self._old
            if old.exists():
                shutil.rmtree(old)
            os.replace(self.directory, old)
        os.replace(self._tmp, self.directory)
        _fsync_path(self.directory.parent)
        if old is not None:
            shutil.rmtree(old)

    def abort(self) -> None:
        """Drop the partial directory (also when closing its files fails, e.g. on a full
        disk)."""
        self._encoder.close()
        for writer in (*self._csv.values(), *self._parquet.values()):
            try:
                writer.close()
            except OSError:
                # pyarrow's ParquetWriter retries a failed close from __del__ and prints
                # the error again; the file is being deleted anyway.
                if isinstance(writer, pq.ParquetWriter):
                    writer.is_open = False
        self._csv.clear()
        self._parquet.clear()
        shutil.rmtree(self._tmp, ignore_errors=True)


def relative_files(directory: Path) -> set[str]:
    """Every file under ``directory``, as relative POSIX paths."""
    return {p.relative_to(directory).as_posix() for p in directory.rglob("*") if p.is_file()}
