"""``pt replay DEMO.mcap SCENE.mcap``: transport the demonstration to the scene, refit the GP policy,
replay it on the simulated Panda and print/write the task metrics (the pipeline's stages, :func:`ptcore.pipeline.run`)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ptcore.commands._pipeline_args import KEYPOINTS, add_config_arguments, config_from_args

NAME = "replay"


def add_parser(subparsers):
    p = subparsers.add_parser(NAME, help="transport + refit + replay one demonstration in one scene (MuJoCo)")
    p.add_argument("demo", type=Path, help="demonstration episode (.mcap)")
    p.add_argument("scene", type=Path, help="scene episode (.mcap) whose metadata has scene_params")
    p.add_argument("--no-transport", action="store_true", help="replay the demonstration's policy as is")
    p.add_argument("--json", type=Path, default=None, help="write the metrics as JSON to this file")
    p.add_argument("--trajectory", type=Path, default=None, help="write the executed trajectory (.npz)")
    p.add_argument("--video", type=Path, default=None, help="record an .mp4 (or PNG frames into a folder); MUJOCO_GL=egl")
    p.add_argument("--duration", type=float, default=None, help="simulated seconds (default 1.3 x demo + 1 s)")
    p.add_argument("--overwrite", action="store_true", help="replace --json, --trajectory and --video outputs that exist")
    # extract = auto (the extractor by task), recorded = the episodes' /scene/keypoints only
    add_config_arguments(p, replay_default=None, keypoint_choices=(*KEYPOINTS, "extract"))
    p.set_defaults(func=run)
    return p


def run(args) -> int:
    from ptcore import pipeline

    from ptcore.commands._outputs import guard, run_inputs

    for path in (args.demo, args.scene):
        if not path.exists():
            raise FileNotFoundError(f"{path}: no such episode file")
    if args.duration is not None and not args.duration > 0:
        raise ValueError(f"--duration: must be a positive number of simulated seconds, got {args.duration:g}")
    video_kind = "file" if args.video is not None and args.video.suffix else "outdir"
    outputs = guard([args.demo, args.scene, *run_inputs(args)],
                    [(args.json, "file", "--json"), (args.trajectory, "file", "--trajectory"),
                     (args.video, video_kind, "--video")], args.overwrite)
    if args.duration is not None:
        args.section_options = getattr(args, "section_options", None) or {}
        args.section_options.setdefault("replay_options", {})["duration"] = args.duration
    config = config_from_args(args)
    cache = None if args.cache in ("", "none") else pipeline.MapCache(args.cache)
    uses_cache = not args.no_cache and args.video is None and args.trajectory is None
    res = pipeline.run(pipeline.PairSpec(args.demo, args.scene, None, config, cache, use_cache=uses_cache,
                                         transport=not args.no_transport, video=args.video))
    if res.notes:
        raise ValueError(f"{args.scene}: {res.notes[0]}")
    out = replay_row(res)
    out["demo"], out["scene"] = str(args.demo), str(args.scene)
    if args.json:
        with outputs.file(args.json, option="--json") as tmp:
            tmp.write_text(json.dumps(out, indent=2, default=str))
    if args.trajectory:
        with outputs.file(args.trajectory, suffix=".npz", option="--trajectory") as tmp:
            np.savez(tmp, **trajectory_arrays(res))
    print(json.dumps(out, indent=2, default=str))
    return 0 if out["success"] else 3


def replay_row(res) -> dict:
    """The replay's metrics as ``pt replay`` prints them: the task metrics unprefixed, plus the transport's."""
    m = res.metrics
    out = {"task": m.get("task"), "success": bool(m["replay_success"])}
    out.update({k.removeprefix("replay_"): v for k, v in m.items() if k.startswith("replay_") and k != "replay_success"})
    out["transport"] = res.map is not None
    if res.map is not None:
        out["keypoint_rmse"] = m["keypoint_rmse"]
        out["det_positive_fraction"] = m["det_positive_fraction"]
    out["keypoints"] = f"{res.demo.method}/{res.scene.method}" if res.map is not None else "none"
    return out


def trajectory_arrays(res) -> dict:
    arrays = dict(res.trajectory or {})
    r = res.replay
    if r is not None:
        arrays.update(t=r.t, positions=r.positions, orientations=r.orientations, attractors=r.attractors,
                      phases=r.phases, gripper=r.gripper, uncertainty=r.uncertainty)
    return arrays
