"""``pt serve FOLDER --cron "..."``: serve ``batch`` over a watched folder as a scheduled Prefect deployment."""

from __future__ import annotations

import json
from pathlib import Path

from ptcore.commands._pipeline_args import add_config_arguments, add_runner_arguments

NAME = "serve"


def add_parser(subparsers):
    p = subparsers.add_parser(
        NAME,
        help="run pt batch over a folder on a cron schedule (Prefect deployment)",
        description="Serves the batch flow as the deployment 'pt-batch/pt-batch-watch' on a cron "
        "schedule over FOLDER (every demonstration in it x the scenes beside it). "
        "Uses PREFECT_API_URL, or starts a local Prefect server while it serves. "
        "Ctrl-C stops it.",
    )
    p.add_argument("folder", type=Path, metavar="FOLDER")
    p.add_argument("--cron", required=True, help='cron schedule, e.g. "*/15 * * * *" (every 15 minutes)')
    p.add_argument("-o", "--out", type=Path, default=Path("out/watch"), help="output folder (default out/watch)")
    p.add_argument("--name", default="pt-batch-watch", help="deployment name (default pt-batch-watch)")
    p.add_argument(
        "--port", type=int, default=4200, help="port of the local server started when PREFECT_API_URL is unset"
    )
    p.add_argument("--no-rerun", action="store_true", help="no Rerun recording per run")
    p.add_argument("--dry-run", action="store_true", help="print the deployment (schedule, parameters) and exit")
    p.add_argument(
        "--settle",
        type=float,
        default=None,
        metavar="S",
        help="a recording without its end (MCAP footer, rosbag2 metadata.yaml) changed in the last S "
        "seconds is still being written: left for the next run (default 120)",
    )
    add_config_arguments(p, output_format=True)
    add_runner_arguments(p)
    p.set_defaults(func=run)
    return p


def run(args) -> int:
    from ptcore.commands._pipeline_args import config_from_args

    config = config_from_args(args)
    from ptcore.commands._orchestrator import orchestrator

    serving = orchestrator(verbose=args.verbose)

    kwargs = dict(
        out_dir=args.out,
        config=config,
        cache_dir=args.cache,
        rerun=not args.no_rerun,
        name=args.name,
        task_runner=args.task_runner,
        dask_address=args.dask_address,
        workers=args.workers,
        settle=args.settle,
    )
    if args.dry_run:
        dep = serving.build_deployment(args.folder, args.cron, **kwargs)
        print(
            json.dumps(
                {
                    "flow": "pt-batch",
                    "deployment": dep.name,
                    "cron": args.cron,
                    "entrypoint": dep.entrypoint,
                    "parameters": dep.parameters,
                },
                indent=2,
                default=str,
            )
        )
        return 0
    try:
        serving.serve(args.folder, args.cron, port=args.port, **kwargs)
    except KeyboardInterrupt:
        print("pt serve: stopped")
    return 0
