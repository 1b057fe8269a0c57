"""``pt bench library``: cost of choosing a source from a library of demonstrations for one scene.

A library of ``--size`` reshelving demonstrations (the scripted expert in scenes with the box and
the shelf moved and yawed at random, seeded; built untimed) and one sample scene's keypoints.
Timed: :func:`ptcore.library.rank_sources` with the pre-screen (gamma only, every source) and the
full GP map for the ``--top-k`` best (median of ``--repeat`` runs after a warm-up). Also reported:
whether the pre-screen kept the source that fitting every map in full would rank first.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

NAME = "library"
HELP = "select a source from a library of demonstrations for one scene: pre-screen + top-k fits, seconds"


def random_reshelving_sources(n: int, seed: int = 0) -> list[tuple[str, dict]]:
    """n scene overrides: box and shelf moved up to +-8 cm and yawed up to +-30 degrees."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        box = [0.45 + rng.uniform(-0.08, 0.08), -0.15 + rng.uniform(-0.08, 0.08)]
        shelf = [0.55 + rng.uniform(-0.06, 0.06), 0.25 + rng.uniform(-0.05, 0.05)]
        out.append((f"random_{i}", {"box": {"position": box, "yaw_deg": float(rng.uniform(-30, 30))},
                                    "shelf": {"position": shelf, "yaw_deg": float(rng.uniform(-30, 30))}}))
    return out


def add_arguments(p):
    p.add_argument("--size", type=int, default=50, help="demonstrations in the library (default 50)")
    p.add_argument("--top-k", type=int, default=3, help="sources fitted in full after the pre-screen (default 3)")
    p.add_argument("--scene", type=Path, default=Path("data/reshelving/scene_2.mcap"), help="the target scene")
    p.add_argument("--repeat", type=int, default=5, help="timed runs (median reported)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", type=Path, default=None, help="write the results as JSON")


def run(args) -> int:
    import json

    from ptcore import tasks
    from ptcore.bench._common import median_time, print_machine
    from ptcore.episodes import read_episode
    from ptcore.library import rank_sources
    from ptcore import pipeline
    from ptcore.sim.library_data import demonstration_library

    if args.size < 1 or args.top_k < 0 or args.repeat < 1:
        raise ValueError("--size and --repeat must be >= 1, --top-k >= 0")
    print_machine()
    t0 = time.perf_counter()
    library = demonstration_library("reshelving", random_reshelving_sources(args.size, args.seed))
    build = time.perf_counter() - t0
    scene = read_episode(args.scene)
    kt = pipeline.ingest(scene, keypoints="given", task="reshelving").keypoints
    pairs = [pipeline.pair_keypoints(s["keypoints"], kt) for s in library]
    sources = [{"keypoints": S.points, "target": T.points, "positions": s["labels"]["positions"],
                "velocities": s["labels"]["velocities"]} for (S, T), s in zip(pairs, library)]
    target = pairs[0][1].points
    opts = tasks.map_options("reshelving")

    def select():
        return rank_sources(sources, target, top_k=args.top_k, map_options=opts)

    seconds, times = median_time(select, repeat=args.repeat)
    ranking = select()
    t1 = time.perf_counter()
    full = rank_sources(sources, target, top_k=0, map_options=opts)
    full_seconds = time.perf_counter() - t1
    pre_rank_of_full_best = next(c.rank for c in ranking.candidates if c.index == full.best)
    print(f"library: {args.size} reshelving demonstrations (built untimed in {build:.1f} s), scene {args.scene}")
    print(f"select (pre-screen {args.size} + top {ranking.top_k} GP fits): median {seconds:.3f} s "
          f"(runs {', '.join(f'{t:.3f}' for t in times)})")
    print(f"every map in full (top_k=0): {full_seconds:.2f} s; its best source {library[full.best]['name']} "
          f"is ranked {pre_rank_of_full_best} by the pre-screened selection "
          f"(chosen: {library[ranking.best]['name']})")
    for c in ranking.candidates[: max(ranking.top_k, 3)]:
        print(f"  {c.rank}. {library[c.index]['name']}: {c.reason}")
    if args.json:
        from ptcore.io import atomic_write_text

        atomic_write_text(args.json, json.dumps({
            "size": args.size, "top_k": ranking.top_k, "seconds": seconds, "times": times,
            "full_seconds": full_seconds, "full_best": full.best, "selected": ranking.best,
            "full_best_rank_in_selection": pre_rank_of_full_best, "ranking": ranking.to_json(),
        }, indent=2))
        print(f"wrote {args.json}")
    return 0
