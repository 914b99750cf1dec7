"""Every JSON file fwavsim writes is strict JSON: a diverged episode's non-finite figures
become null, never the non-standard tokens NaN / Infinity that Python's json would write."""

import json
import math
from pathlib import Path

import numpy as np
import pytest

from fwavsim._json import dumps, finite_or_null

from .conftest import short_episode


def strict_loads(text: str):
    return json.loads(text, parse_constant=lambda c: pytest.fail(f"non-standard JSON: {c}"))


# In bounds but unstable: a 5 kHz, barely damped wing servo blows up within a millisecond
# (no trim: the open-loop wingbeat is the nominal one).
UNSTABLE = dict(
    vehicle={
        "preset": "fwavsim-default",
        "servo": {"natural_frequency_hz": 5000.0, "damping_ratio": 0.05},
    },
    controller={"type": "open-loop", "trim": False},
)


def test_dumps_writes_non_finite_as_null():
    data = {
        "a": math.nan,
        "b": [math.inf, -math.inf, 1.5],
        "c": np.float64("nan"),
        "d": np.array([1.0, np.nan]),
        "e": (np.int64(3), "x"),
        "f": None,
    }
    assert strict_loads(dumps(data)) == {
        "a": None,
        "b": [None, None, 1.5],
        "c": None,
        "d": [1.0, None],
        "e": [3, "x"],
        "f": None,
    }
    assert finite_or_null({"x": [np.float32(2.0)]}) == {"x": [2.0]}


def test_diverged_episode_writes_strict_json(tmp_path, monkeypatch):
    """A diverging episode in a furnished room with a camera: meta.json, scene.json and
    camera_info.json all parse strictly, also when its statistics are non-finite (what a
    far stronger blow-up, the reported 1e6 m/s gust, gives: injected here)."""
    import fwavsim.pipeline as pipeline

    real = pipeline.run_episode

    def run_episode(*args, **kwargs):
        summary = real(*args, **kwargs)
        summary.stats.update(
            final_position_m=[math.nan, math.inf, -math.inf], final_speed_m_s=math.nan
        )
        return summary

    monkeypatch.setattr(pipeline, "run_episode", run_episode)
    cfg = short_episode(
        duration_s=0.2,
        scene={"type": "room"},
        sensors={"camera": {"preset": "ov7251", "width": 40, "height": 30, "rate_hz": 10.0}},
        **UNSTABLE,
    )
    (summary,) = pipeline.run_config(cfg, tmp_path)
    assert summary.termination_reason == "diverged"
    written = sorted(p.relative_to(tmp_path).as_posix() for p in tmp_path.rglob("*.json"))
    assert written == [
        "episode_0000/camera/camera_info.json",
        "episode_0000/meta.json",
        "episode_0000/scene.json",
    ]
    for name in written:
        strict_loads((tmp_path / name).read_text())
    meta = strict_loads((tmp_path / "episode_0000" / "meta.json").read_text())
    assert meta["termination"]["reason"] == "diverged"
    assert meta["stats"]["final_speed_m_s"] is None
    assert meta["stats"]["final_position_m"] == [None, None, None]


def test_trim_prints_strict_json(monkeypatch):
    """``fwavsim trim``'s JSON on stdout: an undefined figure is null."""
    from typer.testing import CliRunner

    import fwavsim.sim.trim
    from fwavsim.cli import app

    class Result:
        power = wing = None
        hover_possible = True

        def to_dict(self):
            return {"figure_of_merit": math.nan, "lift_to_weight": math.inf}

    monkeypatch.setattr(fwavsim.sim.trim, "trim", lambda cfg, dt_s: Result())
    result = CliRunner().invoke(app, ["trim", "fwavsim-default"])
    assert result.exit_code == 0, result.output
    assert strict_loads(result.stdout) == {"figure_of_merit": None, "lift_to_weight": None}


def test_allan_json_is_strict(tmp_path, monkeypatch):
    """allan.json of a fit that came out non-finite."""
    import fwavsim.diagnostics.imu_allan as imu_allan
    from fwavsim.sensors.allan import AllanFit

    monkeypatch.setattr(imu_allan, "fit_allan", lambda *a, **k: AllanFit(math.nan, math.inf, 0.0))
    path = _imu_csv(tmp_path, np.random.default_rng(0).normal(0.0, 0.01, (2000, 6)), 100.0)
    imu_allan.allan_report(path, tmp_path)
    report = strict_loads((tmp_path / "allan.json").read_text())
    assert report["axes"]["gx"]["noise_density"] is None
    assert report["axes"]["gx"]["random_walk"] is None


def _imu_csv(directory: Path, meas: np.ndarray, rate_hz: float) -> Path:
    from fwavsim.sensors.imu import IMU_COLUMNS

    rows = np.zeros((len(meas), len(IMU_COLUMNS)))
    rows[:, :6] = meas
    t_us = (np.arange(len(meas)) + 1) * round(1e6 / rate_hz)
    path = directory / "imu.csv"
    np.savetxt(
        path,
        np.column_stack([t_us, rows]),
        delimiter=",",
        comments="",
        header=",".join(["t_us", *IMU_COLUMNS]),
        fmt="%.17g",
    )
    return path
