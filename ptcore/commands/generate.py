"""``pt generate DEMO... -o DATASET --n N``: training data, validated episodes with observations (docs/generate.md)."""

from __future__ import annotations

import sys
from pathlib import Path

from ptcore.commands._pipeline_args import add_task_arguments

NAME = "generate"


def add_parser(subparsers):
    p = subparsers.add_parser(
        NAME,
        help="training data: N scenes drawn from the task's distribution, transported, "
        "replayed and recorded (LeRobot, robomimic, MCAP)",
        description="For a simulated task: N scenes drawn from the task's scene distribution "
        "(seeded per attempt), rendered, their keypoints extracted from the images, "
        "the demonstration transported, gated on its uncertainty, refitted and "
        "replayed while the cameras and the robot are recorded. Successes go to "
        "DATASET/{lerobot,robomimic,mcap}, failures to DATASET/failed/, the "
        "statistics to DATASET/stats.json. Run again on the same -o to resume.",
    )
    p.add_argument("demos", nargs="+", metavar="DEMO", type=Path, help="demonstration files (one task)")
    p.add_argument("-o", "--out", type=Path, required=True, metavar="DATASET", help="the dataset folder (appended to)")
    p.add_argument("--n", type=int, required=True, help="number of attempts (scenes drawn)")
    add_task_arguments(p)
    p.add_argument(
        "--seed", type=int, default=0, help="the run's seed: attempt i draws scene_seed(seed, i) (default 0)"
    )
    p.add_argument(
        "--method",
        default="gp",
        help="gp (default), affine (one rigid map for the whole scene), "
        "rigid-per-object (MimicGen-style), or another map method",
    )
    p.add_argument(
        "--format", default="lerobot,robomimic,mcap", help="dataset formats, comma-separated (default all three)"
    )
    p.add_argument(
        "--cameras", default="scene,hand", help="cameras recorded, comma-separated: scene, hand (default both)"
    )
    p.add_argument("--image-size", type=int, default=84, help="camera images are N x N pixels (default 84)")
    p.add_argument("--rate", type=float, default=20.0, metavar="HZ", help="recording rate (default 20 Hz)")
    p.add_argument("--no-depth", dest="depth", action="store_false", help="record RGB only")
    p.add_argument(
        "--gate-std",
        type=float,
        default=None,
        metavar="M",
        help="reject a pair whose largest transported position std passes M metres, before simulation "
        "(default: the task's; inf: no std gate; the same as --generate.gate_std, which wins)",
    )
    p.add_argument(
        "--no-gate",
        dest="gate",
        action="store_false",
        help="evaluate the gate but simulate every pair (stats.json's gate_evaluation: how often the gate "
        "would have rejected a success or let a failure through)",
    )
    p.add_argument("--scenes", metavar="FOLDER", help="recorded scenes instead of drawn ones")
    p.add_argument("--workers", type=int, help="worker processes (default: one per core)")
    p.add_argument("--keypoints", default="auto", help="keypoint extractor (default auto: the task's recipe)")
    p.add_argument("--rerun", metavar="FILE.rrd", help="the recording (default DATASET/generate.rrd; '' for none)")
    p.add_argument(
        "--commit-every",
        type=int,
        default=25,
        metavar="K",
        help="commit the dataset (and the ledger, stats.json) every K attempts (default 25): a killed run "
        "loses at most the attempts since the last commit, which a rerun makes again",
    )
    p.add_argument(
        "--rerun-episodes", type=int, default=3, metavar="K", help="episodes shown with their cameras (default 3)"
    )
    g = p.add_argument_group("scale-out")
    g.add_argument(
        "--task-runner",
        choices=("default", "dask"),
        default="default",
        help="default: the attempts in a pool of single-threaded worker processes; dask: prefect-dask "
        "(a LocalCluster or --dask-address)",
    )
    g.add_argument("--dask-address", metavar="tcp://HOST:8786", help="an existing Dask scheduler (implies dask)")
    p.add_argument("--no-prefect", action="store_true", help="run in this process's pool, no Prefect flow run")
    p.add_argument("--verbose", "-v", action="store_true", help="Prefect's INFO logs on the console")
    p.add_argument(
        "--keypoint-option",
        "-K",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="extractor option, value as JSON (also --map.KEY, --policy.KEY, --replay.KEY; and --generate.KEY: "
        "the task's [generate] keys, gate_std, gate_det_min, gate_distance, scenes, value as JSON, e.g. "
        "--generate.gate_std 0.03)",
    )
    p.set_defaults(func=run)
    return p


def spec_from_args(args):
    """The GenerateSpec of the flags; bad values are one line each, before any work (ptcore.generate.plan)."""
    from ptcore.commands._pipeline_args import _kv, task_from_args
    from ptcore.generate.run import GenerateSpec
    from ptcore.pipeline import PipelineConfig

    sections = getattr(args, "section_options", None) or {}
    kp, mp, po, rp = ((sections.get(k) or {}).get("options", {}) for k in ("keypoints", "map", "policy", "replay"))
    config = PipelineConfig(
        keypoints=args.keypoints,
        keypoint_options={**dict(_kv(t) for t in args.keypoint_option), **kp},
        map_options=mp,
        policy_options=po,
        replay_options=rp,
        task=task_from_args(args),
    ).to_json()
    return GenerateSpec(
        demos=[str(d) for d in args.demos],
        out=str(args.out),
        n=args.n,
        task=task_from_args(args),
        seed=args.seed,
        method=args.method,
        formats=args.format,
        cameras=args.cameras,
        image_size=args.image_size,
        rate=args.rate,
        depth=args.depth,
        gate_std=args.gate_std,
        gate=args.gate,
        scenes=args.scenes,
        workers=args.workers,
        config=config,
        generate=dict(sections.get("generate") or {}),
        rerun=args.rerun,
        rerun_episodes=args.rerun_episodes,
        commit_every=args.commit_every,
    )


def progress_line(k: int, n: int, o: dict, elapsed: float, stream=None) -> None:
    what = o["status"] + (f" ({o['reason']})" if o.get("reason") else "")
    print(
        f"  [{k}/{n}] {elapsed:7.1f}s  episode {o['index']} seed {o['scene_seed']}: {what}, {o.get('wall_s', 0):.1f} s",
        file=stream or sys.stdout,
        flush=True,
    )


def summary_lines(stats: dict) -> list[str]:
    r = stats["run"]
    lines = [
        f"this run: {r['attempts']} attempt(s), {r['successes']} successes, {r['failures']} failures, "
        f"{r['gated']} gated, {r['rejected']} rejected; {r['wall_s']:.1f} s, {r['episodes_per_hour']:.0f} validated "
        f"episodes/hour",
        f"dataset: {stats['attempts']} attempts, {stats['successes']} successes (success rate "
        f"{stats['success_rate']:.1%}, {stats['success_rate_simulated']:.1%} of the simulated)",
    ]
    if stats["failure_reasons"]:
        lines.append("failure reasons: " + ", ".join(f"{k} {v}" for k, v in stats["failure_reasons"].items()))
    ev = stats.get("gate_evaluation")
    if ev and not stats["gate"]["applied"]:
        lines.append(
            f"gate (off, evaluated): would reject {ev['would_reject_success']} success(es) and "
            f"{ev['would_reject_failure']} failure(s), let through {ev['would_pass_failure']} failure(s)"
        )
    lines.append(f"statistics: {stats['stats_path']}")
    if stats.get("rerun"):
        lines.append(f"rerun recording: {stats['rerun']}  (open with: pt view {stats['rerun']})")
    return lines


def run(args) -> int:
    from ptcore.generate.run import plan

    spec = spec_from_args(args)
    p = plan(spec)  # every check before any work (the flow plans again in its own process)
    print(
        f"pt generate: {len(p.todo)} of {spec.n} attempt(s) to do ({len(p.kept)} kept from an earlier run), task "
        f"{p.task.name}, method {spec.method}, into {spec.out}",
        flush=True,
    )
    if args.no_prefect:
        from ptcore.generate.run import generate

        stats = generate(spec, progress=progress_line)
    else:
        from ptcore.commands._orchestrator import orchestrator

        orch = orchestrator(verbose=args.verbose)
        if not hasattr(orch, "generate"):
            raise ValueError("the installed orchestrator cannot run pt generate (no generate): use --no-prefect")
        stats = orch.generate(
            spec.to_json(),
            task_runner="dask" if args.dask_address else args.task_runner,
            dask_address=args.dask_address,
        )
    for line in summary_lines(stats):
        print(line)
    return 0
