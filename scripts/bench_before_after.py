#!/usr/bin/env python
"""A ``pt bench`` command on an older commit and on this working tree, in one run, alternating.

    .venv/bin/python scripts/bench_before_after.py main --rounds 2 -- bench sim --repeat 3
    .venv/bin/python scripts/bench_before_after.py a30653e -- bench batch --task cleaning --pairs 100

The older commit is checked out into a temporary git worktree (removed afterwards); the command
runs ``--rounds`` times in each tree, before / after / before / after ..., each as
``python -m ptcore.cli ...`` with that tree on PYTHONPATH and as its working directory (so its
``data/`` is the sample dataset), so that a change of the machine's load hits both alike. Printed:
the machine, the load average around every run and each run's own output, under a heading naming
the tree. Nothing is written into either tree.
"""

from __future__ import annotations

import argparse
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def _load() -> str:
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("base", help="the older commit (any git revision)")
    p.add_argument("--rounds", type=int, default=1, help="runs per tree, alternating (default 1)")
    argv = list(sys.argv[1:] if argv is None else argv)
    split = argv.index("--") if "--" in argv else len(argv)
    argv, command = argv[:split], argv[split + 1 :]
    p.epilog = "after --: the ptcore.cli arguments, e.g. -- bench sim --repeat 3"
    args = p.parse_args(argv)
    if not command:
        p.error("give the pt command after --, e.g. -- bench sim --repeat 3")
    if args.rounds < 1:
        p.error("--rounds must be at least 1")
    rev = subprocess.run(["git", "-C", str(REPO), "rev-parse", "--short", args.base], capture_output=True, text=True)
    if rev.returncode:
        p.error(f"base: {args.base!r} is not a revision of {REPO} ({rev.stderr.strip()})")
    head = subprocess.run(
        ["git", "-C", str(REPO), "rev-parse", "--short", "HEAD"], capture_output=True, text=True
    ).stdout.strip()
    dirty = subprocess.run(
        ["git", "-C", str(REPO), "status", "--porcelain", "--untracked-files=no"], capture_output=True, text=True
    ).stdout.strip()
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))  # a kill still removes the temporary worktree
    tmp = Path(tempfile.mkdtemp(prefix="pt-bench-base-"))
    base_tree = tmp / "tree"
    subprocess.run(
        ["git", "-C", str(REPO), "worktree", "add", "--detach", "--quiet", str(base_tree), args.base], check=True
    )
    trees = [
        (f"before: {args.base} ({rev.stdout.strip()})", base_tree),
        (f"after: this tree ({head}{', with uncommitted changes' if dirty else ''})", REPO),
    ]
    sys.path.insert(0, str(REPO))
    from ptcore.bench._common import print_machine

    print_machine()
    print(
        f"pt {' '.join(command)}: {args.rounds} round(s), before and after alternating; load average 1/5/15 min",
        flush=True,
    )
    status = 0
    try:
        for k in range(args.rounds):
            for label, tree in trees:
                env = dict(os.environ, PYTHONPATH=str(tree))
                env.setdefault("MUJOCO_GL", "egl")  # older trees may predate ptcore/sim/gl.py
                print(f"\n===== round {k + 1}, {label}; load before {_load()}", flush=True)
                t0 = time.perf_counter()
                run = subprocess.run([sys.executable, "-m", "ptcore.cli", *command], cwd=tree, env=env)
                print(
                    f"===== round {k + 1}, {label}: exit {run.returncode}, {time.perf_counter() - t0:.1f} s; "
                    f"load after {_load()}",
                    flush=True,
                )
                status = status or run.returncode
    finally:
        subprocess.run(["git", "-C", str(REPO), "worktree", "remove", "--force", str(base_tree)], check=False)
        shutil.rmtree(tmp, ignore_errors=True)
    return status


if __name__ == "__main__":
    sys.exit(main())
