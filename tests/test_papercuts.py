"""Small things users ran into: units in tables and help texts, the run summary, the
bench's wind share, the Allan fit's static check, the scene preview's scale."""

from pathlib import Path

from rich.console import Console

from fwavsim.config import load_episode
from fwavsim.sim.episode import EpisodeSummary

STATS = {"turbulence_sigma_m_s": 0.31, "position_error_rms_m": 0.012,
         "position_error_max_m": 0.046}  # fmt: skip


def _summary(index: int, reason: str, rows: int = 16001) -> EpisodeSummary:
    return EpisodeSummary("default", index, 0, reason, "m", 80000, 8.0, rows, 200, STATS)


def _render(renderable, width: int = 80) -> str:
    console = Console(width=width, record=True, color_system=None)
    console.print(renderable)
    return console.export_text()


def test_run_table_shows_units_and_marks_divergence_in_80_columns():
    from fwavsim.cli import _run_table

    summaries = [_summary(0, "duration"), _summary(1, "angular_rate_limit"),
                 _summary(2, "diverged"), _summary(3, "ground_contact")]  # fmt: skip
    text = _render(_run_table(load_episode(), Path("runs/default"), summaries))
    for unit in ("t [s]", "[m/s]", "rms [m]", "max [m]"):
        assert unit in text
    assert "DIVERGED" in text and "…" not in text  # nothing cut off


def test_run_exit_code():
    from fwavsim.cli import run_exit_code

    assert run_exit_code([_summary(0, "duration"), _summary(1, "tilt_limit")]) == 0
    assert run_exit_code([_summary(0, "duration"), _summary(1, "diverged")]) == 3
    assert run_exit_code([_summary(0, "altitude_limit", rows=0)]) == 4
    assert run_exit_code([_summary(0, "tilt_limit", rows=0), _summary(1, "diverged")]) == 3
