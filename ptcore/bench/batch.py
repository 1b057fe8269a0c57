"""``pt bench batch``: batch throughput (pairs per minute), cold and warm map cache, and Prefect's overhead.

Workload: 1 demonstration x ``--scenes`` (default 50) scene variants. The variants are cheap:
the sample scene's keypoints (extracted once, AprilTags for reshelving) moved by a random rigid
motion (yaw +-20 deg, +-5 cm) plus 2 mm noise, written as given-keypoint scene episodes; the
demonstration is rewritten with its own extracted keypoints, so every pair reads two MCAPs, fits
(or loads) the GP map, transports every label and writes the transported MCAP. No replay.

Measured, each as the median of ``--repeat`` runs (cold = an empty cache every run):
  direct    ptcore.pipeline.run_pair in a loop (no Prefect), 1 thread
  prefect   the batch flow (ThreadPoolTaskRunner, ``--workers``), server already up
  overhead  per task: (prefect with 1 worker - direct) / pairs, warm cache; and a no-op task
            mapped max(--scenes, 100) times (Prefect's own cost per task, best of >= 5 runs)
The temporary Prefect server's start-up is timed once, separately.

``--pairs N`` measures how a batch scales instead: 1 demonstration x N scene variants made from
the task's sample scenes (variant k: sample scene k mod 5 under a new name, its extracted
keypoints moved by 1 mm noise, so every pair fits its own map and, with ``--replay``, replays in
the sample scene's simulator setup). For transport only and (``--replay``) transport + replay,
on the default runner and (``--dask``) a Dask LocalCluster: pairs/min with a cold cache (empty)
and warm (the same batch again), the peak resident memory of the whole process tree (this
process, the temporary Prefect server, the worker processes; sampled every 0.2 s) and the disk
per pair (outputs + cache). One run each, each starting its worker processes (as a command
does); no Rerun recording.
"""

from __future__ import annotations

import json
import os
import shutil
import statistics
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import psutil
from scipy.spatial.transform import Rotation

from ptcore.bench._common import machine_info, print_machine

NAME = "batch"
HELP = "batch throughput: pairs per minute for 1 demo x 50 scenes, cold/warm cache, Prefect overhead per task"


def add_arguments(p):
    p.add_argument("--task", default="reshelving", help="sample task whose demonstration and scene_0 seed the workload")
    p.add_argument("--data", type=Path, default=None, help="sample dataset folder (default: the repo's data/)")
    p.add_argument("--scenes", type=int, default=50, help="scene variants (default 50)")
    p.add_argument("--workers", type=int, default=None, help="Prefect thread-pool size (default: CPU count)")
    p.add_argument("--repeat", type=int, default=3, help="runs per measurement (median reported)")
    p.add_argument(
        "--dask", action="store_true", help="also time the Dask runner (LocalCluster of --workers processes)"
    )
    p.add_argument(
        "--pairs",
        type=int,
        default=None,
        help="scaling run: N pairs (1 demo x N variants of the sample scenes): pairs/min cold and warm, "
        "peak memory, disk per pair",
    )
    p.add_argument("--replay", action="store_true", help="with --pairs: also transport + replay")
    p.add_argument(
        "--runners",
        nargs="+",
        default=["default"],
        choices=("default", "threads", "dask"),
        help="with --pairs: the task runners to time (default: default; --dask adds dask)",
    )
    p.add_argument("--json", type=Path, default=None, help="write the results as JSON")


def make_workload(folder: Path, task: str, data: Path, n: int, seed: int = 0) -> tuple[Path, list[Path]]:
    """Write ``folder/demonstration.mcap`` and ``folder/scene_<k>.mcap`` (given keypoints)."""
    import ptcore.pipeline.runner  # noqa: F401
    from ptcore import pipeline
    from ptcore.episodes import Episode, write_episode
    from ptcore.types import Keypoints

    d = pipeline.ingest(data / task / "demonstration.mcap")
    s = pipeline.ingest(data / task / "scene_0.mcap")
    src, tgt = pipeline.pair_keypoints(d.keypoints, s.keypoints, d.method)
    demo = d.episode
    demo.keypoints = [Keypoints(ids=src.ids, points=src.points, source="given")]
    demo.cameras, demo.point_clouds = [], []
    demo.metadata.pop("velocities_computed", None)
    folder.mkdir(parents=True, exist_ok=True)
    demo_path = write_episode(folder / "demonstration.mcap", demo, overwrite=True)
    rng = np.random.default_rng(seed)
    centre = tgt.points.mean(0)
    scenes = []
    for k in range(n):
        R = Rotation.from_euler("z", rng.uniform(-20, 20), degrees=True)
        pts = R.apply(tgt.points - centre) + centre + rng.uniform(-0.05, 0.05, 3) * [1, 1, 0.2]
        pts = pts + rng.normal(0.0, 0.002, pts.shape)
        ep = Episode(
            role="scene",
            task=demo.task,
            metadata={"variant": k},
            keypoints=[Keypoints(ids=tgt.ids, points=pts, source="given")],
        )
        scenes.append(write_episode(folder / f"scene_{k:03d}.mcap", ep, overwrite=True))
    return demo_path, scenes


def _direct(demo, scenes, out: Path, cache: Path) -> float:
    import ptcore.pipeline.runner  # noqa: F401
    from ptcore import pipeline

    pipeline.runner._INGEST_MEMO.clear()
    t0 = time.perf_counter()
    for sc in scenes:
        pipeline.run_pair(demo, sc, pipeline.output_path(out, demo, sc), {"keypoints": "given"}, str(cache))
    return time.perf_counter() - t0


def _prefect(batch, demo, out: Path, cache: Path, workers, runner="default") -> float:
    import ptcore.pipeline.runner  # noqa: F401
    from ptcore import pipeline

    pipeline.runner._INGEST_MEMO.clear()
    t0 = time.perf_counter()
    res = batch(
        [str(demo)],
        None,
        str(out),
        {"keypoints": "given"},
        str(cache),
        None,
        runner,
        None,
        workers,
        progress=False,
        resume=False,
    )
    dt = time.perf_counter() - t0
    if res["failed"]:
        raise ValueError(f"bench batch: {len(res['failed'])} pair(s) failed, e.g. {res['rows'][0].get('error')}")
    return dt


def _median(fn, repeat: int) -> tuple[float, list[float]]:
    times = [fn() for _ in range(repeat)]
    return statistics.median(times), times


def run(args) -> int:
    from ptcore.orchestrators import orchestrator

    orch = orchestrator()
    from ptcore.examples import sample_data_dir

    data = args.data or sample_data_dir()
    if args.pairs is not None:
        return run_scaling(args, orch, data)
    workers = args.workers or os.cpu_count() or 1
    n = args.scenes
    root = Path(tempfile.mkdtemp(prefix="pt-bench-batch-"))
    try:
        demo, scenes = make_workload(root / "data", args.task, data, n)
        results: dict = {"pairs": n, "task": args.task, "workers": workers, "machine": machine_info()}

        def fresh(tag):
            d = root / tag
            shutil.rmtree(d, ignore_errors=True)
            return d

        # --- ptcore directly
        cold, cold_all = _median(lambda: _direct(demo, scenes, root / "out-direct", fresh("cache-direct")), args.repeat)
        warm, warm_all = _median(lambda: _direct(demo, scenes, root / "out-direct", root / "cache-direct"), args.repeat)
        results["direct"] = {"cold_s": cold, "warm_s": warm, "cold_runs": cold_all, "warm_runs": warm_all}

        # --- Prefect: server start-up, then the batch flow
        t0 = time.perf_counter()
        batch, noop_flow = orch.batch, orch.noop

        noop_flow(1)  # starts the temporary server when PREFECT_API_URL is unset
        results["prefect_startup_s"] = time.perf_counter() - t0
        _prefect(batch, demo, root / "out-warmup", fresh("cache-warmup"), workers)  # first-call costs, untimed
        noop_flow(n)
        cold, cold_all = _median(
            lambda: _prefect(batch, demo, root / "out-pf", fresh("cache-pf"), workers), args.repeat
        )
        warm, warm_all = _median(
            lambda: _prefect(batch, demo, root / "out-pf", root / "cache-pf", workers), args.repeat
        )
        results["prefect"] = {"cold_s": cold, "warm_s": warm, "cold_runs": cold_all, "warm_runs": warm_all}
        one, one_all = _median(lambda: _prefect(batch, demo, root / "out-pf1", root / "cache-direct", 1), args.repeat)
        results["prefect_1_worker_warm_s"] = one
        # a no-op task: Prefect's bare cost per task; best of max(repeat, 5) runs, since a flow
        # run's fixed cost on the local server varies by seconds on a loaded machine
        m = max(n, 100)
        noop_s = min(_timed(noop_flow, m) for _ in range(max(args.repeat, 5)))
        empty_s = min(_timed(noop_flow, 0) for _ in range(max(args.repeat, 5)))
        results["overhead_per_task_s"] = (one - results["direct"]["warm_s"]) / n
        results["noop_task_s"] = (noop_s - empty_s) / m
        if args.dask:
            cold, _ = _median(
                lambda: _prefect(batch, demo, root / "out-dask", fresh("cache-dask"), workers, "dask"), args.repeat
            )
            warm, _ = _median(
                lambda: _prefect(batch, demo, root / "out-dask", root / "cache-dask", workers, "dask"), args.repeat
            )
            results["dask"] = {"cold_s": cold, "warm_s": warm}
    finally:
        shutil.rmtree(root, ignore_errors=True)

    print_machine()
    print(
        f"pt bench batch: 1 {args.task} demonstration x {n} scene variants (given keypoints, GP map, no replay); "
        f"median of {args.repeat}"
    )
    print(f"  {'':34s} {'cold cache':>18s} {'warm cache':>18s}")

    def line(label, r):
        print(
            f"  {label:34s} {r['cold_s']:7.2f} s {60 * n / r['cold_s']:6.0f}/min {r['warm_s']:7.2f} s "
            f"{60 * n / r['warm_s']:6.0f}/min"
        )

    line("ptcore directly (1 thread)", results["direct"])
    line(f"Prefect batch ({workers} threads)", results["prefect"])
    if "dask" in results:
        line(f"Prefect batch (Dask, {workers} processes)", results["dask"])
    print(
        f"  Prefect overhead per task: {1e3 * results['overhead_per_task_s']:.1f} ms (1 worker vs direct, warm); "
        f"no-op task {1e3 * results['noop_task_s']:.1f} ms (best run); temporary server start "
        f"{results['prefect_startup_s']:.1f} s"
    )
    if args.json:
        from ptcore.io import atomic_write_text

        atomic_write_text(args.json, json.dumps(results, indent=2))
        print(f"  json: {args.json}")
    return 0


def _timed(fn, *a) -> float:
    t0 = time.perf_counter()
    fn(*a)
    return time.perf_counter() - t0


# ----------------------------------------------------------------------------- --pairs: how a batch scales


def make_scaling_workload(
    folder: Path, task: str, data: Path, n: int, seed: int = 0, noise: float = 0.001, n_samples: int = 5
) -> tuple[Path, list[Path]]:
    """``folder/demonstration.mcap`` (its extracted keypoints, given) and ``n`` scene variants: variant
    k is sample scene ``k mod n_samples`` (its ``scene_params`` and ``ground_truth``, no sensor data)
    with the extracted keypoints moved by ``noise`` m (normal): a map and a replay of its own."""
    from ptcore import pipeline
    from ptcore.episodes import Episode, write_episode
    from ptcore.types import Keypoints

    d = pipeline.ingest(data / task / "demonstration.mcap")
    samples = sorted((data / task).glob("scene_*.mcap"))[:n_samples]
    if not samples:
        raise FileNotFoundError(f"{data / task}: no sample scene_*.mcap to make variants of")
    targets, src = [], None
    for path in samples:
        s = pipeline.ingest(path)
        a, b = pipeline.pair_keypoints(d.keypoints, s.keypoints, d.method)
        if src is not None and list(a.ids) != list(src.ids):
            raise ValueError(f"{path}: pairs with other demonstration keypoints than {samples[0].name}")
        src = a
        meta = {k: s.episode.metadata[k] for k in ("scene_params", "ground_truth") if k in s.episode.metadata}
        targets.append((b, meta))
    demo = d.episode
    demo.keypoints = [Keypoints(ids=src.ids, points=src.points, source="given")]
    demo.cameras, demo.point_clouds = [], []
    demo.metadata.pop("velocities_computed", None)
    folder.mkdir(parents=True, exist_ok=True)
    demo_path = write_episode(folder / "demonstration.mcap", demo, overwrite=True)
    rng = np.random.default_rng(seed)
    scenes = []
    for k in range(n):
        tgt, meta = targets[k % len(targets)]
        pts = np.asarray(tgt.points) + rng.normal(0.0, noise, np.shape(tgt.points))
        ep = Episode(
            role="scene",
            task=demo.task,
            metadata=dict(meta, variant=k),
            keypoints=[Keypoints(ids=tgt.ids, points=pts, source="given")],
        )
        scenes.append(write_episode(folder / f"scene_{k:04d}.mcap", ep, overwrite=True))
    return demo_path, scenes


class PeakMemory:
    """Peak resident memory (bytes) of this process and all its descendants, sampled every ``period`` s,
    and the CPU seconds each kind of process used meanwhile (``cpu``: ``workers``, the worker processes
    the pairs run in; ``flow``, this process; ``other``, the temporary Prefect server and the rest): how
    busy the workers kept the cores, and what the flow's own process took from them."""

    def __init__(self, period: float = 0.2):
        self.period, self.peak = period, 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._sample, daemon=True)
        self._cpu_first: dict[int, float] = {}
        self._cpu_last: dict[int, tuple[str, float]] = {}
        self._queued_first: dict[int, float] = {}
        self._queued_last: dict[int, float] = {}

    @staticmethod
    def _kind(p, me) -> str:
        if p.pid == me.pid:
            return "flow"
        try:
            return "workers" if "multiprocessing" in " ".join(p.cmdline()) else "other"
        except (psutil.NoSuchProcess, psutil.AccessDenied):
            return "other"

    def _tree_rss(self) -> int:
        me = psutil.Process()
        total = 0
        for p in [me, *me.children(recursive=True)]:
            try:
                total += p.memory_info().rss
                t = p.cpu_times()
                cpu = t.user + t.system
            except (psutil.NoSuchProcess, psutil.AccessDenied):
                continue
            queued = _run_queue_seconds(p.pid)
            if p.pid not in self._cpu_last:  # seen first: what it used before this run does not count
                self._cpu_first[p.pid] = cpu if self._thread.ident is None else 0.0
                self._queued_first[p.pid] = queued if self._thread.ident is None else 0.0
                self._cpu_last[p.pid] = (self._kind(p, me), cpu)
            self._cpu_last[p.pid] = (self._cpu_last[p.pid][0], cpu)
            self._queued_last[p.pid] = queued
        return total

    @property
    def cpu(self) -> dict[str, float]:
        """CPU seconds by kind of process since entering (a process that ended loses its last period)."""
        out = {"workers": 0.0, "flow": 0.0, "other": 0.0}
        for pid, (kind, cpu) in self._cpu_last.items():
            out[kind] += cpu - self._cpu_first.get(pid, 0.0)
        return out

    @property
    def run_queue(self) -> dict[str, float]:
        """Seconds each kind of process was ready to run but waited for a core (other processes had it;
        Linux's ``/proc/PID/schedstat``; 0 where it is not available)."""
        out = {"workers": 0.0, "flow": 0.0, "other": 0.0}
        for pid, (kind, _) in self._cpu_last.items():
            out[kind] += self._queued_last.get(pid, 0.0) - self._queued_first.get(pid, 0.0)
        return out

    def _sample(self):
        while not self._stop.is_set():
            self.peak = max(self.peak, self._tree_rss())
            self._stop.wait(self.period)

    def __enter__(self):
        self.peak = self._tree_rss()
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join()
        self.peak = max(self.peak, self._tree_rss())


def _run_queue_seconds(pid: int) -> float:
    """How long process ``pid`` has waited on a run queue (ready, not running), in seconds; 0 if unknown."""
    try:
        with open(f"/proc/{pid}/schedstat") as f:
            return int(f.read().split()[1]) / 1e9
    except (OSError, ValueError, IndexError):
        return 0.0


def _disk_bytes(*folders: Path) -> int:
    return sum(f.stat().st_size for d in folders if d.exists() for f in d.rglob("*") if f.is_file())


def _load() -> list[float]:
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except OSError:  # pragma: no cover
        return []


def run_scaling(args, orch, data: Path) -> int:
    n = args.pairs
    if n < 1:
        raise ValueError(f"--pairs: {n} is not a positive number of pairs")
    workers = args.workers or os.cpu_count() or 1
    root = Path(tempfile.mkdtemp(prefix="pt-bench-scaling-"))
    modes = ["transport"] + (["transport + replay"] if args.replay else [])
    runners = list(dict.fromkeys(list(args.runners) + (["dask"] if args.dask else [])))
    results: dict = {"pairs": n, "task": args.task, "workers": workers, "machine": machine_info(), "runs": []}
    try:
        t0 = time.perf_counter()
        demo, _ = make_scaling_workload(root / "data", args.task, data, n)
        results["workload_s"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        orch.noop(1)  # starts the temporary server when PREFECT_API_URL is unset
        results["prefect_startup_s"] = time.perf_counter() - t0
        for mode in modes:
            config = {"keypoints": "given", "replay": mode != "transport"}
            for runner in runners:
                cache, out = (
                    root / f"cache-{runner}-{len(results['runs'])}",
                    root / f"out-{runner}-{len(results['runs'])}",
                )
                entry = {"mode": mode, "runner": runner, "load_before": _load()}
                for phase in ("cold", "warm"):
                    if hasattr(orch, "shutdown_workers"):
                        orch.shutdown_workers()  # every run starts its worker processes, as a command does
                    with PeakMemory() as mem:
                        t0 = time.perf_counter()
                        res = orch.batch(
                            [str(demo)],
                            None,
                            str(out),
                            config,
                            str(cache),
                            None,
                            runner,
                            None,
                            workers,
                            progress=False,
                            resume=False,
                        )
                        dt = time.perf_counter() - t0
                    if res["failed"]:
                        first = next(r for r in res["rows"] if r.get("status") != "ok")
                        raise ValueError(f"bench batch: {len(res['failed'])} pair(s) failed, e.g. {first.get('error')}")
                    entry[f"{phase}_s"], entry[f"{phase}_peak_rss_bytes"] = dt, mem.peak
                    entry[f"{phase}_cpu_s"] = mem.cpu
                    entry[f"{phase}_run_queue_s"] = mem.run_queue
                    if hasattr(orch, "worker_times"):
                        entry[f"{phase}_pool"] = orch.worker_times()
                    if phase == "cold":
                        entry["replay_success_fraction"] = (
                            float(np.mean([bool(r.get("replay_success")) for r in res["rows"]]))
                            if config["replay"]
                            else None
                        )
                entry["disk_per_pair_bytes"] = {"outputs": _disk_bytes(out) / n, "cache": _disk_bytes(cache) / n}
                entry["load_after"] = _load()
                results["runs"].append(entry)
                shutil.rmtree(out, ignore_errors=True)
                shutil.rmtree(cache, ignore_errors=True)
    finally:
        shutil.rmtree(root, ignore_errors=True)
    _print_scaling(results, args.task, n, workers)
    if args.json:
        from ptcore.io import atomic_write_text

        atomic_write_text(args.json, json.dumps(results, indent=2))
        print(f"  json: {args.json}")
    return 0


def _print_scaling(results: dict, task: str, n: int, workers: int) -> None:
    """The table of :func:`run_scaling`: rates, memory and disk per run, then each run's CPU by process."""
    print_machine()
    print(
        f"pt bench batch --pairs {n}: 1 {task} demonstration x {n} variants of the sample scenes "
        f"(given keypoints, GP map); {workers} workers; one run each; load average before/after each row"
    )
    print(f"  {'workload':20s} {'runner':8s} {'cold':>18s} {'warm':>18s} {'peak RSS':>9s} {'disk/pair':>16s}  load")
    for e in results["runs"]:
        disk = e["disk_per_pair_bytes"]
        print(
            f"  {e['mode']:20s} {e['runner']:8s} {e['cold_s']:7.1f} s {60 * n / e['cold_s']:6.0f}/min "
            f"{e['warm_s']:7.1f} s {60 * n / e['warm_s']:6.0f}/min "
            f"{max(e['cold_peak_rss_bytes'], e['warm_peak_rss_bytes']) / 2**30:7.2f} GB "
            f"{disk['outputs'] / 1e3:6.0f}+{disk['cache'] / 1e3:5.0f} kB  "
            f"{'/'.join(f'{x:.1f}' for x in e['load_before'][:1] + e['load_after'][:1])}"
            + (
                f"  replay success {e['replay_success_fraction']:.0%}"
                if e.get("replay_success_fraction") is not None
                else ""
            )
        )
    for e in results["runs"]:
        for phase in ("cold", "warm"):
            _print_cpu(e, phase, n, workers)
    print(
        f"  (disk/pair: transported MCAP + map/replay cache; workload written in {results['workload_s']:.1f} s, "
        f"temporary Prefect server start {results['prefect_startup_s']:.1f} s, not counted)"
    )


def _print_cpu(e: dict, phase: str, n: int, workers: int) -> None:
    """One run's CPU by process, and where the workers' time that was not CPU went: on the run queue (the
    machine's other processes had the core), waiting for their next pair (the runner's serial section
    between pairs, from the pool's own clock), and the rest (blocked in I/O, the workers' start)."""
    cpu, wall = e[f"{phase}_cpu_s"], e[f"{phase}_s"]
    queued = e.get(f"{phase}_run_queue_s", {}).get("workers", 0.0)
    idle = wall * workers - cpu["workers"]
    print(
        f"  CPU {e['mode']}, {e['runner']}, {phase}: workers {cpu['workers']:.1f} s "
        f"({cpu['workers'] / (wall * workers):.0%} of {workers} x wall; idle {idle:.1f} "
        f"worker s = {1e3 * idle / n:.0f} ms a pair), flow process "
        f"{cpu['flow']:.1f} s, server and other {cpu['other']:.1f} s; workers' CPU a pair "
        f"{1e3 * cpu['workers'] / n:.0f} ms"
    )
    pool = e.get(f"{phase}_pool")
    if pool and pool.get("calls"):
        between = pool["between_s"]
        rest = idle - queued - between
        print(
            f"    workers' idle a pair: {1e3 * queued / n:.0f} ms on the run queue (other processes had the core), "
            f"{1e3 * between / n:.1f} ms waiting for their next pair ({pool['calls']} calls), "
            f"{1e3 * rest / n:.0f} ms the rest (I/O, start-up)"
        )
