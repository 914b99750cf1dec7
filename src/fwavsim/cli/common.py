"""What every command of ``fwavsim`` shares: its consoles, the one-line error, the status
line whose errors end the command."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, NoReturn

import typer
from rich.console import Console
from rich.markup import escape

if TYPE_CHECKING:
    from rich.status import Status

console = Console()
# Errors and notices stay one line whatever the width (rich would break them at 80
# columns when stderr is not a terminal, and a path could be cut in two).
err_console = Console(stderr=True, soft_wrap=True)


def error(message: str) -> None:
    """Print ``message`` as one error line on stderr."""
    err_console.print(f"[bold red]error:[/] {escape(message)}")


def fail(message: str, code: int = 2) -> NoReturn:
    """One error line on stderr, then exit with ``code`` (2: usage or configuration)."""
    error(message)
    raise typer.Exit(code=code)


@contextmanager
def reported(title: str) -> Iterator[Status]:
    """A status line ``title`` over the block; a DatasetError it raises ends the command with
    one error line and the error's exit code, a ValueError with one line and 2; a
    dataset's interruption is raised again as the KeyboardInterrupt (or
    :class:`Terminated`) it came from."""
    from fwavsim.dataset import DatasetError, RunInterruptedError  # numpy: once one runs

    with console.status(title) as status:
        try:
            yield status
        except RunInterruptedError as exc:  # as the signal itself, for the caller to say
            signal = Terminated() if exc.exit_code == Terminated.exit_code else KeyboardInterrupt()
            raise signal from None
        except DatasetError as exc:
            fail(str(exc), exc.exit_code)
        except ValueError as exc:
            fail(str(exc))


@contextmanager
def writing(out: Path) -> Iterator[None]:
    """The block writes ``out``: another command's lock on it ends the command with one
    line and exit 3, an OSError with one line (the path and the cause) and exit 4."""
    from fwavsim.io.outlock import EXIT_LOCKED, EXIT_OUTPUT, OutputLockedError
    from fwavsim.io.sinks import os_error_cause

    try:
        yield
    except OutputLockedError as exc:
        fail(str(exc), EXIT_LOCKED)
    except OSError as exc:
        where = "" if exc.filename in (None, str(out)) else f" ({exc.filename})"
        fail(f"{out}: cannot write there: {os_error_cause(exc)}{where}", EXIT_OUTPUT)


@contextmanager
def bad_input() -> Iterator[None]:
    """A ValueError raised in the block (a ConfigError or an EpisodeError among them) ends
    the command with one error line and exit 2."""
    try:
        yield
    except ValueError as exc:
        fail(str(exc))


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised where Ctrl-C's KeyboardInterrupt would be, so that both abandon
    the work in flight the same way (partial files removed)."""

    exit_code = 143


@contextmanager
def sigterm_as_interrupt() -> Iterator[None]:
    """SIGTERM raises :class:`Terminated` in the block (the main thread's handler is put
    back after it)."""
    import signal

    def terminate(signum, frame):
        raise Terminated()

    previous = signal.signal(signal.SIGTERM, terminate)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


@contextmanager
def guarded(out: Path, command: str) -> Iterator[None]:
    """OUT made and locked for ``command`` over the block (:mod:`fwavsim.io.outlock`): a
    second writer ends with one line and exit 3, an output that cannot be written with
    one line and exit 4; Ctrl-C and SIGTERM (exit 130, 143) keep what was finished,
    leave no partial file, and say how to go on."""
    from fwavsim.io.outlock import locked_output

    try:
        with sigterm_as_interrupt(), writing(out), locked_output(out, command):
            yield
    except KeyboardInterrupt as exc:
        err_console.print(
            f"interrupted: {escape(str(out))} keeps what was finished; the same command "
            "with --resume goes on from it",
            highlight=False,
            soft_wrap=True,
        )
        raise typer.Exit(code=getattr(exc, "exit_code", 130)) from None
