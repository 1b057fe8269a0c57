"""``pt generalize DEMO.mcap SCENE.mcap -o OUT.mcap``: one demonstration to one new scene.

``pt generalize LIBRARY/ SCENE.mcap -o OUT.mcap --select best|fuse`` (a folder of demonstrations of
one task, or several DEMO files): the sources are ranked for the scene, then the best goes on as one
demonstration does, or the ``--fuse-k`` best are fused into one policy (:mod:`ptcore.pipeline.library`).
"""

from __future__ import annotations

import json
from pathlib import Path

from ptcore.commands._pipeline_args import add_config_arguments, add_rerun_arguments

NAME = "generalize"


def add_parser(subparsers):
    p = subparsers.add_parser(
        NAME,
        help="transport a demonstration to a new scene (MCAP out, optional replay)",
        description="Demonstration + scene -> keypoints -> transport map (cached) -> "
        "transported episode (MCAP with /ee/pose_std, /ee/twist_var) -> "
        "optional policy refit + MuJoCo replay, as a Prefect flow.",
    )
    p.add_argument(
        "demo",
        type=Path,
        nargs="+",
        metavar="DEMO.mcap",
        help="a demonstration; or a library: a folder of demonstrations of one task, or several files",
    )
    p.add_argument("scene", type=Path, metavar="SCENE.mcap")
    p.add_argument("-o", "--output", type=Path, required=True, metavar="OUT.mcap")
    p.add_argument("--overwrite", action="store_true", help="replace OUT.mcap, --json and --rerun files that exist")
    add_config_arguments(p, output_format=True)
    add_rerun_arguments(p, default_file=False)
    p.add_argument("--json", type=Path, metavar="FILE", help="also write the metrics as JSON")
    p.add_argument("--no-prefect", action="store_true", help="call ptcore directly (no Prefect flow run)")
    g = p.add_argument_group(
        "library",
        description="several demonstrations (a folder or files): ranked for the "
        "scene, then the best or a fusion (a Prefect flow run, "
        "or in this process with --no-prefect)",
    )
    g.add_argument(
        "--select",
        choices=("best", "fuse"),
        default=None,  # ptcore.pipeline.library.SELECT
        help="best: the source ranked first goes on as one demonstration (the default for a library); "
        "fuse: the --fuse-k best fused into one policy for the replay (-o gets the fused episode; "
        "the fused replay is cached)",
    )
    g.add_argument("--fuse-k", type=int, default=3, metavar="K", help="sources fused with --select fuse (default 3)")
    g.add_argument(
        "--top-k",
        type=int,
        default=3,
        metavar="K",
        help="sources fitted in full after the affine pre-screen (default 3; at least --fuse-k)",
    )
    g.add_argument(
        "--workers",
        type=int,
        default=None,
        metavar="N",
        help="processes fitting the top-k maps at once (default: one per core in the Prefect flow, "
        "whose worker pool pt batch shares; with --no-prefect one fit after another unless given)",
    )
    p.set_defaults(func=run)
    return p


def run(args) -> int:

    from ptcore.commands._outputs import guard, run_inputs
    from ptcore.commands._pipeline_args import config_from_args, sink_from_args

    demos = list(args.demo) if isinstance(args.demo, (list, tuple)) else [args.demo]
    if args.select is not None or len(demos) > 1 or demos[0].is_dir():
        return _library(args, demos)
    args.demo = demos[0]
    for f in (args.demo, args.scene):
        if not f.exists():
            raise FileNotFoundError(f"{f}: no such episode file")
    config = config_from_args(args)
    out_kind = "folder" if config.get("output_format") == "ros2" else "file"
    outputs = guard(
        [args.demo, args.scene, *run_inputs(args)],
        [(args.output, out_kind, "-o"), (args.json, "file", "--json"), (args.rerun, "file", "--rerun")],
        args.overwrite,
    )
    with outputs.all_or_nothing():  # a failing run leaves none of its outputs (docs/flows.md)
        sink = sink_from_args(args)
        cache = None if args.cache in ("", "none") else args.cache
        if args.no_prefect:
            metrics = _direct(args, config, sink, cache)
        else:
            from ptcore.commands._orchestrator import orchestrator

            metrics = orchestrator(verbose=args.verbose).generalize(
                str(args.demo), str(args.scene), str(args.output), config, cache, sink, use_cache=not args.no_cache
            )
        _report(args, metrics, sink, outputs, f"transported episode: {args.output}")
    return 0


_COLUMNS = (
    "pair",
    "select",
    "n_keypoints",
    "keypoint_rmse",
    "det_positive_fraction",
    "position_std_max",
    "velocity_var_mean",
    "rotation",
    "cache_hit",
    "replay_success",
)


def _report(args, metrics: dict, sink, outputs, where: str) -> None:
    """The metrics table, where the outputs are, and the metrics as JSON (``--json``, through the guard)."""
    from ptcore.commands._pipeline_args import print_table

    print_table([metrics], [c for c in _COLUMNS if c in metrics])
    if "fusion" in metrics:
        f = metrics["fusion"]
        print(
            f"fused {f['k']} sources ({', '.join(f['sources'])}): disagreement mean {f['disagreement_mean']:.3g} m, "
            f"max {f['disagreement_max']:.3g} m"
        )
    print(where)
    if metrics.get("notes"):
        print(metrics["notes"])
    if sink and sink.get("mode") == "save":
        print(f"rerun recording: {sink['path']}  (open with: pt view {sink['path']})")
    if args.json:
        with outputs.file(args.json, option="--json") as tmp:
            tmp.write_text(json.dumps(metrics, indent=2, default=str))
        print(f"metrics: {args.json}")


def _direct(args, config, sink, cache):
    from ptcore import pipeline
    from ptcore.viz.hooks import rerun_hooks

    with rerun_hooks(sink) as hooks:
        res = pipeline.generalize(
            args.demo,
            args.scene,
            args.output,
            config,
            pipeline.MapCache(cache) if cache else None,
            use_cache=not args.no_cache,
            hooks=hooks,
        )
    return dict(res.metrics, **({"notes": "; ".join(res.notes)} if res.notes else {}))


RANKING_COLUMNS = (
    "rank",
    "name",
    "score",
    "keypoint_rmse",
    "position_std",
    "displacement_std",
    "det_positive_fraction",
    "affine_rmse",
    "reason",
)


def _library(args, demos) -> int:
    from ptcore.commands._outputs import guard, run_inputs
    from ptcore.commands._pipeline_args import config_from_args, print_table, sink_from_args

    workers = _library_workers(args)
    for f in (*demos, args.scene):
        if not f.exists():
            raise FileNotFoundError(f"{f}: no such episode file or folder")
    paths = _library_paths(args, demos)
    config = config_from_args(args)
    out_kind = "folder" if config.get("output_format") == "ros2" else "file"
    outputs = guard(
        [*paths, args.scene, *run_inputs(args)],
        [(args.output, out_kind, "-o"), (args.json, "file", "--json"), (args.rerun, "file", "--rerun")],
        args.overwrite,
    )
    with outputs.all_or_nothing():  # a failing run leaves none of its outputs (docs/flows.md)
        sink = sink_from_args(args)
        cache = None if args.cache in ("", "none") else args.cache
        select = args.select or "best"
        run = _library_here if args.no_prefect else _library_orchestrated
        metrics = run(args, paths, config, cache, sink, select, workers)
        print_table(
            [c for c in metrics["library"]["candidates"]],
            list(RANKING_COLUMNS),
            title=f"library: {len(paths)} demonstrations ranked for {args.scene}",
        )
        where = (
            f"fused episode ({len(metrics['fusion']['sources'])} sources): {args.output}"
            if "fusion" in metrics
            else f"transported episode ({metrics['selected']}): {args.output}"
        )
        _report(args, metrics, sink, outputs, where)
    return 0


def _library_workers(args) -> int | None:
    """``--workers`` (None: the default), after checking it and ``--fuse-k`` / ``--top-k``."""
    if args.fuse_k < 1 or args.top_k < 1:
        raise ValueError(f"--fuse-k and --top-k must be >= 1 (got {args.fuse_k}, {args.top_k})")
    workers = getattr(args, "workers", None)
    if workers is not None and workers < 1:
        raise ValueError(f"--workers: must be >= 1 (got {workers})")
    return workers


def _library_paths(args, demos) -> list:
    """The library's demonstration episodes (the scene itself left out; the skipped ones said)."""
    from ptcore import pipeline

    paths, skipped = pipeline.find_episodes(demos, role="demonstration", profile=args.profile)
    scene = args.scene.resolve()
    paths = [p for p in paths if p.resolve() != scene]
    for p, why in skipped:
        print(f"skipped {p}: {why}")
    if not paths:
        raise ValueError(f"{' '.join(map(str, demos))}: no demonstration episodes in the library")
    return paths


def _library_here(args, paths, config, cache, sink, select, workers) -> dict:
    """The library run in this process (``--no-prefect``), with a pool of ``--workers`` fit processes."""
    from ptcore import pipeline
    from ptcore.library import fit_pool
    from ptcore.viz.hooks import rerun_hooks

    pool = fit_pool(workers) if workers and workers > 1 else None
    try:
        with rerun_hooks(sink) as hooks:
            res = pipeline.generalize_library(
                paths,
                args.scene,
                args.output,
                config,
                pipeline.MapCache(cache) if cache else None,
                select=select,
                top_k=args.top_k,
                fuse_k=args.fuse_k,
                use_cache=not args.no_cache,
                hooks=hooks,
                executor=pool,
            )
    finally:
        if pool is not None:
            pool.shutdown()
    return dict(res.metrics, **({"notes": "; ".join(res.pair.notes)} if res.pair.notes else {}))


def _library_orchestrated(args, paths, config, cache, sink, select, workers) -> dict:
    """The library run by the installed orchestrator (Prefect's flows)."""
    from ptcore.commands._orchestrator import orchestrator

    orch = orchestrator(verbose=args.verbose)
    if not hasattr(orch, "generalize_library"):
        raise ValueError("the installed orchestrator cannot run a library (no generalize_library): pass --no-prefect")
    return orch.generalize_library(
        [str(p) for p in paths],
        str(args.scene),
        str(args.output),
        config,
        cache,
        sink,
        not args.no_cache,
        select,
        args.top_k,
        args.fuse_k,
        **({"workers": workers} if workers is not None else {}),
    )
