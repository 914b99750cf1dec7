"""The figure-eight reference: closed-form derivatives against finite differences, the
smooth start from hover and the ramp down, periodicity, heading modes, the configuration's
refusals, and hover-pid flying it."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest

from fwavsim.config import episode_from_dict
from fwavsim.config.loader import ConfigError
from fwavsim.config.schema import FigureEightConfig
from fwavsim.control.reference import FigureEightReference, ramped_phase
from fwavsim.io.sinks import MemorySink
from fwavsim.pipeline import build_episode
from fwavsim.sim.episode import run_episode

from .conftest import default_episode_dict, short_episode
from .test_config_properties import edge_values, must_refuse, names_field, walk

CENTRE = np.array([0.5, -0.2, 1.5])
FIGURES = {
    "level": dict(half_extents_m=(1.0, 0.5), period_s=8.0, ramp_s=3.0),
    "tilted-path-laps": dict(
        half_extents_m=(1.5, 0.6),
        period_s=6.0,
        ramp_s=2.5,
        laps=2,
        tilt_rad=math.radians(35.0),
        axis_yaw_rad=math.radians(170.0),
        heading="path",
        yaw_rad=0.3,
    ),
    "ramp-longer-than-a-lap": dict(
        half_extents_m=(0.4, 0.8), period_s=2.0, ramp_s=5.0, heading="path"
    ),
}


def figure(name: str) -> FigureEightReference:
    return FigureEightReference(CENTRE, **FIGURES[name])


def knots(ref: FigureEightReference) -> list[float]:
    """Where the phase's fourth derivative jumps (the ramps' ends)."""
    out = [0.0, ref.ramp_s]
    if ref.end_s is not None:
        out += [ref.end_s - ref.ramp_s, ref.end_s]
    return out


def times(ref: FigureEightReference, step: float = 0.005) -> np.ndarray:
    end = ref.end_s if ref.end_s is not None else ref.ramp_s + 2 * ref.period_s
    return np.arange(-0.5, end + 0.5, step)


def test_phase_ramp_is_the_integral_of_a_quintic_smoothstep():
    w, ramp, h = 2.0, 1.5, 1e-5
    for t in np.linspace(0.01, 1.49, 60):
        _, dp, ddp, dddp = ramped_phase(t, w, ramp)
        plus, minus = ramped_phase(t + h, w, ramp), ramped_phase(t - h, w, ramp)
        assert (plus[0] - minus[0]) / (2 * h) == pytest.approx(dp, abs=1e-8)
        assert (plus[1] - minus[1]) / (2 * h) == pytest.approx(ddp, abs=1e-8)
        assert (plus[2] - minus[2]) / (2 * h) == pytest.approx(dddp, abs=1e-6)
    assert ramped_phase(-1.0, w, ramp) == (0.0, 0.0, 0.0, 0.0)
    assert ramped_phase(ramp, w, ramp) == pytest.approx((w * ramp / 2, w, 0.0, 0.0))
    assert ramped_phase(10.0, w, 0.0) == (10.0 * w, w, 0.0, 0.0)


@pytest.mark.parametrize("name", FIGURES)
def test_derivatives_are_those_of_the_position(name):
    """Velocity, acceleration, jerk and yaw rate against central differences of the
    position, velocity, acceleration and yaw, along the whole path (rest, ramps, laps),
    except within the difference step of a ramp's end, where the snap jumps."""
    ref = figure(name)
    h = 1e-5
    cut = np.array(knots(ref))
    checked = 0
    for t in times(ref):
        if np.min(np.abs(cut - t)) < 2 * h:
            continue
        s, plus, minus = ref.sample(t), ref.sample(t + h), ref.sample(t - h)
        np.testing.assert_allclose(
            (plus.position - minus.position) / (2 * h), s.velocity, atol=1e-7
        )
        np.testing.assert_allclose(
            (plus.velocity - minus.velocity) / (2 * h), s.acceleration, atol=1e-6
        )
        np.testing.assert_allclose(
            (plus.acceleration - minus.acceleration) / (2 * h), s.jerk, atol=1e-5
        )
        assert (plus.yaw_rad - minus.yaw_rad) / (2 * h) == pytest.approx(ref.yaw_rate(t), abs=1e-5)
        checked += 1
    assert checked > 0.99 * len(times(ref))


@pytest.mark.parametrize("name", FIGURES)
def test_starts_at_rest_at_the_centre_and_is_continuous(name):
    ref = figure(name)
    for t in (-1.0, 0.0):
        s = ref.sample(t)
        np.testing.assert_array_equal(s.position, CENTRE)
        for v in (s.velocity, s.acceleration, s.jerk):
            np.testing.assert_array_equal(v, np.zeros(3))
    # Across the ends of the ramps everything up to the jerk is continuous: a jump would
    # show as a step much larger than the slope (the snap is below 1e3 m/s^4) times 2 ns.
    eps = 1e-9
    for t in knots(ref):
        a, b = ref.sample(t - eps), ref.sample(t + eps)
        for x, y in (
            (a.position, b.position),
            (a.velocity, b.velocity),
            (a.acceleration, b.acceleration),
            (a.jerk, b.jerk),
        ):
            np.testing.assert_allclose(x, y, atol=1e-6)
        assert a.yaw_rad == pytest.approx(b.yaw_rad, abs=1e-6)
        assert ref.yaw_rate(t - eps) == pytest.approx(ref.yaw_rate(t + eps), abs=1e-6)
    # Full speed only after the ramp: the phase rate, not the position, is smoothed.
    assert ref.phase(ref.ramp_s / 2)[1] == pytest.approx(ref.rate / 2)
    assert ref.phase(ref.ramp_s)[1] == pytest.approx(ref.rate)


def test_laps_end_at_rest_at_the_centre():
    ref = figure("tilted-path-laps")
    assert ref.end_s == 2 * 6.0 + 2.5
    for t in (ref.end_s, ref.end_s + 3.0):
        s = ref.sample(t)
        np.testing.assert_allclose(s.position, CENTRE, atol=1e-12)
        np.testing.assert_allclose(
            np.concatenate([s.velocity, s.acceleration, s.jerk]), 0.0, atol=1e-12
        )
        assert ref.phase(t)[0] == pytest.approx(4 * math.pi)
    assert np.linalg.norm(ref.sample(ref.end_s - 1.0).velocity) > 0.1
    # The heading at rest is where the figure starts and ends moving: the same.
    assert ref.sample(ref.end_s).yaw_rad == pytest.approx(ref.sample(0.0).yaw_rad)


@pytest.mark.parametrize("name", ["level", "tilted-path-laps"])
def test_periodic_after_the_ramp(name):
    ref = figure(name)
    end = ref.end_s - ref.ramp_s - ref.period_s if ref.end_s else ref.ramp_s + 2 * ref.period_s
    for t in np.linspace(ref.ramp_s, end, 200):
        s, later = ref.sample(t), ref.sample(t + ref.period_s)
        for x, y in (
            (s.position, later.position),
            (s.velocity, later.velocity),
            (s.acceleration, later.acceleration),
            (s.jerk, later.jerk),
        ):
            np.testing.assert_allclose(x, y, atol=1e-9)
        assert s.yaw_rad == pytest.approx(later.yaw_rad, abs=1e-9)
    # Not during the ramp: there the phase lags the full-rate one.
    half = ref.ramp_s / 2
    assert (
        np.linalg.norm(ref.sample(half).velocity - ref.sample(half + ref.period_s).velocity) > 0.1
    )


def test_shape_extents_and_orientation():
    """The level figure spans a along its long axis, turned to axis_yaw, and b across;
    tilted about the long axis by 35 deg, its +y side rises by b sin 35 deg."""
    a, b = 1.2, 0.4
    yaw, tilt = math.radians(30.0), math.radians(35.0)
    ref = FigureEightReference(CENTRE, (a, b), 4.0, axis_yaw_rad=yaw, tilt_rad=tilt)
    lap = np.array([ref.sample(t).position - CENTRE for t in np.linspace(0, 4, 4001)])
    long_axis = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    across = np.cross([0.0, 0.0, 1.0], long_axis)
    assert np.abs(lap @ long_axis).max() == pytest.approx(a, rel=1e-6)
    assert np.abs(lap @ across).max() == pytest.approx(b * math.cos(tilt), rel=1e-6)
    assert lap[:, 2].max() == pytest.approx(b * math.sin(tilt), rel=1e-6)
    assert lap[:, 2].min() == pytest.approx(-b * math.sin(tilt), rel=1e-6)
    # The first lobe is on the +long-axis side, its first half on the +across side.
    quarter = lap[len(lap) // 8]
    assert quarter @ long_axis > 0 and quarter @ across > 0 and quarter[2] > 0


def test_fixed_heading_holds_the_yaw():
    ref = FigureEightReference(CENTRE, (1.0, 0.5), 8.0, yaw_rad=0.7, ramp_s=2.0)
    assert {ref.sample(t).yaw_rad for t in np.linspace(-1, 20, 100)} == {0.7}
    assert ref.yaw_rate(5.0) == 0.0


@pytest.mark.parametrize(
    ("axis_deg", "crosses_pi"), [(0.0, True), (100.0, False), (180.0, True), (-135.0, True)]
)
def test_path_heading_follows_the_velocity_continuously(axis_deg, crosses_pi):
    """Nose along the horizontal velocity (plus yaw_rad) while moving, along the direction
    it starts in at rest, and unwrapped: no 2 pi jumps when the heading crosses +-pi."""
    offset = 0.4
    ref = FigureEightReference(
        CENTRE,
        (1.0, 0.5),
        5.0,
        axis_yaw_rad=math.radians(axis_deg),
        tilt_rad=math.radians(50.0),
        heading="path",
        yaw_rad=offset,
        ramp_s=2.0,
        laps=2,
    )
    ts = np.arange(0.0, ref.end_s, 0.002)
    yaws = np.array([ref.sample(t).yaw_rad for t in ts])
    assert np.abs(np.diff(yaws)).max() < 0.02
    # Wrapped to (-pi, pi], the same heading would jump by 2 pi where it passes pi.
    assert (np.abs(np.diff(np.angle(np.exp(1j * yaws)))).max() > 6.0) == crosses_pi
    for t, yaw in zip(ts[1:], yaws[1:], strict=True):
        v = ref.sample(t).velocity[:2]
        if np.linalg.norm(v) > 1e-6:
            nose = yaw - offset
            assert np.dot(v / np.linalg.norm(v), [math.cos(nose), math.sin(nose)]) == (
                pytest.approx(1.0, abs=1e-9)
            )
    start = ref.sample(1e-3).velocity[:2]
    assert math.atan2(start[1], start[0]) == pytest.approx(
        math.remainder(ref.sample(0.0).yaw_rad - offset, 2 * math.pi), abs=1e-6
    )


# ---------------------------------------------------------------------- configuration
def figure_episode(figure_eight: dict, position_m=(0.0, 0.0, 1.0), **reference) -> dict:
    data = default_episode_dict()
    data["reference"] = {
        "type": "figure-eight",
        "position_m": list(position_m),
        "figure_eight": figure_eight,
        **reference,
    }
    return data


def test_config_builds_the_reference():
    data = figure_episode(
        {
            "half_extents_m": [1.2, 0.4],
            "period_s": 6.0,
            "axis_yaw_deg": 30.0,
            "tilt_deg": 20.0,
            "heading": "path",
            "ramp_s": 1.5,
            "laps": 3,
        },
        position_m=(1.0, 2.0, 1.5),
        yaw_deg=10.0,
    )
    data["initial"] = {"position_m": [1.0, 2.0, 1.5]}
    ref = build_episode(episode_from_dict(data)).reference
    expected = FigureEightReference(
        (1.0, 2.0, 1.5),
        (1.2, 0.4),
        6.0,
        axis_yaw_rad=math.radians(30.0),
        tilt_rad=math.radians(20.0),
        heading="path",
        yaw_rad=math.radians(10.0),
        ramp_s=1.5,
        laps=3,
    )
    assert isinstance(ref, FigureEightReference) and ref.end_s == 19.5
    for t in (0.0, 0.7, 4.0, 19.0):
        a, b = ref.sample(t), expected.sample(t)
        np.testing.assert_array_equal(a.position, b.position)
        assert a.yaw_rad == b.yaw_rad


@pytest.mark.parametrize(
    "fields",
    [
        {"half_extents_m": [1.0, 0.5], "period_s": 8.0, "ramp_s": 3.0},
        {"half_extents_m": [3.0, 0.2], "period_s": 5.0, "ramp_s": 0.0, "tilt_deg": -60.0},
        {"half_extents_m": [0.3, 0.3], "period_s": 2.0, "ramp_s": 1.0, "heading": "path"},
    ],
)
def test_peaks_are_those_of_the_reference(fields):
    """The schema's peaks (checked at load) are the maxima of the reference's samples."""
    cfg = FigureEightConfig(**fields)
    ref = FigureEightReference(
        (0.0, 0.0, 1.0),
        cfg.half_extents_m,
        cfg.period_s,
        tilt_rad=math.radians(cfg.tilt_deg),
        heading="path",
        ramp_s=cfg.ramp_s,
    )
    ts = np.linspace(0.0, cfg.ramp_s + cfg.period_s, 20001)
    samples = [ref.sample(t) for t in ts]
    speed = max(np.linalg.norm(s.velocity) for s in samples)
    acceleration = max(np.linalg.norm(s.acceleration) for s in samples)
    yaw_rate = max(abs(ref.yaw_rate(t)) for t in ts)
    np.testing.assert_allclose(cfg.peaks(), (speed, acceleration, yaw_rate), rtol=1e-4)


@pytest.mark.parametrize(
    ("figure_eight", "message"),
    [
        (
            {"period_s": 1.5},
            r"reference: .*figure_eight\.half_extents_m=\(1\.0, 0\.5\), "
            r"period_s=1\.5, ramp_s=4\.0 give a peak acceleration of 37\.3 m/s\^2; at most 20",
        ),
        ({"ramp_s": 0.05}, r"ramp_s=0\.05 give a peak acceleration of 41\.6 m/s\^2"),
        (
            {"half_extents_m": [100.0, 1.0], "period_s": 30.0},
            r"period_s=30\.0, ramp_s=4\.0 give a peak speed of 20\.9 m/s; at most 10 m/s",
        ),
        (
            {"half_extents_m": [1.0, 0.05], "heading": "path"},
            r"tilt_deg=0\.0 with heading 'path' give a peak yaw rate of 7\.85 rad/s; at most 6\.28",
        ),
        ({"heading": "path", "tilt_deg": 88.0}, r"tilt_deg=88\.0 .*peak yaw rate of [\d.]+ rad/s"),
        (
            {"laps": 1, "ramp_s": 9.0},
            r"reference\.figure_eight: .*laps x period_s = 1 x 8\.0 s is shorter than ramp_s=9\.0",
        ),
        (
            {"half_extents_m": [0.0, 0.5]},
            r"reference\.figure_eight\.half_extents_m\.0: .*greater than or equal to 0\.01",
        ),
        ({"half_extents_m": [1.0, 600.0]}, r"half_extents_m\.1: .*less than or equal to 500"),
        ({"period_s": 0.5}, r"reference\.figure_eight\.period_s: .*greater than or equal to 1"),
        ({"ramp_s": -1.0}, r"reference\.figure_eight\.ramp_s: .*greater than or equal to 0"),
        ({"tilt_deg": 91.0}, r"reference\.figure_eight\.tilt_deg: .*less than or equal to 90"),
        ({"laps": 0}, r"reference\.figure_eight\.laps: .*greater than or equal to 1"),
        ({"heading": "velocity"}, r"reference\.figure_eight\.heading: .*'fixed' or 'path'"),
    ],
)
def test_refused_at_load_naming_the_field(figure_eight, message):
    with pytest.raises(ConfigError, match=message):
        episode_from_dict(figure_episode(figure_eight))


def test_figure_and_heading_that_pass():
    """The limits are the figure's own: the same thin figure is fine with a fixed heading,
    and a fast small one is fine when its peaks are."""
    assert episode_from_dict(figure_episode({"half_extents_m": [1.0, 0.05]}))
    assert episode_from_dict(
        figure_episode({"half_extents_m": [0.2, 0.1], "period_s": 1.5, "ramp_s": 1.0})
    )
    # Another reference type ignores the section (its values still in their ranges).
    data = figure_episode({"period_s": 1.0})
    data["reference"]["type"] = "hover"
    assert episode_from_dict(data).reference.figure_eight.period_s == 1.0


def test_lowest_point_above_the_ground():
    """Tilted, the figure dips b |sin tilt| below its centre; that point must clear the
    ground like the hover point does."""
    level = figure_episode({"tilt_deg": 0.0}, position_m=(0.0, 0.0, 0.3))
    level["initial"] = {"position_m": [0.0, 0.0, 0.3]}
    assert episode_from_dict(level)
    tilted = copy.deepcopy(level)
    tilted["reference"]["figure_eight"]["tilt_deg"] = -45.0
    with pytest.raises(
        ConfigError,
        match=r"the figure-eight's lowest point z=-0\.0535534 "
        r"\(reference\.position_m z=0\.3 - reference\.figure_eight\.half_extents_m "
        r"b=0\.5 x \|sin tilt_deg=-45\.0\|\) is below the ground",
    ):
        episode_from_dict(tilted)
    tilted["scene"] = {"ground": False}
    assert episode_from_dict(tilted)
    # Leftover waypoints are not the figure's: they are not checked against the ground.
    level["reference"]["waypoints"] = [{"t_s": 0.0, "position_m": [0.0, 0.0, -1.0]}]
    assert episode_from_dict(level)


def test_every_figure_field_is_bounded_and_named():
    """The configuration property walk (tests/test_config_properties.py) on a path-heading
    figure-eight with laps, where the cross-field checks apply: every value at, inside and
    outside the bounds, NaN, inf, bools, strings and None is accepted only inside its
    range, else refused with a message naming the field."""
    cfg = episode_from_dict(figure_episode({"heading": "path", "laps": 2, "tilt_deg": 10.0}))
    base = cfg.model_dump(mode="json")  # every field present
    leaves = [
        leaf for leaf in walk(cfg, "figure") if leaf.loc.startswith("reference.figure_eight.")
    ]
    assert len(leaves) == 7
    for leaf in leaves:
        for value in edge_values(leaf):
            data = copy.deepcopy(base)
            node = data
            for key in leaf.path[:-1]:
                node = node[key]
            node[leaf.path[-1]] = value
            try:
                episode_from_dict(data)
            except ConfigError as exc:
                assert names_field(str(exc), leaf), f"{leaf.loc}={value!r}:\n{exc}"
                continue
            assert not must_refuse(leaf, value), f"{leaf.loc}={value!r} accepted"


# ---------------------------------------------------------------------- closed loop
@pytest.mark.parametrize(
    ("heading", "max_rmse_m", "max_yaw_rms_deg"),
    # Measured (6 s, still air): fixed 0.078 m RMSE (max 0.126 m), yaw error 2.5 deg RMS;
    # path 0.114 m (max 0.184 m), yaw error 16.5 deg RMS (max 48 deg: hover-pid has no
    # yaw-rate feed-forward and the path's yaw rate peaks at 2.5 rad/s).
    [("fixed", 0.14, 5.0), ("path", 0.2, 30.0)],
)
def test_hover_pid_flies_the_figure_eight(heading, max_rmse_m, max_yaw_rms_deg):
    """hover-pid from hover at the centre through the 2 s ramp and 4 s of a 2 x 1 m
    figure (half-extents 1.0 x 0.5 m, 8 s laps, peak 1.1 m/s and 1.3 m/s^2)."""
    cfg = short_episode(
        duration_s=6.0,
        reference={
            "type": "figure-eight",
            "position_m": [0.0, 0.0, 1.0],
            "figure_eight": {
                "half_extents_m": [1.0, 0.5],
                "period_s": 8.0,
                "ramp_s": 2.0,
                "heading": heading,
            },
        },
    )
    setup = build_episode(cfg)
    sink = MemorySink()
    summary = run_episode(cfg, setup.sim, setup.controller, setup.reference, [sink])
    assert summary.termination_reason == "duration", summary.termination_message
    assert summary.stats["position_error_rms_m"] < max_rmse_m
    # It flew the figure, not a hover near its centre.
    assert np.ptp(sink.column("state", "px")) > 1.5
    c = sink.column
    qw, qx, qy, qz = (c("state", k) for k in ("qw", "qx", "qy", "qz"))
    yaw = np.arctan2(2 * (qw * qz + qx * qy), 1 - 2 * (qy**2 + qz**2))
    ref_yaw = c("control", "ref_yaw")
    state_t, control_t = c("state", "t_us"), c("control", "t_us")
    error = np.angle(np.exp(1j * (yaw[np.searchsorted(state_t, control_t)] - ref_yaw)))
    assert np.degrees(np.sqrt(np.mean(error**2))) < max_yaw_rms_deg
