"""A generation run: plan (every input checked before any work), resume, attempts, writers, statistics.

    spec = GenerateSpec(demos=["data/reshelving/demonstration.mcap"], out="DATASET", n=1000)
    stats = generate(spec)                  # in-process (workers=1) or a process pool of ``workers``
    stats = generate(spec, map_fn=...)      # an orchestrator's map over the attempts (flows/generate.py)

Seeds. Attempt i of a run with ``--seed S`` draws its scene with :func:`scene_seed` (S, i): the same
scene whatever else runs, so a resumed run regenerates exactly the missing attempts. Attempt i uses
demonstration ``i mod len(demos)``.

Dataset indices and resume. ``DATASET/generate.json`` (the ledger) lists the runs (seed, n, the
first dataset index of the run: attempt i is episode ``first_index + i``) and one row per finished
attempt (status, reason, gate values, metrics). A run again on the same ``-o`` with the same seed,
task and method resumes: the attempts whose episode the writers committed
(:func:`ptcore.datasets.existing_episodes`) or that the ledger holds as gated or rejected are kept,
the others made again. Another seed appends a run after the existing indices. The ledger and
``stats.json`` are rewritten (atomically, through the output guard) after every writers' commit.

Statistics (``DATASET/stats.json``, over every run of the dataset, with this run's own numbers under
``run``): MimicGen's: attempts, gated, rejected (no keypoints), simulated, successes, failures,
success_rate (successes / attempts, MimicGen's data-generation rate), success_rate_simulated,
failure_reasons, episode lengths, wall_s, episodes_per_hour (successful, validated episodes per hour
of this run's wall time), seed; with the gate off (``gate=False``), ``gate_evaluation``: how often the
gate would have rejected a success and let through a failure.
"""

from __future__ import annotations

import json
import math
import multiprocessing
import os
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

from ptcore import tasks
from ptcore.baselines import LABEL_METHODS
from ptcore.configs import GenerateConfig
from ptcore.datasets import existing_episodes, open_writers
from ptcore.episodes import episode_role
from ptcore.generate.episode import attempt
from ptcore.generate.memory import release_freed_heap
from ptcore.generate.recording import RerunSample
from ptcore.io import OutputGuard, jsonable
from ptcore.locks import LOCK_NAME, folder_lock
from ptcore.maps import METHODS as MAPS
from ptcore.pipeline import PipelineConfig, find_episodes
from ptcore.sim import scenes

__all__ = ["GenerateSpec", "Plan", "plan", "generate", "scene_seed", "FORMATS", "METHODS", "CAMERAS", "LEDGER", "STATS"]

FORMATS = ("lerobot", "robomimic", "mcap")
CAMERAS = ("scene", "hand")
LEDGER = "generate.json"
STATS = "stats.json"
RERUN = "generate.rrd"
LEDGER_FORMAT = "pt-generate-ledger/1"


def METHODS() -> tuple[str, ...]:
    """Map methods (:mod:`ptcore.maps`, ``affine``) and label baselines (:mod:`ptcore.baselines`)."""
    return ("affine", *MAPS, *LABEL_METHODS)


def scene_seed(seed: int, i: int) -> int:
    """The scene seed of attempt ``i`` of a run seeded ``seed`` (numpy's SeedSequence of the pair)."""
    return int(np.random.SeedSequence([int(seed) & 0xFFFFFFFF, int(i)]).generate_state(1)[0])


@dataclass
class GenerateSpec:
    """What ``pt generate`` was asked (the command line's options; JSON-serialisable).

    config: a :class:`ptcore.pipeline.PipelineConfig` table (keypoint / map / policy / replay options);
    generate: a ``[generate]`` table (:class:`ptcore.configs.GenerateConfig`'s keys: ``gate_std``,
    ``gate_det_min``, ``gate_distance``, ``scenes``) over the task's, and over ``gate_std``;
    method: a map method or a label baseline (``rigid-per-object``); gate_std: None takes the task's;
    gate: False evaluates the gate without applying it; rerun: a .rrd path (None: DATASET/generate.rrd,
    "" for none); rerun_episodes: how many episodes the recording shows with their cameras."""

    demos: list
    out: str
    n: int
    task: str | dict | None = None
    seed: int = 0
    method: str = "gp"
    formats: tuple = FORMATS
    cameras: tuple = CAMERAS
    image_size: int = 84
    rate: float = 20.0
    depth: bool = True
    gate_std: float | None = None
    gate: bool = True
    scenes: str | None = None
    workers: int | None = None
    config: dict = field(default_factory=dict)
    generate: dict = field(default_factory=dict)
    rerun: str | None = None
    rerun_episodes: int = 3
    commit_every: int = 25

    def to_json(self) -> dict:
        return jsonable(asdict(self))


@dataclass
class Plan:
    spec: GenerateSpec
    task: object
    guard: OutputGuard
    run: dict  # this run's ledger entry
    ledger: dict
    todo: list  # attempt numbers i still to do
    kept: dict  # index -> ledger row of finished attempts kept from earlier runs
    gate: dict
    jobs_base: dict


def _fail(option: str, text: str):
    raise ValueError(f"{option}: {text}")


def _check_spec(spec: GenerateSpec) -> None:
    if isinstance(spec.n, bool) or not isinstance(spec.n, (int, np.integer)) or spec.n <= 0:
        _fail("--n", f"must be a positive number of attempts, got {spec.n!r}")
    if not spec.demos:
        _fail("DEMO", "at least one demonstration")
    formats = [f for f in (spec.formats.split(",") if isinstance(spec.formats, str) else spec.formats) if f]
    bad = [f for f in formats if f not in FORMATS]
    if bad or not formats:
        _fail("--format", f"unknown format {bad[0]!r} (known: {', '.join(FORMATS)})" if bad else "at least one format")
    spec.formats = tuple(dict.fromkeys(formats))
    cams = [c for c in (spec.cameras.split(",") if isinstance(spec.cameras, str) else spec.cameras) if c]
    bad = [c for c in cams if c not in CAMERAS]
    if bad:
        _fail("--cameras", f"unknown camera {bad[0]!r} (known: {', '.join(CAMERAS)})")
    spec.cameras = tuple(dict.fromkeys(cams))
    if (
        isinstance(spec.image_size, bool)
        or not isinstance(spec.image_size, (int, np.integer))
        or not 8 <= spec.image_size <= 1024
    ):
        _fail("--image-size", f"must be a whole number of pixels in [8, 1024], got {spec.image_size!r}")
    if not (isinstance(spec.rate, (int, float)) and math.isfinite(spec.rate) and 0 < spec.rate <= 100):
        _fail("--rate", f"must be in (0, 100] Hz (the policy rate), got {spec.rate!r}")
    if spec.gate_std is not None and not (isinstance(spec.gate_std, (int, float)) and spec.gate_std > 0):
        _fail("--gate-std", f"must be a positive number of metres (inf: no std gate), got {spec.gate_std!r}")
    if spec.generate is None:
        spec.generate = {}
    GenerateConfig.from_json(spec.generate, where="--generate")  # its keys and gates, before any file is read
    if spec.method not in METHODS():
        _fail("--method", f"{spec.method!r} is not one of {', '.join(METHODS())}")
    if (
        isinstance(spec.commit_every, bool)
        or not isinstance(spec.commit_every, (int, np.integer))
        or spec.commit_every < 1
    ):
        _fail("--commit-every", f"must be >= 1, got {spec.commit_every!r}")
    if spec.workers is not None and spec.workers < 1:
        _fail("--workers", f"must be >= 1, got {spec.workers}")


def _read_ledger(path: Path) -> dict:
    if not path.exists():
        return {"format": LEDGER_FORMAT, "runs": [], "attempts": {}}
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise ValueError(f"{path}: unreadable generation ledger ({' '.join(str(exc).split())})") from None
    if not isinstance(data, dict) or data.get("format") != LEDGER_FORMAT:
        raise ValueError(
            f"{path}: not a pt generate ledger (format {data.get('format') if isinstance(data, dict) else None!r})"
        )
    return data


def _committed(out: Path, formats) -> dict:
    """index -> success of the episodes the dataset writers committed (empty without writers)."""
    return {e.index: e.success for e in existing_episodes(out, formats)}


def plan(spec: GenerateSpec) -> Plan:
    """Every check before any work: options, the task (simulated, with a scene distribution), the
    demonstrations (read), the output folder (the guard), and what a resume keeps."""
    _check_spec(spec)
    demos = [Path(d) for d in spec.demos]
    for d in demos:
        if not d.is_file():
            _fail(str(d), "no such demonstration file")
    config = PipelineConfig.from_json(spec.config)
    if config.keypoints.method in ("given", "recorded"):
        _fail(
            "--keypoints",
            f"{config.keypoints.method!r} would take the simulator's or the file's keypoints; pt generate "
            "extracts them from the rendered scene (auto or an extractor)",
        )
    task, recorded = _task_and_scenes(spec, config, demos)
    gate = _gate(spec, task)
    out, guard = _guarded_output(spec, demos)
    ledger = _read_ledger(out / LEDGER)
    committed = _committed(out, spec.formats)
    run = _ledger_run(spec, ledger, committed, task, demos, recorded, out)
    kept, todo = _kept_and_todo(spec, run, ledger["attempts"], committed)
    for idx, row in kept.items():  # an episode committed after the killed run's last ledger write: named now
        ledger["attempts"].setdefault(str(idx), row)
    jobs_base = _jobs_base(spec, task, config, gate)
    if recorded is not None:
        jobs_base["scene_paths"] = [str(Path(r).resolve()) for r in recorded]
        jobs_base["transported_dir"] = str((out / "transported").resolve())
        for r in recorded:
            guard.add_input(r)
    return Plan(spec, task, guard, run, ledger, todo, kept, gate, jobs_base)


def _task_and_scenes(spec: GenerateSpec, config, demos: list[Path]):
    """The task of the demonstrations (or ``--task``) and the recorded scenes (None: drawn from the task's
    scene distribution, which is checked here)."""
    demo_tasks = set()
    for d in demos:
        role, t = episode_role(d)
        if role != "demonstration":
            _fail(str(d), f"is a {role} episode, not a demonstration")
        demo_tasks.add(t)
    task = tasks.resolve(
        spec.task if spec.task is not None else config.task, next(iter(demo_tasks)) if len(demo_tasks) == 1 else None
    )
    if spec.generate:  # the task's [generate] section with the given keys over it (it travels as a table)
        task = replace(task, generate=GenerateConfig.from_json(spec.generate, task.generate, where="--generate"))
    recorded = None
    if spec.scenes is not None:  # recorded scenes: replayed where the task has a simulator, else transported only
        recorded, _skipped = find_episodes([spec.scenes], role="scene")
        recorded = sorted(recorded)
        if not recorded:
            _fail("--scenes", f"{spec.scenes}: no scene episodes")
        if spec.n > len(recorded):
            _fail("--n", f"{spec.n} attempts but {len(recorded)} recorded scene(s) in {spec.scenes}")
    elif task.simulator is None:
        _fail(
            "--task",
            f"task {task.name!r} has no simulator to draw and replay scenes in "
            "(pt generate needs a simulated task, or --scenes FOLDER to transport recorded scenes)",
        )
    if recorded is None:
        dist = task.generate.scenes
        if not dist.ranges:
            _fail("--task", f"task {task.name!r} declares no scene distribution ([generate.scenes] in its task file)")
        dist.check_against(
            scenes.default_scene_params(task.simulator.scene), where=f"task {task.name}: [generate.scenes]"
        )
    return task, recorded


def _gate(spec: GenerateSpec, task) -> dict:
    """The uncertainty gate's thresholds: ``--generate.gate_std`` (already in ``task.generate``), else
    ``--gate-std``, else the task's (inf: no std gate)."""
    gcfg = task.generate
    std = gcfg.gate_std
    if spec.gate_std is not None and "gate_std" not in spec.generate:
        std = float(spec.gate_std)
    gate = {"std": std, "det_min": gcfg.gate_det_min, "distance": gcfg.gate_distance}
    if gate["std"] is not None and math.isinf(gate["std"]):
        gate["std"] = None
    return gate


def _guarded_output(spec: GenerateSpec, demos: list[Path]) -> tuple[Path, OutputGuard]:
    """The output folder and its guard, every file the run writes checked (a folder that is not a pt
    generate dataset is refused)."""
    out = Path(spec.out)
    guard = OutputGuard(inputs=demos, overwrite=True)  # the dataset's own files are replaced as it grows
    guard.check_folder(out, "-o")
    for name in (LEDGER, STATS):
        guard.check(out / name, "file", "-o")
    rrd = None if spec.rerun == "" else Path(spec.rerun or out / RERUN)
    if rrd is not None:
        guard.check(rrd, "file", "--rerun")
    if out.is_dir() and not (out / LEDGER).exists() and any(f.name != LOCK_NAME for f in out.iterdir()):
        _fail("-o", f"{out}: exists and is not a pt generate dataset (no {LEDGER}); refusing to write into it")
    return out, guard


def _ledger_run(spec: GenerateSpec, ledger: dict, committed: dict, task, demos, recorded, out: Path) -> dict:
    """This run's ledger entry: the earlier run with the same seed, task, method (and scenes), grown to
    ``--n``, or a new run after every index already used."""
    identity = {
        "seed": int(spec.seed),
        "task": task.name,
        "method": spec.method,
        **({"scenes": str(Path(spec.scenes).resolve())} if recorded is not None else {}),
    }
    runs = ledger["runs"]
    run = next((r for r in runs if all(r.get(k) == v for k, v in identity.items())), None)
    end = max((r["first_index"] + r["n"] for r in runs), default=0)
    end = max(end, max(committed, default=-1) + 1)
    if run is None:
        run = {
            **identity,
            "first_index": end,
            "n": int(spec.n),
            "demos": [str(d) for d in demos],
            "cameras": list(spec.cameras),
            "image_size": int(spec.image_size),
            "rate": float(spec.rate),
        }
        runs.append(run)
    elif spec.n > run["n"]:
        if run["first_index"] + run["n"] != end:
            _fail(
                "--n",
                f"the run with seed {spec.seed} is followed by later runs in {out}: it cannot grow "
                f"past {run['n']} attempts (give another --seed)",
            )
        run["n"] = int(spec.n)
    return run


def _kept_and_todo(spec: GenerateSpec, run: dict, attempts: dict, committed: dict) -> tuple[dict, list]:
    """The finished attempts a resume keeps (index -> ledger row) and the attempt numbers still to do."""
    kept, todo = {}, []
    for i in range(int(spec.n)):
        idx = run["first_index"] + i
        row = attempts.get(str(idx))
        if idx in committed:
            kept[idx] = (
                row
                if row is not None
                else {
                    "index": idx,
                    "attempt": i,
                    "status": "success" if committed[idx] else "failure",
                    "reason": None if committed[idx] else "unknown",
                }
            )
        elif row is not None and row.get("status") in ("gated", "rejected", "transported"):
            kept[idx] = row
        else:
            todo.append(i)
    return kept, todo


def _jobs_base(spec: GenerateSpec, task, config, gate: dict) -> dict:
    """What every attempt's job shares (a plain dict: it travels to worker processes)."""
    registered = task.name in tasks.task_names() and tasks.get_task(task.name) is task
    jobs_base = {
        "task": task.name if registered else task.to_json(),
        "config": config.to_json(),
        "method": spec.method,
        "cameras": list(spec.cameras),
        "image_size": int(spec.image_size),
        "rate": float(spec.rate),
        "depth": bool(spec.depth),
        "gate": gate,
        "gate_on": bool(spec.gate),
        "run_seed": int(spec.seed),
    }
    if spec.method != "rigid-per-object":
        jobs_base["config"] = dict(jobs_base["config"], method=spec.method)
    return jobs_base


def jobs(p: Plan) -> list[dict]:
    demos = p.run["demos"] if p.run.get("demos") else [str(d) for d in p.spec.demos]
    out = []
    for i in p.todo:
        job = dict(
            p.jobs_base,
            attempt=i,
            index=p.run["first_index"] + i,
            scene_seed=scene_seed(p.spec.seed, i),
            demo=str(Path(demos[i % len(demos)]).resolve()),
        )
        paths = job.pop("scene_paths", None)
        if paths is not None:
            job["scene_path"] = paths[i]
        out.append(job)
    return out


def _worker_init() -> None:
    threadpool_limits(1)


def pool_map(fn, items, workers: int):
    """``fn`` over ``items`` in ``workers`` spawned single-threaded processes, as they finish (at most
    2 x workers in flight: memory flat in the number of attempts); in-process for one worker."""
    if workers <= 1:
        for it in items:
            yield fn(it)
        return
    with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn"), initializer=_worker_init) as ex:
        todo = iter(items)
        running = set()
        for it in todo:
            running.add(ex.submit(fn, it))
            if len(running) >= 2 * workers:
                break
        while running:
            done, running = wait(running, return_when=FIRST_COMPLETED)
            for f in done:
                nxt = next(todo, None)
                if nxt is not None:
                    running.add(ex.submit(fn, nxt))
                yield f.result()


def _row(o: dict) -> dict:
    keep = (
        "index",
        "attempt",
        "scene_seed",
        "run_seed",
        "source",
        "status",
        "reason",
        "detail",
        "gate",
        "gate_reason",
        "length",
        "wall_s",
        "transport",
        "scene",
        "output",
    )
    row = {k: o[k] for k in keep if k in o}
    if o.get("metrics"):
        row["metrics"] = {k: v for k, v in o["metrics"].items() if isinstance(v, (int, float, bool))}
    return jsonable(row)


def statistics(rows: list[dict], run_rows: list[dict], wall_s: float, seed: int, gate: dict, gate_on: bool) -> dict:
    """MimicGen's numbers over ``rows`` (every attempt of the dataset); this run's under ``run``."""

    def count(rs):
        st = [r["status"] for r in rs]
        n, succ = len(rs), st.count("success")
        sim = succ + st.count("failure")
        reasons: dict = {}
        for r in rs:
            if r["status"] not in ("success", "transported"):
                key = r.get("reason") or "unknown"
                reasons[key] = reasons.get(key, 0) + 1
        lengths = [r["length"] for r in rs if r.get("length")]
        return {
            "attempts": n,
            "gated": st.count("gated"),
            "rejected": st.count("rejected"),
            "simulated": sim,
            "transported_only": st.count("transported"),
            "errors": st.count("error"),
            "successes": succ,
            "failures": st.count("failure"),
            "success_rate": succ / n if n else 0.0,
            "success_rate_simulated": succ / sim if sim else 0.0,
            "failure_reasons": dict(sorted(reasons.items(), key=lambda kv: -kv[1])),
            "episode_length": {"mean": float(np.mean(lengths)), "min": int(min(lengths)), "max": int(max(lengths))}
            if lengths
            else {},
        }

    out = count(rows)
    this = count(run_rows)
    this.update(
        wall_s=wall_s,
        episodes_per_hour=this["successes"] / wall_s * 3600 if wall_s > 0 else 0.0,
        attempts_per_hour=this["attempts"] / wall_s * 3600 if wall_s > 0 else 0.0,
    )
    out.update(
        wall_s=wall_s,
        episodes_per_hour=this["episodes_per_hour"],
        attempts_per_hour=this["attempts_per_hour"],
        seed=int(seed),
        gate={**gate, "applied": bool(gate_on)},
        run=this,
    )
    sims = [r for r in rows if r["status"] in ("success", "failure") and "gate" in r]
    if sims:
        ev = {"would_reject_success": 0, "would_reject_failure": 0, "would_pass_success": 0, "would_pass_failure": 0}
        for r in sims:
            ev[f"would_{'reject' if r.get('gate_reason') else 'pass'}_{r['status']}"] += 1
        ev["simulated"] = len(sims)
        ev["note"] = (
            "the gate applied: only passed pairs were simulated"
            if gate_on
            else "measured with the gate off: every pair simulated"
        )
        out["gate_evaluation"] = ev
    return out


def _open_writers(p: Plan):
    return open_writers(
        p.spec.out,
        p.spec.formats,
        fps=p.spec.rate,
        tasks={p.task.name: p.task.description or p.task.name},
        guard=p.guard,
        commit_every=p.spec.commit_every,
    )


def generate(spec: GenerateSpec, map_fn=None, progress=None, writers=None, artifact=None) -> dict:
    """Run (or resume) a generation (module docstring); returns the statistics (``stats.json``'s
    content, with ``stats_path``, ``ledger_path``, ``rerun``). ``map_fn(fn, jobs)`` yields each
    attempt's outcome as it finishes (default: :func:`pool_map` on ``spec.workers`` processes);
    ``progress(k, n, outcome, elapsed)`` is called for each; ``writers``: the dataset writers (default
    :func:`ptcore.datasets.open_writers` on ``spec.out``).

    The dataset folder's lock (:func:`ptcore.locks.folder_lock`) is held from the plan to the last
    commit: a second run into the same folder is refused in one line naming the folder and this run."""
    with folder_lock(spec.out, command=f"pt generate ({spec.n} into {spec.out})"):
        return _generate(spec, map_fn, progress, writers, artifact)


def _generate(spec: GenerateSpec, map_fn, progress, writers, artifact) -> dict:
    p = plan(spec)
    out = Path(spec.out)
    out.mkdir(parents=True, exist_ok=True)
    work = jobs(p)
    workers = spec.workers or min(os.cpu_count() or 1, max(len(work), 1))
    map_fn = map_fn or (lambda fn, items: pool_map(fn, items, workers))
    writers = writers if writers is not None else _open_writers(p)
    attempts = p.ledger["attempts"]
    run_rows = []  # this invocation's attempts (the kept ones count in the dataset's numbers)
    rrd = None if spec.rerun == "" else Path(spec.rerun or out / RERUN)
    sample = RerunSample(rrd, spec.rerun_episodes, p.task.generate.scenes)
    t0 = time.perf_counter()
    done = 0
    write_s = [0.0]  # the writers' time in this process (encoding, parquet, HDF5), beside the workers' attempts
    cpu0, attempt_cpu = time.process_time(), [0.0]

    def checkpoint(final: bool = False):
        if writers is not None:
            writers.commit()
        wall = time.perf_counter() - t0
        rows = list(attempts.values())
        stats = statistics(rows, run_rows, wall, spec.seed, p.gate, spec.gate)
        stats["complete"] = final and len(run_rows) + len(p.kept) == spec.n
        r = stats["run"]
        r["writer_s"] = write_s[0]
        # CPU seconds, the measure that other jobs' load does not inflate: the attempts' (in their workers)
        # and this process's (the writers); a 2-core machine to itself makes 7200 / cpu_per_success an hour
        r["cpu_s_attempts"], r["cpu_s_main"] = attempt_cpu[0], time.process_time() - cpu0
        cpu = r["cpu_s_attempts"] + r["cpu_s_main"]
        r["cpu_s_per_success"] = cpu / r["successes"] if r["successes"] else None
        r["episodes_per_hour_2_cores_by_cpu"] = 2 * 3600 / r["cpu_s_per_success"] if r["successes"] else 0.0
        with p.guard.file(out / LEDGER) as tmp:
            tmp.write_text(json.dumps(p.ledger, indent=1))
        with p.guard.file(out / STATS) as tmp:
            tmp.write_text(json.dumps(jsonable(stats), indent=2))
        return stats

    with p.guard.file(out / LEDGER) as tmp:  # the run's entry first: a kill before the first commit still resumes
        tmp.write_text(json.dumps(p.ledger, indent=1))
    try:
        for o in map_fn(attempt, work):
            done += 1
            ep = o.pop("episode", None)
            if ep is not None and writers is not None:
                tw = time.perf_counter()
                writers.add_episode(ep)
                write_s[0] += time.perf_counter() - tw
            sample.add(o, ep)
            if ep is not None:
                ep = None  # written (the sample keeps its own slim copy): its frames go back to the system
                release_freed_heap()
            attempt_cpu[0] += float(o.get("cpu_s", 0.0))
            row = _row(o)
            attempts[str(o["index"])] = row
            run_rows.append(row)
            if progress is not None:
                progress(done, len(work), o, time.perf_counter() - t0)
            if done % spec.commit_every == 0:
                checkpoint()
    finally:
        try:
            stats = checkpoint(final=True)
        finally:
            if writers is not None:
                writers.close()
    stats["rerun"] = sample.save()
    stats.update(
        stats_path=str(out / STATS), ledger_path=str(out / LEDGER), todo=len(work), kept=len(p.kept), workers=workers
    )
    if artifact is not None:
        artifact(stats)
    return stats
