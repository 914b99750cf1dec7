"""The sensors (``sensors``): the IMU, the LiDAR, the camera and motion capture, their presets and
the load-time checks of their working memory."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field, model_validator

from fwavsim.config.schema.base import MIN_RATE_HZ, Angle, Angles3, Offset3, Strict, _mib

IMU_PRESET_NAMES = Literal["ideal", "paper", "adis16448", "bmi088", "icm-42688-p"]


class ImuConfig(Strict):
    """A MEMS IMU on the fuselage (``fwavsim.sensors.imu``): a noise ``preset`` and
    optional overrides of its parameters (None: the preset's value)."""

    rate_hz: float = Field(
        1000.0, ge=MIN_RATE_HZ, le=1e5, description="output rate, divides physics"
    )
    offset_s: float = Field(0.0, ge=0.0, le=10.0, description="first sample after it, whole steps")
    filter: Literal["average", "none"] = Field(
        "average", description="mean over the output period (anti-alias) or point sampling"
    )
    position_m: Offset3 | None = Field(None, description="in the fuselage frame; None: its CoM")
    rpy_deg: Angles3 = Field((0.0, 0.0, 0.0), description="mount orientation in the fuselage frame")
    preset: IMU_PRESET_NAMES = "adis16448"
    gyro_noise_density: float | None = Field(None, ge=0.0, le=1.0, description="rad/s/sqrt(Hz)")
    gyro_random_walk: float | None = Field(None, ge=0.0, le=1.0, description="rad/s^2/sqrt(Hz)")
    accel_noise_density: float | None = Field(None, ge=0.0, le=10.0, description="m/s^2/sqrt(Hz)")
    accel_random_walk: float | None = Field(None, ge=0.0, le=10.0, description="m/s^3/sqrt(Hz)")
    gyro_sigma: float | None = Field(None, ge=0.0, le=10.0, description="rad/s per sample")
    accel_sigma: float | None = Field(None, ge=0.0, le=100.0, description="m/s^2 per sample")
    gyro_turn_on_bias: float | None = Field(None, ge=0.0, le=1.0, description="std, rad/s")
    accel_turn_on_bias: float | None = Field(None, ge=0.0, le=10.0, description="std, m/s^2")
    scale_factor_std: float | None = Field(None, ge=0.0, le=0.1, description="fraction")
    misalignment_std_deg: float | None = Field(None, ge=0.0, le=10.0)
    vibration_gain: float | None = Field(
        None,
        ge=0.0,
        le=100.0,
        description="extra accel noise per sample [m/s^2] per m/s of turbulence sigma",
    )


class MocapConfig(Strict):
    """A motion-capture system (``fwavsim.sensors.mocap``): fuselage poses at ``rate_hz``
    with noise, latency and dropouts in bursts; the defaults are a lab's Vicon or
    OptiTrack setup (docs/control.md)."""

    rate_hz: float = Field(100.0, ge=10.0, le=1000.0, description="frame rate, divides physics")
    offset_s: float = Field(0.0, ge=0.0, le=10.0, description="first frame after it, whole steps")
    latency_s: float = Field(
        0.01, ge=0.0, le=0.2, description="capture to use [s], whole physics steps"
    )
    position_sigma_m: float = Field(5e-4, ge=0.0, le=0.1, description="per axis [m]")
    attitude_sigma_deg: float = Field(0.2, ge=0.0, le=10.0, description="per axis [deg]")
    dropout_probability: float = Field(
        0.01, ge=0.0, le=0.5, description="a tracked frame starting a dropout"
    )
    dropout_mean_frames: float = Field(
        3.0, ge=1.0, le=1000.0, description="mean dropout length [frames]"
    )


LIDAR_PRESET_NAMES = Literal["vlp-16", "os1-64", "os-128", "livox-avia", "user"]
# The pattern sizes of fwavsim.sensors.lidar.LIDAR_PRESETS (which imports MuJoCo; a test
# keeps the two equal), for the load-time size check.
LIDAR_PRESET_SIZES: dict[str, dict[str, int]] = {
    "vlp-16": {"channels": 16, "columns": 1800},
    "os1-64": {"channels": 64, "columns": 1024},
    "os-128": {"channels": 128, "columns": 2048},
    "livox-avia": {"points_per_s": 240_000},
}
# Working memory per ray of a scan (fwavsim.sensors.lidar): the pattern (direction 24 B,
# time offset 8, ring 8), the cast (world direction 24, range 8, geom id 4, normal 24,
# noise 8, keep 1, points 16, extra 16, label 4), the scan's concatenation and its file
# bytes (2 x 36) and the box lookup (8): ~225 B, rounded up for temporaries.
LIDAR_BYTES_PER_RAY = 256
# 2^22 rays per scan (~1 GiB of working memory): 16x an OS-128 at 2048 columns (262 144),
# 17x a Livox Avia integrated for a whole second (240 000 points at 1 Hz).
MAX_LIDAR_RAYS = 2**22
Elevation = Annotated[float, Field(ge=-90.0, le=90.0, allow_inf_nan=False)]


def lidar_rays_per_scan(lidar: LidarConfig) -> int:
    """Rays cast per scan: channels x columns (spinning), points_per_s / rate_hz (rosette,
    as ``fwavsim.pipeline.make_lidar`` rounds it), or the user pattern's length."""
    preset = LIDAR_PRESET_SIZES.get(lidar.preset, {})

    def pick(name: str) -> int:
        value = getattr(lidar, name)
        return value if value is not None else preset[name]

    if lidar.preset == "user":
        return len(lidar.azimuth_deg or ())
    if lidar.preset == "livox-avia":
        return int(pick("points_per_s") / lidar.rate_hz)
    return pick("channels") * pick("columns")


def lidar_scan_bytes(rays: int) -> int:
    """Estimated working memory [bytes] of a scan of ``rays`` rays."""
    return rays * LIDAR_BYTES_PER_RAY


class LidarReturnConfig(Strict):
    """Return-rate model (``fwavsim.sensors.lidar``): each ray is kept with probability
    ``p0 exp(-k_turbulence sigma_turb - k_rate |omega| - k_aoa max(0, |alpha| - alpha0))``."""

    enabled: bool = False
    p0: float = Field(1.0, gt=0.0, le=1.0)
    k_turbulence: float = Field(0.0, ge=0.0, le=100.0, description="1/(m/s)")
    k_rate: float = Field(0.0, ge=0.0, le=100.0, description="1/(rad/s)")
    k_aoa: float = Field(0.0, ge=0.0, le=100.0, description="1/rad")
    aoa_threshold_deg: float = Field(20.0, ge=0.0, le=180.0)


class LidarConfig(Strict):
    """A LiDAR on the fuselage (``fwavsim.sensors.lidar``): a ``preset`` pattern and range
    model, each value overridable (None: the preset's)."""

    preset: LIDAR_PRESET_NAMES = "vlp-16"
    rate_hz: float = Field(10.0, ge=MIN_RATE_HZ, le=1000.0, description="scans per second")
    offset_s: float = Field(0.0, ge=0.0, le=10.0)
    mode: Literal["instantaneous", "sweep"] = "instantaneous"
    sweep_slice_s: float = Field(1e-3, gt=0.0, le=1.0, description="sweep time resolution")
    channels: int | None = Field(None, ge=1, le=512)
    vertical_fov_deg: tuple[Elevation, Elevation] | None = None
    columns: int | None = Field(None, ge=1, le=100000, description="azimuths per scan")
    rosette_fov_deg: float | None = Field(None, gt=0.0, le=180.0)
    points_per_s: int | None = Field(None, ge=1, le=10_000_000)
    azimuth_deg: list[Angle] | None = Field(
        None, max_length=MAX_LIDAR_RAYS, description="user pattern"
    )
    elevation_deg: list[Elevation] | None = Field(
        None, max_length=MAX_LIDAR_RAYS, description="user pattern"
    )
    time_offset_s: list[Annotated[float, Field(ge=0.0, le=1.0)]] | None = Field(
        None, max_length=MAX_LIDAR_RAYS, description="user pattern, each < 1 / rate_hz"
    )
    min_range_m: float = Field(0.1, ge=0.0, le=100.0)
    max_range_m: float | None = Field(None, gt=0.0, le=1000.0)
    range_noise_m: float | None = Field(None, ge=0.0, le=1.0, description="std")
    position_m: Offset3 = Field((0.0, 0.0, 0.02), description="mount in the fuselage frame")
    rpy_deg: Angles3 = (0.0, 0.0, 0.0)
    returns: LidarReturnConfig = LidarReturnConfig()

    @model_validator(mode="after")
    def _pattern(self) -> LidarConfig:
        fov = self.vertical_fov_deg
        if fov is not None and not (-90.0 <= fov[0] <= fov[1] <= 90.0):
            raise ValueError(f"vertical_fov_deg={fov}: need -90 <= low <= high <= 90")
        if self.preset == "user":
            az, el = self.azimuth_deg, self.elevation_deg
            if not az or el is None or len(az) != len(el):
                raise ValueError(
                    "preset 'user' needs azimuth_deg and elevation_deg of equal length"
                )
            if any(not -90.0 <= e <= 90.0 for e in el):
                raise ValueError("elevation_deg values must be in [-90, 90]")
            if self.time_offset_s is not None and len(self.time_offset_s) != len(az):
                raise ValueError("time_offset_s must have one value per ray")
        if self.time_offset_s is not None and any(
            not 0.0 <= t < 1.0 / self.rate_hz for t in self.time_offset_s
        ):
            raise ValueError("time_offset_s values must lie in [0, 1 / rate_hz)")
        if self.max_range_m is not None and self.max_range_m <= self.min_range_m:
            raise ValueError("max_range_m must exceed min_range_m")
        rays = lidar_rays_per_scan(self)
        if rays < 1:
            raise ValueError(
                f"points_per_s / rate_hz = {rays} rays per scan: need at least one "
                f"(points_per_s >= rate_hz = {self.rate_hz})"
            )
        if rays > MAX_LIDAR_RAYS:
            raise ValueError(
                f"{rays:,} rays per scan (channels x columns, points_per_s / rate_hz or the "
                f"user pattern's length) would need ~{_mib(lidar_scan_bytes(rays))} of memory "
                f"per scan ({LIDAR_BYTES_PER_RAY} B per ray); at most {MAX_LIDAR_RAYS:,} rays "
                f"(~{_mib(lidar_scan_bytes(MAX_LIDAR_RAYS))})"
            )
        return self


CAMERA_PRESET_NAMES = Literal["ov7251", "ov5647", "imx219", "custom"]
# Working memory per pixel of a frame (fwavsim.sensors.camera and .render): the float32
# radiance sums (12 B) and their mean (12), the shot and read noise (24), the rendered
# band and its flipped copy (6), the 8-bit output (3), depth (float32 4, float64
# conversion 8, copies 8, millimetres 8 + 2), segmentation (int64 colour 24, ids 8 + 4,
# instance and class 16 + 3), optical flow (float64 2 x 8 + grids 48): ~210 B, rounded
# up. Memory does not grow with the sub-frames (they accumulate into the sums); the
# rendering work does: every sub-frame renders the whole image once.
CAMERA_BYTES_PER_PIXEL = 256
# Pixels rendered per frame (width x height x max_subframes): 32 sub-frames of the largest
# image (1280 x 720), 7x the IMX219 preset at 8 sub-frames (820 x 616 x 8 = 4.0 M); a
# software renderer (llvmpipe) takes tens of ms per megapixel.
MAX_CAMERA_SUBFRAME_PIXELS = 1280 * 720 * 32


def camera_frame_bytes(width: int, height: int) -> int:
    """Estimated working memory [bytes] of one ``width`` x ``height`` frame."""
    return width * height * CAMERA_BYTES_PER_PIXEL


def camera_subframe_pixels(width: int, height: int, max_subframes: int) -> int:
    """Pixels rendered for one frame at most: the image once per sub-frame."""
    return width * height * max_subframes


CAMERA_PRESETS: dict[str, dict] = {
    # Small-FWAV cameras; readout times marked "estimated" come from the frame rate limit.
    "ov7251": {
        "width": 640,
        "height": 480,
        "hfov_deg": 86.0,
        "max_rate_hz": 120.0,
        "readout_s": 0.0,
        "bands": 1,
        "source": "OmniVision OV7251 global-shutter VGA, 120 fps (datasheet); FOV of a "
        "typical M12 lens",
    },
    "ov5647": {
        "width": 640,
        "height": 480,
        "hfov_deg": 62.0,
        "max_rate_hz": 90.0,
        "readout_s": 0.010,
        "bands": 24,
        "source": "OmniVision OV5647 rolling shutter, VGA 90 fps, 53.5 x 41.4 deg "
        "... 62 deg module lens; readout estimated from 90 fps",
    },
    "imx219": {
        "width": 820,
        "height": 616,
        "hfov_deg": 77.0,
        "max_rate_hz": 60.0,
        "readout_s": 0.016,
        "bands": 32,
        "source": "Sony IMX219 binned 2x2, rolling shutter, 60 fps (RPi v2 "
        "module: 62.2 deg; 77 deg lens variant); readout estimated from 60 fps",
    },
}


class CameraConfig(Strict):
    """A camera on the fuselage (``fwavsim.sensors.camera``): a ``preset`` (resolution,
    FOV, rate limit, readout) with overrides (None: the preset's). Depth, class, instance
    and flow are ground truth taken band by band, each rolling-shutter band's rows at that
    band's mid-exposure (a global shutter: once), the instant its image rows are centred
    on; under blur a label is what the pixel saw then (or see ``labels``)."""

    preset: CAMERA_PRESET_NAMES = "ov7251"
    rate_hz: float = Field(30.0, ge=MIN_RATE_HZ, le=1000.0, description="frames per second")
    offset_s: float = Field(0.0, ge=0.0, le=10.0)
    width: int | None = Field(None, ge=1, le=1280)
    height: int | None = Field(None, ge=1, le=720)
    hfov_deg: float | None = Field(None, gt=0.0, lt=180.0, description="horizontal FOV")
    readout_s: float | None = Field(None, ge=0.0, le=1.0, description="0: global shutter")
    bands: int | None = Field(None, ge=1, le=720, description="rolling-shutter bands")
    exposure_s: float = Field(0.005, gt=0.0, le=1.0, description="initial / fixed")
    gain: float = Field(1.0, ge=1.0, le=64.0)
    auto_exposure: bool = True
    ae_target: float = Field(0.18, gt=0.0, lt=1.0, description="mean linear brightness")
    ae_rate: float = Field(0.5, gt=0.0, le=1.0, description="log-error fraction per frame")
    min_exposure_s: float = Field(1e-5, gt=0.0, le=1.0)
    max_exposure_s: float = Field(0.02, gt=0.0, le=1.0)
    max_gain: float = Field(16.0, ge=1.0, le=64.0)
    noise: bool = True
    full_well_e: float = Field(10000.0, gt=0.0, le=1e6)
    read_noise_e: float = Field(5.0, ge=0.0, le=1000.0)
    bits: int = Field(10, ge=8, le=16)
    blur: Literal["subframes", "kernel", "off"] = "subframes"
    max_subframes: int = Field(8, ge=1, le=256)
    vibration_std_m: float = Field(1e-4, ge=0.0, le=0.01, description="per frame, per axis")
    depth: bool = True
    segmentation: bool = True
    labels: Literal["mid", "majority"] = Field(
        "mid",
        description="class and instance under blur: what the pixel saw at its band's "
        "mid-exposure, or the object it saw in most of the band's sub-frames (ties: the "
        "mid-exposure's; a segmentation render at every sub-frame tick)",
    )
    depth_format: Literal["png16", "float32"] = "png16"
    optical_flow: bool = Field(False, description="ground-truth flow, static scene [px/s]")
    position_m: Offset3 = Field((0.03, 0.0, 0.0), description="mount in the fuselage frame")
    rpy_deg: Angles3 = Field((0.0, 0.0, 0.0), description="0: looking along body +x")
    backend: Literal["auto", "egl", "osmesa"] = "auto"
    msaa_samples: int = Field(0, ge=0, le=16, description="costly on llvmpipe")
    shadows: bool = Field(False, description="costly on llvmpipe")


class SensorsConfig(Strict):
    """The sensors of an episode, each on its own clock (rate and offset)."""

    imu: ImuConfig | None = None
    lidar: LidarConfig | None = None
    camera: CameraConfig | None = None
    mocap: MocapConfig | None = None

    @model_validator(mode="after")
    def _camera_timing(self) -> SensorsConfig:
        c = self.camera
        if c is None:
            return self
        preset = CAMERA_PRESETS.get(c.preset, {})
        period = 1.0 / c.rate_hz
        max_rate = preset.get("max_rate_hz")
        if max_rate is not None and c.rate_hz > max_rate:
            raise ValueError(f"camera.rate_hz={c.rate_hz} above the {c.preset}'s {max_rate} Hz")
        readout = c.readout_s if c.readout_s is not None else preset.get("readout_s", 0.0)
        if readout >= period:
            raise ValueError(
                f"camera.readout_s={readout} must be shorter than the frame "
                f"period 1 / camera.rate_hz = {period:g} s"
            )
        if c.exposure_s + readout >= period:
            raise ValueError(
                f"camera.exposure_s={c.exposure_s} plus readout {readout} s must "
                f"be shorter than the frame period 1 / camera.rate_hz = "
                f"{period:g} s"
            )
        if c.min_exposure_s > c.max_exposure_s:
            raise ValueError("camera.min_exposure_s must not exceed max_exposure_s")
        if c.preset == "custom" and (c.width is None or c.height is None or c.hfov_deg is None):
            raise ValueError("camera preset 'custom' needs width, height and hfov_deg")
        bands = c.bands if c.bands is not None else preset.get("bands", 1)
        height = c.height if c.height is not None else preset.get("height")
        if height is not None and bands > height:
            raise ValueError(
                f"camera.bands={bands} must not exceed the image height {height} "
                "(a band is at least one row)"
            )
        width = c.width if c.width is not None else preset.get("width")
        if width is not None and height is not None:
            pixels = camera_subframe_pixels(width, height, c.max_subframes)
            if c.blur == "subframes" and pixels > MAX_CAMERA_SUBFRAME_PIXELS:
                raise ValueError(
                    f"camera.width x height x max_subframes = {width} x {height} x "
                    f"{c.max_subframes} = {pixels:,} pixels rendered per frame; at most "
                    f"{MAX_CAMERA_SUBFRAME_PIXELS:,} (the frame itself needs "
                    f"~{_mib(camera_frame_bytes(width, height))} of memory, "
                    f"{CAMERA_BYTES_PER_PIXEL} B per pixel; each sub-frame renders it again)"
                )
        return self
