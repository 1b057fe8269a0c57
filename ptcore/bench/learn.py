"""``pt bench learn``: does the generated data teach a policy? Behaviour cloning on ``pt generate``
datasets, success vs dataset size, one line per generator (docs/learn.md).

    pt bench learn --task T [--sizes 1,10,100,1000] [--generators gp,rigid-per-object,affine,none]
                   [--policy lowdim|image] [--eval 50] [--seed S] [--train-seed S] [--data DATASET] [--json F]

Per generator (a ``pt generate`` method: ``gp``, ``rigid-per-object``, ``affine``; ``none``: no
generation), one dataset ``DATA/<task>-<distribution hash>/<generator>/`` generated with ``--seed S``
through :func:`ptcore.generate.generate` (robomimic, no cameras for the low-dimensional policy; grown
until it holds the largest size's successes, at most ``--max-attempts`` times that many attempts;
a rerun reuses it), and the source demonstration replayed in its own scene (``source/``, size 1).
Size N trains on the first N successful episodes (``demo_0`` ... in the robomimic file, read with
h5py); size 1 is the source demonstration alone for every generator, and ``none`` at size N is that
episode repeated N times: with a fixed number of gradient steps over uniformly drawn frames both are
the size-1 training set, so those cells are trained and evaluated once and their row repeated
(``same_as``). Every cell is evaluated on the same ``--eval`` held-out scenes
(:func:`ptcore.learn.scenes.eval_seeds`: disjoint from every generation seed), and so is the
transported policy itself (``pt generate``'s attempt with the gate off and no recording), for the
size at which the learned policy reaches 90 % of its success rate. ``--train-seed`` (default: ``--seed``)
seeds only the training (the network's initialisation, its minibatches and its injected noise), so that a
second training seed is trained on the same datasets and evaluated on the same scenes.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import shlex
import sys
import time
from pathlib import Path

NAME = "learn"
HELP = "behaviour cloning on pt generate datasets: success vs dataset size per generator (docs/learn.md)"

GENERATED = ("gp", "rigid-per-object", "affine")
GENERATORS = (*GENERATED, "none")
POLICIES = ("lowdim", "image")


def add_arguments(p):
    p.add_argument("--task", required=True, help="a simulated task (reshelving, cleaning, dressing, or a task file)")
    p.add_argument("--sizes", default="1,10,100,1000", help="dataset sizes, comma-separated (default 1,10,100,1000)")
    p.add_argument("--generators", default=",".join(GENERATORS), help=f"comma-separated of {', '.join(GENERATORS)}")
    p.add_argument(
        "--policy", default="lowdim", help="lowdim (MLP on the robot state and keypoints) | image (CNN on the cameras)"
    )
    p.add_argument("--eval", type=int, default=50, help="held-out evaluation scenes per cell (default 50)")
    p.add_argument("--seed", type=int, default=0, help="generation seed; evaluation and training derive from it")
    p.add_argument(
        "--train-seed",
        type=int,
        default=None,
        help="seed of the training alone (initialisation, minibatches, noise; default --seed); same data and scenes",
    )
    p.add_argument(
        "--data", type=Path, default=Path("out/learn"), help="the datasets' folder (default out/learn; reruns reuse it)"
    )
    p.add_argument("--json", type=Path, help="write the rows and the run's description as JSON")
    p.add_argument("--demo", type=Path, help="source demonstration (default data/<task>/demonstration.mcap)")
    p.add_argument(
        "--steps", type=int, default=None, help="gradient steps per training (default 8000 lowdim, 3000 image)"
    )
    p.add_argument("--workers", type=int, default=None, help="generation and baseline worker processes")
    p.add_argument(
        "--max-attempts", type=float, default=3.0, help="generation attempts per wanted episode at most (default 3)"
    )
    p.add_argument("--no-baseline", action="store_true", help="skip the transported policy's own evaluation")
    p.add_argument("--figure", type=Path, help="success vs size PNG (default DATA/<task>-<hash>/learn.png)")
    p.add_argument("--rerun", help="Rerun recording (default DATA/<task>-<hash>/learn.rrd; '' for none)")


def _fail(option: str, text: str):
    print(f"pt bench learn: {option}: {text}", file=sys.stderr)
    return 2


def parse_list(text: str, option: str, known=None, number: bool = False) -> list:
    """A comma-separated option as a list (ValueError naming ``option`` on an unknown or bad item)."""
    items = [s.strip() for s in str(text).split(",") if s.strip()]
    if not items:
        raise ValueError(f"{option}: empty list")
    if number:
        try:
            vals = [int(s) for s in items]
        except ValueError:
            raise ValueError(f"{option}: expected whole numbers, got {text!r}") from None
        if any(v < 1 for v in vals):
            raise ValueError(f"{option}: sizes must be >= 1, got {text!r}")
        return sorted(set(vals))
    bad = [s for s in items if known is not None and s not in known]
    if bad:
        raise ValueError(f"{option}: unknown {bad[0]!r} (known: {', '.join(known)})")
    return list(dict.fromkeys(items))


def check(args):
    """Every argument checked before any work: (task, sizes, generators, demo) or ValueError."""
    from ptcore import tasks

    sizes = parse_list(args.sizes, "--sizes", number=True)
    generators = parse_list(args.generators, "--generators", GENERATORS)
    if args.policy not in POLICIES:
        raise ValueError(f"--policy: {args.policy!r} is not one of {', '.join(POLICIES)}")
    if args.eval < 1:
        raise ValueError(f"--eval: must be >= 1 scene, got {args.eval}")
    if args.steps is not None and args.steps < 1:
        raise ValueError(f"--steps: must be >= 1, got {args.steps}")
    if args.train_seed is not None and args.train_seed < 0:
        raise ValueError(f"--train-seed: must be >= 0, got {args.train_seed}")
    task = tasks.resolve(args.task)
    if task.simulator is None or not task.generate.scenes.ranges:
        raise ValueError(f"--task: {task.name!r} has no simulator and scene distribution to generate and evaluate in")
    demo = args.demo or Path("data") / task.name / "demonstration.mcap"
    if not Path(demo).is_file():
        raise ValueError(f"--demo: {demo}: no such demonstration file")
    return task, sizes, generators, Path(demo)


def data_root(data: Path, task) -> Path:
    """``DATA/<task>-<hash>``: the hash of the task's scene distribution and keypoint recipe, so that a changed
    distribution or extractor never reuses datasets (or keypoints) made with the old one. The recipe enters
    only when it has options, so that the folders of tasks whose recipe is a bare method name stay as they were."""
    ranges = json.dumps({k: list(v) for k, v in sorted(task.generate.scenes.ranges.items())})
    recipe = task.keypoints
    if getattr(recipe, "options", None):
        ranges += json.dumps({"keypoints": recipe.method, "options": recipe.options}, sort_keys=True)
    return Path(data) / f"{task.name}-{hashlib.sha256(ranges.encode()).hexdigest()[:8]}"


def train_seed(args) -> int:
    """The training's seed: ``--train-seed``, or ``--seed`` when it is not given."""
    return int(args.seed if getattr(args, "train_seed", None) is None else args.train_seed)


def dataset_dir(root: Path, name: str, args) -> Path:
    """``root/<name>``: a generator's (or the source's) dataset; ``<name>-image`` with the cameras of the
    image policy (the low-dimensional datasets are generated without them)."""
    return root / (f"{name}-image" if args.policy == "image" else name)


def ensure_dataset(root: Path, demo: Path, task, method: str, want: int, args) -> dict:
    """Generate (or resume) ``root/<method>`` until it holds ``want`` successes or ``--max-attempts``
    x ``want`` attempts; returns its stats.json."""
    from ptcore.generate import GenerateSpec, generate
    from ptcore.learn.image import CAMERAS

    out = dataset_dir(root, method, args)
    stats_path = out / "stats.json"
    stats = json.loads(stats_path.read_text()) if stats_path.is_file() else None
    cap = max(int(math.ceil(args.max_attempts * want)), want)
    n = int(stats["attempts"]) if stats else 0
    while stats is None or (stats["successes"] < want and n < cap):
        rate = max(stats["successes"] / max(stats["attempts"], 1), 0.05) if stats else 0.9
        missing = want - (stats["successes"] if stats else 0)
        n = min(cap, n + max(int(math.ceil(1.1 * missing / rate)), 2))
        print(f"  generating {task.name}/{method}: {n} attempts (wanted {want} successes)", flush=True)
        spec = GenerateSpec(
            demos=[str(demo)],
            out=str(out),
            n=n,
            task=task.name,
            seed=int(args.seed),
            method=method,
            formats=("robomimic",),
            cameras=CAMERAS if args.policy == "image" else (),
            depth=False,
            rerun="",
            workers=args.workers,
        )
        stats = generate(spec)
    return stats


def _row(task, generator, size, cell, policy, seed: int) -> dict:
    return {
        "task": task,
        "generator": generator,
        "size": int(size),
        "policy": policy,
        "train_seed": int(seed),
        **{k: cell[k] for k in ("success_rate", "ci_low", "ci_high", "n_eval", "train_s", "eval_s")},
        **{k: v for k, v in cell.items() if k.startswith("median_")},
        "episodes": cell["episodes"],
        "successes": cell["successes"],
        "failure_reasons": cell["failure_reasons"],
        "final_loss": cell["final_loss"],
        # each evaluation scene's outcome, in eval_seeds order: the generators share the scenes, so a
        # paired test (McNemar's) can compare two rows scene by scene
        "scenes": [{"seed": r["seed"], "success": r["success"], "reason": r["reason"]} for r in cell["scenes"]],
    }


def run_cell(episodes, keypoints, task, seeds, args, label: str) -> dict:
    """Train on ``episodes`` and evaluate on ``seeds``: the cell's summary with its training record."""
    from ptcore.learn import BCConfig, evaluate, summarize, train_lowdim
    from ptcore.learn.image import ImageConfig, train_image
    from ptcore.sim.metrics import TOOLS

    has_gripper = TOOLS.get(task.simulator.scene, "gripper") == "gripper"
    if args.policy == "image":
        config = ImageConfig(steps=args.steps or ImageConfig.steps, seed=train_seed(args))
        policy, record = train_image(episodes, keypoints, config, has_gripper)
    else:
        config = BCConfig(steps=args.steps or BCConfig.steps, seed=train_seed(args))
        policy, record = train_lowdim(episodes, keypoints, config, has_gripper)
    keypoints.save()
    print(
        f"  {label}: trained on {record['episodes']} episodes ({record['frames']} frames) in {record['train_s']:.1f} s"
    )
    t0 = time.perf_counter()
    try:
        rows = evaluate(policy, task.name, seeds, keypoints)
    finally:
        getattr(policy, "close", lambda: None)()  # the image policy's renderer
    keypoints.save()
    cell = summarize(rows)
    cell.update(
        train_s=record["train_s"],
        eval_s=time.perf_counter() - t0,
        episodes=record["episodes"],
        final_loss=record["curve"][-1]["loss"],
        curve=record["curve"],
        scenes=rows,
    )
    print(
        f"  {label}: {cell['successes']}/{cell['n_eval']} = {cell['success_rate']:.0%} "
        f"[{cell['ci_low']:.0%}, {cell['ci_high']:.0%}] in {cell['eval_s']:.0f} s {cell['failure_reasons']}",
        flush=True,
    )
    return cell


def baseline(demo: Path, task, method: str, seeds, args) -> dict:
    """The transported policy (``method``) on the evaluation scenes: ``pt generate``'s attempt with the gate
    off, no cameras, nothing written (the plan's folder is never created)."""
    from ptcore.generate import GenerateSpec, plan
    from ptcore.generate.run import jobs, pool_map
    from ptcore.learn import summarize

    spec = GenerateSpec(
        demos=[str(demo)],
        out=str(Path(args.data) / ".baseline-plan-never-written"),
        n=len(seeds),
        task=task.name,
        seed=int(args.seed),
        method=method,
        formats=("robomimic",),
        cameras=(),
        depth=False,
        gate=False,
        rerun="",
    )
    work = jobs(plan(spec))
    for job, s in zip(work, seeds, strict=True):
        job["scene_seed"] = int(s)
    t0 = time.perf_counter()
    rows = []
    for o in pool_map(_attempt, work, args.workers or min(os.cpu_count() or 1, 2)):
        rows.append(
            {
                "seed": o["scene_seed"],
                "success": o["status"] == "success",
                "reason": o.get("reason") if o["status"] != "success" else None,
                "metrics": {k: float(v) for k, v in (o.get("metrics") or {}).items() if isinstance(v, (int, float))},
            }
        )
    cell = summarize(rows)
    cell["eval_s"] = time.perf_counter() - t0
    return cell


def _attempt(job):
    from ptcore.generate import attempt

    out = attempt(job)
    out.pop("episode", None)  # the recording is not needed back in this process
    return out


def threshold_size(rows: list[dict], generator: str, reference: float, fraction: float = 0.9):
    """The smallest size whose learned success reaches ``fraction`` x ``reference`` (None: none does)."""
    for r in sorted((r for r in rows if r["generator"] == generator), key=lambda r: r["size"]):
        if r["success_rate"] >= fraction * reference:
            return r["size"]
    return None


def run(args) -> int:
    from ptcore.bench._common import machine_info, print_load, print_machine

    try:
        task, sizes, generators, demo = check(args)
    except ValueError as exc:
        return _fail(*str(exc).split(": ", 1)) if ": " in str(exc) else _fail("pt bench learn", str(exc))
    print_machine()
    load0 = print_load("before")
    print(f"seed {args.seed} (generation, evaluation scenes), train seed {train_seed(args)}", flush=True)
    t_all = time.perf_counter()
    result = run_grid(task, sizes, generators, demo, args)
    result.update(
        seed=int(args.seed),
        train_seed=train_seed(args),
        machine=machine_info(),
        load_before=load0,
        load_after=os.getloadavg(),
        wall_s=time.perf_counter() - t_all,
        command="pt bench learn " + shlex.join(sys.argv[sys.argv.index("learn") + 1 :] if "learn" in sys.argv else []),
    )
    print_load("after")
    print(format_table(result["rows"], result.get("transported")))
    root = data_root(args.data, task)
    figure = args.figure or root / f"learn_{task.name}.png"
    from ptcore.learn.report import log_rerun, plot_success

    plot_success(result["rows"], result.get("transported"), figure, f"{task.name}: learned policy vs dataset size")
    print(f"figure: {figure}")
    rrd = root / f"learn_{task.name}.rrd" if args.rerun is None else (Path(args.rerun) if args.rerun else None)
    if rrd is not None:
        log_rerun(result, rrd, figure)
        print(f"rerun: {rrd}")
    if args.json:
        from ptcore.sim.replay import write_json

        write_json(result, args.json)
    return 0


def run_grid(task, sizes, generators, demo, args) -> dict:
    """Datasets, cells, the transported baseline: the JSON's body (``rows``, ``generation``, ``transported``)."""
    from ptcore.learn import SceneKeypoints, eval_seeds, read_robomimic
    from ptcore.learn.image import CAMERAS
    from ptcore.learn.scenes import SOURCE_KEY
    from ptcore.learn.source import record_source

    cameras = CAMERAS if args.policy == "image" else ()

    root = data_root(args.data, task)
    root.mkdir(parents=True, exist_ok=True)
    big = max([s for s in sizes if s > 1], default=0)
    generation = {}
    for g in generators:
        if g in GENERATED and big:
            generation[g] = ensure_dataset(root, demo, task, g, big, args)
    taken = set()
    for g in generation:
        taken |= {int(e.seed) for e in read_robomimic(dataset_dir(root, g, args) / "robomimic" / "dataset.hdf5")}
    seeds = eval_seeds(args.seed, args.eval, exclude=taken)
    keypoints = SceneKeypoints(task.name, str(demo), root / "keypoints.json")
    rows, cells = [], {}
    if 1 in sizes or "none" in generators:
        source_file = record_source(demo, dataset_dir(root, "source", args), task.name, cameras=cameras)
        source = read_robomimic(source_file, source_key=SOURCE_KEY, cameras=cameras)
        cells[1] = run_cell(source, keypoints, task, seeds, args, "size 1 (the source demonstration)")
    for g in generators:
        for size in sizes:
            if size == 1 or g == "none":
                same = "size 1: the source demonstration alone"
                rows.append(dict(_row(task.name, g, size, cells[1], args.policy, train_seed(args)), same_as=same))
                continue
            eps = read_robomimic(dataset_dir(root, g, args) / "robomimic" / "dataset.hdf5", limit=size, cameras=cameras)
            cell = run_cell(eps, keypoints, task, seeds, args, f"{g} size {size}")
            cells[(g, size)] = cell
            rows.append(_row(task.name, g, size, cell, args.policy, train_seed(args)))
    out = {"rows": rows, "eval_seeds": seeds, "generation": _generation_summary(generation), "data": str(root)}
    out["curves"] = {f"{k[0]}/{k[1]}" if isinstance(k, tuple) else "source/1": c["curve"] for k, c in cells.items()}
    if not args.no_baseline:
        tr = baseline(demo, task, "gp", seeds, args)
        out["transported"] = {k: v for k, v in tr.items()}
        print(f"  transported policy (gp): {tr['successes']}/{tr['n_eval']} = {tr['success_rate']:.0%}")
        out["size_at_90pct"] = {
            g: threshold_size(rows, g, tr["success_rate"]) for g in generators if g in GENERATED or g == "none"
        }
    return out


def _generation_summary(generation: dict) -> dict:
    keys = ("attempts", "gated", "rejected", "simulated", "successes", "success_rate", "failure_reasons", "wall_s")
    return {g: {k: s.get(k) for k in keys} for g, s in generation.items()}


def format_table(rows: list[dict], transported: dict | None = None) -> str:
    """The markdown table of docs/learn.md."""
    lines = [
        "| task | generator | size | episodes | success | 95 % (Wilson) | n_eval | train s | eval s | failures |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        fails = ", ".join(f"{k} {v}" for k, v in sorted(r["failure_reasons"].items(), key=lambda kv: -kv[1]))
        lines.append(
            f"| {r['task']} | {r['generator']} | {r['size']} | {r['episodes']} | **{r['success_rate']:.0%}** | "
            f"{r['ci_low']:.0%}-{r['ci_high']:.0%} | {r['n_eval']} | {r['train_s']:.0f} | {r['eval_s']:.0f} | {fails} |"
        )
    if transported:
        lines.append(
            f"\ntransported policy (gp map, gate off) on the same scenes: {transported['successes']}/"
            f"{transported['n_eval']} = {transported['success_rate']:.0%} "
            f"[{transported['ci_low']:.0%}, {transported['ci_high']:.0%}] in {transported['eval_s']:.0f} s"
        )
    return "\n".join(lines)
