"""``pt batch DEMO... [--scenes ...]``: every demonstration x every scene episode, as concurrent Prefect tasks."""

from __future__ import annotations

import json
from pathlib import Path

from ptcore.commands._pipeline_args import add_config_arguments, add_rerun_arguments, add_runner_arguments
from ptcore.viz.batch_index import split_dir

NAME = "batch"
TABLE = [
    "pair",
    "status",
    "n_keypoints",
    "keypoint_rmse",
    "det_positive_fraction",
    "position_std_max",
    "velocity_var_mean",
    "cache_hit",
    "replay_success",
    "seconds",
]


def add_parser(subparsers):
    p = subparsers.add_parser(
        NAME,
        help="generalize demonstrations to every scene in a folder (summary table)",
        description="Demonstrations x scene episodes (same task) as concurrent Prefect tasks: "
        "transported MCAPs under OUT/<demo>/<scene>.mcap, OUT/summary.csv, "
        "one Rerun recording. Failed pairs are reported by name; a rerun resumes "
        "from the map cache.",
    )
    p.add_argument("demos", nargs="+", metavar="DEMO", help="demonstration files, or folders searched for them")
    p.add_argument(
        "--scenes",
        nargs="+",
        metavar="PATH",
        help="scene files, folders or globs (default: each demonstration's folder)",
    )
    p.add_argument("-o", "--out", type=Path, default=Path("out/batch"), help="output folder (default out/batch)")
    p.add_argument(
        "--overwrite",
        action="store_true",
        help="replace the outputs of an earlier batch in OUT (a rerun is served from the map cache)",
    )
    p.add_argument(
        "--settle",
        type=float,
        default=None,
        metavar="S",
        help="a recording without its end (MCAP footer, rosbag2 metadata.yaml) changed in the last S "
        "seconds is still being written: skipped as incomplete, taken up by a later run (default 120)",
    )
    add_config_arguments(p, output_format=True)
    add_rerun_arguments(p, default_file=True)
    add_runner_arguments(p)
    p.add_argument(
        "--pairs-per-task",
        type=int,
        default=None,
        metavar="N",
        help="pairs a Prefect task run holds (default: about 2 s of work, one pair while pairs take that "
        "long, up to 16 cheap ones; 1: every pair its own task run in the UI)",
    )
    g = p.add_argument_group("library")
    g.add_argument(
        "--select",
        choices=("all", "best"),
        default="all",
        help="all: every demonstration x every scene (default); best: per scene, only the demonstration "
        "ranked first for it (rankings in OUT/library.json)",
    )
    g.add_argument(
        "--top-k",
        type=int,
        default=3,
        metavar="K",
        help="with --select best: demonstrations fitted in full after the affine pre-screen (default 3)",
    )
    p.set_defaults(func=run)
    return p


def run(args) -> int:
    if getattr(args, "pairs_per_task", None) is not None and args.pairs_per_task < 1:
        raise ValueError(f"--pairs-per-task: must be >= 1, got {args.pairs_per_task}")
    result = run_batch(args, args.demos, args.scenes, args.out, overwrite=args.overwrite)
    return 1 if result["failed"] else 0


def check_outputs(args, config: dict, sink, demos, scenes, out: Path, overwrite: bool, library: bool = False):
    """Before any work: the pairs exist, and no output (a pair's episode, summary.csv, the recording,
    with ``library`` OUT/library.json) is an input or, without ``overwrite``, an existing file.
    Returns (the output guard, the planned pairs)."""
    from ptcore.commands._outputs import guard, run_inputs
    from ptcore.pipeline import output_path, plan_pairs

    pairs, skipped = plan_pairs(demos, scenes, profile=config.get("profile"))
    if not pairs:
        why = "; ".join(f"{p}: {e}" for p, e in skipped[:3])
        raise ValueError(
            f"{' '.join(map(str, demos))}: no (demonstration, scene) pair of the same task"
            + (f" (skipped {why})" if why else "")
        )
    fmt = config.get("output_format", "mcap")
    kind = "folder" if fmt == "ros2" else "file"
    outputs = [(out, "outdir", "-o"), (Path(out) / "summary.csv", "file", "-o")]
    if library:
        outputs.append((Path(out) / "library.json", "file", "-o"))
    if sink and sink.get("mode") == "save":
        outputs.append((Path(sink["path"]), "file", "--rerun"))
    outputs += [(output_path(out, d, s, fmt), kind, "-o") for d, s in pairs]
    if (
        not overwrite
    ):  # a rerun: what an earlier run of this batch completed is kept (or, summary and recording, rewritten)
        from ptcore.pipeline.manifest import completed_outputs

        ours = completed_outputs(out, pairs, config, fmt, [p for p, k, _ in outputs if k == "file"])
        outputs = [(None if p in ours else p, k, o) for p, k, o in outputs]
    return guard([p for pair in pairs for p in pair] + run_inputs(args), outputs, overwrite), pairs


def run_batch(args, demos, scenes, out: Path, title: str = "pt batch", overwrite: bool = False) -> dict:
    """Shared by ``pt batch`` and ``pt demo``: run the flow, print the table and where things are."""
    from ptcore.io import OutputGuard
    from ptcore.locks import folder_lock

    OutputGuard().check_folder(out, "-o")  # a file there, or no writable folder: said before the lock makes it
    with folder_lock(out, command=title):  # one writer per output folder; the flow takes it again
        return _run_batch_locked(args, demos, scenes, out, title, overwrite)


def _run_batch_locked(args, demos, scenes, out: Path, title: str, overwrite: bool) -> dict:
    from ptcore.commands._pipeline_args import config_from_args, print_table, sink_from_args

    config = config_from_args(args)
    sink = sink_from_args(args, default_file=Path(out) / "run.rrd")
    select = getattr(args, "select", "all")  # pt demo runs every pair
    outputs, pairs = check_outputs(args, config, sink, demos, scenes, Path(out), overwrite, library=select == "best")
    from ptcore.commands._orchestrator import orchestrator

    batch = orchestrator(verbose=args.verbose).batch
    runner = "dask" if args.dask_address else args.task_runner
    cache = None if args.cache in ("", "none") else args.cache
    selected = None
    if select == "best":
        selected = _select_best(args, config, cache, pairs, Path(out), outputs, orchestrator(verbose=args.verbose))
    result = batch(
        [str(d) for d in demos],
        [str(s) for s in scenes] if scenes else None,
        str(out),
        config,
        cache,
        sink,
        runner,
        args.dask_address,
        args.workers,
        use_cache=not args.no_cache,
        resume=not overwrite,
        settle=getattr(args, "settle", None),
        pairs_per_task=getattr(args, "pairs_per_task", None),
        **({"pairs": selected} if selected is not None else {}),
    )
    rows = result["rows"]
    print_table(rows, [c for c in TABLE if any(c in r for r in rows)], title=title)
    ok = sum(r.get("status") == "ok" for r in rows)
    kept = f" ({result['kept']} kept from an earlier run)" if result.get("kept") else ""
    print(f"{ok}/{len(rows)} pair(s) ok{kept}; transported episodes under {Path(out)}/")
    for p in result.get("incomplete") or []:
        print(f"incomplete, will retry: {p} (still being written)")
    print(f"summary: {result['summary']}")
    if result["rerun"]:
        print(f"rerun recording: {result['rerun']}  (open with: pt view {result['rerun']})")
        index = split_dir(result["rerun"]) / "index.rrd"
        if index.is_file():  # quicker to open: the summary alone, and each pair in a file of its own
            print(f"  the summary alone: {index}; each pair alone: {split_dir(result['rerun'])}/<task>/<scene>.rrd")
    for r in rows:
        if r.get("status") != "ok":
            print(f"FAILED {r['pair']}: {r.get('error', '')}")
    return result


def _select_best(args, config: dict, cache, pairs, out: Path, outputs, orch=None) -> list[list[str]]:
    """Rank the demonstrations per scene (:func:`ptcore.pipeline.library.select_pairs`; through the
    orchestrator's ``select_pairs`` when it has one: a flow whose fits are task runs in the batch's
    worker pool), write OUT/library.json, print each scene's choice; -> the pairs to run."""
    from ptcore.pipeline import MapCache
    from ptcore.pipeline.library import select_pairs

    if args.top_k < 1:
        raise ValueError(f"--top-k: must be >= 1, got {args.top_k}")
    if orch is not None and hasattr(orch, "select_pairs"):
        kept, rankings = orch.select_pairs(
            [[str(d), str(s)] for d, s in pairs], config, cache, not args.no_cache, args.top_k, args.workers
        )
        kept = [(Path(d), Path(s)) for d, s in kept]
    else:
        kept, rankings = select_pairs(
            pairs, config, MapCache(cache) if cache else None, use_cache=not args.no_cache, top_k=args.top_k
        )
    for scene, r in rankings.items():
        if "error" in r:
            print(f"select best: {scene}: not ranked ({r['error']}); every demonstration runs")
        else:
            c = r["candidates"][0]
            print(f"select best: {scene}: {c['name']} (1 of {len(r['candidates'])}: {c['reason']})")
    out.mkdir(parents=True, exist_ok=True)
    with outputs.file(out / "library.json", option="-o") as tmp:
        tmp.write_text(json.dumps({"select": "best", "top_k": args.top_k, "rankings": rankings}, indent=2, default=str))
    return [[str(d), str(s)] for d, s in kept]
