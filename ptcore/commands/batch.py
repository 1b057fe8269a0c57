"""``pt batch DEMO... [--scenes ...]``: every demonstration x every scene episode, as concurrent Prefect tasks."""

from __future__ import annotations

from pathlib import Path

from ptcore.commands._pipeline_args import add_config_arguments, add_rerun_arguments, add_runner_arguments

NAME = "batch"
TABLE = ["pair", "status", "n_keypoints", "keypoint_rmse", "det_positive_fraction", "position_std_max",
         "velocity_var_mean", "cache_hit", "replay_success", "seconds"]


def add_parser(subparsers):
    p = subparsers.add_parser(NAME, help="generalize demonstrations to every scene in a folder (summary table)",
                              description="Demonstrations x scene episodes (same task) as concurrent Prefect tasks: "
                                          "transported MCAPs under OUT/<demo>/<scene>.mcap, OUT/summary.csv, "
                                          "one Rerun recording. Failed pairs are reported by name; a rerun resumes "
                                          "from the map cache.")
    p.add_argument("demos", nargs="+", metavar="DEMO", help="demonstration files, or folders searched for them")
    p.add_argument("--scenes", nargs="+", metavar="PATH", help="scene files, folders or globs "
                                                               "(default: each demonstration's folder)")
    p.add_argument("-o", "--out", type=Path, default=Path("out/batch"), help="output folder (default out/batch)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace the outputs of an earlier batch in OUT (a rerun is served from the map cache)")
    add_config_arguments(p, output_format=True)
    add_rerun_arguments(p, default_file=True)
    add_runner_arguments(p)
    p.set_defaults(func=run)
    return p


def run(args) -> int:
    result = run_batch(args, args.demos, args.scenes, args.out, overwrite=args.overwrite)
    return 1 if result["failed"] else 0


def check_outputs(args, config: dict, sink, demos, scenes, out: Path, overwrite: bool) -> None:
    """Before any work: the pairs exist, and no output (a pair's episode, summary.csv, the recording)
    is an input or, without ``overwrite``, an existing file."""
    from ptcore.commands._outputs import guard, run_inputs
    from ptcore.pipeline import output_path, plan_pairs

    pairs, skipped = plan_pairs(demos, scenes, profile=config.get("profile"))
    if not pairs:
        why = "; ".join(f"{p}: {e}" for p, e in skipped[:3])
        raise ValueError(f"{' '.join(map(str, demos))}: no (demonstration, scene) pair of the same task"
                         + (f" (skipped {why})" if why else ""))
    fmt = config.get("output_format", "mcap")
    kind = "folder" if fmt == "ros2" else "file"
    outputs = [(out, "outdir", "-o"), (Path(out) / "summary.csv", "file", "-o")]
    if sink and sink.get("mode") == "save":
        outputs.append((Path(sink["path"]), "file", "--rerun"))
    outputs += [(output_path(out, d, s, fmt), kind, "-o") for d, s in pairs]
    guard([p for pair in pairs for p in pair] + run_inputs(args), outputs, overwrite)


def run_batch(args, demos, scenes, out: Path, title: str = "pt batch", overwrite: bool = False) -> dict:
    """Shared by ``pt batch`` and ``pt demo``: run the flow, print the table and where things are."""
    from ptcore.commands._pipeline_args import config_from_args, print_table, sink_from_args

    config = config_from_args(args)
    sink = sink_from_args(args, default_file=Path(out) / "run.rrd")
    check_outputs(args, config, sink, demos, scenes, Path(out), overwrite)
    from ptcore.commands._orchestrator import orchestrator

    batch = orchestrator(verbose=args.verbose).batch
    runner = "dask" if args.dask_address else args.task_runner
    cache = None if args.cache in ("", "none") else args.cache
    result = batch([str(d) for d in demos], [str(s) for s in scenes] if scenes else None, str(out), config, cache,
                   sink, runner, args.dask_address, args.workers, use_cache=not args.no_cache)
    rows = result["rows"]
    print_table(rows, [c for c in TABLE if any(c in r for r in rows)], title=title)
    ok = sum(r.get("status") == "ok" for r in rows)
    print(f"{ok}/{len(rows)} pair(s) ok; transported episodes under {Path(out)}/")
    print(f"summary: {result['summary']}")
    if result["rerun"]:
        print(f"rerun recording: {result['rerun']}  (open with: pt view {result['rerun']})")
    for r in rows:
        if r.get("status") != "ok":
            print(f"FAILED {r['pair']}: {r.get('error', '')}")
    return result
