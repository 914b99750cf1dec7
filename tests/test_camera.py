"""The camera: pinhole projection, depth, segmentation, motion blur, rolling shutter,
auto-exposure, frames in an episode, and bad input."""

import io
import math
import os
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from fwavsim.config import ConfigError, load_vehicle
from fwavsim.io.sinks import MemorySink
from fwavsim.pipeline import build_episode, camera_mount
from fwavsim.sensors.camera import CameraModel, CameraSensor, srgb_to_linear
from fwavsim.sensors.samples import CameraFrame, CameraInfo
from fwavsim.sim.episode import run_episode
from fwavsim.sim.simulator import Simulator
from fwavsim.vehicle.builder import build_vehicle
from fwavsim.vehicle.kinematics import WingbeatCommand
from fwavsim.world.scene import BOX, SPHERE, Part, Scene, SceneObject

from .conftest import short_episode

STILL = WingbeatCommand(frequency_hz=0.01, amplitude_rad=0.0)
BALL = ((2.0, 0.3, 1.2), 0.05)
WALL_X = 3.0  # the wall's face
PLAIN = dict(noise=False, auto_exposure=False, vibration_std_m=0.0, blur="off")


def _scene(wall_half_width=2.0) -> Scene:
    scene = Scene(spawn=(0.0, 0.0, 1.0))
    scene.add(
        SceneObject(
            "wall",
            "structure",
            [Part(BOX, (0.1, wall_half_width, 1.5), (0, 0, 1.5), rgba=(0.9, 0.9, 0.9, 1))],
            (WALL_X + 0.1, 0.0, -0.5),
        )
    )
    scene.add(
        SceneObject(
            "ball", "obstacle", [Part(SPHERE, (BALL[1],), rgba=(0.9, 0.1, 0.1, 1))], BALL[0]
        )
    )
    return scene


def _rig(model: CameraModel, *, spin=None, wall_half_width=2.0, scene=None):
    """Tethered vehicle at (0, 0, 1), level; or free in zero gravity spinning at ``spin``
    (rad/s about world z), aerodynamics off, wings still; in ``scene`` (default: the wall
    and the ball)."""
    vehicle = load_vehicle("fwavsim-default")
    vehicle = vehicle.model_copy(
        update={"aero": vehicle.aero.model_copy(update={"enabled": False, "body_drag": False})}
    )
    built = build_vehicle(
        vehicle,
        fixed_base=spin is None,
        ground=False,
        gravity_m_s2=0.0 if spin is not None else 9.81,
        scene=scene or _scene(wall_half_width),
        camera_mount=camera_mount(model),
    )
    sim = Simulator(built, command=STILL)
    if spin is not None:
        sim.reset(command=STILL, position_m=(0.0, 0.0, 1.0), angular_velocity_rad_s=(0, 0, spin))
    camera = CameraSensor(model, sim, np.random.default_rng(0))
    camera.reset()
    return sim, camera


def _frames(sim, camera, n):
    """The first ``n`` index rows and frames (CameraFrame samples) of ``camera``."""
    rows, frames = [], []
    while len(rows) < n:
        sim.run(camera.clock.next_after(sim.tick) - sim.tick)
        if camera.clock.due(sim.tick):
            row = camera.sample(sim)
            if row is not None:
                rows.append(row)
        frames += [s for s in camera.pop_samples() if isinstance(s, CameraFrame)]
    return np.array(rows), frames


def test_projection_depth_and_segmentation():
    model = CameraModel(width=320, height=240, hfov_deg=80.0, rate_hz=10.0, **PLAIN)
    sim, camera = _rig(model)
    _, (frame,) = _frames(sim, camera, 1)
    inst, klass = frame.instance, frame.class_id
    # Sphere: pixel predicted by the pinhole model from the mount (camera at (0.03, 0, 1)
    # looking along +x; OpenCV axes x right = -y world, y down = -z world).
    c = np.array([0.03, 0.0, 1.0])
    x, y, z = np.asarray(BALL[0]) - c
    u = model.intrinsics[0, 2] + model.fx * (-y / x)
    v = model.intrinsics[1, 2] + model.fx * (-z / x)
    vs, us = np.nonzero(inst == 2)
    assert len(us) > 10
    assert math.hypot(us.mean() - u, vs.mean() - v) < 1.0
    assert np.all(klass[inst == 2] == 3) and np.all(klass[inst == 1] == 1)  # obstacle, structure
    assert set(np.unique(inst)) <= {0, 1, 2}
    # Depth along the optical axis to the wall face: 3 - 0.03 m everywhere on the wall.
    depth = frame.depth_m
    assert depth.dtype == np.float32 and depth.shape == (240, 320)
    wall = inst == 1
    assert wall.sum() > 10000
    np.testing.assert_allclose(depth[wall], WALL_X - 0.03, atol=2e-3)


def _edge_profile(rgb, rows):
    """Horizontal gradient of the mean linear brightness over ``rows`` (blur averages
    radiance; the sRGB encoding would bend the ramp)."""
    g = srgb_to_linear(rgb[rows] / 255.0).mean(axis=(0, 2))
    return np.abs(np.diff(g))


def _width(grad):
    """Width [px] of a smeared edge: the rise of a box blur is linear over its width, so
    fit a line to the cumulative rise between 20 % and 80 % and take rise / slope (a
    sub-frame staircase of n steps spaced W / n has the same mean slope), over the span
    around the strongest gradient where pixels rise by more than a fifth of its."""
    peak = int(np.argmax(grad))
    near = np.arange(max(peak - 30, 0), min(peak + 31, len(grad)))
    strong = near[grad[near] > 0.2 * grad[peak]]  # the wall's own shading rises far less
    win = grad[strong.min() - 1 : strong.max() + 2]
    rise = np.cumsum(win) / win.sum()
    mid = np.nonzero((rise > 0.2) & (rise < 0.8))[0]
    if len(mid) < 2:
        return 0.0  # a sharp edge: all of the rise in one pixel
    return 1.0 / np.polyfit(mid, rise[mid], 1)[0]


def test_motion_blur_width_is_rate_times_exposure():
    """Spinning at 4 rad/s with a 20 ms exposure: the wall edge is smeared over
    fx x rate x exposure / cos^2(angle off axis) pixels (15 % tolerance; 4x MSAA gives the
    edges sub-pixel positions); sharp without blur."""
    spin, exposure = 4.0, 0.02
    widths = {}
    for blur in ("subframes", "off"):
        model = CameraModel(
            width=320,
            height=240,
            hfov_deg=80.0,
            rate_hz=25.0,
            exposure_s=exposure,
            reference_exposure_s=exposure,  # no clipping
            **{**PLAIN, "blur": blur},
            msaa_samples=4,
            max_subframes=64,
            depth=False,
            segmentation=False,
        )
        sim, camera = _rig(model, spin=spin, wall_half_width=0.6)
        _, (frame,) = _frames(sim, camera, 1)
        grad = _edge_profile(frame.rgb, slice(100, 140))
        widths[blur], edge_u = _width(grad), int(np.argmax(grad))
    # Image speed of a point at angle a off the axis under a yaw rate w: fx w / cos^2 a.
    off = (edge_u - model.intrinsics[0, 2]) / model.fx
    expected = model.fx * spin * exposure * (1 + off**2)
    assert widths["off"] < 1.5
    assert widths["subframes"] == pytest.approx(expected, rel=0.15)


def test_rolling_shutter_skews_a_vertical_edge():
    """Spinning at 3 rad/s, readout 20 ms in 30 bands, short exposure: the edge moves by
    fx x rate per second of readout from top to bottom (10 % tolerance)."""
    spin, readout = 3.0, 0.02
    model = CameraModel(
        width=320,
        height=240,
        hfov_deg=80.0,
        rate_hz=25.0,
        exposure_s=2e-4,
        reference_exposure_s=2e-4,
        readout_s=readout,
        bands=30,
        **PLAIN,
        msaa_samples=4,
        depth=False,
        segmentation=False,
    )
    sim, camera = _rig(model, spin=spin, wall_half_width=0.6)
    rows, (frame,) = _frames(sim, camera, 1)
    rgb = frame.rgb
    centres, times = [], []
    right = 190  # the wall's right edge lies right of here, its left edge left of it
    for b in range(30):
        band = slice(b * 8 + 2, b * 8 + 6)
        grad = _edge_profile(rgb, band)[right:]
        if grad.max() < 0.1:
            continue  # the wall does not span this band
        peak = int(np.argmax(grad))
        win = grad[max(peak - 6, 0) : peak + 7]
        centre = max(peak - 6, 0) + (win * np.arange(len(win))).sum() / win.sum()
        centres.append(right + centre)
        times.append(b * readout / 30)
    assert len(centres) > 15
    slope = np.polyfit(times, centres, 1)[0]  # px per second of readout
    # Image speed of a point at angle a off the axis under a yaw rate w: fx w / cos^2 a.
    off = (np.mean(centres) - model.intrinsics[0, 2]) / model.fx
    assert slope == pytest.approx(model.fx * spin * (1 + off**2), rel=0.10)
    phases = rows[0, -30:]
    assert np.all(np.diff(phases) > 0)  # each band records its own wingbeat phase


def test_auto_exposure_converges_after_a_lighting_change():
    """Exposure starts 10x too short; then the lights drop to a quarter. With rate 0.5
    (half the log error per frame) the brightness is within 5 % of the target after
    6 frames each time."""
    model = CameraModel(
        width=160,
        height=120,
        hfov_deg=80.0,
        rate_hz=20.0,
        exposure_s=5e-4,
        noise=False,
        vibration_std_m=0.0,
        blur="off",
        depth=False,
        segmentation=False,
        ae_target=0.18,
        ae_rate=0.5,
    )
    sim, camera = _rig(model)
    rows, _ = _frames(sim, camera, 8)
    assert rows[0, 3] < 0.5 * 0.18
    assert abs(rows[6, 3] / 0.18 - 1) < 0.05 and abs(rows[7, 3] / 0.18 - 1) < 0.05
    sim.model.light_diffuse[:] *= 0.25
    sim.model.vis.headlight.diffuse[:] = np.asarray(sim.model.vis.headlight.diffuse) * 0.25
    sim.model.vis.headlight.ambient[:] = np.asarray(sim.model.vis.headlight.ambient) * 0.25
    rows2, _ = _frames(sim, camera, 8)
    assert rows2[0, 3] < 0.6 * 0.18
    assert abs(rows2[6, 3] / 0.18 - 1) < 0.05
    assert rows2[7, 1] > rows[7, 1] * 2 or rows2[7, 2] > 1.5  # more exposure or gain


def test_flight_writes_frames_at_the_rate_with_exact_timestamps():
    cfg = short_episode(
        duration_s=0.35,
        scene={"type": "room"},
        sensors={"camera": {"preset": "ov5647", "rate_hz": 10.0, "width": 160, "height": 120}},
    )
    setup = build_episode(cfg)
    sink = MemorySink()
    run_episode(cfg, setup.sim, setup.controller, setup.reference, [sink], sensors=setup.sensors)
    assert sink.column("camera", "t_us").tolist() == [100000, 200000, 300000]
    # Mid-exposure: half the readout (ov5647: 10 ms) and half the exposure later, on a tick.
    mid = sink.column("camera", "t_mid_us") - sink.column("camera", "t_us")
    expect = np.round((0.005 + sink.column("camera", "exposure_s") / 2) / 1e-4) * 100
    np.testing.assert_array_equal(mid, expect)
    # The samples: the info first, then a frame a row with the row's stamps and exposure
    # and each band's start (24 bands over the 10 ms readout, on ticks).
    assert isinstance(sink.samples[0], CameraInfo) and sink.samples[0].bands == 24
    frames = sink.samples_of(CameraFrame)
    assert [f.index for f in frames] == [0, 1, 2]
    assert [f.t_us for f in frames] == sink.column("camera", "t_us").tolist()
    assert [f.t_mid_us for f in frames] == sink.column("camera", "t_mid_us").tolist()
    assert [f.exposure_s for f in frames] == sink.column("camera", "exposure_s").tolist()
    band_start = frames[1].band_start_us - frames[1].t_us
    np.testing.assert_array_equal(band_start, np.round(np.arange(24) * 0.01 / 24 / 1e-4) * 100)
    assert frames[1].rgb.shape == (120, 160, 3) and frames[1].rgb.std() > 5
    assert frames[1].flow_px_s is None
    # The episode directory's files of these samples: each image as a PNG of its array,
    # depth in millimetres.
    from fwavsim.io.encode import SampleEncoder, depth_mm

    encoder = SampleEncoder()
    for sample in sink.samples:
        encoder.submit(sample)
    files = dict(encoder.ready(final=True))
    encoder.close()
    assert "camera/camera_info.json" in files
    assert sorted(files) == sorted(
        ["camera/camera_info.json"]
        + [
            f"camera/{k}/{i:06d}.png"
            for i in range(3)
            for k in ("rgb", "depth", "class", "instance")
        ]
    )

    def png(name):
        return np.array(Image.open(io.BytesIO(files[f"camera/{name}/000001.png"])))

    np.testing.assert_array_equal(png("rgb"), frames[1].rgb)
    np.testing.assert_array_equal(png("depth"), depth_mm(frames[1].depth_m))
    np.testing.assert_array_equal(png("class"), frames[1].class_id)
    np.testing.assert_array_equal(png("instance"), frames[1].instance)


@pytest.mark.parametrize(
    ("camera", "match"),
    [
        ({"hfov_deg": 180.0}, "hfov_deg"),
        ({"hfov_deg": 0.0}, "hfov_deg"),
        ({"width": 0}, "width"),
        ({"exposure_s": 0.05, "rate_hz": 30.0}, "exposure_s=0.05 plus readout"),
        ({"preset": "ov5647", "readout_s": 0.05, "rate_hz": 30.0}, "readout_s=0.05 must be"),
        ({"preset": "ov7251", "rate_hz": 200.0}, "above the ov7251"),
        ({"preset": "custom"}, "needs width, height and hfov_deg"),
        ({"preset": "imx219", "height": 24, "width": 32}, "bands=32 must not exceed the image"),
        ({"labels": "mode"}, "labels"),
    ],
)
def test_bad_camera_config_refused(camera, match):
    with pytest.raises(ConfigError, match=match):
        short_episode(sensors={"camera": camera})


def test_backends_render_the_same_scene(tmp_path):
    """EGL (this process) and OSMesa (forced by FWAVSIM_GL in a subprocess; one backend per
    process) give the same image of the same state: both are Mesa's llvmpipe here."""
    import subprocess
    import sys

    script = tmp_path / "render.py"
    root = str(Path(__file__).parents[1])
    script.write_text(
        "import sys, numpy as np\n"
        f"sys.path.insert(0, {root!r})\n"
        "from tests.test_camera import CameraModel, PLAIN, _rig\n"
        "sim, camera = _rig(CameraModel(width=160, height=120, hfov_deg=80.0, rate_hz=10.0,"
        " **PLAIN))\n"
        "rgb = camera.renderer.render(sim.data, camera.cam_id)[0]\n"
        "np.save(sys.argv[1], rgb); print(camera.renderer.backend)\n"
    )
    images = {}
    for backend in ("egl", "osmesa"):
        out = tmp_path / f"{backend}.npy"
        env = {**os.environ, "FWAVSIM_GL": backend}
        proc = subprocess.run(
            [sys.executable, str(script), str(out)],
            env=env,
            capture_output=True,
            text=True,
            timeout=300,
        )
        assert proc.returncode == 0, proc.stderr
        assert proc.stdout.strip().splitlines()[0] == backend
        images[backend] = np.load(out).astype(int)
    assert np.abs(images["egl"] - images["osmesa"]).mean() < 2.0
    assert images["egl"].std() > 10  # there is a scene in it


def test_kernel_blur_mode_is_kept_for_comparison():
    """The seed paper's fast blur (one render, smeared along the instantaneous image
    motion): its edge width also follows fx x rate x exposure (20 %: no off-axis term)."""
    spin, exposure = 4.0, 0.02
    model = CameraModel(
        width=320,
        height=240,
        hfov_deg=80.0,
        rate_hz=25.0,
        exposure_s=exposure,
        reference_exposure_s=exposure,
        **{**PLAIN, "blur": "kernel"},
        msaa_samples=4,
        depth=False,
        segmentation=False,
    )
    sim, camera = _rig(model, spin=spin, wall_half_width=0.6)
    _, (frame,) = _frames(sim, camera, 1)
    width = _width(_edge_profile(frame.rgb, slice(100, 140)))
    assert width == pytest.approx(model.fx * spin * exposure, rel=0.20)


def test_mount_vibration_moves_the_camera_per_frame():
    """Each frame's camera position is offset by N(0, sigma^2) per axis (recorded in the
    index and applied to the render): 60 frames, sigma = 1 mm, std within 25 %."""
    model = CameraModel(
        width=80,
        height=60,
        hfov_deg=80.0,
        rate_hz=50.0,
        **{**PLAIN, "vibration_std_m": 1e-3},
        depth=False,
        segmentation=False,
    )
    sim, camera = _rig(model)
    rows, _ = _frames(sim, camera, 60)
    col = {name: k for k, name in enumerate(camera.columns)}
    vib = rows[:, col["vib_x"] : col["vib_z"] + 1]
    np.testing.assert_allclose(vib.std(axis=0), 1e-3, rtol=0.25)
    base = np.array([0.03, 0.0, 1.0])  # the mount on the tethered fuselage
    pos = rows[:, col["px"] : col["pz"] + 1]
    np.testing.assert_allclose(pos - base, vib, atol=1e-9)  # the pose used


def test_optical_flow_matches_the_image_motion():
    """Spinning at 3 rad/s: the ground-truth flow at the wall's right edge equals the
    edge's measured motion between two frames 20 ms apart (5 %), and on the wall it is
    fx w (1 + x^2) horizontally, ~0 vertically at the image centre row."""
    spin = 3.0
    model = CameraModel(
        width=320,
        height=240,
        hfov_deg=80.0,
        rate_hz=50.0,
        exposure_s=2e-4,
        reference_exposure_s=2e-4,
        **PLAIN,
        msaa_samples=4,
        optical_flow=True,
        segmentation=False,
    )
    sim, camera = _rig(model, spin=spin, wall_half_width=0.6)
    _, frames = _frames(sim, camera, 2)
    edges = []
    for i in range(2):
        grad = _edge_profile(frames[i].rgb, slice(110, 130))[190:]
        peak = int(np.argmax(grad))
        win = grad[peak - 4 : peak + 5]
        edges.append(190 + peak - 4 + (win * np.arange(9)).sum() / win.sum())
    measured = (edges[1] - edges[0]) / 0.02
    flow = frames[0].flow_px_s
    assert flow.shape == (240, 320, 2)
    u = int(round(edges[0]))
    at_edge = flow[118:122, u - 3, 0].mean()  # on the wall, just inside its edge
    assert at_edge == pytest.approx(measured, rel=0.05)
    x = (u - 3 - model.intrinsics[0, 2]) / model.fx
    assert at_edge == pytest.approx(model.fx * spin * (1 + x * x), rel=0.03)
    assert abs(flow[119:121, u - 3, 1]).max() < 0.02 * at_edge


def test_band_render_equals_the_whole_frames_rows():
    """A rolling-shutter band rendered through its slice of the frustum has the pixels of
    the same rows of a whole-frame render, RGB, depth and segmentation (the ball and the
    wall's edge cross the bands)."""
    model = CameraModel(width=160, height=120, hfov_deg=80.0, rate_hz=10.0, **PLAIN)
    sim, camera = _rig(model, wall_half_width=0.5)
    camera._pose_now(sim)
    renderer = camera.renderer
    whole, whole_depth = renderer.render(sim.data, camera.cam_id, depth=True)
    whole_ids = renderer.segmentation(sim.data, camera.cam_id)
    for rows in (slice(0, 15), slice(45, 60), slice(50, 83), slice(105, 120)):
        band, depth = renderer.render(sim.data, camera.cam_id, depth=True, rows=rows)
        assert band.shape == (rows.stop - rows.start, 160, 3)
        differs = np.abs(band.astype(int) - whole[rows].astype(int)).max(axis=2) > 1
        assert differs.mean() < 0.002, (rows, differs.sum())
        np.testing.assert_allclose(depth, whole_depth[rows], atol=1e-3)
        ids = renderer.segmentation(sim.data, camera.cam_id, rows=rows)
        assert ids.shape == band.shape[:2]
        assert (ids != whole_ids[rows]).mean() < 0.002, rows
    assert len(np.unique(whole_ids)) >= 3  # the wall, the ball and the background
    assert len(np.unique(whole.reshape(-1, 3), axis=0)) > 3  # not a blank image
    with pytest.raises(ValueError, match="select no row"):
        renderer.render(sim.data, camera.cam_id, rows=slice(60, 60))


def test_pixel_noise_generator_is_standard_normal_and_independent():
    """The exposure pass's counter-based normals (two per pixel and channel): mean 0 and
    std 1 within 5 standard errors over 2 million draws, a fourth moment of 3 within 2 %,
    and no correlation (|r| < 5 / sqrt(n)) between the two draws of a counter, between
    neighbouring counters, or between the streams of two frames."""
    from fwavsim.sensors.streams import frame_seed, gaussian_pairs, normal_table

    n = 1_000_000
    a, b = np.empty((n, 2), np.float32), np.empty((n, 2), np.float32)
    gaussian_pairs(np.uint64(frame_seed(np.uint64(12345), 0)), n, normal_table(), a)
    gaussian_pairs(np.uint64(frame_seed(np.uint64(12345), 1)), n, normal_table(), b)
    z = a.astype(np.float64)
    se = 1.0 / math.sqrt(2 * n)
    assert abs(z.mean()) < 5 * se
    assert abs(z.std() - 1.0) < 5 * se
    assert abs(np.mean(z**4) - 3.0) < 0.06
    bound = 5.0 / math.sqrt(n)
    pairs = {
        "shot-read": (z[:, 0], z[:, 1]),
        "neighbours": (z[:-1, 0], z[1:, 0]),
        "frames": (z[:, 0], b[:, 0].astype(np.float64)),
    }
    for name, (x, y) in pairs.items():
        assert abs(np.corrcoef(x, y)[0, 1]) < bound, name
    # Reproducible: the same stream gives the same draws.
    again = np.empty((1000, 2), np.float32)
    gaussian_pairs(np.uint64(frame_seed(np.uint64(12345), 0)), 1000, normal_table(), again)
    np.testing.assert_array_equal(again, a[:1000])


def test_noise_leaves_the_vibration_draws_alone():
    """Pixel noise has its own stream: the same camera with and without noise gets the
    same mount vibration every frame (paired ablations), and different RGB."""
    rows, rgb = {}, {}
    for noise in (False, True):
        model = CameraModel(
            width=80,
            height=60,
            hfov_deg=80.0,
            rate_hz=50.0,
            **{**PLAIN, "noise": noise, "vibration_std_m": 1e-3},
            depth=False,
            segmentation=False,
        )
        sim, camera = _rig(model)
        rows[noise], frames = _frames(sim, camera, 5)
        rgb[noise] = frames[4].rgb
    col = {name: k for k, name in enumerate(camera.columns)}
    vib = slice(col["vib_x"], col["vib_z"] + 1)
    np.testing.assert_array_equal(rows[True][:, vib], rows[False][:, vib])
    assert not np.array_equal(rgb[True], rgb[False])


def test_depth_and_label_conversions_match_their_definitions():
    """The compiled depth-to-millimetre and label passes against the numpy formulas:
    round half to even, 0 beyond 65.535 m or at no depth; -1 geoms get class and
    instance 0."""
    from fwavsim.io.encode import depth_mm
    from fwavsim.sensors.camera import _labels

    rng = np.random.default_rng(3)
    depth = rng.uniform(-1.0, 70.0, (50, 40)).astype(np.float32)
    depth[0, :4] = [0.0005, 0.0015, 65.535, 65.5355]
    mm = depth_mm(depth)
    ref = np.round(depth * 1000.0)
    ref[(ref > 65535) | (ref <= 0)] = 0
    np.testing.assert_array_equal(mm, ref.astype(np.uint16))
    seg = rng.integers(-1, 6, (50, 40)).astype(np.int32)
    geom_class = np.array([0, 3, 4, 1, 2, 2], np.int32)
    geom_instance = np.array([0, 7, 300, 0, 1, 2], np.int32)
    klass, inst = np.empty(seg.shape, np.uint8), np.empty(seg.shape, np.uint16)
    _labels(seg, geom_class, geom_instance, klass, inst)
    np.testing.assert_array_equal(klass, np.where(seg >= 0, geom_class[seg.clip(0)], 0))
    np.testing.assert_array_equal(inst, np.where(seg >= 0, geom_instance[seg.clip(0)], 0))


def test_rolling_shutter_sub_frames_share_renders_with_the_same_offsets():
    """Blur and a rolling shutter (16 bands, 10 ms readout, up to 4 sub-frames, spinning
    fast enough for 4): every band is rendered at the same offsets from its own start
    (whole band steps, so the skew between bands is exact), and the bands share their
    renders: 16 + 8 render ticks a frame, not 16 x 4."""
    bands, readout, exposure = 16, 0.01, 0.005
    model = CameraModel(
        width=160,
        height=128,
        hfov_deg=80.0,
        rate_hz=25.0,
        exposure_s=exposure,
        readout_s=readout,
        bands=bands,
        **{**PLAIN, "blur": "subframes"},
        max_subframes=4,
        depth=False,
        segmentation=False,
    )
    sim, camera = _rig(model, spin=20.0)
    calls, band_ticks = [], []
    render, finish = camera.renderer.render, camera._finish

    def spy(data, cam, depth=False, rows=None):
        calls.append(sim.tick)
        return render(data, cam, depth=depth, rows=rows)

    def spy_finish(sim_):
        band_ticks.extend(camera.frame.band_ticks)
        return finish(sim_)

    camera.renderer.render, camera._finish = spy, spy_finish
    _frames(sim, camera, 1)
    start = camera.period_ticks  # the first frame's start (offset 0)
    step = readout / bands / sim.dt  # 6.25 ticks: band starts are rounded to ticks
    offsets = np.array([np.array(t) - start - round(b * step) for b, t in enumerate(band_ticks)])
    assert offsets.shape == (bands, 4)
    assert np.ptp(offsets, axis=0).max() <= 1  # the same, up to that rounding
    np.testing.assert_allclose(offsets[0], np.array([1, 3, 5, 7]) * step, atol=1)
    assert len(set(calls)) == len(calls)  # one render a tick
    assert len(calls) <= bands + 8  # shared, where 16 bands x 4 sub-frames were 64
    assert bands <= len(calls) <= bands + 8 + 1


@pytest.mark.parametrize(
    "shape,dtype",
    [((7, 5, 3), np.uint8), ((9, 4), np.uint8), ((6, 11), np.uint16), ((1, 3, 3), np.uint8)],
)
def test_png_writer_round_trips_through_pil(shape, dtype):
    """The episode sink's own PNG writer: PIL decodes exactly the array written (RGB, 8-
    and 16-bit grey, a single row), extremes included."""
    from fwavsim.io.encode import png

    top = np.iinfo(dtype).max
    img = np.random.default_rng(1).integers(0, top, shape, endpoint=True).astype(dtype)
    img.flat[0], img.flat[-1] = 0, top
    back = np.array(Image.open(io.BytesIO(png(img))))
    assert back.dtype == dtype
    np.testing.assert_array_equal(back, img)


def test_direct_exposure_equals_the_general_pass():
    """A frame rendered once a band without noise takes the table path: the same bytes
    and the same radiance sum as the general exposure pass over its decoded values."""
    from fwavsim.sensors.camera import _decode_table, _expose, _expose_direct

    render = np.random.default_rng(2).integers(0, 256, (30, 40, 3)).astype(np.uint8)
    encode = np.round(np.linspace(0, 255, 1024)).astype(np.uint8)
    table = _decode_table()
    for scale, to_dn in ((12345.6, 0.1023), (2000.0, 0.5)):
        a, b = np.empty_like(render), np.empty_like(render)
        total_a = _expose_direct(render, table, scale, to_dn, encode, a)
        total_b = _expose(
            table[render],
            np.ones(30, np.float32),
            scale,
            5.0,
            np.uint64(0),
            False,
            table,
            to_dn,
            encode,
            b,
        )
        np.testing.assert_array_equal(a, b)
        assert total_a == total_b


def test_encoder_writes_float32_depth_and_flow_in_frame_order():
    """The episode sink's files of a frame with float32 depth and optical flow: the raw
    little-endian float32 bytes of each, beside the RGB PNG, in the order the frames
    came; labels only where the frame has them."""
    from fwavsim.io.encode import SampleEncoder

    rng = np.random.default_rng(2)

    def frame(i):
        return CameraFrame(
            index=i,
            t_us=1000 * i,
            t_mid_us=1000 * i + 500,
            band_start_us=np.array([1000 * i]),
            band_mid_us=np.array([1000 * i + 500]),
            exposure_s=1e-3,
            rgb=rng.integers(0, 256, (6, 8, 3), dtype=np.uint8),
            depth_m=rng.uniform(0.0, 5.0, (6, 8)).astype(np.float32),
            class_id=None,
            instance=None,
            flow_px_s=rng.normal(size=(6, 8, 2)),
        )

    frames = [frame(0), frame(1)]
    encoder = SampleEncoder("float32")
    for f in frames:
        encoder.submit(f)
    files = encoder.ready(final=True)
    encoder.close()
    assert [name for name, _ in files] == [
        f"camera/{kind}/{i:06d}.{ext}"
        for i in range(2)
        for kind, ext in (("flow", "f32"), ("rgb", "png"), ("depth", "f32"))
    ]
    data = dict(files)
    assert data["camera/depth/000001.f32"] == frames[1].depth_m.astype("<f4").tobytes()
    assert data["camera/flow/000000.f32"] == frames[0].flow_px_s.astype("<f4").tobytes()
    rgb = np.array(Image.open(io.BytesIO(data["camera/rgb/000001.png"])))
    np.testing.assert_array_equal(rgb, frames[1].rgb)


def _edge_scene() -> Scene:
    """A tall flat-coloured dark box (obstacle) 2.4 m ahead, its left edge (vertical, at
    y = 0.5 m) against a bright wall 3 m ahead that fills the view behind it."""
    scene = Scene(spawn=(0.0, 0.0, 1.0))
    scene.add(
        SceneObject(
            "wall",
            "structure",
            [Part(BOX, (0.1, 4.0, 3.0), rgba=(0.9, 0.9, 0.9, 1))],
            (WALL_X + 0.1, 0.0, 1.0),
        )
    )
    scene.add(
        SceneObject(
            "box",
            "obstacle",
            [Part(BOX, (0.1, 2.0, 3.0), rgba=(0.08, 0.08, 0.08, 1))],
            (2.5, -1.5, 1.0),
        )
    )
    return scene


def _rocking_frames(sim, camera, n, *, rate, hz, t0):
    """The first ``n`` index rows and frames of ``camera`` on a vehicle rocking in yaw
    about its hover pose: yaw ``rate / (2 pi hz) sin(2 pi hz (t - t0))`` [rad] (peak rate
    ``rate`` [rad/s] at ``t0`` [s]), the pose and its rate set at every physics tick."""
    rows, frames = [], []
    w = 2 * math.pi * hz
    while len(rows) < n:
        sim.run(1)
        t = sim.tick * sim.dt - t0
        yaw = rate / w * math.sin(w * t)
        sim.data.qpos[0:7] = (0.0, 0.0, 1.0, math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))
        sim.data.qvel[0:6] = (0.0, 0.0, 0.0, 0.0, 0.0, rate * math.cos(w * t))
        if camera.clock.due(sim.tick):
            row = camera.sample(sim)
            if row is not None:
                rows.append(row)
        frames += [s for s in camera.pop_samples() if isinstance(s, CameraFrame)]
    return np.array(rows), frames


def _row_edges(rgb, klass, rows):
    """Per image row of ``rows``, the box's left edge [px from the left] in the RGB and in
    the class image, and the RGB edge's 10-90 % width [px]. Class: the first box pixel
    (the row is wall, then box). RGB: in a window of 31 px about the first pixel darker
    than halfway between the row's ends, its start plus the summed wall fraction of its
    pixels (linear brightness scaled from the box's level, the window's last 6 px, to the
    wall's, a line through its first 6 px: the wall's shading brightens towards the box):
    for an edge blurred symmetrically about its position (a box blur,
    a sub-frame staircase) its 50 % crossing, and for a sharp edge its first box pixel."""
    light = srgb_to_linear(rgb / 255.0).mean(axis=2)
    out = []
    for i in rows:
        g = light[i]
        c = int(np.argmax(g < (g[:4].mean() + g[-4:].mean()) / 2))
        win = slice(c - 15, c + 16)
        assert win.start >= 0 and win.stop <= g.size
        x = np.arange(win.start, win.stop)
        wall = np.polyval(np.polyfit(x[:6], g[win][:6], 1), x)
        box = g[win][-6:].mean()
        f = np.clip((g[win] - box) / (wall - box), 0.0, 1.0)
        ramp = ((f > 0.1) & (f < 0.9)).sum()
        out.append([win.start + f.sum(), np.argmax(klass[i] == 3), ramp])
        assert np.all(klass[i, : int(out[-1][1])] == 1) and np.all(klass[i, int(out[-1][1]) :] == 3)
    return np.array(out, float)


@pytest.mark.parametrize("labels", ["mid", "majority"])
def test_rocking_rolling_shutter_blurred_labels_agree_with_image_edges_in_every_band(labels):
    """A vehicle rocking in yaw (10 Hz, 16 rad/s peak rate), rolling shutter (9.6 ms
    readout in 16 bands), 10 ms exposure blurred by 8 sub-frames (the box edge smeared
    over ~12 px and skewed by the readout): in every band the segmentation's box edge lies
    within 1 px (median over the band's rows) of the image's (its 50 % crossing), and the
    depth's on the segmentation's (both taken at the band's mid-exposure). Labels of one
    instant for the whole frame (its mid-exposure: the masks before they were per band)
    miss by more than 1 px in the top and bottom bands."""
    from fwavsim.sensors.camera import _labels

    bands, readout, exposure = 16, 0.0096, 0.01  # band steps of 6 ticks
    model = CameraModel(
        width=128,
        height=96,
        hfov_deg=80.0,
        rate_hz=25.0,
        exposure_s=exposure,
        reference_exposure_s=exposure,
        readout_s=readout,
        bands=bands,
        **{**PLAIN, "blur": "subframes"},
        max_subframes=8,
        labels=labels,
    )
    sim, camera = _rig(model, spin=0.0, scene=_edge_scene())
    t_mid = 1 / model.rate_hz + readout / 2 + exposure / 2  # the first frame's mid-exposure
    renderer, render_tick = camera.renderer, camera._render_tick
    segmentation, seg_ticks, whole, rgb_ticks = renderer.segmentation, [], [], []

    def spy_segmentation(data, cam, rows=None):
        seg_ticks.append((sim.tick, rows.start, rows.stop))
        return segmentation(data, cam, rows=rows)

    def spy_tick(sim_, tick):
        if any(tick in ticks for ticks in camera.frame.band_ticks):
            rgb_ticks.append(tick)
        render_tick(sim_, tick)
        if tick == camera.frame.mid_tick:  # one instant's labels of the whole frame
            reg = sim_.vehicle.scene
            ids = segmentation(sim_.data, camera.cam_id)
            klass = np.empty(ids.shape, np.uint8)
            _labels(ids, reg.geom_class, reg.geom_instance, klass, np.empty(ids.shape, np.uint16))
            whole.append(klass)

    renderer.segmentation, camera._render_tick = spy_segmentation, spy_tick
    rows, (frame,) = _rocking_frames(sim, camera, 1, rate=16.0, hz=10.0, t0=t_mid)
    # Each band's labels at its own mid-exposure tick, recorded in the frame and the index.
    step = readout / bands / sim.dt
    expect = frame.t_us + np.round(np.arange(bands) * step + exposure / 2 / sim.dt) * sim.dt_us
    np.testing.assert_array_equal(frame.band_mid_us, expect)
    col = {name: k for k, name in enumerate(camera.columns)}
    np.testing.assert_array_equal(rows[0, col["t_mid_b0_us"] :], frame.band_mid_us)
    h = model.height // bands
    new, old, depth_off, ramps, edges = [], [], [], [], []
    for b in range(bands):
        band = range(b * h, (b + 1) * h)
        e = _row_edges(frame.rgb, frame.class_id, band)
        new.append(np.median(np.abs(e[:, 0] - e[:, 1])))
        old.append(np.median(np.abs(e[:, 0] - _row_edges(frame.rgb, whole[0], band)[:, 1])))
        d_edge = (frame.depth_m[band] > 2.7).sum(axis=1)  # wall 2.97 m, box 2.37 m ahead
        depth_off.append(np.median(np.abs(d_edge - e[:, 1])))
        ramps.append(np.median(e[:, 2]))
        edges.append(np.median(e[:, 0]))
    assert min(ramps) >= 8  # blurred: the rate x exposure x fx is 10-12 px
    assert abs(edges[-1] - edges[0]) > 4  # skewed by the readout
    assert max(new) <= 1.0, new
    assert old[0] > 1.0 and old[-1] > 1.0, old
    if labels == "mid":
        assert max(depth_off) <= 0.5, depth_off
    # Segmentation renders: each band's rows once, at its mid-exposure; or (majority) one
    # at each tick that renders RGB rows or is a band's mid-exposure, for all the bands
    # voting or labelled then.
    mids = (frame.band_mid_us // sim.dt_us).tolist()
    if labels == "mid":
        assert seg_ticks == [(t, h * b, h * b + h) for b, t in enumerate(mids)]
    else:
        assert [t for t, *_ in seg_ticks] == sorted({*rgb_ticks, *mids})


@pytest.mark.parametrize("n", [1, 2, 4, 5])
def test_majority_label_is_the_most_frequent_with_mid_exposure_ties(n):
    """The majority pass against its definition, per pixel: the most frequent key of the
    sub-frames' votes; among equally frequent ones the mid-exposure key if it is one, else
    the first in vote order (nearest mid-exposure first); class the key's low byte,
    instance the rest."""
    from collections import Counter

    from fwavsim.sensors.camera import _majority

    rng = np.random.default_rng(n)
    keys = np.array([1, 2 << 8 | 3, 7 << 8 | 2, 300 << 8 | 4], np.int32)
    votes = keys[rng.integers(0, 4, (n, 20, 30))]
    tie = keys[rng.integers(0, 4, (20, 30))]
    klass, inst = np.empty((20, 30), np.uint8), np.empty((20, 30), np.uint16)
    _majority(votes, tie, klass, inst)
    ties = 0
    for i in range(20):
        for j in range(30):
            seq = votes[:, i, j].tolist()
            count = Counter(seq)
            top = [k for k in dict.fromkeys(seq) if count[k] == max(count.values())]
            ties += len(top) > 1
            want = tie[i, j] if tie[i, j] in top else top[0]
            assert (klass[i, j], inst[i, j]) == (want & 255, want >> 8)
    assert n == 1 or ties > 20  # the tie rules were exercised


def test_global_shutter_labels_take_one_render():
    """A global shutter (one band, blur by 3 sub-frames): the labels are one whole-frame
    segmentation render a frame, and the depth comes from the RGB render at mid-exposure
    (no render of its own): 3 renders and 1 segmentation a frame, as before labels were
    per band."""
    model = CameraModel(
        width=64,
        height=48,
        hfov_deg=80.0,
        rate_hz=25.0,
        exposure_s=0.008,
        **{**PLAIN, "blur": "subframes"},
        max_subframes=3,
    )
    sim, camera = _rig(model, spin=8.0, scene=_edge_scene())
    calls = []
    render, segmentation = camera.renderer.render, camera.renderer.segmentation

    def spy_render(data, cam, depth=False, rows=None):
        calls.append(("render", depth, rows))
        return render(data, cam, depth=depth, rows=rows)

    def spy_segmentation(data, cam, rows=None):
        calls.append(("segmentation", False, rows))
        return segmentation(data, cam, rows=rows)

    camera.renderer.render, camera.renderer.segmentation = spy_render, spy_segmentation
    _, frames = _frames(sim, camera, 2)
    full = slice(0, 48)
    assert calls == 2 * [
        ("render", False, full),
        ("render", True, full),
        ("segmentation", False, full),
        ("render", False, full),
    ]
    assert frames[1].band_mid_us.tolist() == [frames[1].t_mid_us]
    assert (frames[1].class_id == 3).sum() > 100 and (frames[1].depth_m > 0).all()
