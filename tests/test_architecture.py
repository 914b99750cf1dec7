"""Imports flow one way. Every import of ours in src/fwavsim (at the top level, inside
functions, under ``if TYPE_CHECKING``; relative ones resolved) is checked against the rules
table of docs/architecture.md, which this test reads, so the doc and the code cannot drift;
and the rooms' actual import graph has no cycle.

A module's room is the first path component under ``fwavsim/`` with ``.py`` stripped
(``fwavsim/cli.py`` and ``fwavsim/cli/run.py`` are both in ``cli``); the package's own
``__init__.py`` is the room ``fwavsim``. Imports within a room are free.
"""

from __future__ import annotations

import ast
import itertools
import re
from dataclasses import dataclass
from functools import cache
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "src" / "fwavsim"
DOC_NAME = "docs/architecture.md"
DOC = ROOT / DOC_NAME
TOP = "fwavsim"  # the room of the package's own __init__.py
EVERY_ROOM_ABOVE = "every room above"  # a "may import" cell that allows all earlier rows


@dataclass(frozen=True)
class Import:
    """One imported module of ours: where (file relative to the repository, line), which
    module imports it, the module imported, and the statement as written."""

    file: str
    line: int
    source: str
    target: str
    statement: str

    @property
    def where(self) -> str:
        return f"{self.file}:{self.line}"


def room_of(module: str) -> str:
    """The room of a dotted module name under fwavsim."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else TOP


def _module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


@cache
def modules() -> dict[str, Path]:
    """Every module under src/fwavsim by its dotted name."""
    return {_module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


def _ours(name: str) -> bool:
    return name == TOP or name.startswith(TOP + ".")


def _imports_of(module: str, path: Path) -> list[Import]:
    known = modules()
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    file = str(path.relative_to(ROOT))
    found = []
    for node in ast.walk(ast.parse(path.read_text(), filename=file)):
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative: ``from .x import y`` in package p means p.x
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                stem = ".".join([*base, node.module] if node.module else base)
            else:
                stem = node.module or ""
            # ``from p import m`` imports the module p.m where there is one, else names of p.
            targets = [
                f"{stem}.{a.name}" if f"{stem}.{a.name}" in known else stem for a in node.names
            ]
        else:
            continue
        statement = ast.unparse(node)
        found += [
            Import(file, node.lineno, module, t, statement)
            for t in dict.fromkeys(targets)
            if _ours(t)
        ]
    return found


@cache
def all_imports() -> tuple[Import, ...]:
    return tuple(i for m, p in modules().items() for i in _imports_of(m, p))


def _cells(line: str) -> list[str]:
    return [c.strip() for c in line.strip().strip("|").split("|")]


@cache
def rules() -> dict[str, frozenset[str]]:
    """The rules table of docs/architecture.md (the table with a ``room`` and a ``may
    import`` column): each room and the rooms it may import, in the table's order (bottom
    layer first). Rooms are the names in backticks; other text in a cell is commentary."""
    lines = DOC.read_text().splitlines()
    headers = [
        n
        for n, line in enumerate(lines)
        if line.startswith("|") and {"room", "may import"} <= {c.lower() for c in _cells(line)}
    ]
    assert headers, f"{DOC_NAME}: no table with a 'room' and a 'may import' column"
    start = headers[0]
    header = [c.lower() for c in _cells(lines[start])]
    room_col, may_col = header.index("room"), header.index("may import")
    table: dict[str, frozenset[str]] = {}
    for line in lines[start + 2 :]:  # after the header and its |---| row
        if not line.startswith("|"):
            break
        cells = _cells(line)
        names = re.findall(r"`([^`]+)`", cells[room_col])
        assert len(names) == 1, f"{DOC_NAME}: a rules row names one room in backticks: {line}"
        room = names[0].removeprefix("fwavsim.")
        assert room not in table, f"{DOC_NAME}: room {room!r} has two rows"
        may = set(re.findall(r"`([^`]+)`", cells[may_col]))
        if EVERY_ROOM_ABOVE in cells[may_col]:
            may |= set(table)
        table[room] = frozenset(n.removeprefix("fwavsim.") for n in may)
    return table


def test_rules_table_is_layered():
    """Each room may import only rooms of earlier rows: the table is the layering, bottom
    up, so the rules alone allow no cycle."""
    seen: set[str] = set()
    wrong = []
    for room, may in rules().items():
        wrong += [f"{room} may import {m!r}, which is not a room above it" for m in may - seen]
        seen.add(room)
    assert not wrong, f"{DOC_NAME}:\n" + "\n".join(sorted(wrong))


def test_every_room_has_a_rule():
    in_code = {room_of(m) for m in modules()}
    missing, stale = in_code - set(rules()), set(rules()) - in_code
    assert not missing, f"{DOC_NAME}: rooms with no row in the rules table: {sorted(missing)}"
    assert not stale, f"{DOC_NAME}: rows for rooms that are not in src/fwavsim: {sorted(stale)}"


def test_imports_name_modules_that_exist():
    known = modules()
    broken = [
        f"{i.where}: {i.statement} (no module {i.target})"
        for i in all_imports()
        if i.target not in known
    ]
    assert not broken, "\n".join(broken)


def test_imports_follow_the_rules_table():
    table = rules()
    broken = []
    for i in all_imports():
        source, target = room_of(i.source), room_of(i.target)
        if source == target or source not in table or target in table[source]:
            continue
        allowed = ", ".join(sorted(table[source])) or "nothing of ours"
        broken.append(
            f"{i.where}: {i.statement}\n    {source} imports {target}; "
            f"{source} may import: {allowed} ({DOC_NAME})"
        )
    assert not broken, "imports against the rules table:\n" + "\n".join(broken)


def test_rooms_import_graph_has_no_cycle():
    graph: dict[str, dict[str, Import]] = {}
    for i in all_imports():
        source, target = room_of(i.source), room_of(i.target)
        if source != target:
            graph.setdefault(source, {}).setdefault(target, i)
    state: dict[str, str] = {}  # "open" while on the search path, "done" after
    path: list[str] = []

    def cycle_from(room: str) -> list[str] | None:
        state[room] = "open"
        path.append(room)
        for nxt in graph.get(room, {}):
            if state.get(nxt) == "open":
                return [*path[path.index(nxt) :], nxt]
            if nxt not in state and (found := cycle_from(nxt)):
                return found
        state[room] = "done"
        path.pop()
        return None

    for room in sorted(graph):
        if room not in state and (cycle := cycle_from(room)):
            edges = [graph[a][b] for a, b in itertools.pairwise(cycle)]
            detail = "\n".join(f"    {e.where}: {e.statement}" for e in edges)
            raise AssertionError(f"rooms import each other: {' -> '.join(cycle)}\n{detail}")
