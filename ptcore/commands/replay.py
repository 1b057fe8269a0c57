"""``pt replay DEMO.mcap SCENE.mcap``: transport the demonstration to the scene, refit the GP policy,
replay it on the simulated Panda and print/write the task metrics."""

from __future__ import annotations

from pathlib import Path

NAME = "replay"


def add_parser(subparsers):
    p = subparsers.add_parser(NAME, help="transport + refit + replay one demonstration in one scene (MuJoCo)")
    p.add_argument("demo", type=Path, help="demonstration episode (.mcap)")
    p.add_argument("scene", type=Path, help="scene episode (.mcap) whose metadata has scene_params")
    p.add_argument("--no-transport", action="store_true", help="replay the demonstration's policy as is")
    p.add_argument("--keypoints", default="auto", choices=("auto", "extract", "recorded", "given"),
                   help="where keypoints come from (auto: extraction, then /scene/keypoints, then ground truth)")
    p.add_argument("--json", type=Path, default=None, help="write the metrics as JSON to this file")
    p.add_argument("--trajectory", type=Path, default=None, help="write the executed trajectory (.npz)")
    p.add_argument("--video", type=Path, default=None, help="record an .mp4 (or PNG frames into a folder); MUJOCO_GL=egl")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--duration", type=float, default=None, help="simulated seconds (default 1.3 x demo + 1 s)")
    p.set_defaults(func=run)
    return p


def run(args) -> int:
    import json

    from ptcore.sim.pipeline import run_pair
    from ptcore.sim.replay import write_json

    for path in (args.demo, args.scene):
        if not path.is_file():
            raise FileNotFoundError(f"{path}: no such episode file")
    res = run_pair(args.demo, args.scene, transport=not args.no_transport, keypoints=args.keypoints, seed=args.seed,
                   video=args.video, duration=args.duration)
    out = res.to_json()
    out["demo"], out["scene"] = str(args.demo), str(args.scene)
    if args.json:
        write_json(out, args.json)
    if args.trajectory:
        res.replay.save_npz(args.trajectory)
    print(json.dumps(out, indent=2))
    return 0 if out["success"] else 3
