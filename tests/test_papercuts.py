"""Small things users ran into: units in tables and help texts, the run summary, the
bench's wind share, the Allan fit's static check, the scene preview's scale."""

from pathlib import Path

from rich.console import Console

from fwavsim.config import load_episode
from fwavsim.sim.episode import EpisodeSummary

STATS = {"turbulence_sigma_m_s": 0.31, "position_error_rms_m": 0.012, "position_error_max_m": 0.046}


def _summary(index: int, reason: str, rows: int = 16001) -> EpisodeSummary:
    return EpisodeSummary("default", index, 0, reason, "m", 80000, 8.0, rows, 200, STATS)


def _render(renderable, width: int = 80) -> str:
    console = Console(width=width, record=True, color_system=None)
    console.print(renderable)
    return console.export_text()


def test_run_table_shows_units_and_marks_divergence_in_80_columns():
    from fwavsim.cli import _run_table

    summaries = [
        _summary(0, "duration"),
        _summary(1, "angular_rate_limit"),
        _summary(2, "diverged"),
        _summary(3, "ground_contact"),
    ]
    text = _render(_run_table(load_episode(), Path("runs/default"), summaries))
    for unit in ("t [s]", "[m/s]", "rms [m]", "max [m]"):
        assert unit in text
    assert "DIVERGED" in text and "…" not in text  # nothing cut off


def test_run_exit_code():
    from fwavsim.cli import run_exit_code

    assert run_exit_code([_summary(0, "duration"), _summary(1, "tilt_limit")]) == 0
    assert run_exit_code([_summary(0, "duration"), _summary(1, "diverged")]) == 5
    assert run_exit_code([_summary(0, "altitude_limit", rows=0)]) == 6
    assert run_exit_code([_summary(0, "tilt_limit", rows=0), _summary(1, "diverged")]) == 5


def _help_texts():
    """(command path, text) of every help text of the CLI: commands and parameters."""
    import typer.main

    from fwavsim.cli import app

    def walk(cmd, path):
        yield path, cmd.help or ""
        for param in cmd.params:
            yield f"{path} {param.name}", getattr(param, "help", None) or ""
        for name, sub in getattr(cmd, "commands", {}).items():
            yield from walk(sub, f"{path} {name}")

    yield from walk(typer.main.get_command(app), "fwavsim")


def test_no_help_text_loses_brackets_to_markup():
    """Typer renders help as rich markup, which takes "[viz]" or a unit "[m/s]" for a tag
    and drops it: every bracket in a help text must be escaped ("\\[")."""
    import inspect

    from rich.text import Text

    texts = list(_help_texts())
    assert len(texts) > 50
    for where, text in texts:
        text = inspect.cleandoc(text)
        assert Text.from_markup(text).plain == text.replace("\\[", "["), where


def test_help_shows_extras_and_units():
    from typer.testing import CliRunner

    from fwavsim.cli import app

    for args, literal in (
        (["view", "--help"], "pip install 'fwavsim[viz]'"),
        (["trim", "--help"], "physics step [s]"),
        (["wind", "sampling", "--help"], "mean wind along x [m/s]"),
    ):
        result = CliRunner().invoke(app, args, terminal_width=100)
        assert result.exit_code == 0
        assert literal in " ".join(result.stdout.replace("│", " ").split()), args


def test_presets_table_shows_units():
    from typer.testing import CliRunner

    from fwavsim.cli import app

    result = CliRunner().invoke(app, ["presets"], terminal_width=80)
    assert result.exit_code == 0
    for unit in ("[g]", "[mm]", "[Hz]"):
        assert unit in result.stdout
    assert "…" not in result.stdout  # no name or figure cut off
    assert "(Roshanbin et al. 2017)" in " ".join(result.stdout.split())


def test_bench_wind_share_is_never_negative():
    """A wind variant measured faster than the constant-wind step (noise) is reported as
    below the noise of the rounds, not as a negative share."""
    import math

    from fwavsim.diagnostics.bench import BenchResult, format_share

    assert format_share(0.213, 0.04) == "21%"
    assert format_share(-0.02, 0.04) == "< noise (±4.0 %)"
    assert format_share(0.03, 0.04) == "< noise (±4.0 %)"
    assert format_share(-0.02, math.nan) == "~0 (noise unknown: one round)"
    assert format_share(0.2, math.nan) == "20%"
    r = BenchResult(
        "v",
        1e-4,
        12,
        150e3,
        80e3,
        30e3,
        40e3,
        82e3,
        70e3,
        1e6,
        spread={"full": 0.02, "strips": 0.01, "quadratic": 0.03, "cp": 0.01},
    )
    assert r.wind_share_text("strips") == "50%"
    assert r.wind_share_text("quadratic") == "< noise (±5.0 %)"  # measured 2.5 % faster
    assert r.wind_share_text("cp") == "12%"
    assert "-" not in r.wind_share_text("quadratic")


def _imu_file(path: Path, meas) -> Path:
    import numpy as np
    import pyarrow as pa
    import pyarrow.parquet as pq

    from fwavsim.sensors.imu import IMU_COLUMNS

    t_us = (np.arange(len(meas)) + 1) * 5000  # 200 Hz
    columns = {"t_us": t_us, **{c: np.zeros(len(meas)) for c in IMU_COLUMNS}}
    columns.update({c: meas[:, i] for i, c in enumerate(("ax", "ay", "az", "gx", "gy", "gz"))})
    pq.write_table(pa.table(columns), path)
    return path


def test_allan_static_record_passes_the_static_check(tmp_path):
    import numpy as np

    from fwavsim.diagnostics.imu_allan import allan_report
    from fwavsim.sensors import IMU_PRESETS, ImuNoiseModel

    true = np.zeros((200 * 600, 6))  # 10 min at rest, gravity along +z
    true[:, 2] = 9.81
    meas, _ = ImuNoiseModel(IMU_PRESETS["bmi088"], 0.005, np.random.default_rng(3)).apply(true)
    report = allan_report(_imu_file(tmp_path / "imu.parquet", meas), tmp_path)
    assert report["static"] is True and "warning" not in report
    for fit in report["axes"].values():
        assert 0.8 < fit["variance_ratio"] < 1.25 and fit["fit_deviation"] < 1.6


def test_allan_of_a_flying_vehicle_warns(tmp_path):
    """An ordinary (hovering, flapping) episode's IMU: a yellow warning line, and
    "static": false with the warning in allan.json."""
    import json

    from typer.testing import CliRunner

    from fwavsim.cli import app
    from fwavsim.pipeline import run_config

    from .conftest import short_episode

    run_config(short_episode(sensors={"imu": {"rate_hz": 1000.0}}), tmp_path)
    imu = tmp_path / "episode_0000" / "imu.csv"
    result = CliRunner().invoke(app, ["imu", "allan", str(imu)], terminal_width=200)
    assert result.exit_code == 0, result.output
    assert "warning: not a static record" in result.stdout
    report = json.loads((imu.parent / "allan.json").read_text())
    assert report["static"] is False and "describe the motion" in report["warning"]


def test_scene_top_view_is_a_map_with_a_scale_bar():
    import matplotlib.pyplot as plt
    import numpy as np
    import pytest
    from mpl_toolkits.axes_grid1.anchored_artists import AnchoredSizeBar

    from fwavsim.diagnostics.scene_preview import draw_top_view, scale_bar_length

    assert [scale_bar_length(w) for w in (12.1, 60.0, 1.0, 0.3, 5.0)] == pytest.approx(
        [2.0, 10.0, 0.2, 0.05, 1.0]
    )
    fig, ax = plt.subplots()
    bar = draw_top_view(ax, np.zeros((480, 640, 3), np.uint8), (1.0, -2.0, 1.5), 8.8)
    assert ax.get_xlabel() == "x [m]" and ax.get_ylabel() == "y [m]"
    assert ax.get_xlim() == pytest.approx((1.0 - 5.867, 1.0 + 5.867), abs=1e-3)
    assert ax.get_ylim() == pytest.approx((-2.0 - 4.4, -2.0 + 4.4))
    (sizebar,) = [a for a in ax.artists if isinstance(a, AnchoredSizeBar)]
    assert bar == 2.0 and sizebar.txt_label.get_text() == "2 m"
    plt.close(fig)
