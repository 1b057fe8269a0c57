#!/usr/bin/env python
"""One pair through the pipeline into a Rerun recording whose replay tab shows the simulated robot
doing the task (ptcore.viz.mujoco_scene), and the size of what the scene adds.

    .venv/bin/python scripts/rerun_replay.py data/dressing/demonstration.mcap \\
        data/dressing/scene_4.mcap out/replay.rrd [--rate 100] [--camera] [--screenshot docs/img/x.png]

The scene is logged from the replay's own recorded fields (record_t, qpos, contacts, attractor,
stiffness), as the pipeline's PairLogger does; here with the replay tab first and optionally the
simulated camera. Prints the bytes of the pair's scene part (geometry + per-tick poses, then with
contacts/attractor/stiffness) written to separate files.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
import ptcore  # noqa: E402,F401  (chooses MuJoCo's offscreen GL platform: ptcore/sim/gl.py)


def _size_of(log) -> int:
    import rerun as rr

    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "part.rrd"
        rec = rr.RecordingStream("size", recording_id="size")
        rec.save(str(path))
        log(rec)
        rec.flush()
        rec.disconnect()
        return path.stat().st_size


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("demo", type=Path)
    parser.add_argument("scene", type=Path)
    parser.add_argument("rrd", type=Path)
    parser.add_argument("--rate", type=float, default=None, help="Hz of the logged poses (default 100)")
    parser.add_argument("--camera", action="store_true", help="also log the simulated camera's images (5 Hz)")
    parser.add_argument("--screenshot", type=Path, default=None, help="render the replay tab headless to this PNG")
    parser.add_argument(
        "--at", type=float, default=None, help="replay time (s) of the screenshot (default: the peak contact force)"
    )
    parser.add_argument("--port", type=int, default=9877, help="the headless viewer's port")
    parser.add_argument("--overwrite", action="store_true")
    args = parser.parse_args(argv)

    import rerun.blueprint as rrb

    from ptcore.io import atomic_output
    from ptcore.pipeline import PipelineConfig, generalize, pair_name
    from ptcore.sim.replay import task_model
    from ptcore.viz import mujoco_scene as ms
    from ptcore.viz.rerun_log import PairLogger, RerunSink, pair_blueprint, recording

    if args.rrd.exists() and not args.overwrite:
        print(f"{args.rrd}: already exists (give --overwrite)", file=sys.stderr)
        return 2
    name = pair_name(args.demo, args.scene)
    config = PipelineConfig(replay=True)
    state = {}

    class SceneLogger(PairLogger):
        """PairLogger + the MuJoCo scene in its replay stage (what PairLogger.replay will call)."""

        def transport(self, demo, transported, out, tp):
            super().transport(demo, transported, out, tp)
            state["transported"] = transported

        def replay(self, metrics, traj, scene=None, scene_params=None, scene_motion=None):
            super().replay(metrics, traj)  # the path and plots; the scene below, with the camera option
            model, _, _ = task_model(scene, scene_params)
            R = traj
            state.update(metrics=metrics, model=model, R=R)
            root = f"{self.prefix}/world/sim"
            t0 = time.perf_counter()
            ms.log_scene_geometry(self.rec, model, root)
            info = ms.log_replay_states(
                self.rec,
                model,
                R["record_t"],
                R["qpos"],
                root,
                rate=args.rate,
                contacts=(R["contact_t"], R["contact_pos"], R["contact_force"]),
                attractor=R["attractor"],
                stiffness=R["stiffness"],
                camera="camera" if args.camera else None,
            )
            state["log_seconds"] = time.perf_counter() - t0
            self.has["sim_camera"] = bool(info["camera_frames"])
            state["info"] = info

    with (
        atomic_output(args.rrd, overwrite=True, suffix=".rrd") as tmp,
        recording(RerunSink.from_args(tmp), name=name) as rec,
    ):
        logger = SceneLogger(rec, name)
        res = generalize(args.demo, args.scene, config=config, logger=logger, use_cache=False)
        rec.send_blueprint(
            rrb.Blueprint(
                rrb.Tabs(ms.replay_blueprint(name, has=logger.has), pair_blueprint(name, logger.has), active_tab=0),
                collapse_panels=True,
            )
        )
    _report(args, name, res, state, ms)
    R = state["R"]
    if args.screenshot:
        import numpy as np

        at = args.at
        if at is None and len(R["forces"]):
            at = float(R["record_t"][int(np.argmax(np.linalg.norm(R["forces"], axis=1)))])
        from ptcore.viz.rerun_log import screenshot

        screenshot(args.rrd, args.screenshot, wait=10.0, port=args.port, timeout=90.0, at=at)
        print(f"  screenshot at t = {at} s: {args.screenshot}")
    return 0


def _report(args, name: str, res, state: dict, ms) -> None:
    """What the replay holds and what its scene costs in the recording (geometry, poses, the rest)."""
    info, R, model = state["info"], state["R"], state["model"]
    root = "sim"
    geo = _size_of(lambda r: ms.log_scene_geometry(r, model, root))
    poses = _size_of(
        lambda r: (
            ms.log_scene_geometry(r, model, root),
            ms.log_replay_states(r, model, R["record_t"], R["qpos"], root, rate=args.rate),
        )
    )
    full = _size_of(
        lambda r: (
            ms.log_scene_geometry(r, model, root),
            ms.log_replay_states(
                r,
                model,
                R["record_t"],
                R["qpos"],
                root,
                rate=args.rate,
                contacts=(R["contact_t"], R["contact_pos"], R["contact_force"]),
                attractor=R["attractor"],
                stiffness=R["stiffness"],
            ),
        )
    )
    T = float(R["record_t"][-1] - R["record_t"][0])
    print(
        f"{name}: replay {T:.2f} s, {info['ticks']} ticks at {info['rate']:g} Hz, {len(info['bodies'])} moving bodies, "
        f"{len(R['contact_t'])} contacts; success={res.metrics.get('replay_success')}, peak contact force "
        f"{res.metrics.get('replay_peak_contact_force', float('nan')):.2f} N"
    )
    print(
        f"  scene part: geometry {geo / 1e6:.3f} MB, + poses {poses / 1e6:.3f} MB, "
        f"+ contacts/attractor/stiffness {full / 1e6:.3f} MB; whole recording {args.rrd.stat().st_size / 1e6:.3f} MB"
    )
    wall = state["metrics"].get("wall_seconds", float("nan"))
    print(
        f"  logging the scene took {state['log_seconds']:.2f} s (replay {wall:.2f} s wall)"
        + (f", {info['camera_frames']} camera frames" if info["camera_frames"] else "")
    )


if __name__ == "__main__":
    raise SystemExit(main())
