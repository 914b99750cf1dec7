"""The ``fwavsim`` command: run episodes, trim vehicles, list presets, validate, benchmark,
datasets, exports, the ROS 2 bridge, the paper's studies, training.

One module per command group. The top-level commands are plain functions there and the
groups Typers; both are registered here, in the order ``fwavsim --help`` lists them (the
commands, then the groups), which no import order then decides."""

from __future__ import annotations

import sys

import typer

from fwavsim.cli import bench, bridge, data, simulate, study, train
from fwavsim.cli.common import error
from fwavsim.cli.simulate import _run_table, run_exit_code
from fwavsim.config.loader import ConfigError

# _run_table and run_exit_code: the tests import them from here.
__all__ = ["_run_table", "app", "main", "run_exit_code"]

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    help="fwavsim: flapping-wing vehicle simulation on MuJoCo.",
    pretty_exceptions_enable=False,
)
for command in (
    simulate.run,
    simulate.trim,
    simulate.presets,
    simulate.validate,
    bench.bench,
    bridge.bridge,
    data.export,
    data.view,
    data.report,
):
    app.command()(command)
for group, name in (
    (simulate.wind_app, "wind"),
    (simulate.scene_app, "scene"),
    (data.dataset_app, "dataset"),
    (study.study_app, "study"),
    (train.train_app, "train"),
    (data.imu_app, "imu"),
):
    app.add_typer(group, name=name)


def main() -> None:
    """The ``fwavsim`` entry point: ``app``, with a configuration error that escaped a
    command reported as one line (exit 2)."""
    try:
        app()
    except ConfigError as exc:
        error(str(exc))
        sys.exit(2)
