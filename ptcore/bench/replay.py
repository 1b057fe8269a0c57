"""``pt bench replay``: simulation speed of one Panda, and (``--table``) the metrics of every scene
of the sample dataset for the transported policy and the untransported one.

Speed: simulated seconds per wall second of :func:`ptcore.sim.replay.replay` with its default
controller (``native``: MuJoCo evaluates the impedance law in every 1 ms step, Python runs the GP
policy and the task metrics at 100 Hz), median of ``--repeat`` runs of a scripted reshelving
demonstration in the default scene, one BLAS thread; and bare ``mj_step`` on the same model.
``pt bench sim`` times each task's sample pair with both controllers.
"""

from __future__ import annotations

from pathlib import Path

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
    p.add_argument("--tasks", nargs="*", default=None, help="default: every built-in task with a simulator")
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
        result["speed"] = speed(args.repeat, args.seconds)
        s = result["speed"]
        print(
            f"replay, one Panda, {s['controller']} controller (1 ms steps), 100 Hz GP policy ({s['n_labels']} labels): "
            f"{s['median_rtf']:.2f} simulated s per wall s "
            f"(median of {args.repeat}; runs {', '.join(f'{r:.2f}' for r in s['rtf'])})"
        )
        print(f"  of which bare mj_step: {s['mj_step_rtf']:.1f} sim s / wall s")
    if args.json:
        from ptcore.sim.replay import write_json

        write_json(result, args.json)
    return 0


def speed(repeat: int, seconds: float) -> dict:
    import time

    import mujoco

    from ptcore._threads import single_threaded
    from ptcore.policy import GPPolicy
    from ptcore.sim.replay import replay, task_model
    from ptcore.sim.scripted import reshelving_demo

    policy = GPPolicy().fit(**reshelving_demo())
    rtf = []
    with single_threaded():
        for _ in range(repeat):
            r = replay(policy, "reshelving", duration=seconds, settle=0.0)
            rtf.append(r.sim_seconds / r.wall_seconds)
        model, data, _ = task_model("reshelving")
        n = int(seconds / model.opt.timestep)
        t0 = time.perf_counter()
        for _ in range(n):
            mujoco.mj_step(model, data)
        bare = n * model.opt.timestep / (time.perf_counter() - t0)
    rtf_sorted = sorted(rtf)
    return {
        "rtf": rtf,
        "median_rtf": rtf_sorted[len(rtf) // 2],
        "mj_step_rtf": bare,
        "seconds": seconds,
        "n_labels": policy.n_labels_,
        "controller": r.controller,
    }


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
