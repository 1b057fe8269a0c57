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
    add_config_arguments(p)
    add_rerun_arguments(p, default_file=True)
    add_runner_arguments(p)
    p.set_defaults(func=run)
    return p


def run(args) -> int:
    result = run_batch(args, args.demos, args.scenes, args.out)
    return 1 if result["failed"] else 0


def run_batch(args, demos, scenes, out: Path, title: str = "pt batch") -> dict:
    """Shared by ``pt batch`` and ``pt demo``: run the flow, print the table and where things are."""
    from ptcore.commands._pipeline_args import config_from_args, print_table, sink_from_args

    config = config_from_args(args)
    sink = sink_from_args(args, default_file=Path(out) / "run.rrd")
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
