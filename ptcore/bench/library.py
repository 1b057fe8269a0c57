"""``pt bench library``: cost of choosing a source from a library of demonstrations for one scene.

A library of ``--size`` reshelving demonstrations (the scripted expert in scenes with the box and
the shelf moved and yawed at random, seeded; built untimed) and one sample scene's keypoints.
Timed: :func:`ptcore.library.rank_sources` with the pre-screen (gamma only, every source) and the
full GP map for the ``--top-k`` best (median of ``--repeat`` runs after a warm-up), one fit after
another and, with ``--workers`` > 1, concurrently in a pool of that many single-threaded processes
(:func:`ptcore.library.fit_pool`; the pool's start is timed apart, as a long-lived process such as
``pt serve`` or a batch pays it once). Several ``--top-k`` values are measured in one run. Also
reported: whether the pre-screen kept the source that fitting every map in full would rank first.
"""

from __future__ import annotations

import json
import os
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
        out.append(
            (
                f"random_{i}",
                {
                    "box": {"position": box, "yaw_deg": float(rng.uniform(-30, 30))},
                    "shelf": {"position": shelf, "yaw_deg": float(rng.uniform(-30, 30))},
                },
            )
        )
    return out


def add_arguments(p):
    p.add_argument("--size", type=int, default=50, help="demonstrations in the library (default 50)")
    p.add_argument(
        "--top-k",
        type=int,
        nargs="+",
        default=[3],
        metavar="K",
        help="sources fitted in full after the pre-screen (default 3; several: each measured)",
    )
    p.add_argument(
        "--dense",
        type=int,
        default=0,
        metavar="N",
        help="also time 8 synthetic demonstrations over an N-keypoint surface (e.g. 400, the cleaning "
        "grid's size), top 4, where one fit takes a good part of a second (default: off)",
    )
    p.add_argument(
        "--workers",
        type=int,
        default=None,
        help="processes for the concurrent runs (default: one per core; 1: sequential only)",
    )
    p.add_argument("--scene", type=Path, default=Path("data/reshelving/scene_2.mcap"), help="the target scene")
    p.add_argument("--repeat", type=int, default=5, help="timed runs (median reported)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", type=Path, default=None, help="write the results as JSON")


def dense_sources(n: int, seed: int = 0) -> tuple[list[dict], np.ndarray]:
    """8 demonstrations over a wavy surface of about n keypoints (each copy jittered by 4 mm) and a
    target surface bent by up to 3 cm: (sources, target keypoints)."""
    rng = np.random.default_rng(seed)
    side = max(int(round(np.sqrt(n))), 2)
    g = np.linspace(-0.2, 0.2, side)
    S0 = np.array([[x, y, 0.02 * np.sin(8 * x)] for x in g for y in g])
    X = np.column_stack([np.linspace(-0.15, 0.15, 200), 0.1 * np.sin(np.linspace(0, 6, 200)), np.full(200, 0.01)])
    target = S0 + 0.03 * np.sin(5 * S0[:, [1, 0, 2]])
    return [{"keypoints": S0 + 0.004 * rng.normal(size=S0.shape), "positions": X} for _ in range(8)], target


def run(args) -> int:
    from ptcore.bench._common import print_machine

    top_ks = list(args.top_k) if isinstance(args.top_k, (list, tuple)) else [args.top_k]
    workers = os.cpu_count() or 1 if args.workers is None else args.workers
    if args.size < 1 or args.repeat < 1 or min(top_ks) < 0 or workers < 1:
        raise ValueError("--size, --repeat and --workers must be >= 1, --top-k >= 0")
    print_machine()
    library, sources, target, opts = _library_and_scene(args)
    timed = _time_selections(args, sources, target, opts, top_ks, workers)
    ranking = _report(args, library, sources, target, opts, top_ks, workers, timed)
    if args.json:
        _write_json(args, ranking, workers, timed)
    return 0


def _library_and_scene(args):
    """The library (built untimed), its sources paired with the scene's keypoints, the target keypoints and the
    task's map options."""
    from ptcore import pipeline, tasks
    from ptcore.episodes import read_episode
    from ptcore.pipeline.library_data import demonstration_library

    t0 = time.perf_counter()
    library = demonstration_library("reshelving", random_reshelving_sources(args.size, args.seed))
    build = time.perf_counter() - t0
    scene = read_episode(args.scene)
    kt = pipeline.ingest(scene, keypoints="given", task="reshelving").keypoints
    pairs = [pipeline.pair_keypoints(s["keypoints"], kt) for s in library]
    sources = [
        {
            "keypoints": S.points,
            "target": T.points,
            "positions": s["labels"]["positions"],
            "velocities": s["labels"]["velocities"],
        }
        for (S, T), s in zip(pairs, library, strict=False)
    ]
    target = pairs[0][1].points
    opts = tasks.map_options("reshelving")
    print(
        f"library: {args.size} reshelving demonstrations (built untimed in {build:.1f} s), scene {args.scene}; "
        f"load average {', '.join(f'{v:.1f}' for v in os.getloadavg())}"
    )
    return library, sources, target, opts


def _time_selections(args, sources, target, opts, top_ks, workers) -> dict:
    """The timed selections: each ``--top-k``, the dense case, every map in full; sequential and, with a pool,
    concurrent (the pool's start timed apart)."""
    from ptcore.bench._common import median_time
    from ptcore.library import fit_pool, rank_sources

    pool = fit_pool(workers) if workers > 1 else None
    out: dict = {"pool_start": None, "full_concurrent": None}
    try:
        if pool is not None:  # start the workers (spawn + imports) untimed by the selections below
            t1 = time.perf_counter()
            list(pool.map(abs, range(workers)))
            rank_sources(sources[:workers], target, top_k=workers, map_options=opts, executor=pool)
            out["pool_start"] = time.perf_counter() - t1
        runs = []
        for k in top_ks:

            def select(ex=None, k=k):
                return rank_sources(sources, target, top_k=k, map_options=opts, executor=ex)

            seq, seq_times = median_time(select, repeat=args.repeat)
            run = {"top_k": k, "seconds": seq, "times": seq_times}
            if pool is not None:
                conc, conc_times = median_time(lambda: select(pool), repeat=args.repeat)
                same = select(pool).order == select().order
                run.update(concurrent_seconds=conc, concurrent_times=conc_times, same_ranking=same)
            runs.append(run)
        out["runs"] = runs
        out["dense"] = _time_dense(args, pool) if args.dense > 0 else None
        t1 = time.perf_counter()
        out["full"] = rank_sources(sources, target, top_k=0, map_options=opts)
        out["full_seconds"] = time.perf_counter() - t1
        if pool is not None:
            t1 = time.perf_counter()
            rank_sources(sources, target, top_k=0, map_options=opts, executor=pool)
            out["full_concurrent"] = time.perf_counter() - t1
    finally:
        if pool is not None:
            pool.shutdown()
    return out


def _time_dense(args, pool) -> dict:
    """8 synthetic demonstrations over a ``--dense``-keypoint surface, top 4."""
    from ptcore.bench._common import median_time
    from ptcore.library import rank_sources

    d_src, d_tgt = dense_sources(args.dense, args.seed)

    def dense_select(ex=None):
        return rank_sources(d_src, d_tgt, top_k=4, executor=ex)

    d_seq, d_times = median_time(dense_select, repeat=args.repeat)
    dense = {"keypoints": len(d_tgt), "top_k": 4, "seconds": d_seq, "times": d_times}
    if pool is not None:
        d_conc, d_ctimes = median_time(lambda: dense_select(pool), repeat=args.repeat)
        dense.update(
            concurrent_seconds=d_conc,
            concurrent_times=d_ctimes,
            same_ranking=dense_select(pool).order == dense_select().order,
        )
    return dense


def _report(args, library, sources, target, opts, top_ks, workers, timed: dict):
    """Print each selection (and where it ranks the full-fit best), the dense case, the pool's start and the
    full fit; returns the ranking of the first ``--top-k``."""
    from ptcore.library import rank_sources

    runs, dense, full, pool_start = timed["runs"], timed["dense"], timed["full"], timed["pool_start"]
    concurrent = pool_start is not None
    ranking = rank_sources(sources, target, top_k=top_ks[0], map_options=opts)
    for run in runs:
        r = (
            ranking
            if run["top_k"] == top_ks[0]
            else rank_sources(sources, target, top_k=run["top_k"], map_options=opts)
        )
        run["full_best_rank_in_selection"] = next(c.rank for c in r.candidates if c.index == full.best)
        run["selected"] = r.best
        line = (
            f"select (pre-screen {args.size} + top {r.top_k} GP fits): sequential median {run['seconds']:.3f} s "
            f"(runs {', '.join(f'{t:.3f}' for t in run['times'])})"
        )
        if concurrent:
            line += (
                f"; {workers} processes median {run['concurrent_seconds']:.3f} s "
                f"(runs {', '.join(f'{t:.3f}' for t in run['concurrent_times'])}; "
                f"same ranking: {run['same_ranking']})"
            )
        print(line)
        print(
            f"  the full-fit best {library[full.best]['name']} is ranked {run['full_best_rank_in_selection']} "
            f"(chosen: {library[r.best]['name']})"
        )
    if dense is not None:
        line = (
            f"dense: 8 demonstrations x {dense['keypoints']} keypoints, top 4: sequential median "
            f"{dense['seconds']:.2f} s (runs {', '.join(f'{t:.2f}' for t in dense['times'])})"
        )
        if "concurrent_seconds" in dense:
            line += (
                f"; {workers} processes median {dense['concurrent_seconds']:.2f} s (runs "
                f"{', '.join(f'{t:.2f}' for t in dense['concurrent_times'])}; same ranking: {dense['same_ranking']})"
            )
        print(line)
    if pool_start is not None:
        print(f"process pool start ({workers} workers, once per process): {pool_start:.2f} s")
    full_conc = timed["full_concurrent"]
    print(
        f"every map in full (top_k=0): sequential {timed['full_seconds']:.2f} s"
        + (f", {workers} processes {full_conc:.2f} s" if full_conc is not None else "")
    )
    for c in ranking.candidates[: max(ranking.top_k, 3)]:
        print(f"  {c.rank}. {library[c.index]['name']}: {c.reason}")
    return ranking


def _write_json(args, ranking, workers, timed: dict) -> None:
    from ptcore.io import atomic_write_text

    first = timed["runs"][0]
    atomic_write_text(
        args.json,
        json.dumps(
            {
                "size": args.size,
                "top_k": ranking.top_k,
                "seconds": first["seconds"],
                "times": first["times"],
                "full_seconds": timed["full_seconds"],
                "full_best": timed["full"].best,
                "selected": ranking.best,
                "full_best_rank_in_selection": first["full_best_rank_in_selection"],
                "ranking": ranking.to_json(),
                "workers": workers,
                "pool_start_seconds": timed["pool_start"],
                "full_concurrent_seconds": timed["full_concurrent"],
                "runs": timed["runs"],
                "dense": timed["dense"],
            },
            indent=2,
        ),
    )
    print(f"wrote {args.json}")
