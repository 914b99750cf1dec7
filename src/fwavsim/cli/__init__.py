"""The ``fwavsim`` command: run episodes, trim vehicles, list presets, validate, benchmark,
datasets, exports, the ROS 2 bridge, the paper's studies, training.

One module per command group. The top-level commands are plain functions there and the
groups Typers; both are registered here, in the order ``fwavsim --help`` lists them (the
commands, then the groups), which no import order then decides."""

from __future__ import annotations

import os
import sys
import warnings

import typer
from rich.markup import escape

from fwavsim.cli import bench, bridge, data, simulate, study, train
from fwavsim.cli.common import err_console, error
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


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    """A Python warning as one line on stderr, once per text (not the source path and
    line that ``warnings`` prints by default)."""
    text = " ".join(str(message).split())
    if text not in _SHOWN:
        _SHOWN.add(text)
        err_console.print(f"[yellow]warning:[/] {escape(text)}", highlight=False)


_SHOWN: set[str] = set()


def main() -> None:
    """The ``fwavsim`` entry point: ``app``, with a configuration error that escaped a
    command reported as one line (exit 2), and Python warnings as one line each."""
    warnings.showwarning = _show_warning
    try:
        app()
        code = 0
    except SystemExit as exc:
        code = exc.code
    except ConfigError as exc:
        error(str(exc))
        code = 2
    if "cyclonedds" in sys.modules or code in INTERRUPTED_CODES:
        _exit_without_teardown(code)
    sys.exit(code)


# Exit statuses of a run that Ctrl-C (130) or SIGTERM (143) interrupted.
INTERRUPTED_CODES = (130, 143)


def _exit_without_teardown(code) -> None:
    """End the process without Python's finalizers, where they are known to hang or crash
    (by now every file is written and closed, the abandoned ones removed, and the output
    lock released; the kernel frees the rest):

    - once Cyclone DDS was used (the ROS 2 bridge): Cyclone can deadlock deleting its
      domain while a remote node's discovery traffic arrives. The bridge stayed minutes
      after its summary, its main thread in ``ddsi_stop`` waiting on the built-ins
      delivery queue, under a finalizer of the last entity (seen with an rclpy node alive
      and the cores loaded);
    - after an interruption: a thread an extension had running when the signal came can
      call into Python during finalization. ``train ppo`` stopped by SIGTERM once printed
      its line and then aborted ("Fatal Python error: PyThreadState_Get: ... the GIL is
      released", "runtime state: finalizing"), status -6 instead of 143."""
    if code is None:
        code = 0
    elif not isinstance(code, int):  # sys.exit("text"): print it, status 1
        print(code, file=sys.stderr)
        code = 1
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)
