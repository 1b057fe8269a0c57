"""``pt bench online``: latency of online re-transport (:class:`ptcore.OnlinePolicy`).

For each task of the sample dataset (``data/<task>/demonstration.mcap`` and a scene: the real keypoint
layouts, 18 tag keypoints for reshelving, 48 for dressing, the 400-point grid for cleaning) the map
is fitted once through the pipeline's stages with the task's configuration, then a stream of
``--updates`` keypoint observations follows: the scene takes a rigid step per observation (turned by
up to ``--degrees`` about a random axis through the keypoints' centroid, shifted by up to ``--mm``)
and each observation adds 0.3 mm of noise per keypoint (seeded). Per update it times the warm refit plus the first
policy query (``observe(t, keypoints)`` then ``predict``, the replay's order; a query during a switch evaluates
two push-forwards), with ``--rate`` observations per second against a 100 Hz policy clock. It also
times one query of the push-forward (:class:`ptcore.policy.TransportedPolicy`) at states along the
transported demonstration, and, for reference, one query of the source GPPolicy that it calls.
Everything runs inside one single-BLAS-thread block, as in a replay.
"""

from __future__ import annotations

import json
import statistics
import time
from pathlib import Path

import numpy as np

NAME = "online"
_NOISE = 3e-4  # m, per keypoint and observation
HELP = "online re-transport latency: keypoint update (warm refit + first query) and one push-forward query"


def add_arguments(p):
    p.add_argument("--data", type=Path, default=Path("data"), help="sample dataset root (default data/)")
    p.add_argument(
        "--tasks",
        nargs="*",
        default=None,
        help="default: reshelving dressing cleaning dressing:4 (NAME:K: scene_K instead of --scene; "
        "dressing's scene_4 map is constrained to invertible steps at its fit, which every refit redoes)",
    )
    p.add_argument("--scene", type=int, default=1, help="scene_<k>.mcap of each task (the first target)")
    p.add_argument("--updates", type=int, default=60, help="keypoint observations per task")
    p.add_argument("--queries", type=int, default=300, help="timed single queries per task")
    p.add_argument("--degrees", type=float, default=1.0, help="largest rotation per update")
    p.add_argument("--mm", type=float, default=3.0, help="largest translation per update, millimetres")
    p.add_argument("--rate", type=float, default=30.0, help="observations per second (policy at 100 Hz)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", type=Path, default=None, help="write the results as JSON")
    p.add_argument("--overwrite", action="store_true", help="replace an existing --json file")


def _pair(data: Path, task_name: str, scene: int):
    from ptcore import tasks
    from ptcore.pipeline import stages
    from ptcore.pipeline.config import PipelineConfig
    from ptcore.policy import GPPolicy

    config = PipelineConfig()
    demo_path, scene_path = data / task_name / "demonstration.mcap", data / task_name / f"scene_{scene}.mcap"
    for f in (demo_path, scene_path):
        if not f.is_file():
            raise ValueError(f"{f}: not found (pt bench online reads the sample dataset; --data names its root)")
    demo, target = stages.ingest(demo_path, config), stages.ingest(scene_path, config)
    task = tasks.resolve(None, demo.task)
    config = config.for_task(task)
    paired = stages.pair(stages.keypoints(demo, config, task), stages.keypoints(target, config, task), config)
    fitted = stages.fit(paired, config, None, False, task.name)
    source = GPPolicy(**config.policy_options).fit_episode(demo)
    return demo, paired, fitted, source


def _small_motion(T: np.ndarray, rng, degrees: float, mm: float) -> np.ndarray:
    """T (N, 3) turned by up to ``degrees`` about a random axis through its centroid and shifted by up
    to ``mm`` millimetres (a rigid step of the scene)."""
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    angle = np.deg2rad(degrees) * rng.uniform(-1.0, 1.0)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    R = np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K
    c = T.mean(0)
    return (T - c) @ R.T + c + rng.uniform(-1.0, 1.0, 3) * mm * 1e-3


def _stats(seconds: list[float]) -> dict:
    ms = [1e3 * s for s in seconds]
    return {"median_ms": statistics.median(ms), "min_ms": min(ms), "max_ms": max(ms), "n": len(ms)}


def measure(data: Path, task_name: str, args, scene: int | None = None) -> dict:
    from ptcore._threads import single_threaded
    from ptcore.online import OnlinePolicy
    from ptcore.policy import TransportedPolicy

    scene = args.scene if scene is None else scene
    demo, paired, fitted, source = _pair(data, task_name, scene)
    tp = fitted.map
    constrained_at_fit = tp.constraint_.startswith("constrained")
    rng = np.random.default_rng(args.seed)
    push = TransportedPolicy(source, tp)
    X = tp.predict(demo.positions)
    s = (demo.stamps - demo.stamps[0]) / (demo.stamps[-1] - demo.stamps[0])
    Q = push.predict(X[:1], s[:1]).orientation
    Q = np.broadcast_to(Q[0], (len(X), 4)) if Q is not None else None
    pick = rng.integers(0, len(X), args.queries)
    with single_threaded():
        online = OnlinePolicy(source, paired.source.points, tp)
        T = tp.target_.copy()
        dt = 0.01
        every = max(1, int(round(1.0 / (args.rate * dt))))
        updates, refits, rmse = [], [], []
        k = 0
        while len(updates) < args.updates:
            k += 1
            t = k * dt
            i = int(pick[k % len(pick)])
            x, q = X[i], None if Q is None else Q[i]
            if k % every:
                online.observe(t)
                online.predict(x, s[i], orientation=q)
                continue
            T = _small_motion(T, rng, args.degrees, args.mm)
            observed = T + rng.normal(0.0, _NOISE, T.shape)  # the camera's noise, not accumulated
            t0 = time.perf_counter()
            online.observe(t, observed)
            online.predict(x, s[i], orientation=q)
            updates.append(time.perf_counter() - t0)
            refits.append(online.updates_[-1][1] if online.updates_ and online.updates_[-1][0] == t else float("nan"))
            rmse.append(online.updates_[-1][2] if online.updates_ and online.updates_[-1][0] == t else float("nan"))
        queries, source_queries = [], []
        for i in pick:
            q = None if Q is None else Q[i]
            t0 = time.perf_counter()
            push.predict(X[i], s[i], orientation=q)
            queries.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            source.predict(demo.positions[i], s[i], orientation=q)
            source_queries.append(time.perf_counter() - t0)
    method = tp.method if tp.residual_ is None else getattr(tp.residual_, "method_used_", tp.method)
    return {
        "task": task_name,
        "n_keypoints": int(len(tp.source_)),
        "method": method,
        "n_labels": int(source.n_labels_),
        "update": _stats(updates),
        "refit": _stats([r for r in refits if np.isfinite(r)]),
        "query": _stats(queries),
        "source_query": _stats(source_queries),
        "n_rejected": int(online.n_rejected_),
        "fit_seconds": float(fitted.fit_seconds),
        "keypoint_rmse_median_mm": float(1e3 * np.nanmedian(rmse)),
        "scene": int(scene),
        "constrained": bool(constrained_at_fit),
        "constraint": tp.constraint_,
    }


def _three(st: dict) -> str:
    return f"{st['median_ms']:.2f} / {st['min_ms']:.2f} / {st['max_ms']:.2f}"


def format_table(rows: list[dict]) -> str:
    head = (
        "| task | keypoints | map | update median / min / max (ms) | of which refit, median (ms) | "
        "push-forward query median / min / max (ms) | source GPPolicy query median (ms) | keypoint RMSE (mm) | "
        "rejected | "
        "scene | map at fit |"
    )
    lines = [head, "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(
            f"| {r['task']} | {r['n_keypoints']} | {r['method']} | {_three(r['update'])} | "
            f"{r['refit']['median_ms']:.2f} | {_three(r['query'])} | "
            f"{r['source_query']['median_ms']:.2f} | {r['keypoint_rmse_median_mm']:.2f} | {r['n_rejected']} | "
            f"scene_{r['scene']} | {'constrained (steps refitted)' if r['constrained'] else 'no fold'} |"
        )
    return "\n".join(lines)


def run(args) -> int:
    from ptcore.bench._common import machine_info, print_load, print_machine
    from ptcore.io import atomic_write_text

    if args.json and args.json.exists() and not args.overwrite:  # before the minutes of measuring, not after
        from ptcore.io import OutputExistsError

        raise OutputExistsError(f"{args.json}: exists; pass --overwrite to replace it")
    print_machine()
    load = list(print_load())
    names = args.tasks or ["reshelving", "dressing", "cleaning", "dressing:4"]
    rows = []
    for spec in names:
        name, _, k = spec.partition(":")
        try:
            scene = int(k) if k else None
        except ValueError:
            raise ValueError(f"--tasks: {spec!r}: expected NAME or NAME:SCENE_NUMBER") from None
        row = measure(args.data, name, args, scene)
        rows.append(row)
        print(
            f"{name}: {row['n_keypoints']} keypoints ({row['method']}), update median {row['update']['median_ms']:.2f} "
            f"ms "
            f"max {row['update']['max_ms']:.2f} ms, push-forward query median {row['query']['median_ms']:.2f} ms",
            flush=True,
        )
    print(format_table(rows))
    if args.json:
        atomic_write_text(
            args.json,
            json.dumps({"machine": machine_info(), "load": load, "rows": rows}, indent=2),
            overwrite=args.overwrite,
        )
    return 0
