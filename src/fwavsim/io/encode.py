"""The episode files of the sensors' samples (:mod:`fwavsim.sensors.samples`; layouts in
docs/sensors.md), made by :class:`SampleEncoder` for
:class:`fwavsim.io.sinks.EpisodeDirectorySink`:

- :class:`~fwavsim.sensors.samples.CameraInfo`: ``camera/camera_info.json``;
- :class:`~fwavsim.sensors.samples.CameraFrame` ``NNNNNN``: ``camera/rgb/NNNNNN.png``,
  ``camera/depth/NNNNNN.png`` (uint16 millimetres, 0 = nothing within 65.535 m; depth
  format ``png16``) or ``.f32`` (float32 metres; ``float32``), ``camera/class/NNNNNN.png``
  (uint8 class ids), ``camera/instance/NNNNNN.png`` (uint16 instance ids),
  ``camera/flow/NNNNNN.f32`` (float32 (h, w, 2) [px/s]), each where the frame has it;
- :class:`~fwavsim.sensors.samples.LidarScan` ``NNNNNN``: its point arrays' bytes,
  ``lidar/NNNNNN.bin`` (points: the KITTI velodyne layout), ``.extra.bin`` and
  ``.label`` (the SemanticKITTI layout), ``.boxes.csv`` (:data:`BOX_HEADER`) and
  ``.poses.bin`` (its casts' poses, float64 (k, 8) little-endian,
  :data:`fwavsim.io.deskew.POSE_COLUMNS`).
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor

import numpy as np
from isal import isal_zlib
from numba import njit

from fwavsim._json import dumps as strict_json
from fwavsim.sensors.samples import CameraFrame, CameraInfo, LidarScan, Sample
from fwavsim.world.semantics import CLASSES

BOX_HEADER = "instance,class_id,class,cx,cy,cz,sx,sy,sz,qw,qx,qy,qz,points"
_BOX_ROW = "%d,%d,%s," + ",".join(["%.9g"] * 10) + ",%d"

Files = list[tuple[str, bytes]]


class SampleEncoder:
    """Turns samples into their files, (relative path, bytes), handed back in the order
    the samples came; PNGs and scan files are made on ``workers`` threads beside the
    physics (ISA-L and numpy release the GIL), so a sample's files come with a later
    :meth:`ready`, all with ``final``. ``depth_format``: ``png16`` or ``float32``."""

    def __init__(self, depth_format: str = "png16", workers: int = 2):
        self.depth_format = depth_format
        self._pool = ThreadPoolExecutor(max_workers=workers)
        self._queue: list[Future | Files] = []

    def submit(self, sample: Sample) -> None:
        """Queue the files of ``sample``."""
        if isinstance(sample, CameraInfo):
            self._queue.append([("camera/camera_info.json", camera_info_json(sample))])
        elif isinstance(sample, CameraFrame):
            self._frame(sample)
        elif isinstance(sample, LidarScan):
            self._later(scan_files, sample)
        else:
            raise TypeError(f"no files for a {type(sample).__name__}")

    def ready(self, final: bool = False) -> Files:
        """The files made since the last call, in order; with ``final`` all of them
        (waiting for the workers)."""
        out: Files = []
        while self._queue and (final or _done(self._queue[0])):
            item = self._queue.pop(0)
            out += item.result() if isinstance(item, Future) else item
        return out

    def close(self) -> None:
        """Stop the workers, dropping what is still queued."""
        self._pool.shutdown(wait=True, cancel_futures=True)
        self._queue.clear()

    def _later(self, make: Callable[..., Files], *args) -> None:
        self._queue.append(self._pool.submit(make, *args))

    def _frame(self, f: CameraFrame) -> None:
        stem = f"{f.index:06d}"
        if f.flow_px_s is not None:
            self._queue.append([(f"camera/flow/{stem}.f32", f.flow_px_s.astype("<f4").tobytes())])
        self._later(_png_file, f"camera/rgb/{stem}.png", f.rgb)
        if f.depth_m is not None:
            if self.depth_format == "png16":
                self._later(_depth_png_file, f"camera/depth/{stem}.png", f.depth_m)
            else:
                self._queue.append(
                    [(f"camera/depth/{stem}.f32", f.depth_m.astype("<f4").tobytes())]
                )
        if f.class_id is not None:
            self._later(_png_file, f"camera/class/{stem}.png", f.class_id)
            self._later(_png_file, f"camera/instance/{stem}.png", f.instance)


def _done(item: Future | Files) -> bool:
    return not isinstance(item, Future) or item.done()


def _png_file(path: str, img: np.ndarray) -> Files:
    return [(path, png(img))]


def _depth_png_file(path: str, depth_m: np.ndarray) -> Files:
    return [(path, png(depth_mm(depth_m)))]


def camera_info_record(info: CameraInfo) -> dict:
    """The content of ``camera/camera_info.json`` (SI units, K [px])."""
    return {
        "width": info.width,
        "height": info.height,
        "K": info.K.tolist(),
        "distortion": [],
        "hfov_deg": info.hfov_deg,
        "fovy_deg": info.fovy_deg,
        "rate_hz": info.rate_hz,
        "readout_s": info.readout_s,
        "bands": info.bands,
        "blur": info.blur,
        "mount_position_m": list(info.mount_position_m),
        "mount_rpy_deg": list(info.mount_rpy_deg),
        "axes": "OpenCV: x right, y down, z forward; the index pose is MuJoCo's camera "
        "frame (x right, y up, looking along -z), world",
        "depth": "png16: uint16 millimetres along the optical axis, 0 = none; float32: metres",
    }


def camera_info_json(info: CameraInfo) -> bytes:
    """``camera/camera_info.json`` of ``info``, as bytes."""
    return strict_json(camera_info_record(info), indent=2).encode()


@njit(cache=True)
def _depth_mm(depth, out):
    """Depth [m] (float32) as uint16 millimetres, rounded half to even; 0 where none or
    beyond 65.535 m."""
    for i in range(depth.shape[0]):
        for j in range(depth.shape[1]):
            mm = np.rint(depth[i, j] * np.float32(1000.0))
            out[i, j] = np.uint16(mm) if 0.0 < mm <= 65535.0 else 0


def depth_mm(depth_m: np.ndarray) -> np.ndarray:
    """Depth (h, w) float32 [m] as the png16 format's uint16 millimetres (0: none)."""
    mm = np.empty(depth_m.shape, np.uint16)
    _depth_mm(depth_m, mm)
    return mm


def stored_depth_m(depth_m: np.ndarray, depth_format: str) -> np.ndarray:
    """Depth (h, w) float32 [m] as a reader of its file gets it back (png16: whole
    millimetres; 0 = none)."""
    if depth_format == "png16":
        return depth_mm(depth_m).astype(np.float32) / 1000.0
    return depth_m.astype("<f4")


def scan_files(scan: LidarScan) -> Files:
    """The five files of ``scan``: points, extra, labels, boxes and the casts' poses."""
    stem = f"lidar/{scan.index:06d}"
    return [
        (f"{stem}.bin", scan.points.tobytes()),
        (f"{stem}.extra.bin", scan.extra.tobytes()),
        (f"{stem}.label", scan.label.tobytes()),
        (f"{stem}.boxes.csv", boxes_csv(scan.boxes)),
        (f"{stem}.poses.bin", scan.poses.astype("<f8").tobytes()),
    ]


def _box_lines(boxes: np.ndarray) -> list[str]:
    """The :data:`BOX_HEADER` CSV rows of ``boxes`` (one %-format a row: 5x faster than
    one per value, the same text)."""
    return [
        _BOX_ROW % (b[0], b[1], CLASSES[int(b[1])].name, *b[2:12], b[12]) for b in boxes.tolist()
    ]


def boxes_csv(boxes: np.ndarray) -> bytes:
    """A scan's boxes (m, 13) as its ``.boxes.csv``."""
    return "".join(f"{line}\n" for line in [BOX_HEADER, *_box_lines(boxes)]).encode()


def box_records(boxes: np.ndarray) -> list[dict[str, str]]:
    """A scan's boxes (m, 13) as the rows of its ``.boxes.csv`` read back ({column: text},
    9 significant digits), as :meth:`fwavsim.io.reader.Episode.scan` gives them."""
    names = BOX_HEADER.split(",")
    return [dict(zip(names, line.split(","))) for line in _box_lines(boxes)]


def png(img: np.ndarray) -> bytes:
    """A PNG of ``img``: (h, w, 3) uint8 RGB, (h, w) uint8 or uint16 grey (lossless).

    Written here rather than with PIL, whose PNG writer takes zlib's deflate and its own
    row filters: at its fastest level that took 13 ms for a 320 x 240 frame of the room
    and 50-70 ms at 640 x 480 with noise, more than the frame's render, and the camera's
    worker could not keep up. Here every row takes the Up filter (one numpy subtraction)
    and the rows are deflated by ISA-L (python-isal) at its level 1: 3.3 ms for a
    640 x 480 room frame against 11.8 ms for zlib's level 1, in a file no larger. Any
    PNG reader decodes it (tested against PIL)."""
    a = np.ascontiguousarray(img)
    if a.dtype == np.uint16:
        a = a.astype(">u2")  # PNG samples are big-endian
    h, w = a.shape[:2]
    channels = 1 if a.ndim == 2 else a.shape[2]
    raw = a.view(np.uint8).reshape(h, -1)
    rows = np.empty((h, raw.shape[1] + 1), np.uint8)
    rows[:, 0] = 2  # the Up filter: each byte less the one above it, modulo 256
    rows[0, 1:] = raw[0]
    np.subtract(raw[1:], raw[:-1], out=rows[1:, 1:])
    header = struct.pack(">IIBBBBB", w, h, 8 * a.dtype.itemsize, {1: 0, 3: 2}[channels], 0, 0, 0)
    return (
        b"\x89PNG\r\n\x1a\n"
        + _chunk(b"IHDR", header)
        + _chunk(b"IDAT", isal_zlib.compress(rows.data, 1))
        + _chunk(b"IEND", b"")
    )


def _chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))
