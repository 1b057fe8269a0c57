"""``pt bench moving``: the moving scenes of the sample dataset, one-shot transport against the online policy.

Each variant of :data:`ptcore.sim.moving.VARIANTS` runs on the first scenes of its task's sample
data (``--scenes``), twice through the pipeline as ``pt replay --moving`` runs it: the one-shot
transport (the map fitted once on the scene episode, the refitted GP policy) and the online policy
(the demonstration's policy pushed through the map, re-transported at every camera frame of
ground-truth keypoints). The table (docs/moving.md) has the task metrics of both and says whether
the online policy succeeds on every scene where the one-shot fails.
"""

from __future__ import annotations

import json
from pathlib import Path

NAME = "moving"
HELP = "moving scenes (conveyor, shelf bump, arm rotation): one-shot transport vs the online policy"

DEFAULT_VARIANTS = ("conveyor-2", "conveyor-5", "shelf-bump", "arm-rotate")


def add_arguments(p):
    p.add_argument("--variants", nargs="*", default=list(DEFAULT_VARIANTS), help="ptcore.sim.moving.VARIANTS names")
    p.add_argument(
        "--scenes",
        nargs="*",
        default=["scene_0", "scene_1", "scene_2", "scene_3", "scene_4"],
        help="scene episodes per task (default: all five of the sample data)",
    )
    p.add_argument("--data", type=Path, default=Path("data"), help="sample dataset root (default data/)")
    p.add_argument("--camera-rate", type=float, default=20.0, metavar="HZ", help="keypoint camera rate (default 20)")
    p.add_argument("--keypoint-noise", type=float, default=0.0, metavar="MM", help="tag-corner noise, mm (default 0)")
    p.add_argument(
        "--blend-time",
        type=float,
        default=None,
        metavar="S",
        help="the online policy's map switch time (default: one camera period, 1 / --camera-rate)",
    )
    p.add_argument("--json", type=Path, default=None, help="write the rows as JSON")
    p.add_argument("--overwrite", action="store_true", help="replace an existing --json file")


def run(args) -> int:
    from ptcore.bench._common import machine_info, print_load, print_machine
    from ptcore.io import OutputExistsError, atomic_write_text, jsonable
    from ptcore.sim.moving import VARIANTS

    unknown = [v for v in args.variants if v not in VARIANTS]
    if unknown:
        raise ValueError(f"--variants: {', '.join(unknown)}: not one of {', '.join(sorted(VARIANTS))}")
    if args.json and args.json.exists() and not args.overwrite:  # before the minutes of replays, not after
        raise OutputExistsError(f"{args.json}: exists; pass --overwrite to replace it")
    print_machine()
    load = list(print_load())
    online = {} if args.blend_time is None else {"blend_time": float(args.blend_time)}
    rows = table(args.data, args.variants, args.scenes, args.camera_rate, args.keypoint_noise / 1000.0, online)
    print(format_table(rows))
    if args.json:
        result = {
            "machine": machine_info(),
            "load": load,
            "camera_rate": args.camera_rate,
            "keypoint_noise_mm": args.keypoint_noise,
            "blend_time": args.blend_time,
            "rows": rows,
        }
        atomic_write_text(args.json, json.dumps(jsonable(result), indent=2, default=str), overwrite=args.overwrite)
    return 0


def table(
    data: Path, variants, scene_names, camera_rate: float = 20.0, noise: float = 0.0, online_options: dict | None = None
) -> list[dict]:
    """One row per (variant, scene, policy): ``pt replay --moving``'s rows (``online_options``: the
    online policy's keyword arguments)."""
    from ptcore import pipeline
    from ptcore.episodes import read_episode
    from ptcore.pipeline.summary import replay_row
    from ptcore.sim.moving import VARIANTS

    rows = []
    demos = {}
    for name in variants:
        v = VARIANTS[name]
        folder = data / v.task
        if v.task not in demos:
            path = folder / "demonstration.mcap"
            if not path.is_file():
                raise FileNotFoundError(f"{path}: no demonstration (generate the sample dataset first)")
            demos[v.task] = pipeline.ingest(read_episode(path))
        config = {
            "replay": True,
            "replay_options": {
                "scene_motion": v.motion,
                "camera_rate": float(camera_rate),
                "keypoint_noise": float(noise),
            },
        }
        for scene in scene_names:
            path = folder / f"{scene}.mcap"
            if not path.is_file():
                raise FileNotFoundError(f"{path}: no such scene episode")
            ep = read_episode(path)
            for policy, online in (("one-shot", False), ("online", True)):
                res = pipeline.run(
                    pipeline.PairSpec(
                        demos[v.task],
                        ep,
                        None,
                        config,
                        None,
                        use_cache=False,
                        online=online,
                        online_options=online_options if online else None,
                    )
                )
                row = replay_row(res)
                row.update(variant=name, scene=scene, policy=policy)
                rows.append(row)
                print(f"  {name} {scene} {policy}: success={row['success']}", flush=True)
    return rows


def format_table(rows: list[dict]) -> str:
    from ptcore import tasks
    from ptcore.sim.moving import VARIANTS

    lines = []
    for name in dict.fromkeys(r["variant"] for r in rows):
        v = VARIANTS[name]
        sim = tasks.get_task(v.task).simulator
        cols = [*(sim.table_columns if sim is not None else ()), *(sim.moving_columns if sim else ()), "map_updates"]
        lines.append(f"\n### {name} ({v.task}): {v.description}\n")
        lines.append("| scene | policy | success | " + " | ".join(cols) + " |")
        lines.append("|---|---|---|" + "---|" * len(cols))
        mine = [r for r in rows if r["variant"] == name]
        for r in mine:
            vals = []
            for c in cols:
                x = r.get(c, "")
                vals.append(f"{x:.3g}" if isinstance(x, float) else str(x))
            lines.append(
                f"| {r['scene']} | {r['policy']} | {'yes' if r['success'] else 'NO'} | " + " | ".join(vals) + " |"
            )
        one = {r["scene"]: r["success"] for r in mine if r["policy"] == "one-shot"}
        on = {r["scene"]: r["success"] for r in mine if r["policy"] == "online"}
        rescued = [s for s in one if not one[s] and on.get(s)]
        missed = [s for s in one if not one[s] and not on.get(s)]
        lines.append(
            f"\none-shot: {sum(one.values())}/{len(one)} successful; online: {sum(on.values())}/{len(on)}; "
            f"online succeeds where the one-shot fails: {len(rescued)}/{len(rescued) + len(missed)}"
            + (f" (not on {', '.join(missed)})" if missed else "")
        )
    return "\n".join(lines)
