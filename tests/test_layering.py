"""The package graph: ptcore never imports flows (not even inside a function), and reaches the Prefect
orchestrator only through the ``ptcore.orchestrators`` entry point."""

from __future__ import annotations

import ast
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def _imports(path: Path) -> set[str]:
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.add(node.module)
    return out


def test_ptcore_imports_nothing_from_flows_or_prefect():
    bad = {}
    for f in sorted((REPO / "ptcore").rglob("*.py")):
        hits = {m for m in _imports(f) if m.split(".")[0] in ("flows", "prefect", "prefect_dask")}
        if hits:
            bad[str(f.relative_to(REPO))] = sorted(hits)
    assert not bad, bad


def test_the_orchestrator_entry_point_is_declared():
    import tomllib

    meta = tomllib.loads((REPO / "pyproject.toml").read_text())
    eps = meta["project"]["entry-points"]["ptcore.orchestrators"]
    assert eps == {"prefect": "flows.orchestrator:ORCHESTRATOR"}
    from flows.orchestrator import ORCHESTRATOR

    assert all(
        callable(getattr(ORCHESTRATOR, m)) for m in ("setup", "generalize", "batch", "serve", "build_deployment")
    )


def test_no_module_outside_ptcore_tasks_and_sim_names_a_builtin_task():
    names = ("reshelving", "dressing", "cleaning")
    allowed = {"tasks", "sim", "bench"}  # sim: the scenes themselves; bench: benchmarks of the sample data
    bad = []
    for f in sorted((REPO / "ptcore").rglob("*.py")):
        rel = f.relative_to(REPO / "ptcore")
        if rel.parts[0] in allowed:
            continue
        for node in ast.walk(ast.parse(f.read_text())):
            if isinstance(node, ast.Constant) and isinstance(node.value, str) and node.value in names:
                bad.append(f"{rel}:{node.lineno}: {node.value!r}")
    assert not bad, bad
