"""What every command of ``fwavsim`` shares: its consoles, the one-line error, the status
line whose errors end the command."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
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
    one error line and the error's exit code, a ValueError with one line and 2."""
    from fwavsim.dataset import DatasetError  # numpy and the schema: once a command runs

    with console.status(title) as status:
        try:
            yield status
        except DatasetError as exc:
            fail(str(exc), exc.exit_code)
        except ValueError as exc:
            fail(str(exc))


@contextmanager
def bad_input() -> Iterator[None]:
    """A ValueError raised in the block (a ConfigError or an EpisodeError among them) ends
    the command with one error line and exit 2."""
    try:
        yield
    except ValueError as exc:
        fail(str(exc))
