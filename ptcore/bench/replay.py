"""``pt bench replay``: simulation speed of one Panda, and (``--table``) the metrics of every scene
of the sample dataset for the transported policy and the untransported one.

Speed: simulated seconds per wall second of :func:`ptcore.sim.replay.replay` with its default
controller (``native``: MuJoCo evaluates the impedance law in every 1 ms step, Python runs the GP
policy and the task metrics at 100 Hz), median of ``--repeat`` runs of each task's scripted
demonstration (:mod:`ptcore.sim.scripted`) in its default scene, one BLAS thread; bare ``mj_step``
on the same model, timed between the replays (median of as many runs), and their ratio; the same
per CPU second of this thread (the replay's loop and the bare steps, ``time.thread_time``: what
another process's load changes least). Then the
share of each part of a policy tick (``mj_step``, the policy query, the controller's
``set_target``, the task tracker, the recorder, the rest of the loop), from one further replay
with each part timed by a wrapper (:func:`ptcore.bench.sim.tick_parts`). The bare model is the
task's inert model (no gravity compensation: the arm falls, the tool touches nothing), so its
steps cost what the replay's do only where the replay's contacts are few; the ``mj_step`` share of
the tick is the replay's speed relative to its own physics steps, the quantity to compare across
tasks (a cleaning replay's steps, the pad pressed on a height field, take twice a bare step). A
last replay runs each of its ``mj_step`` calls twice (:func:`same_state_steps`): as the replay
runs it, after the tick's Python, and at once again from the same state (``mj_setState``): a bare
step of the replay's own contact state, on warm caches; the replay's speed against that is the
share of the physics it could reach with no Python at all.
``pt bench sim`` times each task's sample pair with both controllers.
"""

from __future__ import annotations

import statistics
import time
from pathlib import Path

import numpy as np

from ptcore.configs import KEYPOINT_METHODS

NAME = "replay"
HELP = "replay speed (sim s per wall s, native controller, 100 Hz policy); --table: metrics on data/<task>/scene_*.mcap"


def _table_columns(task: str) -> tuple:
    from ptcore import tasks

    sim = tasks.get_task(task).simulator
    return sim.table_columns if sim is not None else ()


def add_arguments(p):
    p.add_argument("--repeat", type=int, default=3, help="timed runs (median reported)")
    p.add_argument("--seconds", type=float, default=4.0, help="simulated seconds per timed run")
    p.add_argument("--table", action="store_true", help="run every scene of the sample dataset, both variants")
    p.add_argument("--data", type=Path, default=Path("data"), help="sample dataset root (default data/)")
    p.add_argument(
        "--tasks", nargs="*", default=None, help="default: every built-in task with a simulator (speed: those scripted)"
    )
    p.add_argument(
        "--keypoints",
        default="auto",
        choices=(*KEYPOINT_METHODS, "extract"),
        help="as pt replay's (extract = auto: the task's extractor)",
    )
    p.add_argument("--json", type=Path, default=None, help="write the results as JSON")


def run(args) -> int:
    from ptcore.bench._common import machine_info, print_machine

    print_machine()
    result = {"machine": machine_info()}
    if args.table:
        from ptcore import tasks

        names = args.tasks or tasks.scene_tasks()
        rows = table(args.data, names, args.keypoints)
        result["table"] = rows
        print(format_table(rows))
    else:
        names = [t for t in (args.tasks or SCRIPTED) if t in SCRIPTED]
        rows = {task: speed(args.repeat, args.seconds, task) for task in names}
        result["speed_tasks"] = rows
        if "reshelving" in rows:
            result["speed"] = rows["reshelving"]  # the reshelving row where it always was
        for task, s in rows.items():
            print_speed(task, s, args.repeat)
    if args.json:
        from ptcore.sim.replay import write_json

        write_json(result, args.json)
    return 0


def _dressing_labels() -> dict:
    from ptcore.sim import scenes, scripted

    gt = scenes.ground_truth("dressing")["arm"]
    return scripted.dressing_demo(gt["hand_tip"], gt["wrist"], gt["elbow"], gt["shoulder"])


def _scripted(name: str):
    def labels() -> dict:
        from ptcore.sim import scripted

        return getattr(scripted, name)()

    return labels


#: task -> the labels of the scripted demonstration (ptcore.sim.scripted) its speed is timed with
SCRIPTED = {
    "reshelving": _scripted("reshelving_demo"),
    "dressing": _dressing_labels,
    "cleaning": _scripted("cleaning_demo"),
}


def speed(repeat: int, seconds: float, task: str = "reshelving") -> dict:
    """Replay and bare ``mj_step`` speeds (sim s per wall s, runs alternating) of ``task``'s scripted
    demonstration in its default scene, and the wall microseconds of each part of a policy tick."""
    # mujoco is heavy and must load after ptcore.sim.gl has chosen MUJOCO_GL
    import mujoco

    from ptcore._threads import single_threaded
    from ptcore.bench.sim import tick_parts
    from ptcore.policy import GPPolicy
    from ptcore.sim import replay as sim_replay

    policy = GPPolicy().fit(**SCRIPTED[task]())
    rtf, bare, rtf_cpu, bare_cpu = [], [], [], []
    loop_cpu = []
    run = sim_replay._run

    def timed_run(*a, **kw):  # the replay's loop, in CPU seconds of this thread
        c0 = time.thread_time()
        try:
            return run(*a, **kw)
        finally:
            loop_cpu.append(time.thread_time() - c0)

    with single_threaded():
        sim_replay.replay(policy, task, duration=0.2, settle=0.0)  # untimed: first-call costs out of the runs
        model, data, _ = sim_replay.task_model(task)
        n = int(seconds / model.opt.timestep)
        for _ in range(repeat):
            sim_replay._run = timed_run
            try:
                r = sim_replay.replay(policy, task, duration=seconds, settle=0.0)
            finally:
                sim_replay._run = run
            rtf.append(r.sim_seconds / r.wall_seconds)
            rtf_cpu.append(r.sim_seconds / loop_cpu[-1])
            mujoco.mj_resetData(model, data)
            t0, c0 = time.perf_counter(), time.thread_time()
            for _ in range(n):
                mujoco.mj_step(model, data)
            bare.append(n * model.opt.timestep / (time.perf_counter() - t0))
            bare_cpu.append(n * model.opt.timestep / (time.thread_time() - c0))
    parts = tick_parts(policy, task, None, seconds)
    same = same_state_steps(policy, task, seconds)
    tick = parts["tick"]
    same_rtf = same["tick_seconds"] / (same["again_us_per_tick"] * 1e-6)
    return {
        "rtf": rtf,
        "median_rtf": statistics.median(rtf),
        "mj_step_rtf": statistics.median(bare),
        "mj_step_rtf_runs": bare,
        "share_of_bare": statistics.median(rtf) / statistics.median(bare),
        "cpu_rtf": rtf_cpu,
        "mj_step_cpu_rtf": bare_cpu,
        "share_of_bare_cpu": statistics.median(rtf_cpu) / statistics.median(bare_cpu),
        "parts_us_per_tick": parts,
        "parts_share": {k: v / tick for k, v in parts.items() if k != "tick"},
        "share_of_own_steps": parts["mj_step"] / tick,
        "same_state_steps": same,
        "same_state_rtf": same_rtf,
        "share_of_same_state": statistics.median(rtf) / same_rtf,
        "seconds": seconds,
        "n_labels": policy.n_labels_,
        "controller": r.controller,
    }


def same_state_steps(policy, task: str, seconds: float) -> dict:
    """Wall us per policy tick of the ``mj_step`` calls of one native replay, each run twice: as
    the replay runs it (``own``) and at once again from the state before it, restored with
    ``mj_setState`` (``again``: the same contact state, caches warm). MuJoCo is deterministic, so
    the second call ends where the first did and the replay goes on unchanged (``mismatches``
    counts the calls where it did not)."""
    # mujoco is heavy and must load after ptcore.sim.gl has chosen MUJOCO_GL
    import mujoco

    from ptcore._threads import single_threaded
    from ptcore.sim import replay as sim_replay

    step, spec = mujoco.mj_step, mujoco.mjtState.mjSTATE_INTEGRATION
    spent = {"own": 0.0, "again": 0.0, "calls": 0, "mismatches": 0}
    buffers = {}

    def twice(model, data, nstep=1):
        if id(model) not in buffers:
            n = mujoco.mj_stateSize(model, spec)
            buffers[id(model)] = (np.empty(n), np.empty(n), np.empty(n))
        before, after, again = buffers[id(model)]
        mujoco.mj_getState(model, data, before, spec)
        t0 = time.perf_counter()
        step(model, data, nstep)
        t1 = time.perf_counter()
        mujoco.mj_getState(model, data, after, spec)
        mujoco.mj_setState(model, data, before, spec)
        t2 = time.perf_counter()
        step(model, data, nstep)
        t3 = time.perf_counter()
        mujoco.mj_getState(model, data, again, spec)
        spent["own"] += t1 - t0
        spent["again"] += t3 - t2
        spent["calls"] += 1
        spent["mismatches"] += int(not np.array_equal(after, again))

    try:
        sim_replay.mujoco.mj_step = twice
        with single_threaded():
            r = sim_replay.replay(policy, task, controller="native", duration=seconds, settle=0.0)
    finally:
        sim_replay.mujoco.mj_step = step
    ticks = len(r.t)
    return {
        "own_us_per_tick": spent["own"] / ticks * 1e6,
        "again_us_per_tick": spent["again"] / ticks * 1e6,
        "calls": spent["calls"],
        "mismatches": spent["mismatches"],
        "tick_seconds": r.sim_seconds / ticks,  # simulated, settle 0
    }


def print_speed(task: str, s: dict, repeat: int) -> None:
    runs = ", ".join(f"{r:.2f}" for r in s["rtf"])
    print(
        f"replay {task}, one Panda, {s['controller']} controller (1 ms steps), 100 Hz GP policy ({s['n_labels']} "
        f"labels): {s['median_rtf']:.2f} simulated s per wall s (median of {repeat}; runs {runs})"
    )
    print(
        f"  bare mj_step (inert model): {s['mj_step_rtf']:.1f} sim s / wall s; the replay runs at"
        f" {s['share_of_bare']:.2f} of it, at {s['share_of_own_steps']:.2f} of its own mj_step time"
    )
    print(
        f"  per CPU s of this thread (less sensitive to other processes): replay {statistics.median(s['cpu_rtf']):.2f},"
        f" bare mj_step {statistics.median(s['mj_step_cpu_rtf']):.1f}; the replay runs at {s['share_of_bare_cpu']:.2f}"
        " of it"
    )
    same = s["same_state_steps"]
    print(
        f"  mj_step from the replay's own states: {same['own_us_per_tick']:.0f} us a tick as the replay runs it,"
        f" {same['again_us_per_tick']:.0f} us run again at once from the same state ({s['same_state_rtf']:.1f}"
        f" sim s / wall s); the replay runs at {s['share_of_same_state']:.2f} of the latter"
    )
    parts = s["parts_us_per_tick"]
    shares = ", ".join(f"{k} {v:.0%} ({parts[k]:.0f} us)" for k, v in s["parts_share"].items())
    print(f"  share of a {parts['tick']:.0f} us policy tick: {shares}")


def table(data: Path, tasks, keypoints: str = "auto") -> list[dict]:
    from ptcore import pipeline
    from ptcore.episodes import read_episode
    from ptcore.pipeline.summary import replay_row

    rows = []
    config = {"keypoints": {"extract": "auto"}.get(keypoints, keypoints), "replay": True}
    for task in tasks:
        folder = data / task
        demo_path = folder / "demonstration.mcap"
        if not demo_path.is_file():
            raise FileNotFoundError(f"{demo_path}: no demonstration (generate the sample dataset first)")
        demo = read_episode(demo_path)
        scenes = sorted(
            folder.glob("scene_*.mcap"),
            key=lambda p: int(p.stem.split("_")[1]) if p.stem.split("_")[1].isdigit() else p.stem,
        )
        for path in scenes:
            scene = read_episode(path)
            for transport in (True, False):
                res = pipeline.run(pipeline.PairSpec(demo, scene, None, config, transport=transport))
                row = replay_row(res)
                row.update(task=task, scene=path.stem, variant="transported" if transport else "as demonstrated")
                rows.append(row)
                print(f"  {task} {path.stem} {row['variant']}: success={row['success']}", flush=True)
    return rows


def format_table(rows: list[dict]) -> str:
    lines = []
    for task in dict.fromkeys(r["task"] for r in rows):
        cols = _table_columns(task)
        lines.append(f"\n### {task}\n")
        lines.append("| scene | policy | success | " + " | ".join(cols) + " |")
        lines.append("|---|---|---|" + "---|" * len(cols))
        for r in rows:
            if r["task"] != task:
                continue
            vals = []
            for c in cols:
                v = r.get(c)
                vals.append(f"{v:.3g}" if isinstance(v, float) else str(v))
            lines.append(
                f"| {r['scene']} | {r['variant']} | {'yes' if r['success'] else 'NO'} | " + " | ".join(vals) + " |"
            )
        n_ok = sum(r["success"] for r in rows if r["task"] == task and r["variant"] == "transported")
        n = sum(1 for r in rows if r["task"] == task and r["variant"] == "transported")
        n_ok_b = sum(r["success"] for r in rows if r["task"] == task and r["variant"] != "transported")
        lines.append(f"\ntransported: {n_ok}/{n} successful; as demonstrated: {n_ok_b}/{n}")
    return "\n".join(lines)
