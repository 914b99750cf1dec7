"""What the sensors hand to the sinks besides their index rows: plain data (numpy arrays
and numbers), with no file format in them. :mod:`fwavsim.io.encode` turns each into its
episode files (docs/sensors.md); a live sink (the ROS 2 bridge) publishes the arrays as
they are; :class:`fwavsim.io.sinks.MemorySink` keeps them.

Times are integer microseconds of simulated time (``t_us``, the streams' clock); lengths
in metres, angles in radians unless named ``_deg``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class CameraInfo:
    """The camera's calibration and timing, once per episode (before its first frame).

    ``K`` (3, 3) [px] is the pinhole matrix in OpenCV axes (x right, y down, z forward),
    no lens distortion; the mount is in the fuselage frame."""

    width: int  # [px]
    height: int  # [px]
    K: np.ndarray  # (3, 3) float64 [px]
    hfov_deg: float
    fovy_deg: float
    rate_hz: float  # frames per second
    readout_s: float  # rolling-shutter readout [s]; 0: global shutter
    bands: int  # rolling-shutter bands (rows b h / bands .. (b + 1) h / bands)
    blur: str  # subframes | kernel | off
    mount_position_m: tuple[float, float, float]
    mount_rpy_deg: tuple[float, float, float]


@dataclass(frozen=True)
class CameraFrame:
    """One camera frame (h x w pixels; rows top to bottom, columns left to right).

    Stamps: ``t_us`` the exposure start of the first band (the frame's index row), each
    band's exposure start in ``band_start_us`` (rolling shutter: band ``b`` starts ``b R /
    B`` later; one entry a band, all equal for a global shutter), ``t_mid_us`` the
    frame's mid-exposure ``t_us + R / 2 + T / 2``: the time of its pose. The ground truth
    (depth, class, instance, flow; rendered without blur or noise) is taken band by band:
    band ``b``'s rows at its mid-exposure ``band_mid_us[b]`` (``band_start_us[b] + T / 2``
    on a physics tick), the instant its image rows are centred on. Under blur a label is
    what the pixel saw then, or with the camera's ``labels = "majority"`` (class and
    instance) what it saw in most of the band's sub-frames."""

    index: int  # frame number, from 0
    t_us: int
    t_mid_us: int
    band_start_us: np.ndarray  # (bands,) int64 [us]
    band_mid_us: np.ndarray  # (bands,) int64 [us], when each band's labels were taken
    exposure_s: float  # of every band [s]
    rgb: np.ndarray  # (h, w, 3) uint8, sRGB
    depth_m: np.ndarray | None  # (h, w) float32 [m] along the optical axis, 0 = none
    class_id: np.ndarray | None  # (h, w) uint8 (fwavsim.world.semantics.CLASSES)
    instance: np.ndarray | None  # (h, w) uint16, 0 = no object
    flow_px_s: np.ndarray | None  # (h, w, 2) float64 [px/s], u then v (static scene)


@dataclass(frozen=True)
class LidarScan:
    """One LiDAR scan: its returns, the sensor pose of each cast and the oriented boxes of
    the objects they hit.

    ``t_us`` is the time of its first rays (its first cast), of the sensor pose its index
    row gives and of the frame its boxes are in; a point is in the sensor frame (x
    forward, y left, z up) at its own time ``t_us + time_offset_s``, the time of the cast
    that made it. Point arrays in the layouts of the scan files: ``points`` (n, 4) float32
    x, y, z [m], intensity (reflectivity x |cos incidence|); ``extra`` (n, 4) float32 time
    offset [s], ring, instance id, class id; ``label`` (n,) uint32 class | instance << 16.
    ``poses`` (k, 8) float64, one row per cast
    (:data:`fwavsim.io.deskew.POSE_COLUMNS`): its time offset [s] (the float32 of which
    is its points' offset), the sensor's position [m] and quaternion w, x, y, z
    (sensor-to-world) in the world then, the first at offset 0; one row in instantaneous
    mode.
    ``boxes`` (m, 13) float64, one row per object hit (instance, class id, centre [m],
    size [m], quaternion w, x, y, z with w >= 0, its points;
    :data:`fwavsim.io.encode.BOX_HEADER` less the class name), in the sensor frame at
    ``t_us``: a static object where it stands, a moving one at the cast nearest the mean
    time of its points (:func:`fwavsim.io.deskew.deskew` puts the points in that
    frame)."""

    index: int  # scan number, from 0
    t_us: int
    points: np.ndarray
    extra: np.ndarray
    label: np.ndarray
    boxes: np.ndarray
    poses: np.ndarray

    @property
    def time_offset_s(self) -> np.ndarray:
        """Each point's time after ``t_us`` [s], (n,) float32."""
        return self.extra[:, 0]

    @property
    def ring(self) -> np.ndarray:
        """Each point's ring (channel) number, (n,) int."""
        return self.extra[:, 1].astype(int)

    @property
    def instance(self) -> np.ndarray:
        """Each point's instance id (0: no object), (n,) int."""
        return self.extra[:, 2].astype(int)

    @property
    def class_id(self) -> np.ndarray:
        """Each point's class id, (n,) int."""
        return self.extra[:, 3].astype(int)


Sample = CameraInfo | CameraFrame | LidarScan
