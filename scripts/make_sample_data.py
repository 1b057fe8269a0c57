#!/usr/bin/env python
"""Regenerate the sample dataset (data/<task>/*.mcap), the schema files (schemas/*.json) and the tag
textures (ptcore/sim/assets/*.png), deterministically.

    .venv/bin/python scripts/make_sample_data.py            # everything
    .venv/bin/python scripts/make_sample_data.py --schemas-only           # just schemas/*.json
    .venv/bin/python scripts/make_sample_data.py --check    # regenerate to a temp dir, compare
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
import ptcore  # noqa: E402,F401  (chooses MuJoCo's offscreen GL platform: ptcore/sim/gl.py)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=REPO / "data", help="dataset folder (default: data/)")
    parser.add_argument("--tasks", nargs="*", default=None, help="only these tasks")
    parser.add_argument("--schemas-only", action="store_true", help="only write schemas/*.json")
    parser.add_argument("--check", action="store_true",
                        help="regenerate into a temp folder and compare with --out (bytes, else arrays)")
    args = parser.parse_args(argv)

    from ptcore.episodes.schemas import write_schema_files

    write_schema_files(REPO / "schemas")
    if args.schemas_only:
        return 0
    from ptcore.sim import sample_data, scenes

    scenes.write_tag_assets()
    tasks = tuple(args.tasks) if args.tasks else scenes.TASKS
    if not args.check:
        sample_data.make_sample_data(args.out, tasks)
        return 0
    with tempfile.TemporaryDirectory() as tmp:
        fresh = sample_data.make_sample_data(tmp, tasks, log=lambda *_: None)
        return _compare(Path(tmp), args.out, fresh)


def _compare(fresh_dir: Path, old_dir: Path, fresh: list[Path]) -> int:
    import numpy as np

    from ptcore.episodes import read_episode

    bad = 0
    for path in fresh:
        rel = path.relative_to(fresh_dir)
        old = old_dir / rel
        if not old.exists():
            print(f"{rel}: missing in {old_dir}")
            bad += 1
            continue
        if old.read_bytes() == path.read_bytes():
            print(f"{rel}: identical bytes")
            continue
        a, b = read_episode(path), read_episode(old)
        diffs = []
        for name in ("stamps", "positions", "orientations", "velocities", "stiffness", "damping", "gripper"):
            x, y = getattr(a, name), getattr(b, name)
            if (x is None) != (y is None) or (x is not None and not np.array_equal(x, y)):
                diffs.append(name)
        for i, (ca, cb) in enumerate(zip(a.cameras, b.cameras)):
            for name in ("color", "depth", "K", "T_base_camera"):
                if not np.array_equal(getattr(ca, name), getattr(cb, name)):
                    d = np.abs(getattr(ca, name).astype(float) - getattr(cb, name).astype(float))
                    diffs.append(f"camera[{i}].{name} (max abs diff {d.max():.3g}, {np.mean(d > 0):.2%} differ)")
        if diffs:
            bad += 1
            print(f"{rel}: DIFFERENT: {', '.join(diffs)}")
        else:
            print(f"{rel}: same arrays (bytes differ)")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
