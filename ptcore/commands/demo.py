"""``pt demo``: the main job on bundled data.

Default: the whole chain on the sample dataset (``data/<task>/``, every registered simulated task):
keypoints from the recorded observations, transport maps (cached), transported MCAPs, policy
refit + MuJoCo replay, the summary table and one Rerun recording, as a Prefect batch flow.
``--example 2d``: the bundled 2-D surface-cleaning example and its picture (no Prefect).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ptcore import tasks
from ptcore.commands._pipeline_args import add_config_arguments, add_rerun_arguments, add_runner_arguments
from ptcore.examples import sample_data_dir

NAME = "demo"
# the sample dataset's tasks (data/<task>/), in registration order
TASKS = tuple(tasks.scene_tasks())


def _default_data() -> Path:
    return sample_data_dir()


def add_parser(subparsers):
    p = subparsers.add_parser(
        NAME,
        help="run the whole chain on the bundled sample dataset (--example 2d: the 2-D example)",
        description="Batch over the sample dataset's tasks: transported MCAPs under "
        "OUT/<task>/, OUT/summary.csv, OUT/run.rrd. Works without a Prefect "
        "server (a temporary one starts) and with PREFECT_API_URL set.",
    )
    p.add_argument(
        "--example",
        choices=("dataset", "2d"),
        default="dataset",
        help="dataset: the sample tasks (default); 2d: the bundled 2-D surface-cleaning picture",
    )
    p.add_argument(
        "--out",
        "-o",
        type=Path,
        default=Path("out/demo"),
        help="output folder (default out/demo; each run replaces what the demo wrote there)",
    )
    p.add_argument("--data", type=Path, default=None, help="sample dataset folder (default: the repo's data/)")
    p.add_argument("--tasks", nargs="+", choices=TASKS, default=list(TASKS), help="tasks to run (default all)")
    add_config_arguments(p, replay_default=True)
    add_rerun_arguments(p, default_file=True)
    add_runner_arguments(p)
    p.set_defaults(func=run)
    return p


def run(args) -> int:
    if args.example == "2d":
        return run_2d(args)
    from ptcore.commands._pipeline_args import config_from_args
    from ptcore.commands.batch import run_batch

    config_from_args(args)  # bad options fail here, in one line, before anything starts
    data = args.data or _default_data()
    demos = [data / t / "demonstration.mcap" for t in args.tasks]
    missing = [str(d) for d in demos if not d.is_file()]
    if missing:
        raise FileNotFoundError(f"{missing[0]}: sample dataset not found (regenerate it, see docs/episodes.md)")
    print(
        f"pt demo: {', '.join(args.tasks)} from {data}/ -> {args.out}/ "
        f"(keypoints {args.keypoints}, map {args.method or 'per task'}{', replay' if args.replay else ''})",
        flush=True,
    )
    # the demo's folder holds only what the demo wrote: each run replaces it
    result = run_batch(args, demos, None, args.out, title="pt demo: sample dataset", overwrite=True)
    return 1 if result["failed"] else 0


def run_2d(args) -> int:
    from ptcore.examples import surface_cleaning_2d
    from ptcore.plotting import plot_transport_2d
    from ptcore.transport import PolicyTransport

    ex = surface_cleaning_2d()
    method = args.method or "gp"
    tp = PolicyTransport(method=method).fit(ex["source"], ex["target"])
    out = tp.transport(ex["demo"], velocities=np.gradient(ex["demo"], axis=0))
    png = plot_transport_2d(
        tp, ex["demo"], args.out / "transport_2d.png", title=f"pt demo: 2-D surface cleaning, method={method}"
    )
    print(f"2-D surface cleaning: {len(ex['source'])} keypoints, {len(ex['demo'])} labels")
    print(
        f"  keypoint RMSE {tp.keypoint_rmse:.3g}, det J > 0 on {out.det_positive_fraction:.1%} of labels, "
        f"mean position std {out.position_std.mean():.3g}"
    )
    print(f"  picture: {png}")
    return 0
