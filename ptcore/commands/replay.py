"""``pt replay DEMO.mcap SCENE.mcap``: transport the demonstration to the scene, refit the GP policy,
replay it on the simulated Panda and print/write the task metrics (the pipeline's stages, :func:`ptcore.pipeline.run`).

``--moving MOTION``: the scene moves during the replay (:mod:`ptcore.sim.moving`); the pair runs
twice through the pipeline, with the one-shot transport (the map fitted once on the scene
episode, the refitted policy: today's pipeline) and with the online policy (the demonstration's
policy pushed through the map, re-transported at every camera frame), and both rows are reported."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from ptcore.commands._pipeline_args import (
    KEYPOINTS,
    add_config_arguments,
    add_rerun_arguments,
    config_from_args,
    set_section_options,
    sink_from_args,
)
from ptcore.sim.moving import VARIANTS

NAME = "replay"


def add_parser(subparsers):
    p = subparsers.add_parser(NAME, help="transport + refit + replay one demonstration in one scene (MuJoCo)")
    p.add_argument("demo", type=Path, help="demonstration episode (.mcap)")
    p.add_argument("scene", type=Path, help="scene episode (.mcap) whose metadata has scene_params")
    p.add_argument("--no-transport", action="store_true", help="replay the demonstration's policy as is")
    p.add_argument("--json", type=Path, default=None, help="write the metrics as JSON to this file")
    p.add_argument("--trajectory", type=Path, default=None, help="write the executed trajectory (.npz)")
    p.add_argument(
        "--video",
        type=Path,
        default=None,
        help="record an .mp4 (or PNG frames into a folder); headless EGL, else OSMesa (ptcore.sim.gl)",
    )
    p.add_argument("--duration", type=float, default=None, help="simulated seconds (default 1.3 x demo + 1 s)")
    p.add_argument(
        "--overwrite", action="store_true", help="replace --json, --trajectory, --video and --rerun outputs that exist"
    )
    m = p.add_argument_group("moving scene")
    m.add_argument(
        "--moving",
        metavar="MOTION",
        default=None,
        help="move the scene during the replay and run both the one-shot transport and the online "
        f"policy: a variant ({', '.join(sorted(VARIANTS))}; each belongs to one task's scene), "
        'a motion JSON file or a JSON string {"moves": [...]} (docs/moving.md); '
        "--trajectory and --video then record the online run",
    )
    m.add_argument(
        "--camera-rate",
        type=float,
        default=20.0,
        metavar="HZ",
        help="with --moving: rate of the simulated camera's keypoints (ground truth + noise), default 20",
    )
    m.add_argument(
        "--blend-time",
        type=float,
        default=None,
        metavar="S",
        help="with --moving: seconds over which the online policy switches to a new map "
        "(default: one camera period, 1 / --camera-rate)",
    )
    m.add_argument(
        "--keypoint-noise",
        type=float,
        default=0.0,
        metavar="MM",
        help="with --moving: Gaussian noise on the observed tag corners, millimetres (seeded by --seed)",
    )
    # extract = auto (the extractor by task), recorded = the episodes' /scene/keypoints only
    add_config_arguments(p, replay_default=None, keypoint_choices=(*KEYPOINTS, "extract"))
    add_rerun_arguments(p, default_file=False)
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
    moving = _checked_motion(args)
    if args.video is not None:
        from ptcore.sim.gl import check_can_render

        check_can_render()  # before any work: no offscreen GL is one line now, not after the transport
    video_kind = "file" if args.video is not None and args.video.suffix else "outdir"
    outputs = guard(
        [args.demo, args.scene, *run_inputs(args)],
        [
            (args.json, "file", "--json"),
            (args.trajectory, "file", "--trajectory"),
            (args.video, video_kind, "--video"),
            (args.rerun, "file", "--rerun"),
        ],
        args.overwrite,
    )
    with outputs.all_or_nothing():  # a failing run leaves none of its outputs (docs/flows.md)
        sink = sink_from_args(args)
        if args.duration is not None:
            set_section_options(args, "replay", duration=args.duration)
        if moving is not None:
            set_section_options(
                args,
                "replay",
                scene_motion=moving[1],
                camera_rate=float(args.camera_rate),
                keypoint_noise=args.keypoint_noise / 1000.0,
            )
        config = config_from_args(args)
        cache = None if args.cache in ("", "none") else pipeline.MapCache(args.cache)
        uses_cache = not args.no_cache and args.video is None and args.trajectory is None
        if moving is not None:
            res, out = _run_moving(args, config, cache, uses_cache, sink, moving)
        else:
            res, out = _run_pair(args, config, cache, uses_cache, sink)
        out["demo"], out["scene"] = str(args.demo), str(args.scene)
        if args.json:
            with outputs.file(args.json, option="--json") as tmp:
                tmp.write_text(json.dumps(out, indent=2, default=str))
        if args.trajectory:
            with outputs.file(args.trajectory, suffix=".npz", option="--trajectory") as tmp:
                np.savez(tmp, **trajectory_arrays(res))
        print(json.dumps(out, indent=2, default=str))
        if sink and sink.get("mode") == "save":
            print(f"rerun recording: {sink['path']}  (open with: pt view {sink['path']})")
    return 0 if out["success"] else 3


def _checked_motion(args):
    """The ``--moving`` scene motion (None without it), after checking the options that go with it."""
    if args.moving is None:
        return None
    from ptcore.sim.moving import motion_from_text

    if args.no_transport:
        raise ValueError("--moving: compares transports; it cannot run with --no-transport")
    if not (0 < args.camera_rate <= 100):
        raise ValueError(f"--camera-rate: must be in (0, 100] Hz (the policy rate), got {args.camera_rate:g}")
    if args.blend_time is not None and not args.blend_time >= 0:
        raise ValueError(f"--blend-time: must be >= 0 s, got {args.blend_time:g}")
    if not args.keypoint_noise >= 0:
        raise ValueError(f"--keypoint-noise: must be >= 0 mm, got {args.keypoint_noise:g}")
    return motion_from_text(args.moving)


def _run_pair(args, config, cache, uses_cache, sink):
    """(result, row) of one demonstration-scene pair through the pipeline, transported or not."""
    from ptcore import pipeline
    from ptcore.viz.hooks import rerun_hooks

    with rerun_hooks(sink) as hooks:
        res = pipeline.run(
            pipeline.PairSpec(
                args.demo,
                args.scene,
                None,
                config,
                cache,
                use_cache=uses_cache,
                transport=not args.no_transport,
                video=args.video,
            ),
            hooks,
        )
    _no_replay(args, res)
    return res, pipeline.replay_row(res)


def _no_replay(args, res) -> None:
    """pt replay exists to replay: a pair the pipeline could only transport is an error; other notes
    (a units warning) are printed."""
    for note in res.notes:
        if res.replay is None and note.endswith("transported only"):
            raise ValueError(f"{args.scene}: {note}")
        print(f"note: {note}", file=sys.stderr)


def _online_options(args) -> dict:
    return {} if args.blend_time is None else {"blend_time": float(args.blend_time)}


def _run_moving(args, config, cache, uses_cache, sink, moving):
    """The pair on the moving scene twice through the pipeline: one-shot, then online. (online
    PairResult, the printed row: ``success`` = the online run's, ``one_shot`` and ``online`` rows)."""
    from ptcore import pipeline
    from ptcore.pipeline.stages import pair_name
    from ptcore.viz.rerun_log import LoggerHooks, PairLogger, recording, run_blueprint

    name = pair_name(args.demo, args.scene)
    runs = (("one_shot", False), ("online", True))
    rows, res = {}, None
    # the online run's tabs first: the keypoints and the lattice moving on the timeline
    layout = run_blueprint([(f"{name}/{kind}", None) for kind, _ in runs[::-1]], summary=False) if sink else None
    with recording(sink, blueprint=layout, name=f"{name} moving") as rec:
        for kind, online in runs:
            hooks = [LoggerHooks(PairLogger(rec, f"{name}/{kind}", rate=sink.get("rate")))] if rec is not None else []
            res = pipeline.run(
                pipeline.PairSpec(
                    args.demo,
                    args.scene,
                    None,
                    config,
                    cache,
                    use_cache=uses_cache and not online,
                    online=online,
                    online_options=_online_options(args),
                    video=args.video if online else None,
                ),
                hooks,
            )
            _no_replay(args, res)
            rows[kind] = pipeline.replay_row(res)
    variant, motion = moving
    out = {
        "task": rows["online"]["task"],
        "success": rows["online"]["success"],
        "moving": variant or "custom",
        "scene_motion": motion,
        "camera_rate": float(args.camera_rate),
        "keypoint_noise_mm": float(args.keypoint_noise),
        "blend_time": args.blend_time if args.blend_time is not None else 1.0 / float(args.camera_rate),
        "one_shot_success": rows["one_shot"]["success"],
        "online_success": rows["online"]["success"],
        "one_shot": rows["one_shot"],
        "online": rows["online"],
    }
    return res, out


def trajectory_arrays(res) -> dict:
    arrays = dict(res.trajectory or {})
    r = res.replay
    if r is not None:
        arrays.update(
            t=r.t,
            positions=r.positions,
            orientations=r.orientations,
            attractors=r.attractors,
            phases=r.phases,
            gripper=r.gripper,
            uncertainty=r.uncertainty,
        )
    return arrays
