"""A fuzz of the whole command line (issue 32): hypothesis draws argument lists for every
``fwavsim`` command, each with at least one bad value (a number that is not one or is out
of any range, NaN, infinity, an empty or broken list, a config file that is missing, a
folder, garbage, not UTF-8 or nested too deeply, an unknown option), and every command
must refuse it with a clear line: an exit status, never a traceback, never a hang.

Each runs in a fresh temporary working folder, with ``--out`` there or the command's
default output (under ``runs/``), so that nothing here writes into the checkout; a
refusal must leave no output behind, not even an empty folder."""

from __future__ import annotations

import contextlib
import signal
import tempfile
from pathlib import Path

import pytest
import typer.main
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from fwavsim.cli import app
from fwavsim.config.loader import ConfigError

ROOT = typer.main.get_command(app)
LIMIT_S = 60  # one refusal's wall time at most (the first import of torch included)


# Typer 0.27 carries its own copy of click (typer._click): its classes are told apart by
# what they have and are called, not by isinstance against the click package.
def _commands(cmd, path: tuple[str, ...] = ()):
    if hasattr(cmd, "commands"):
        for name, sub in cmd.commands.items():
            yield from _commands(sub, (*path, name))
    else:
        yield path, cmd


def _is(kind, name: str) -> bool:
    return any(c.__name__ == name for c in type(kind).__mro__)


COMMANDS = dict(_commands(ROOT))

BAD_NUMBERS = ["x", "1.5.2", "", "nan", "inf", "-inf", "1e309", "-99999999999999999999999"]
BAD_INTS = [*BAD_NUMBERS, "1.5", "99999999999999999999999"]
BAD_TEXT = ["", ",", "a,,b", "nope", "\u00e9\u00e9", "-", "a" * 300]


def _bad_files(root: Path) -> list[str]:
    """Paths a config or episode argument must refuse, made once under ``root``."""
    root.mkdir(parents=True, exist_ok=True)
    garbage = root / "garbage.toml"
    garbage.write_text("this is = not [valid toml\n")
    binary = root / "binary.toml"
    binary.write_bytes(b"\xff\xfe\x00\x01" * 64)
    deep = root / "deep.toml"
    deep.write_text("x = " + "[" * 5000 + "]" * 5000 + "\n")
    empty_dir = root / "a_folder"
    empty_dir.mkdir(exist_ok=True)
    typed = root / "typed.toml"
    typed.write_text('duration_s = "long"\nvehicle = 3\n')
    paths = [root / "missing.toml", garbage, binary, deep, empty_dir, typed]
    return [str(p) for p in paths]


FILES = _bad_files(Path(tempfile.gettempdir()) / "fwavsim-fuzz-inputs")


def _bad_value(param):
    """A strategy of values ``param`` must refuse."""
    kind = param.type
    if _is(kind, "Choice"):
        return st.sampled_from(["nope", "", "\u00e9"])
    if _is(kind, "IntParamType"):
        return st.sampled_from(BAD_INTS)
    if _is(kind, "FloatParamType"):
        return st.sampled_from(BAD_NUMBERS)
    if param.param_type_name == "argument" or "config" in param.name:
        return st.sampled_from(FILES)
    return st.sampled_from(BAD_TEXT)


def _fuzzable(cmd) -> list:
    """The parameters that take a value (not flags, not --out, not --help)."""
    return [
        p
        for p in cmd.params
        if not getattr(p, "is_flag", False)
        and not getattr(p, "count", False)
        and p.name not in ("out", "help")
    ]


@st.composite
def invocations(draw):
    """(command path, argument list): one to three bad values, or an unknown option."""
    path = draw(st.sampled_from(sorted(COMMANDS)))
    cmd = COMMANDS[path]
    params = _fuzzable(cmd)
    args: list[str] = list(path)
    if not params or draw(st.integers(0, 9)) == 0:
        args.append(draw(st.sampled_from(["--nope", "-x"])))
    else:
        for p in draw(st.lists(st.sampled_from(params), min_size=1, max_size=3, unique=True)):
            value = draw(_bad_value(p))
            args += [value] if p.param_type_name == "argument" else [p.opts[-1], value]
    return path, args, draw(st.booleans())


class Hang(Exception):  # noqa: N818 (what the alarm found, not an error of ours)
    """Raised by the alarm: the command gave no answer in LIMIT_S."""


def _alarm(signum, frame):
    raise Hang()


@settings(
    max_examples=300,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
    derandomize=True,
)
@given(invocations())
def test_every_command_refuses_bad_input_without_a_traceback(case):
    path, args, give_out = case
    with tempfile.TemporaryDirectory() as tmp, contextlib.chdir(tmp):
        out = Path(tmp) / "out"
        cmd = COMMANDS[path]
        has_out = any(p.name == "out" for p in cmd.params)
        extra = ["--out", str(out)] if give_out and has_out else []
        previous = signal.signal(signal.SIGALRM, _alarm)
        signal.alarm(LIMIT_S)
        try:
            result = CliRunner().invoke(app, [*args, *extra])
        except Hang:
            pytest.fail(f"fwavsim {' '.join(args)}: no answer in {LIMIT_S} s")
        finally:
            signal.alarm(0)
            signal.signal(signal.SIGALRM, previous)
        said = f"fwavsim {' '.join(args)} -> {result.exit_code}: {result.output[-600:]}"
        if isinstance(result.exception, Hang):
            pytest.fail(f"no answer in {LIMIT_S} s: {said}")
        # A ConfigError that escapes a command is the entry point's to report (one line,
        # exit 2; tests/test_cli.py): CliRunner calls the app, not the entry point.
        handled = result.exception is None or isinstance(result.exception, SystemExit | ConfigError)
        assert handled, f"traceback: {said}\n{result.exception!r}"
        assert "Traceback" not in result.output, said
        assert result.exit_code != 0, f"accepted: {said}"
        assert not out.exists() or any(out.iterdir()), f"an empty output folder: {said}"
        if not extra:  # the default output (runs/...) is under the working folder
            assert not list(Path(tmp).iterdir()), f"wrote into the working folder: {said}"
