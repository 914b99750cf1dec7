"""Every public function, class and method of the documented packages has a docstring
(issue 29). Public: a name not starting with ``_`` (so dunder methods are exempt), at a
module's top level or in a public class; nested functions, methods of private classes and
``@overload`` stubs are not checked. What a docstring says (its first line: what the
function does, with units and frames) is for review; this test keeps none from going
missing.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "src" / "fwavsim"
PACKAGES = ("envs", "io", "world", "bridge", "studies", "sensors", "cli", "config")
DEFINITIONS = (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)


def is_overload(node: ast.AST) -> bool:
    """Whether ``node`` is decorated ``@overload`` or ``@typing.overload``."""
    return any(
        (isinstance(d, ast.Name) and d.id == "overload")
        or (isinstance(d, ast.Attribute) and d.attr == "overload")
        for d in getattr(node, "decorator_list", ())
    )


def undocumented(body: list[ast.stmt], prefix: str = ""):
    """(line, qualified name) of each public definition in ``body`` without a docstring,
    descending into public classes only."""
    for node in body:
        if not isinstance(node, DEFINITIONS) or node.name.startswith("_") or is_overload(node):
            continue
        if ast.get_docstring(node) is None:
            yield node.lineno, prefix + node.name
        if isinstance(node, ast.ClassDef):
            yield from undocumented(node.body, f"{prefix}{node.name}.")


def test_public_api_has_docstrings():
    files = sorted(f for p in PACKAGES for f in (PACKAGE / p).rglob("*.py"))
    assert files, f"no modules under {PACKAGE}"
    missing = [
        f"{f.relative_to(ROOT)}:{line} {name}"
        for f in files
        for line, name in undocumented(ast.parse(f.read_text(), str(f)).body)
    ]
    assert not missing, "public definitions without a docstring:\n" + "\n".join(missing)
