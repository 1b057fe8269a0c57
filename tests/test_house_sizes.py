"""The house's sizes: a module of ptcore/ or flows/ at most 600 lines, a function at most 100 (one idea each).

A file or function still over is listed below with why it may stay for now; the test fails on a NEW one
over and on a listed one that is no longer over (delete its line then), as tests/test_import_cycles.py
does for its lists. Functions are named by their qualified name in the module (``Class.method``,
``outer.inner``), their length counted from the ``def`` line to the last line of the body.
"""

from __future__ import annotations

import ast
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
ROOTS = ("ptcore", "flows")
MAX_MODULE_LINES = 600
MAX_FUNCTION_LINES = 100

#: modules over MAX_MODULE_LINES, none left: a new one is split by idea, or listed here with the reason
KNOWN_LONG_MODULES: frozenset[str] = frozenset()

#: functions over MAX_FUNCTION_LINES, as (file, qualified name), none left (as above)
KNOWN_LONG_FUNCTIONS: frozenset[tuple[str, str]] = frozenset()


def _files() -> list[Path]:
    return sorted(p for root in ROOTS for p in (REPO / root).rglob("*.py"))


def _rel(path: Path) -> str:
    return str(path.relative_to(REPO))


def _function_lengths(source: str) -> dict[str, int]:
    """qualified name -> lines, for every function and method of ``source`` (nested ones too)."""
    out: dict[str, int] = {}

    def visit(node, prefix: str) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)):
                name = prefix + child.name
                out[name] = max(out.get(name, 0), child.end_lineno - child.lineno + 1)
                visit(child, name + ".")
            elif isinstance(child, ast.ClassDef):
                visit(child, prefix + child.name + ".")
            else:
                visit(child, prefix)

    visit(ast.parse(source), "")
    return out


def _long_modules() -> set[str]:
    return {_rel(p) for p in _files() if len(p.read_text().splitlines()) > MAX_MODULE_LINES}


def _long_functions() -> dict[tuple[str, str], int]:
    out = {}
    for p in _files():
        for name, n in _function_lengths(p.read_text()).items():
            if n > MAX_FUNCTION_LINES:
                out[(_rel(p), name)] = n
    return out


def test_no_module_is_over_600_lines():
    new = sorted(_long_modules() - KNOWN_LONG_MODULES)
    assert not new, f"modules over {MAX_MODULE_LINES} lines (split them by idea): {new}"


def test_no_function_is_over_100_lines():
    found = _long_functions()
    new = sorted(f"{f}:{name} ({found[(f, name)]} lines)" for f, name in set(found) - KNOWN_LONG_FUNCTIONS)
    assert not new, f"functions over {MAX_FUNCTION_LINES} lines (split them by idea): {new}"


def test_the_known_long_ones_are_still_long():
    short_modules = sorted(KNOWN_LONG_MODULES - _long_modules())
    short_functions = sorted(KNOWN_LONG_FUNCTIONS - set(_long_functions()))
    assert not short_modules, (
        f"no longer over {MAX_MODULE_LINES} lines: delete from KNOWN_LONG_MODULES: {short_modules}"
    )
    assert not short_functions, (
        f"no longer over {MAX_FUNCTION_LINES} lines (or gone): delete from KNOWN_LONG_FUNCTIONS: {short_functions}"
    )


def test_the_counter_names_methods_and_nested_functions():
    body = "\n".join(f"        x{i} = {i}" for i in range(MAX_FUNCTION_LINES))
    source = f"class A:\n    def long(self):\n{body}\n\n    def short(self):\n        def inner():\n            pass\n"
    lengths = _function_lengths(source)
    assert lengths["A.long"] == MAX_FUNCTION_LINES + 1
    assert lengths["A.short"] == 3 and lengths["A.short.inner"] == 2
