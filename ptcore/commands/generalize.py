"""``pt generalize DEMO.mcap SCENE.mcap -o OUT.mcap``: one demonstration to one new scene."""

from __future__ import annotations

from pathlib import Path

from ptcore.commands._pipeline_args import add_config_arguments, add_rerun_arguments

NAME = "generalize"


def add_parser(subparsers):
    p = subparsers.add_parser(NAME, help="transport a demonstration to a new scene (MCAP out, optional replay)",
                              description="Demonstration + scene -> keypoints -> transport map (cached) -> "
                                          "transported episode (MCAP with /ee/pose_std, /ee/twist_var) -> "
                                          "optional policy refit + MuJoCo replay, as a Prefect flow.")
    p.add_argument("demo", type=Path, metavar="DEMO.mcap")
    p.add_argument("scene", type=Path, metavar="SCENE.mcap")
    p.add_argument("-o", "--output", type=Path, required=True, metavar="OUT.mcap")
    p.add_argument("--overwrite", action="store_true", help="replace OUT.mcap, --json and --rerun files that exist")
    add_config_arguments(p, output_format=True)
    add_rerun_arguments(p, default_file=False)
    p.add_argument("--json", type=Path, metavar="FILE", help="also write the metrics as JSON")
    p.add_argument("--no-prefect", action="store_true", help="call ptcore directly (no Prefect flow run)")
    p.set_defaults(func=run)
    return p


def run(args) -> int:
    import json

    from ptcore.commands._pipeline_args import config_from_args, print_table, sink_from_args

    from ptcore.commands._outputs import guard, run_inputs

    for f in (args.demo, args.scene):
        if not f.exists():
            raise FileNotFoundError(f"{f}: no such episode file")
    config = config_from_args(args)
    out_kind = "folder" if config.get("output_format") == "ros2" else "file"
    outputs = guard([args.demo, args.scene, *run_inputs(args)],
                    [(args.output, out_kind, "-o"), (args.json, "file", "--json"), (args.rerun, "file", "--rerun")],
                    args.overwrite)
    sink = sink_from_args(args)
    cache = None if args.cache in ("", "none") else args.cache
    if args.no_prefect:
        metrics = _direct(args, config, sink, cache)
    else:
        from ptcore.commands._orchestrator import orchestrator

        metrics = orchestrator(verbose=args.verbose).generalize(str(args.demo), str(args.scene), str(args.output), config, cache, sink,
                             use_cache=not args.no_cache)
    cols = [c for c in ("pair", "n_keypoints", "keypoint_rmse", "det_positive_fraction", "position_std_max",
                        "velocity_var_mean", "cache_hit", "replay_success") if c in metrics]
    print_table([metrics], cols)
    print(f"transported episode: {args.output}")
    if metrics.get("notes"):
        print(metrics["notes"])
    if sink and sink.get("mode") == "save":
        print(f"rerun recording: {sink['path']}  (open with: pt view {sink['path']})")
    if args.json:
        with outputs.file(args.json, option="--json") as tmp:
            tmp.write_text(json.dumps(metrics, indent=2, default=str))
        print(f"metrics: {args.json}")
    return 0


def _direct(args, config, sink, cache):
    from ptcore import pipeline
    from ptcore.viz.rerun_log import RerunHooks

    hooks = RerunHooks(sink) if sink else None
    try:
        res = pipeline.generalize(args.demo, args.scene, args.output, config, pipeline.MapCache(cache) if cache else None,
                                  use_cache=not args.no_cache, hooks=hooks)
    finally:
        if hooks is not None:
            hooks.close()
    return dict(res.metrics, **({"notes": "; ".join(res.notes)} if res.notes else {}))
