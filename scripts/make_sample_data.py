#!/usr/bin/env python
"""Regenerate the sample dataset (data/<task>/*.mcap), the schema files (schemas/*.json) and the tag
textures (ptcore/tasks/<task>/assets/*.png), deterministically.

    .venv/bin/python scripts/make_sample_data.py            # everything
    .venv/bin/python scripts/make_sample_data.py --schemas-only           # just schemas/*.json
    .venv/bin/python scripts/make_sample_data.py --check    # regenerate to a temp dir, compare
        # (labels within sample_data.regeneration_bounds, images within a GL driver's rounding)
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
    parser.add_argument(
        "--check",
        action="store_true",
        help="regenerate into a temp folder and compare with --out (bytes, else arrays within bounds)",
    )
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
    from ptcore.sim import sample_data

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
        diffs, notes = [], []
        # labels: within sample_data.regeneration_bounds (another machine's BLAS kernels and SIMD loops
        # round differently; the bounds follow each array's computation)
        if a.positions is not None or b.positions is not None:
            for name, (diff, bound) in sample_data.regeneration_differences(a, b).items():
                if diff > 0:
                    (diffs if diff > bound else notes).append(f"{name} ({diff:.1e}, bound {bound:.1e})")
        # images: a GL driver's rounding changes a few pixel values (the bounds of the sample-data test)
        for i, (ca, cb) in enumerate(zip(a.cameras, b.cameras, strict=False)):
            for name in ("K", "T_base_camera"):
                if not np.allclose(getattr(ca, name), getattr(cb, name), rtol=0, atol=1e-12):
                    diffs.append(f"camera[{i}].{name}")
            dc = np.abs(ca.color.astype(int) - cb.color.astype(int))
            dd = np.abs(ca.depth.astype(float) - cb.depth.astype(float))
            if dc.mean() >= 1.0 or np.mean(dd > 1e-3) >= 0.01:
                diffs.append(
                    f"camera[{i}] images (mean |colour diff| {dc.mean():.3g}, {np.mean(dd > 1e-3):.2%} depth > 1 mm)"
                )
            elif dc.any() or dd.any():
                notes.append(
                    f"camera[{i}] images (mean |colour diff| {dc.mean():.3g}, max depth diff {dd.max():.3g} m)"
                )
        if diffs:
            bad += 1
            print(f"{rel}: DIFFERENT: {', '.join(diffs + notes)}")
        else:
            print(f"{rel}: same within bounds" + (f": {', '.join(notes)}" if notes else " (bytes differ)"))
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
