"""A camera: RGB, metric depth and segmentation rendered offscreen on the simulated
vehicle, with the effects that make flapping-wing perception hard.

Geometry: a pinhole camera on the fuselage (mount position and roll-pitch-yaw; zero
angles look along body +x). Intrinsics from the resolution and horizontal FOV:
``fx = fy = (w / 2) / tan(hfov / 2)``, principal point at the image centre
``((w - 1) / 2, (h - 1) / 2)`` (pixel centres at integers, OpenCV axes: u right, v down,
optical axis z forward); no lens distortion.

Timing: frame ``j`` starts at tick ``offset + j P`` (j >= 1); with a rolling shutter the
image is read out in ``bands`` bands, band ``b`` exposed over
``[t0 + b R / B, t0 + b R / B + T]`` (``R`` readout time, ``T`` exposure); a global shutter
has ``R = 0``. Band ``b``'s mid-exposure is the tick of ``t0 + b R / B + T / 2``; the
frame records the wingbeat phase there, per band, so images are synchronised to the
wingbeat.

Motion blur (``blur``): ``subframes`` integrates each band over its exposure by rendering
``n`` sub-frames at the true poses within it (``n`` from the image-space motion when the
band's exposure starts: one per pixel of motion, at most ``max_subframes``; with a rolling
shutter the sub-frame offsets from mid-exposure are whole band steps ``R / B``, the same
for every band and symmetric about it, so bands exposed together share one render of
their rows and each band's sub-frames average to its mid-exposure); ``kernel`` (the seed
paper's method, kept for comparison) renders once per band at mid-exposure and smears it
along the image motion ``(-fx w_y, fy w_x) T`` of the camera's angular velocity ``w``;
``off`` renders once per band at mid-exposure. Times fall on physics ticks.

Exposure and noise: the render is taken as the scene radiance for a reference exposure
``T_ref`` at gain 1 (sRGB decoded to linear); the sensor collects
``L T / T_ref x full_well`` electrons, with shot noise (Gaussian of variance = electrons,
Poisson's limit) and Gaussian read noise,
times the gain, quantised to ``bits`` and sRGB-encoded to 8 bits. Auto-exposure scales
exposure x gain by ``(target / measured)^rate`` per frame (``measured``: the frame's mean
linear brightness), exposure first up to ``min(max_exposure, P - R)``, then gain up to
``max_gain``.

Labels (depth, class, instance and the optional optical flow) are ground truth, rendered
without blur or noise band by band: each band's rows at that band's mid-exposure tick
(``labels = "mid"``), so that every label row describes the instant its image row is
centred on (bands whose mid-exposures fall on one tick share one render: a global shutter
renders the labels once). The depth comes from the RGB render of that tick where that
drew the band's rows, else from its own render; the flow (:func:`motion_field`) from that
depth and the camera's velocity then. Under blur an image pixel mixes what it saw over
the exposure; its label is what it saw at mid-exposure. ``labels = "majority"`` instead
gives each pixel the object (instance and class) it saw in most of its band's sub-frames
(ties: the one it saw at mid-exposure if tied, else the tied one seen nearest
mid-exposure), from a segmentation render at every sub-frame tick (one render a tick
for all the bands voting or labelled then); depth and flow stay at mid-exposure; a band
of one sub-frame keeps its mid-exposure labels. The frame's pose (index row) is the one
at ``t_mid``, the frame's mid-exposure ``t0 + R / 2 + T / 2`` (band ``B / 2``'s for an
even ``B``). Mount vibration: the camera position gets ``N(0, vibration_std^2)`` per
axis per frame (the seed paper: 0.1 mm).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import mujoco
import numpy as np
from numba import njit
from scipy import ndimage

from fwavsim.sensors.render import OffscreenRenderer
from fwavsim.sensors.samples import CameraFrame, CameraInfo
from fwavsim.sensors.streams import LOW16, counter_bits, frame_seed, normal_table
from fwavsim.sim.seeding import substream_key


@dataclass(frozen=True)
class CameraModel:
    """Camera parameters (SI units)."""

    width: int = 640
    height: int = 480
    hfov_deg: float = 80.0
    rate_hz: float = 30.0
    offset_s: float = 0.0
    readout_s: float = 0.0  # 0: global shutter
    bands: int = 1
    exposure_s: float = 0.005
    gain: float = 1.0
    auto_exposure: bool = True
    ae_target: float = 0.18  # mean linear brightness
    ae_rate: float = 0.5  # fraction of the log error corrected per frame
    min_exposure_s: float = 1e-5
    max_exposure_s: float = 0.02
    max_gain: float = 16.0
    reference_exposure_s: float = 0.005
    full_well_e: float = 10000.0
    read_noise_e: float = 5.0
    bits: int = 10
    noise: bool = True
    blur: str = "subframes"  # subframes | kernel | off
    max_subframes: int = 8
    vibration_std_m: float = 1e-4
    depth: bool = True
    segmentation: bool = True
    labels: str = "mid"  # mid | majority (class and instance under blur)
    optical_flow: bool = False
    mount_position_m: tuple[float, float, float] = (0.03, 0.0, 0.0)
    mount_rpy_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)
    backend: str = "auto"
    msaa_samples: int = 0
    shadows: bool = False

    @property
    def fx(self) -> float:
        """Focal length [px] (fx = fy)."""
        return (self.width / 2) / math.tan(math.radians(self.hfov_deg) / 2)

    @property
    def fovy_deg(self) -> float:
        """Vertical field of view [deg]."""
        return math.degrees(2 * math.atan((self.height / 2) / self.fx))

    @property
    def intrinsics(self) -> np.ndarray:
        """The pinhole matrix K (3, 3) [px]."""
        return np.array(
            [
                [self.fx, 0.0, (self.width - 1) / 2],
                [0.0, self.fx, (self.height - 1) / 2],
                [0.0, 0.0, 1.0],
            ]
        )


INDEX_FIXED = [
    "frame",
    "exposure_s",
    "gain",
    "brightness",
    "phase_mid_rad",
    "t_mid_us",
    "vib_x",
    "vib_y",
    "vib_z",
    "px",
    "py",
    "pz",
    "qw",
    "qx",
    "qy",
    "qz",
]


@functools.cache
def _decode_table() -> np.ndarray:
    """8-bit sRGB -> linear radiance, float32 (256,)."""
    return srgb_to_linear(np.arange(256) / 255.0).astype(np.float32)


@njit(cache=True)
def _accumulate(acc, rgb, table):
    """acc += linear(rgb) for an (h, w, 3) uint8 band (numpy would allocate twice)."""
    h, w, _ = rgb.shape
    for i in range(h):
        for j in range(w):
            for c in range(3):
                acc[i, j, c] += table[rgb[i, j, c]]


@njit(cache=True)
def _expose(sums, row_scale, scale, read_noise, seed, noisy, table, to_dn, encode, out):
    """The sensor of the module docstring in one pass: radiance = ``sums`` x the row's
    ``row_scale`` (1 / renders summed); electrons = radiance x scale, plus shot noise
    (sqrt(e) x a standard normal) and read noise (x another) when ``noisy``, both from
    stream ``seed`` (:func:`fwavsim.sensors.streams.gaussian_pairs`), x ``to_dn``
    rounded and clipped to the DN range, then 8-bit sRGB via ``encode``. Returns the
    radiance's sum (float64)."""
    h, w, _ = sums.shape
    top = encode.size - 1
    s = np.uint64(seed)
    total = 0.0
    for i in range(h):
        for j in range(w):
            for c in range(3):
                radiance = sums[i, j, c] * row_scale[i]
                total += radiance
                e = radiance * scale
                if noisy:
                    z = counter_bits(s, np.uint64((i * w + j) * 3 + c))
                    shot = table[z & LOW16]
                    read = table[(z >> np.uint64(16)) & LOW16]
                    e += math.sqrt(max(e, 0.0)) * shot + read_noise * read
                dn = int(round(e * to_dn))
                out[i, j, c] = encode[min(max(dn, 0), top)]
    return total


@njit(cache=True)
def _expose_direct(render, table, scale, to_dn, encode, out):
    """:func:`_expose` of a frame rendered once a band, without noise: the same arithmetic
    on each of the 256 input values, then a table lookup per value (the same bytes and
    the same radiance sum, in the same order)."""
    top = encode.size - 1
    lut = np.empty(256, np.uint8)
    for v in range(256):
        radiance = table[v] * np.float32(1.0)
        dn = int(round(radiance * scale * to_dn))
        lut[v] = encode[min(max(dn, 0), top)]
    h, w, _ = render.shape
    total = 0.0
    for i in range(h):
        for j in range(w):
            for c in range(3):
                v = render[i, j, c]
                total += table[v]
                out[i, j, c] = lut[v]
    return total


@njit(cache=True)
def _labels(seg, geom_class, geom_instance, klass, inst):
    """Class (uint8) and instance (uint16) images from the geom id image (-1: none)."""
    for i in range(seg.shape[0]):
        for j in range(seg.shape[1]):
            g = seg[i, j]
            klass[i, j] = np.uint8(geom_class[g]) if g >= 0 else 0
            inst[i, j] = np.uint16(geom_instance[g]) if g >= 0 else 0


@njit(cache=True)
def _label_keys(seg, geom_class, geom_instance, out):
    """``instance << 8 | class`` (int32) of each pixel of the geom id image (-1: 0)."""
    for i in range(seg.shape[0]):
        for j in range(seg.shape[1]):
            g = seg[i, j]
            out[i, j] = (geom_instance[g] << 8) | geom_class[g] if g >= 0 else 0


@njit(cache=True)
def _majority(votes, tie, klass, inst):
    """Per pixel the most frequent of the ``votes`` (n, h, w) label keys
    (:func:`_label_keys`); among equally frequent ones ``tie``'s (h, w) key if it is one
    of them, else the one that appears first along axis 0. As class (uint8) and instance
    (uint16) images. Work per pixel: n x its distinct keys."""
    n = votes.shape[0]
    keys = np.empty(n, np.int32)
    counts = np.empty(n, np.int32)
    for i in range(votes.shape[1]):
        for j in range(votes.shape[2]):
            k = 0
            for s in range(n):
                v = votes[s, i, j]
                c = 0
                while c < k and keys[c] != v:
                    c += 1
                if c == k:
                    keys[k], counts[k] = v, 0
                    k += 1
                counts[c] += 1
            best = 0
            for c in range(1, k):
                if counts[c] > counts[best]:
                    best = c
            for c in range(k):
                if counts[c] == counts[best] and keys[c] == tie[i, j]:
                    best = c
            klass[i, j] = np.uint8(keys[best] & 255)
            inst[i, j] = np.uint16(keys[best] >> 8)


def _round_half_away(x: float) -> float:
    """``x`` rounded to an integer, halves away from zero (symmetric: -x gives -that)."""
    return math.copysign(math.floor(abs(x) + 0.5), x)


def srgb_to_linear(x: np.ndarray) -> np.ndarray:
    """sRGB values in [0, 1] as linear radiance in [0, 1] (IEC 61966-2-1)."""
    return np.where(x <= 0.04045, x / 12.92, ((x + 0.055) / 1.055) ** 2.4)


def linear_to_srgb(x: np.ndarray) -> np.ndarray:
    """Linear radiance (clipped to [0, 1]) as sRGB values in [0, 1] (IEC 61966-2-1)."""
    x = np.clip(x, 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * x ** (1 / 2.4) - 0.055)


class CameraClock:
    """Frame starts every ``period_ticks`` (from ``offset_ticks``, j >= 1) plus the extra
    ticks a frame needs (its exposure samples), set when the frame starts."""

    def __init__(self, period_ticks: int, offset_ticks: int):
        self.period_ticks, self.offset_ticks = period_ticks, offset_ticks
        self.pending: list[int] = []

    def _frame_start(self, tick: int) -> bool:
        k = tick - self.offset_ticks
        return k > 0 and k % self.period_ticks == 0

    def due(self, tick: int) -> bool:
        """Whether the camera is sampled at physics step ``tick``."""
        return self._frame_start(tick) or tick in self.pending

    def next_after(self, tick: int) -> int:
        """The first physics step after ``tick`` at which the camera is sampled."""
        k = tick - self.offset_ticks
        nxt = self.offset_ticks + (max(k, 0) // self.period_ticks + 1) * self.period_ticks
        later = [t for t in self.pending if t > tick]
        return min([nxt, *later])


@dataclass
class _Frame:
    start_tick: int
    band_ticks: list[list[int]]  # per band, the ticks rendered for it
    mid_tick: int  # the frame's mid-exposure: its pose
    band_mid: list[int] = field(default_factory=list)  # per band, its mid-exposure tick
    labels_at: dict[int, list[int]] = field(default_factory=dict)  # tick -> bands labelled
    decide: dict[int, list[int]] = field(default_factory=dict)  # tick -> bands to schedule
    band_start: list[int] = field(default_factory=list)  # per band, its exposure's first tick
    phases: list[float] = field(default_factory=list)  # per band, at its mid-exposure
    sums: np.ndarray | None = None  # (h, w, 3) accumulated linear radiance, band by band
    direct: bool = False  # sums holds the 8-bit render itself (see _start)
    counts: np.ndarray | None = None  # per band, the renders summed
    kernel: tuple[float, float] | None = None
    depth: np.ndarray | None = None  # (h, w) float32 [m], filled band by band
    klass: np.ndarray | None = None  # (h, w) uint8
    inst: np.ndarray | None = None  # (h, w) uint16
    flow: np.ndarray | None = None  # (h, w, 2) [px/s]
    votes: list = field(default_factory=list)  # majority: per band (n, rows, w) label keys
    slots: list = field(default_factory=list)  # majority: per band, tick -> row of votes
    ties: list = field(default_factory=list)  # majority: per band, its mid-exposure keys
    vib: np.ndarray | None = None
    pose: tuple | None = None  # (position, quaternion, phase) at mid_tick


class CameraSensor:
    """The camera as a :class:`~fwavsim.sensors.base.Sensor` of stream ``camera`` (one
    index row per frame: number, exposure [s], gain, mean linear brightness, wingbeat
    phase at mid-exposure [rad], its time [us], vibration offset [m], camera pose at
    mid-exposure (world), then per band the wingbeat phase and the time [us] at that
    band's mid-exposure, when its labels were taken), handing out a
    :class:`~fwavsim.sensors.samples.CameraInfo` at reset and a
    :class:`~fwavsim.sensors.samples.CameraFrame` (its images) with each row
    (:meth:`pop_samples`)."""

    name = "camera"

    def __init__(self, model: CameraModel, sim, rng: np.random.Generator):
        self.m, self.rng = model, rng
        self._rng_state = rng.bit_generator.state
        self._noise_key = substream_key(rng, "pixel-noise")
        self.dt = sim.dt
        self.period_ticks = round(1.0 / (model.rate_hz * sim.dt))
        self.clock = CameraClock(self.period_ticks, round(model.offset_s / sim.dt))
        self.columns = [
            *INDEX_FIXED,
            *(f"phase_b{b}" for b in range(model.bands)),
            *(f"t_mid_b{b}_us" for b in range(model.bands)),
        ]
        self.cam_id = sim.model.camera("camera").id
        levels = 2**model.bits - 1  # digital number -> 8-bit sRGB, as a table
        self._encode = np.round(linear_to_srgb(np.arange(levels + 1) / levels) * 255).astype(
            np.uint8
        )
        sim.model.vis.quality.offsamples = model.msaa_samples
        self.renderer = OffscreenRenderer(
            sim.model, model.width, model.height, backend=model.backend, shadows=model.shadows
        )
        self._cam_pos0 = sim.model.cam_pos[self.cam_id].copy()

    # ------------------------------------------------------------------ protocol
    def reset(self) -> None:
        """Back to the episode's start: exposure, gain and random stream as built."""
        self.rng.bit_generator.state = self._rng_state
        self.exposure, self.gain = self.m.exposure_s, self.m.gain
        self.frame: _Frame | None = None
        self.clock.pending = []
        self._n = 0
        self._samples: list[CameraInfo | CameraFrame] = [self.info()]

    def pop_samples(self) -> list[CameraInfo | CameraFrame]:
        """The samples made since the last call: the info after a reset, then a frame
        with each index row."""
        out, self._samples = self._samples, []
        return out

    def sample(self, sim) -> np.ndarray | None:
        """Advance the frame being exposed at ``sim``'s tick; its index row once its last
        band and its ground truth are in (None before)."""
        tick = sim.tick
        if self.frame is None and self.clock._frame_start(tick):
            self._start(sim, tick)
        f = self.frame
        if f is None:
            return None
        if tick in f.decide:
            self._schedule(sim, tick)
        self._render_tick(sim, tick)
        if f.decide or tick < max(f.mid_tick, f.band_mid[-1], *(max(t) for t in f.band_ticks)):
            return None
        return self._finish(sim)

    # ------------------------------------------------------------------ frames
    def _max_exposure(self) -> float:
        return min(self.m.max_exposure_s, 1.0 / self.m.rate_hz - self.m.readout_s)

    def _start(self, sim, tick: int) -> None:
        m = self.m
        mid = tick + round((m.readout_s / 2 + self.exposure / 2) / self.dt)
        self.frame = _Frame(tick, [[] for _ in range(m.bands)], mid)
        f = self.frame
        # One render a band and no noise: each value's output is a function of its 8-bit
        # input alone, so the render's bytes are kept and mapped through a table.
        f.direct = m.blur == "off" and not m.noise
        shape = (m.height, m.width, 3)
        f.sums = np.empty(shape, np.uint8) if f.direct else np.zeros(shape, np.float32)
        f.counts = np.zeros(m.bands)
        f.vib = self.rng.normal(0.0, m.vibration_std_m, 3)
        f.phases = [0.0] * m.bands
        if m.depth:
            f.depth = np.zeros((m.height, m.width), np.float32)
        if m.segmentation:
            f.klass = np.zeros((m.height, m.width), np.uint8)
            f.inst = np.zeros((m.height, m.width), np.uint16)
        if m.optical_flow:
            f.flow = np.zeros((m.height, m.width, 2))
        f.votes, f.ties = [None] * m.bands, [None] * m.bands
        f.slots = [{} for _ in range(m.bands)]
        # Each band's sub-frames are chosen when its exposure starts (its decision tick);
        # its labels are taken at its mid-exposure.
        lag = [b * m.readout_s / m.bands for b in range(m.bands)]  # band b's start [s]
        f.band_start = [tick + round(t / self.dt) for t in lag]
        f.band_mid = [tick + round((t + self.exposure / 2) / self.dt) for t in lag]
        for b, start in enumerate(f.band_start):
            f.decide.setdefault(start, []).append(b)
        for b, t in enumerate(f.band_mid):
            f.labels_at.setdefault(t, []).append(b)
        self.clock.pending = sorted({*f.decide, *f.labels_at, mid})

    def _schedule(self, sim, tick: int) -> None:
        """Sub-frames of the bands whose exposure starts at ``tick``: ``n`` from the
        image-space motion now (one per pixel of motion from the camera's rotation, at most
        ``max_subframes``), at ``(k + 1/2) T / n`` into the exposure. With a rolling
        shutter and ``n > 1``, those offsets from mid-exposure are rounded (half away
        from it) to whole band steps ``R / B`` (the readout's own time resolution; the
        same offsets for every band, so the skew between bands is exact, and symmetric
        about mid-exposure, so they average to it), so that the bands exposed together
        share their renders: a tick renders all of them at once."""
        m, f = self.m, self.frame
        n = 1
        if m.blur == "subframes":
            w = self._camera_rates(sim)
            motion_px = math.hypot(w[0], w[1]) * self.exposure * m.fx
            n = int(min(max(math.ceil(motion_px), 1), m.max_subframes))
        step = m.readout_s / m.bands if m.bands > 1 else 0.0
        half = self.exposure / 2
        offsets = [(k + 0.5) * self.exposure / n for k in range(n)]
        if n > 1 and step > 0.0:
            offsets = [half + step * _round_half_away((c - half) / step) for c in offsets]
        for b in f.decide.pop(tick, []):
            t_b = b * m.readout_s / m.bands  # as its start and mid-exposure (_start)
            f.band_ticks[b] = sorted({f.start_tick + round((t_b + c) / self.dt) for c in offsets})
            self.clock.pending = sorted({*self.clock.pending, *f.band_ticks[b]})
            if m.segmentation and m.labels == "majority" and len(f.band_ticks[b]) > 1:
                # Votes nearest mid-exposure first (they win ties), earlier first.
                order = sorted(f.band_ticks[b], key=lambda t, c=f.band_mid[b]: (abs(t - c), t))
                f.slots[b] = {t: k for k, t in enumerate(order)}
                f.votes[b] = np.empty((len(order), *self._band_shape(b)), np.int32)

    def _band_rows(self, b: int) -> slice:
        h = self.m.height
        return slice(b * h // self.m.bands, (b + 1) * h // self.m.bands)

    def _band_shape(self, b: int) -> tuple[int, int]:
        rows = self._band_rows(b)
        return (rows.stop - rows.start, self.m.width)

    def _pose_now(self, sim) -> None:
        """Kinematics of the present state (qpos is current after a step; xpos lags)."""
        mujoco.mj_kinematics(sim.model, sim.data)
        mujoco.mj_camlight(sim.model, sim.data)

    def _camera_velocity(self, sim) -> tuple[np.ndarray, np.ndarray]:
        """(linear [m/s], angular [rad/s]) velocity of the camera in OpenCV camera axes."""
        st = sim.base_state()
        w_world = st.rotation @ st.angular_velocity_rad_s
        cam_pos = sim.data.cam_xpos[self.cam_id]
        v_world = st.velocity_m_s + np.cross(w_world, cam_pos - st.position_m)
        cam = sim.data.cam_xmat[self.cam_id].reshape(3, 3) * np.array([1.0, -1.0, -1.0])
        return cam.T @ v_world, cam.T @ w_world

    def _camera_rates(self, sim) -> np.ndarray:
        """Angular velocity of the camera in OpenCV camera axes (x right, y down, z fwd)."""
        st = sim.base_state()
        w_world = st.rotation @ st.angular_velocity_rad_s
        cam = sim.data.cam_xmat[self.cam_id].reshape(3, 3)  # MuJoCo: x right, y up, -z fwd
        w = cam.T @ w_world
        return np.array([w[0], -w[1], -w[2]])

    def _band_span(self, bands: list[int]) -> slice:
        """The image rows of the consecutive ``bands``."""
        return slice(self._band_rows(bands[0]).start, self._band_rows(bands[-1]).stop)

    def _render_tick(self, sim, tick: int) -> None:
        """The renders of ``tick``: the rows of the bands exposed now (RGB), the labels of
        the bands whose mid-exposure is now (depth from the RGB render where that covers
        their rows, else its own render; flow), one segmentation render of the rows of
        both those and the bands exposed now that take a majority (a vote each), and the
        pose at the frame's mid-exposure."""
        f, m = self.frame, self.m
        bands = [b for b in range(m.bands) if tick in f.band_ticks[b]]
        labelled = f.labels_at.get(tick, [])
        for b in labelled:
            f.phases[b] = sim.phase_rad
        want_depth = m.depth or m.optical_flow
        label = bool(labelled) and (want_depth or m.segmentation)
        if not bands and not label and tick != f.mid_tick:
            return
        sim.model.cam_pos[self.cam_id] = self._cam_pos0 + f.vib  # the vibration, this frame
        try:
            self._pose_now(sim)
            rows = self._band_span(labelled) if label else None
            depth = None
            if bands:  # only the rows of the bands exposed now
                span = self._band_span(bands)
                covers = rows is not None and span.start <= rows.start and rows.stop <= span.stop
                rgb, d = self.renderer.render(
                    sim.data, self.cam_id, depth=want_depth and covers, rows=span
                )
                if d is not None:
                    depth = d[rows.start - span.start : rows.stop - span.start]
                if m.blur == "kernel":
                    f.kernel = tuple(self._camera_rates(sim)[:2])
                for b in bands:
                    band_rows = self._band_rows(b)
                    band = rgb[band_rows.start - span.start : band_rows.stop - span.start]
                    if f.direct:
                        f.sums[band_rows] = band
                    else:
                        _accumulate(f.sums[band_rows], band, _decode_table())
                    f.counts[b] += 1
            if label:
                self._depth_flow(sim, rows, depth)
            voters = [b for b in bands if f.votes[b] is not None]
            named = labelled if label and m.segmentation else []
            if voters or named:
                self._segment(sim, tick, voters, named)
            if tick == f.mid_tick:
                quat = np.zeros(4)
                mujoco.mju_mat2Quat(quat, sim.data.cam_xmat[self.cam_id])
                f.pose = (sim.data.cam_xpos[self.cam_id].copy(), quat, sim.phase_rad)
        finally:
            sim.model.cam_pos[self.cam_id] = self._cam_pos0

    def _depth_flow(self, sim, rows: slice, depth: np.ndarray | None) -> None:
        """Depth and flow of image ``rows`` now; ``depth``: theirs from this tick's RGB
        render, if it drew them."""
        f, m = self.frame, self.m
        if not (m.depth or m.optical_flow):
            return
        if depth is None:
            depth = self.renderer.render(sim.data, self.cam_id, depth=True, rows=rows)[1]
        if m.depth:
            f.depth[rows] = depth
        if m.optical_flow:
            v, w = self._camera_velocity(sim)
            f.flow[rows] = motion_field(depth, m.intrinsics, v, w, row0=rows.start)

    def _segment(self, sim, tick: int, voters: list[int], named: list[int]) -> None:
        """One segmentation render now of the rows of ``voters`` (exposed now, taking a
        majority: a vote each) and ``named`` (at their mid-exposure: their class and
        instance, or for a band taking a majority its tie-break)."""
        f = self.frame
        span = self._band_span(sorted({*voters, *named}))
        ids = self.renderer.segmentation(sim.data, self.cam_id, rows=span)
        reg = sim.vehicle.scene
        for b in named:
            rows = self._band_rows(b)
            ids_b = ids[rows.start - span.start : rows.stop - span.start]
            if f.votes[b] is None:
                _labels(ids_b, reg.geom_class, reg.geom_instance, f.klass[rows], f.inst[rows])
            else:
                f.ties[b] = np.empty(ids_b.shape, np.int32)
                _label_keys(ids_b, reg.geom_class, reg.geom_instance, f.ties[b])
        for b in voters:
            rows = self._band_rows(b)
            ids_b = ids[rows.start - span.start : rows.stop - span.start]
            vote = f.votes[b][f.slots[b].pop(tick)]
            _label_keys(ids_b, reg.geom_class, reg.geom_instance, vote)
        for b in {*voters, *named}:
            self._tally(b)

    def _tally(self, b: int) -> None:
        """Band ``b``'s majority labels, once all its sub-frames and its mid-exposure are
        in."""
        f = self.frame
        if f.slots[b] or f.ties[b] is None:
            return
        rows = self._band_rows(b)
        _majority(f.votes[b], f.ties[b], f.klass[rows], f.inst[rows])
        f.votes[b] = f.ties[b] = None

    def _finish(self, sim) -> np.ndarray:
        f, m = self.frame, self.m
        heights = [self._band_shape(b)[0] for b in range(m.bands)]
        row_scale = np.repeat(1.0 / np.maximum(f.counts, 1), heights).astype(np.float32)
        radiance = f.sums
        if m.blur == "kernel" and f.kernel is not None:
            radiance = _smear(
                radiance * row_scale[:, None, None],
                -m.fx * f.kernel[1] * self.exposure,
                m.fx * f.kernel[0] * self.exposure,
            )
            row_scale = np.ones(m.height, np.float32)
        # Sensor: electrons, shot and read noise, gain, quantisation, sRGB (the shot noise
        # is Gaussian with variance = electrons, Poisson's limit, within 1 % of it in
        # standard deviation above 10 e-). Its own stream (the vibration's draws do not
        # depend on it), a seed a frame.
        scale = self.exposure / m.reference_exposure_s * m.full_well_e
        seed = np.uint64(frame_seed(np.uint64(self._noise_key), self._n))
        rgb = np.empty(radiance.shape, np.uint8)
        to_dn = self.gain / m.full_well_e * (2**m.bits - 1)
        if f.direct:
            total = _expose_direct(radiance, _decode_table(), scale, to_dn, self._encode, rgb)
        else:
            total = _expose(
                radiance,
                row_scale,
                scale,
                m.read_noise_e,
                seed,
                m.noise,
                normal_table(),
                to_dn,
                self._encode,
                rgb,
            )
        mean = total / radiance.size  # the mean linear radiance
        brightness = mean * self.exposure / m.reference_exposure_s * self.gain
        pos, quat, phase_mid = f.pose
        t_mid_us = f.mid_tick * sim.dt_us  # the time of the pose
        band_mid_us = np.array(f.band_mid, np.int64) * sim.dt_us  # of each band's labels
        self._samples.append(
            CameraFrame(
                index=self._n,
                t_us=f.start_tick * sim.dt_us,
                t_mid_us=t_mid_us,
                band_start_us=np.array(f.band_start, np.int64) * sim.dt_us,
                band_mid_us=band_mid_us,
                exposure_s=self.exposure,
                rgb=rgb,
                depth_m=f.depth,
                class_id=f.klass,
                instance=f.inst,
                flow_px_s=f.flow,
            )
        )
        row = np.array(
            [
                self._n,
                self.exposure,
                self.gain,
                brightness,
                phase_mid,
                t_mid_us,
                *f.vib,
                *pos,
                *quat,
                *f.phases,
                *band_mid_us,
            ]
        )
        self.row_tick = f.start_tick
        self._n += 1
        if m.auto_exposure:
            self._auto_expose(brightness)
        self.frame = None
        self.clock.pending = []
        return row

    def _auto_expose(self, measured: float) -> None:
        m = self.m
        product = self.exposure * self.gain
        if measured > 0:
            product *= (m.ae_target / measured) ** m.ae_rate
        top = self._max_exposure()
        self.exposure = float(np.clip(product, m.min_exposure_s, top))
        self.gain = float(np.clip(product / self.exposure, 1.0, m.max_gain))

    def info(self) -> CameraInfo:
        """The camera's calibration and timing (SI units, K [px])."""
        m = self.m
        return CameraInfo(
            width=m.width,
            height=m.height,
            K=m.intrinsics,
            hfov_deg=m.hfov_deg,
            fovy_deg=m.fovy_deg,
            rate_hz=m.rate_hz,
            readout_s=m.readout_s,
            bands=m.bands,
            blur=m.blur,
            mount_position_m=m.mount_position_m,
            mount_rpy_deg=m.mount_rpy_deg,
        )


def motion_field(
    depth: np.ndarray, K: np.ndarray, v: np.ndarray, w: np.ndarray, row0: int = 0
) -> np.ndarray:
    """Ground-truth optical flow (h, w, 2) [px/s] of a static scene seen at ``depth``
    (h, w) [m, along the optical axis; image rows ``row0 .. row0 + h``] by a camera of
    intrinsics ``K`` moving at ``v`` [m/s] and ``w`` [rad/s] (OpenCV camera axes): the
    instantaneous motion field (Longuet-Higgins and Prazdny 1980), with
    x = (u - cx) / fx, y = (v - cy) / fy,
    ``x' = (-vx + x vz) / Z + x y wx - (1 + x^2) wy + y wz``,
    ``y' = (-vy + y vz) / Z + (1 + y^2) wx - x y wy - x wz``. Pixels without depth get 0;
    moving objects' own motion is not in it."""
    h, wid = depth.shape
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    x = (np.arange(wid) - cx) / fx
    y = (np.arange(row0, row0 + h) - cy) / fy
    x, y = np.meshgrid(x, y)
    inv_z = np.where(depth > 0, 1.0 / np.maximum(depth, 1e-9), 0.0)
    xd = (-v[0] + x * v[2]) * inv_z + x * y * w[0] - (1 + x * x) * w[1] + y * w[2]
    yd = (-v[1] + y * v[2]) * inv_z + (1 + y * y) * w[0] - x * y * w[1] - x * w[2]
    flow = np.stack([fx * xd, fy * yd], axis=-1)
    flow[depth <= 0] = 0.0
    return flow


def _smear(img: np.ndarray, du: float, dv: float) -> np.ndarray:
    """Average of ``img`` shifted along (du, dv) pixels (a box blur along the motion)."""
    n = int(math.ceil(math.hypot(du, dv)))
    if n < 1:
        return img
    out = np.zeros_like(img)
    for k in range(n + 1):
        s = k / n - 0.5
        out += ndimage.shift(img, (s * dv, s * du, 0), order=1, mode="nearest")
    return out / (n + 1)
