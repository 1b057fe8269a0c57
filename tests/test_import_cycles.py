"""The import graph of ptcore, read with ``ast``: every import counts, also those inside functions.

Nodes are ptcore's subpackages (``ptcore.pipeline``) and top-level modules (``ptcore.configs`` is a
package, ``ptcore.transport`` a module): a cycle between two of them is a layer that imports the
layer above it, hidden or not, and fails here naming the files. The root package ``ptcore`` is the
facade (the lazy public names, the GL platform chosen before MuJoCo loads): ptcore's own modules
import only ``__version__`` from it, so it is no node.

Imports inside functions are only for optional heavy dependencies (:data:`HEAVY`), for ptcore
modules that import one at their top (computed: ``ptcore.sim.replay`` loads MuJoCo), and in the
command line's modules (:data:`DEFERRING`): ``pt --help`` imports every command module, so a
command imports the pipeline when it runs. The root package's lazy public names are its own
(``import ptcore`` pays for nothing it does not use).
"""

from __future__ import annotations

import ast
import subprocess
import sys
from collections import defaultdict
from functools import cache
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PTCORE = REPO / "ptcore"

#: third-party packages that are slow to import or not needed by every command; an import of one of
#: them inside a function is fine (with a comment saying why where it is not obvious)
HEAVY = frozenset(
    {
        "torch",
        "gpytorch",
        "open3d",
        "rerun",
        "prefect",
        "prefect_dask",
        "cv2",
        "h5py",
        "av",
        "dask",
        "distributed",
        "mujoco",  # also: MUJOCO_GL must be chosen first (ptcore/sim/gl.py)
        "matplotlib",
        "pyarrow",
        "rosbags",
        "rich",
        "fsspec",
        "psutil",
        "similaritymeasures",
        "websockets",  # the DevTools socket that drives headless Chromium (ptcore/viz/web_view.py)
        "huggingface_hub",
        "PIL",
        "imageio",
        "pandas",
        "sklearn",
        "tblib",
        "lerobot",
        "dt_apriltags",
        "pupil_apriltags",
        "apriltag",
        "safetensors",  # torch's
        "linear_operator",  # gpytorch's
        "foxglove",
        "jsonschema",
        "yaml",
    }
)

#: modules whose inner imports of ptcore are by design: the command line's (``pt --help`` imports
#: every command module and ``pt bench --help`` every benchmark; each imports the pipeline, about
#: 2 s, only when it runs)
DEFERRING = ("ptcore/cli.py", "ptcore/commands/", "ptcore/bench/")

#: Known cycles, each one import (file, the ptcore module it imports) left out of the graph; a new
#: cycle still fails, and an entry whose import is gone fails too. None left.
KNOWN_CYCLE_EDGES: set[tuple[str, str]] = set()

#: Files allowed to import something light inside a function, with the reason (an entry whose file
#: has none left fails the test below). None left: every file imports at its top.
KNOWN_INNER_IMPORTS: frozenset[str] = frozenset()


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(REPO).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


@cache
def _modules() -> dict[str, Path]:
    return {_module_name(p): p for p in sorted(PTCORE.rglob("*.py"))}


def _node(module: str) -> str:
    """The graph node of a ptcore module: its subpackage, or itself for a top-level module."""
    return ".".join(module.split(".")[:2])


@cache
def _imports(module: str) -> tuple[tuple[str, int, bool], ...]:
    """(imported module, line, inside a function) for every import of ``module``: relative imports
    resolved, ``from ptcore.x import y`` counted as ``ptcore.x.y`` where ``y`` is a submodule."""
    path = _modules()[module]
    tree = ast.parse(path.read_text())
    inner = {
        id(n)
        for f in ast.walk(tree)
        if isinstance(f, (ast.FunctionDef, ast.AsyncFunctionDef))
        for n in ast.walk(f)
        if isinstance(n, (ast.Import, ast.ImportFrom))
    }
    package = module.split(".") if path.name == "__init__.py" else module.split(".")[:-1]
    out = []
    for n in ast.walk(tree):
        if isinstance(n, ast.Import):
            out += [(a.name, n.lineno, id(n) in inner) for a in n.names]
        elif isinstance(n, ast.ImportFrom):
            base = n.module or ""
            if n.level:
                base = ".".join(package[: len(package) - n.level + 1] + ([n.module] if n.module else []))
            for a in n.names:
                sub = f"{base}.{a.name}"
                out.append((sub if sub in _modules() else base, n.lineno, id(n) in inner))
    return tuple(out)


def _rel(module: str) -> str:
    return str(_modules()[module].relative_to(REPO))


@cache
def _heavy_at_top(module: str) -> bool:
    """Whether importing ``module`` imports a :data:`HEAVY` package (its top-level imports, transitively)."""
    seen: set[str] = set()
    todo = [module]
    while todo:
        m = todo.pop()
        if m in seen:
            continue
        seen.add(m)
        for target, _, inside in _imports(m):
            if inside:
                continue
            if target.split(".")[0] in HEAVY:
                return True
            todo += [t for t in (target, *_parents(target)) if t in _modules() and t != "ptcore"]
    return False


def _parents(module: str) -> list[str]:
    parts = module.split(".")
    return [".".join(parts[:i]) for i in range(2, len(parts))]


def _graph():
    """{(node a, node b): [(file, imported module, line), ...]} for every import between two nodes."""
    edges = defaultdict(list)
    for m in _modules():
        for target, line, _ in _imports(m):
            if target.split(".")[0] != "ptcore" or target == "ptcore":
                continue
            if (_rel(m), target) in KNOWN_CYCLE_EDGES or (_rel(m), _node(target)) in KNOWN_CYCLE_EDGES:
                continue
            a, b = _node(m), _node(target)
            if a != b and a != "ptcore":
                edges[(a, b)].append((_rel(m), target, line))
    return edges


def _cycles(edges) -> list[list[str]]:
    """The strongly connected components with more than one node (Tarjan), each as a cycle through them."""
    succ = defaultdict(set)
    for a, b in edges:
        succ[a].add(b)
    index, low, stack, on, comps = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(succ[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                comps.append(comp)

    for v in sorted(set(succ) | {b for s in succ.values() for b in s}):
        if v not in index:
            visit(v)
    out = []
    for comp in comps:  # one cycle through the component: a shortest path back to its first node
        members, start = set(comp), min(comp)
        paths = {start: [start]}
        frontier = [start]
        while frontier and start not in {w for v in frontier for w in succ[v] if w in members and w != v}:
            nxt = []
            for v in frontier:
                for w in sorted(succ[v] & members):
                    if w not in paths:
                        paths[w] = [*paths[v], w]
                        nxt.append(w)
            frontier = nxt
        last = next(v for v in frontier if start in succ[v])
        out.append([*paths[last], start])
    return out


def _describe(cycle: list[str], edges) -> str:
    steps = []
    for a, b in zip(cycle, cycle[1:], strict=False):
        f, target, line = edges[(a, b)][0]
        more = len(edges[(a, b)]) - 1
        steps.append(f"{a} -> {b} ({f}:{line} imports {target}" + (f", and {more} more" if more else "") + ")")
    return " -> ".join(cycle) + ":\n    " + "\n    ".join(steps)


def test_no_import_cycle_between_ptcore_packages():
    edges = _graph()
    cycles = _cycles(edges)
    assert not cycles, "import cycles:\n" + "\n".join(_describe(c, edges) for c in cycles)


def test_the_known_cycle_edges_still_exist():
    imports = {(_rel(m), t) for m in _modules() for t, _, _ in _imports(m)}
    imports |= {(f, _node(t)) for f, t in imports}
    gone = sorted(KNOWN_CYCLE_EDGES - imports)
    assert not gone, f"no longer imported: delete from KNOWN_CYCLE_EDGES: {gone}"


def test_ptcore_imports_only_the_version_from_the_root_package():
    bad = []
    for m, path in _modules().items():
        if m == "ptcore" or _rel(m).startswith(DEFERRING):
            continue
        for n in ast.walk(ast.parse(path.read_text())):
            if isinstance(n, ast.ImportFrom) and n.module == "ptcore" and n.level == 0:
                names = [a.name for a in n.names if f"ptcore.{a.name}" not in _modules() and a.name != "__version__"]
                bad += [f"{_rel(m)}:{n.lineno}: from ptcore import {name}" for name in names]
    assert not bad, "import these from their own modules:\n" + "\n".join(bad)


def test_imports_inside_functions_are_of_heavy_dependencies_only():
    bad = []
    for m in _modules():
        rel = _rel(m)
        if m == "ptcore" or rel in KNOWN_INNER_IMPORTS:
            continue
        for target, line, inside in _imports(m):
            if not inside or target.split(".")[0] in HEAVY or target == "ptcore":
                continue
            if rel.startswith(DEFERRING) and target.split(".")[0] == "ptcore":
                continue  # the command line defers ptcore, nothing else
            if target.split(".")[0] == "ptcore" and target in _modules() and _heavy_at_top(target):
                continue
            if target.split(".")[0] == "ptcore" and _node(target) == _node(m) == "ptcore.bench":
                continue  # a benchmark's own modules
            bad.append(f"{rel}:{line}: {target}")
    assert not bad, "import at the top of the module (or list a heavy dependency in HEAVY):\n" + "\n".join(bad)


def test_the_flows_import_ptcore_at_their_top():
    # the flows import Prefect anyway: deferring a light ptcore module saves nothing and hides the edge
    bad = []
    for path in sorted((REPO / "flows").glob("*.py")):
        tree = ast.parse(path.read_text())
        for f in ast.walk(tree):
            if not isinstance(f, (ast.FunctionDef, ast.AsyncFunctionDef)):
                continue
            for n in ast.walk(f):
                if isinstance(n, ast.ImportFrom) and (n.module or "").split(".")[0] == "ptcore":
                    targets = [f"{n.module}.{a.name}" for a in n.names]
                    targets = [t if t in _modules() else n.module for t in targets]
                    if not all(t in _modules() and _heavy_at_top(t) for t in targets):
                        bad.append(f"{path.relative_to(REPO)}:{n.lineno}: {n.module}")
    assert not bad, bad


def test_the_known_inner_imports_are_still_there():
    clean = []
    for rel in sorted(KNOWN_INNER_IMPORTS):
        m = _module_name(REPO / rel)
        deferring = rel.startswith(DEFERRING)
        if not any(
            inside
            and t.split(".")[0] not in HEAVY
            and not (t in _modules() and _heavy_at_top(t))
            and not (deferring and t.split(".")[0] == "ptcore")
            for t, _, inside in _imports(m)
        ):
            clean.append(rel)
    assert not clean, f"no inner imports left: delete from KNOWN_INNER_IMPORTS: {clean}"


def test_the_command_line_parser_does_not_load_the_pipeline():
    # why DEFERRING exists: `pt --help` builds every command's parser, and must not pay for the pipeline
    code = (
        "import sys, ptcore.cli; ptcore.cli.build_parser(); "
        "print(sorted(m for m in ('ptcore.pipeline', 'ptcore.viz.hooks', 'torch', 'rerun') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]", out.stdout + out.stderr


def test_the_graph_reader_resolves_what_it_must(tmp_path):
    # relative imports and submodules named in a from-import are edges of the graph
    imports = {t for t, _, _ in _imports("ptcore.pipeline")}
    assert "ptcore.pipeline.runner" in imports or "ptcore.pipeline.config" in imports
    found = {t for t, _, inside in _imports("ptcore.commands.bench") if inside}
    assert "ptcore.bench" in found
    assert _heavy_at_top("ptcore.viz.mujoco_geometry") and not _heavy_at_top("ptcore.io")
    # a cycle of three nodes is found and described through its files
    edges = {("a", "b"): [("a.py", "b", 1)], ("b", "c"): [("b.py", "c", 2)], ("c", "a"): [("c.py", "a", 3)]}
    (cycle,) = _cycles(edges)
    assert cycle[0] == cycle[-1] and set(cycle) == {"a", "b", "c"}
    assert "c.py:3 imports a" in _describe(cycle, edges)
