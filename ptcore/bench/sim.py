"""``pt bench sim``: replay speed, native controller against the 1 kHz reference, per task.

For each task one pair of the sample dataset (``data/<task>/demonstration.mcap`` -> ``--scene``)
goes through the pipeline's transport (:func:`ptcore.pipeline.generalize`), a
:class:`ptcore.policy.GPPolicy` with the task's options is fitted on the transported episode, and
:func:`ptcore.sim.replay.replay` runs it ``--repeat`` times with each controller (alternating, so
that a change of load hits both alike). Printed per task and controller: simulated seconds per
wall second (median and runs) and per CPU second of this process (less sensitive to other
processes on a shared machine), success, the task's headline metric, and how far the native
replay's tcp path lies from the reference's. The machine, the load average before and after and
the BLAS threads are printed too. ``--profile N``: the top N entries (cProfile, internal time) of
one replay per task and controller. ``--parts``: where a native replay's tick goes, the wall
microseconds per 10 ms policy tick of ``mj_step``, the policy query, the controller's
``set_target``, the task tracker, the recorder and the rest of the loop (each timed by a wrapper
around it, in one further replay per task).
"""

from __future__ import annotations

import cProfile
import io
import json
import pstats
import statistics
import time
from pathlib import Path

import numpy as np

from ptcore.sim.task import sim_task

NAME = "sim"
HELP = "replay speed per task: native controller vs the 1 kHz reference (sim s per wall s, medians)"


def add_arguments(p):
    p.add_argument("--data", type=Path, default=Path("data"), help="sample dataset root (default data/)")
    p.add_argument("--scene", default="scene_1", help="scene episode per task (default scene_1)")
    p.add_argument("--tasks", nargs="*", default=["reshelving", "dressing", "cleaning"])
    p.add_argument("--controllers", nargs="*", default=["native", "reference"], choices=("native", "reference"))
    p.add_argument("--repeat", type=int, default=3, help="timed replays per task and controller (median reported)")
    p.add_argument("--seconds", type=float, default=None, help="simulated seconds per replay (default: the full task)")
    p.add_argument("--keypoints", default="auto", help="keypoint method of the transport (default auto)")
    p.add_argument(
        "--profile", type=int, default=0, metavar="N", help="print the top N profile entries of one replay each"
    )
    p.add_argument(
        "--parts", action="store_true", help="print where a native replay's tick goes (wall us per policy tick)"
    )
    p.add_argument("--json", type=Path, default=None, help="write the results as JSON")


def pair_policy(data: Path, task: str, scene: str, keypoints: str = "auto"):
    """(policy, scene_params, pair name): the transported, refitted policy of one sample pair."""
    from ptcore import tasks
    from ptcore.pipeline import generalize
    from ptcore.policy import GPPolicy

    demo, target = data / task / "demonstration.mcap", data / task / f"{scene}.mcap"
    for path in (demo, target):
        if not path.is_file():
            raise ValueError(f"--data: {path} not found")
    res = generalize(demo, target, config={"keypoints": keypoints})
    policy = GPPolicy(**tasks.get_task(task).policy.options).fit_episode(res.transported)
    return policy, res.scene.episode.metadata.get("scene_params"), f"{task}/{scene}"


def _timed_replay(policy, task, scene_params, controller, seconds):
    from ptcore.sim.replay import replay

    c0 = time.process_time()
    r = replay(policy, task, scene_params, controller=controller, duration=seconds)
    return r, time.process_time() - c0


def run(args) -> int:
    from ptcore._threads import single_threaded
    from ptcore.bench._common import machine_info, print_load, print_machine

    if args.repeat < 1:
        print("pt bench sim: --repeat must be at least 1")
        return 1
    print_machine()
    load0 = print_load()
    result = {"machine": machine_info(), "load_before": load0, "tasks": {}}
    for task in args.tasks:
        try:
            policy, params, name = pair_policy(args.data, task, args.scene, args.keypoints)
        except ValueError as exc:
            print(f"{task}: skipped ({exc})")
            continue
        runs = {c: [] for c in args.controllers}
        with single_threaded():
            for c in args.controllers:  # untimed: first-call costs (imports, caches) out of the runs
                _timed_replay(policy, task, params, c, 0.2)
            for _ in range(args.repeat):
                for c in args.controllers:
                    runs[c].append(_timed_replay(policy, task, params, c, args.seconds))
        row = {"pair": name, "labels": policy.n_labels_}
        for c, rs in runs.items():
            r = rs[-1][0]
            wall = [x.sim_seconds / x.wall_seconds for x, _ in rs]
            cpu = [x.sim_seconds / t for x, t in rs]
            row[c] = {
                "sim_seconds": r.sim_seconds,
                "rtf_wall": wall,
                "rtf_wall_median": statistics.median(wall),
                "rtf_cpu": cpu,
                "rtf_cpu_median": statistics.median(cpu),
                "success": bool(r.success),
                "metrics": {k: v for k, v in r.metrics.items() if isinstance(v, (bool, int, float))},
            }
        if "native" in runs and "reference" in runs:
            a, b = runs["native"][-1][0], runs["reference"][-1][0]
            row["path_difference_max_m"] = float(np.linalg.norm(a.positions - b.positions, axis=1).max())
            row["path_difference_median_m"] = float(np.median(np.linalg.norm(a.positions - b.positions, axis=1)))
            row["speedup_wall"] = row["native"]["rtf_wall_median"] / row["reference"]["rtf_wall_median"]
        result["tasks"][task] = row
        _print_row(task, row, args.controllers)
        if args.parts:
            row["parts_us_per_tick"] = tick_parts(policy, task, params, args.seconds)
            print("  native tick, wall us: " + ", ".join(f"{k} {v:.0f}" for k, v in row["parts_us_per_tick"].items()))
        if args.profile:
            for c in args.controllers:
                print(f"  profile, {c}:")
                print(_profile(policy, task, params, c, args.seconds, args.profile))
    result["load_after"] = print_load("after")
    if args.json:
        from ptcore.io import atomic_write_text, jsonable

        atomic_write_text(args.json, json.dumps(jsonable(result), indent=2))
    return 0


def _print_row(task, row, controllers):
    print(f"{task} ({row['pair']}, {row['labels']} labels):")
    key = sim_task(task).headline  # the metric the task's unit puts first
    for c in controllers:
        d = row[c]
        runs = ", ".join(f"{x:.1f}" for x in d["rtf_wall"])
        m = d["metrics"].get(key)
        print(
            f"  {c:9s} {d['rtf_wall_median']:6.1f} sim s / wall s (runs {runs}), {d['rtf_cpu_median']:6.1f} / cpu s;"
            f" {d['sim_seconds']:.1f} s simulated; success {d['success']}, {key} {m:.4g}"
        )
    if "speedup_wall" in row:
        print(
            f"  native / reference {row['speedup_wall']:.1f}x; tcp paths differ by "
            f"{row['path_difference_max_m'] * 1000:.2f} mm max,"
            f" {row['path_difference_median_m'] * 1000:.2f} mm median"
        )


def _profile(policy, task, params, controller, seconds, top):
    from ptcore._threads import single_threaded
    from ptcore.sim.replay import replay

    prof = cProfile.Profile()
    with single_threaded():
        prof.enable()
        replay(policy, task, params, controller=controller, duration=seconds)
        prof.disable()
    out = io.StringIO()
    pstats.Stats(prof, stream=out).sort_stats("tottime").print_stats(top)
    lines = [ln for ln in out.getvalue().splitlines() if ln.strip()]
    start = next((i for i, ln in enumerate(lines) if ln.lstrip().startswith("ncalls")), 0)
    return "\n".join("    " + ln.replace(str(Path.cwd()) + "/", "") for ln in lines[start:])


def tick_parts(policy, task, params, seconds) -> dict:
    """Wall microseconds per policy tick of each part of one native replay (wrappers around the
    policy's predict, the controller's set_target, the tracker's update, the recorder and mj_step;
    'loop' is the rest), and 'tick' the whole."""
    # mujoco is heavy and must load after ptcore.sim.gl has chosen MUJOCO_GL
    import mujoco

    from ptcore._threads import single_threaded
    from ptcore.sim import replay as sim_replay
    from ptcore.sim.robot import NativeImpedanceController

    spent = {"mj_step": 0.0, "policy": 0.0, "set_target": 0.0, "tracker": 0.0, "recorder": 0.0}

    def timed(fn, part):
        def wrapper(*a, **kw):
            t0 = time.perf_counter()
            try:
                return fn(*a, **kw)
            finally:
                spent[part] += time.perf_counter() - t0

        return wrapper

    tracker_cls = sim_task(task).metrics
    patches = [
        (sim_replay.mujoco, "mj_step", mujoco.mj_step, "mj_step"),
        (NativeImpedanceController, "set_target", NativeImpedanceController.set_target, "set_target"),
        (sim_replay._Recorder, "record", sim_replay._Recorder.record, "recorder"),
        (tracker_cls, "update", tracker_cls.update, "tracker"),
    ]
    # the replay asks through predict_tick where the policy has it, else through predict
    queries = [name for name in ("predict", "predict_tick") if callable(getattr(policy, name, None))]
    try:
        for obj, name, fn, part in patches:
            setattr(obj, name, timed(fn, part))
        for name in queries:
            setattr(policy, name, timed(getattr(policy, name), "policy"))
        with single_threaded():
            r = sim_replay.replay(policy, task, params, controller="native", duration=seconds)
    finally:
        for obj, name, fn, _ in patches:
            setattr(obj, name, fn)
        for name in queries:
            delattr(policy, name)
    ticks = len(r.t)
    out = {k: v / ticks * 1e6 for k, v in spent.items()}
    out["loop"] = r.wall_seconds / ticks * 1e6 - sum(out.values())
    out["tick"] = r.wall_seconds / ticks * 1e6
    return out
