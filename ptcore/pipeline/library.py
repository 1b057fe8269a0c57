"""A library of demonstrations of one task for one scene: rank the sources, then go on with the best or a fusion.

    rank(demos, scene, config, cache)        -> Candidates     pair every source with the scene, fit the
                                                               pre-screen's top k (the fit stage: cached),
                                                               :func:`ptcore.library.rank_sources`
    select_pairs(pairs, config, cache)       -> pairs kept     ``pt batch --select best``: per scene, the
                                                               pair of its rank-1 demonstration
    generalize_library(demos, scene, ...)    -> LibraryResult  ``select="best"``: :func:`ptcore.pipeline.run`
                                                               on the rank-1 source, exactly as for one
                                                               demonstration; ``select="fuse"``: the k best
                                                               transported, one fused policy
                                                               (:func:`ptcore.library.fuse`) refitted and replayed

The metrics row gets ``library`` (the ranking: :meth:`ptcore.library.Ranking.to_json`),
``library_ranking`` (one line per candidate, also in the Rerun metrics view), ``select``,
``selected`` and, with fusion, ``fusion`` (:meth:`ptcore.library.Fusion.to_json` plus the fused
sources, their map cache keys and ``output``). With fusion the output file holds the fused episode
(:func:`fused_episode`: the fused labels on the phase grid with their std and velocity variance)
and the replay is the fused policy's, cached under a content key of the fused sources' transported
labels, their maps' keys and the fusion's and replay's options (:func:`fused_replay_key`).
"""

from __future__ import annotations

import contextvars
import functools
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ptcore import tasks
from ptcore.episodes import Episode, write_episode
from ptcore.io import jsonable
from ptcore.library import Fusion, Ranking, fuse, rank_sources
from ptcore.pipeline import stages
from ptcore.pipeline.cache import content_key
from ptcore.pipeline.config import PipelineConfig
from ptcore.pipeline.keypoints import episode_name
from ptcore.pipeline.runner import Hooks, OnePair, PairResult, PairSpec, _Chain, ingest_cached, run
from ptcore.pipeline.stages import Fitted, Ingested, Paired

__all__ = [
    "SELECT",
    "Candidates",
    "LibraryResult",
    "rank",
    "generalize_library",
    "select_pairs",
    "episode_labels",
    "fuse_episodes",
    "fused_episode",
    "fused_replay_key",
]

SELECT = ("best", "fuse")
EXTRA_LABELS = ("orientations", "stiffness", "damping", "gripper")


@dataclass
class Candidates:
    """The sources paired with the scene (``paired[i]`` for ``demos[i]``), the maps fitted for the
    ranking by source index, and the :class:`ptcore.library.Ranking`."""

    demos: list[Ingested]
    scene: Ingested
    paired: list[Paired]
    fitted: dict[int, Fitted]
    ranking: Ranking


@dataclass
class LibraryResult:
    """:class:`ptcore.pipeline.PairResult` of the chosen source (its metrics carry the ranking), the
    ranking and, with ``select="fuse"``, the :class:`ptcore.library.Fusion` that was replayed."""

    pair: PairResult
    ranking: Ranking
    fusion: Fusion | None = None

    @property
    def metrics(self) -> dict:
        return self.pair.metrics


def episode_labels(episode: Episode) -> dict:
    """The labels of a demonstration (or transported) episode as :meth:`ptcore.policy.GPPolicy.fit` takes them."""
    for name in ("positions", "velocities", "stamps"):
        if getattr(episode, name) is None:
            raise ValueError(f"{episode_name(episode)}: demonstration has no {name} (/ee/pose)")
    out = {n: getattr(episode, n) for n in ("positions", "velocities", "stamps", *EXTRA_LABELS)}
    if episode.velocity_var is not None:
        out["velocity_var"] = episode.velocity_var
    return out


def fuse_episodes(episodes: list[Episode], policy_options: dict | None = None, fit_policy: bool = True) -> Fusion:
    """Fuse transported episodes (best first; each with ``position_std`` and ``velocity_var``) into one
    :class:`ptcore.library.Fusion` whose ``policy`` is a GPPolicy (``policy_options``) on their union
    (None with ``fit_policy=False``)."""
    sets, extra = [], []
    for ep in episodes:
        lab = episode_labels(ep)
        sets.append(
            {
                "positions": lab["positions"],
                "position_std": ep.position_std,
                "velocities": lab["velocities"],
                "velocity_var": ep.velocity_var,
                "stamps": lab["stamps"],
            }
        )
        extra.append({n: lab.get(n) for n in EXTRA_LABELS})
    return fuse(sets, extra_labels=extra, policy_options=policy_options, fit_policy=fit_policy)


def fused_episode(
    fusion: Fusion, episodes: list[Episode], scene: Episode | None = None, info: dict | None = None
) -> Episode:
    """The fused labels as a transported demonstration :class:`Episode` (what ``-o`` holds with fusion).

    On the fusion's phase grid, stamped over the sources' mean duration: positions, position_std
    (the product of Gaussians' std) and velocities, velocity_var (fused likewise, plus the sources'
    spread); orientations the precision-weighted mean of the sign-aligned quaternions; stiffness and
    damping the weighted mean matrices; the gripper the best source's. ``episodes``: the fused
    transported episodes, best first; keypoints: the scene's (the sources' differ); metadata: the
    scene's ``scene_params``/``ground_truth``/``tag_size`` and ``fusion`` (``info``)."""
    a0 = fusion.aligned
    w = fusion.weights[:, :, None]  # (k, P, 1)
    duration = fusion.duration or 1.0
    stamps = float(episodes[0].stamps[0]) + fusion.phases * duration
    labels = {}
    if all("orientations" in a for a in a0):
        Q = np.stack([a["orientations"] for a in a0])
        Q = Q * np.sign(np.einsum("kpi,pi->kp", Q, Q[0]) + 1e-12)[..., None]
        q = (w * Q).sum(0)
        labels["orientations"] = q / np.linalg.norm(q, axis=1, keepdims=True)
    for name in ("stiffness", "damping"):
        if all(name in a for a in a0):
            labels[name] = (w[..., None] * np.stack([a[name] for a in a0])).sum(0)
    if "gripper" in a0[0]:
        labels["gripper"] = a0[0]["gripper"]
    meta = {}
    if scene is not None:
        meta.update({k: scene.metadata[k] for k in ("scene_params", "ground_truth", "tag_size") if k in scene.metadata})
    meta["fusion"] = jsonable(info or {})
    kps = [episodes[0].keypoints[-1]] if episodes[0].keypoints else []
    return Episode(
        path=None,
        role="demonstration",
        task=episodes[0].task,
        metadata=meta,
        stamps=stamps,
        positions=fusion.positions,
        velocities=fusion.velocities,
        position_std=fusion.position_std,
        velocity_var=fusion.velocity_var,
        keypoints=kps,
        **labels,
    )


FUSION_OPTIONS = {"align": "time", "n_phases": None}  # what fuse_episodes passes to ptcore.library.fuse


def fused_replay_key(
    episodes: list[Episode], map_keys: list[str], scene: str, scene_params, config: PipelineConfig
) -> str:
    """Content key of a fused replay: every fused source's transported labels (best first) and its map's
    cache key, the fusion's options, the scene and the policy/replay options (as a pair's replay key)."""
    fields = (
        "stamps",
        "positions",
        "orientations",
        "velocities",
        "stiffness",
        "damping",
        "gripper",
        "position_std",
        "velocity_var",
    )
    arrays = {f"{r}.{f}": getattr(ep, f) for r, ep in enumerate(episodes) for f in fields}
    params = {
        "task": scene,
        "scene_params": scene_params,
        "policy": config.policy_options,
        "replay": config.replay_options,
        "seed": int(config.seed),
        "maps": list(map_keys),
        "fusion": FUSION_OPTIONS,
    }
    return content_key("fused-replay", arrays, params)


def _check_demo(d: Ingested) -> None:
    if d.episode.role != "demonstration" or d.episode.positions is None:
        raise ValueError(f"{d.name}: not a demonstration (needs /ee/pose labels)")


def _in_executor(executor, fn, *args):
    """``fn(*args)`` run by ``executor`` (a worker process), waited for here."""
    return executor.submit(fn, *args).result()


class _ContextThreads(ThreadPoolExecutor):
    """Threads that run each call in a copy of the submitter's context (an orchestrator's run context,
    e.g. Prefect's flow run, reaches the stage calls made in them)."""

    def submit(self, fn, /, *args, **kwargs):
        return super().submit(contextvars.copy_context().run, fn, *args, **kwargs)


def rank(
    demos: list[Ingested],
    scene: Ingested,
    config: PipelineConfig,
    cache=None,
    use_cache: bool = True,
    top_k: int = 3,
    task_name: str | None = None,
    hooks=None,
    executor=None,
) -> Candidates:
    """Rank the library ``demos`` for ``scene`` (all :class:`Ingested`, ``config`` already for the task).

    Every source is paired with the scene (stage pair); the ``top_k`` sources of the gamma pre-screen
    are fitted through stage fit (so through ``cache``: the replay of the chosen one reuses its map).
    ``hooks``: their ``call`` runs the pair and fit stages (e.g. as Prefect task runs).
    ``executor``: where the fit stages' work runs (``submit(fn, *args)``; e.g. the processes of
    :func:`ptcore.library.fit_pool`): every top-k fit stage is then called at once, each from a thread
    of its own (so the hooks' task runs overlap), and waits for its fit in the executor. A cache
    that is not a local folder is per process: with it the fits run in this process's threads.
    """
    if not demos:
        raise ValueError("library: no demonstrations")
    for d in demos:
        _check_demo(d)
    h = hooks if isinstance(hooks, _Chain) else _Chain(hooks or [])
    paired = [h.call("pair", stages.pair, d, scene, config) for d in demos]
    fitted: dict[int, Fitted] = {}
    fit_stage = stages.fit
    if executor is not None and (cache is None or cache.is_local):
        fit_stage = functools.partial(_in_executor, executor, stages.fit)

    def fit(i, _source, _target):
        fitted[i] = h.call("fit", fit_stage, paired[i], config, cache, use_cache, task_name)
        return fitted[i].map

    sources = [
        {
            "keypoints": p.source.points,
            "target": p.target.points,
            "positions": d.episode.positions,
            "velocities": d.episode.velocities,
        }
        for d, p in zip(demos, paired, strict=False)
    ]
    threads = None
    if executor is not None:
        n = len(demos) if top_k <= 0 else min(int(top_k), len(demos))
        threads = _ContextThreads(max_workers=max(n, 1), thread_name_prefix="pt-rank")
    try:
        ranking = rank_sources(
            sources,
            paired[0].target.points,
            top_k=top_k,
            method=config.map_config()["method"],
            names=[d.name for d in demos],
            seed=int(config.seed),
            fit=fit,
            executor=threads,
        )
    finally:
        if threads is not None:
            threads.shutdown(wait=True)
    return Candidates(list(demos), scene, paired, fitted, ranking)


def ranking_lines(ranking: Ranking) -> str:
    """One line per candidate: ``rank. name: reason``."""
    return "\n".join(f"{c.rank}. {c.name}: {c.reason}" for c in ranking.candidates)


class _LibraryRow(Hooks):
    """Puts the ranking into the metrics row before the other hooks (the Rerun metrics view) see it;
    with ``candidates``, hands ``others`` the stage ``library`` (the ranking and its transports) first."""

    wraps_stages = False

    def __init__(self, extra: dict, candidates: Candidates | None = None, others=()):
        self.extra, self.candidates, self.others = extra, candidates, list(others)

    def done(self, stage, value, **context):
        if stage == "metrics":
            if self.candidates is not None:
                r = self.candidates.ranking
                for h in self.others:
                    h.done("library", r, fusion=None, transports=r.transports, demos=self.candidates.demos)
            value.update(self.extra)


def _ingest_all(demos, scene, config: PipelineConfig, h):
    def read(x):
        if isinstance(x, Ingested):
            return x.episode
        return h.call("ingest", stages.ingest, x, config)

    d_eps = [read(x) for x in demos]
    s_ep = read(scene)
    known = [ep.task for ep in d_eps if ep.task not in ("", tasks.UNKNOWN)]
    if config.task is None:
        for ep in d_eps:
            if ep.task not in ("", tasks.UNKNOWN) and known and ep.task != known[0]:
                raise ValueError(
                    f"{episode_name(ep)}: task {ep.task!r}, the library's first demonstration's "
                    f"is {known[0]!r} (a library holds one task; or give --task)"
                )
        if known and s_ep.task not in ("", tasks.UNKNOWN) and s_ep.task != known[0]:
            raise ValueError(
                f"{episode_name(s_ep)}: a {s_ep.task!r} scene, the library's demonstrations are "
                f"{known[0]!r} (or give --task)"
            )
    task = tasks.resolve(config.task, known[0] if known else s_ep.task)
    config = config.for_task(task)
    ds = [
        x if isinstance(x, Ingested) else h.call("keypoints", stages.keypoints, ep, config, task)
        for x, ep in zip(demos, d_eps, strict=False)
    ]
    s = scene if isinstance(scene, Ingested) else h.call("keypoints", stages.keypoints, s_ep, config, task)
    return ds, s, task, config


def generalize_library(
    demos,
    scene,
    output=None,
    config: PipelineConfig | dict | None = None,
    cache=None,
    select: str = "best",
    top_k: int = 3,
    fuse_k: int = 3,
    overwrite: bool = True,
    use_cache: bool = True,
    hooks=None,
    video=None,
    executor=None,
) -> LibraryResult:
    """A library of demonstrations (paths, Episodes or :class:`Ingested`) + one scene -> :class:`LibraryResult`.

    select: ``best`` (the rank-1 source through :func:`ptcore.pipeline.run`) or ``fuse`` (the
    ``fuse_k`` best fused into one policy). top_k: sources fitted in full after the pre-screen
    (at least ``fuse_k`` with fusion). ``output``, ``cache``, ``overwrite``, ``use_cache``, ``hooks``,
    ``video`` as for :func:`ptcore.pipeline.run`. ``executor``: where the ranking's fits run
    concurrently (:func:`rank`).
    """
    if select not in SELECT:
        raise ValueError(f"select: {select!r} is not one of {', '.join(SELECT)}")
    if int(top_k) < 1 or int(fuse_k) < 1:
        raise ValueError(f"top_k and fuse_k must be >= 1 (got {top_k}, {fuse_k})")
    demos = list(demos)
    if not demos:
        raise ValueError("library: no demonstrations")
    t_start = time.perf_counter()
    config = PipelineConfig.from_json(config)
    hs = [h for h in (hooks if isinstance(hooks, (list, tuple)) else [hooks]) if h is not None]
    ranking_hooks = _Chain([h for h in hs if getattr(type(h), "wraps_stages", True)])  # the orchestrator's only
    ds, s, task, config = _ingest_all(demos, scene, config, ranking_hooks)
    k_fuse = min(int(fuse_k), len(ds)) if select == "fuse" else 1
    cands = rank(
        ds,
        s,
        config,
        cache,
        use_cache,
        top_k=max(int(top_k), k_fuse),
        task_name=task.name,
        hooks=ranking_hooks,
        executor=executor,
    )
    ranking = cands.ranking
    extra = {"select": select, "selected": ranking.candidates[0].name, "library_ranking": ranking_lines(ranking)}
    best = ranking.best
    if select == "best":
        res = run(
            PairSpec(ds[best], s, output, config, cache, use_cache, overwrite, True, video),
            [_LibraryRow(extra, cands, hs), *hs],
        )
        res.metrics["library"] = ranking.to_json()
        return LibraryResult(res, ranking)
    plan = _FusionPlan(cands, k_fuse, t_start)
    res = run(
        PairSpec(ds[ranking.order[0]], s, output, config, cache, use_cache, overwrite, True, video, plan=plan),
        [_LibraryRow(extra), *hs],
    )
    res.metrics["library"] = ranking.to_json()
    return LibraryResult(res, ranking, plan.fusion)


class _FusionPlan(OnePair):
    """``select="fuse"`` through :func:`ptcore.pipeline.run`: the pair and fit stages of the ranking's
    ``k`` best sources (already run by :func:`rank`), each transported, fused into one policy
    (:func:`fuse_episodes`) whose labels the output holds (:func:`fused_episode`) and whose replay is
    cached under :func:`fused_replay_key`."""

    def __init__(self, cands: Candidates, k: int, t_start: float):
        self.cands, self.t_start = cands, t_start
        self.order = cands.ranking.order[:k]
        self.fusion = self.key = self.hit = None

    def fit(self, h, d, s, config, spec):
        i = self.order[0]
        return self.cands.paired[i], self.cands.fitted[i]

    def transport(self, h, d0, s, paired, fitted, config, spec, task):
        cands, order = self.cands, self.order
        transported = [
            h.call(
                "transport",
                stages.transport,
                cands.demos[i],
                s,
                cands.paired[i],
                cands.fitted[i],
                config,
                None,
                spec.overwrite,
            )
            for i in order
        ]
        episodes = [tr.episode for tr in transported]
        map_keys = [cands.fitted[i].cache_key for i in order]
        found = None
        if config.replay.enabled and task.simulator is not None:
            found = spec.replay_scene or stages.scene_for_replay(task, s, required=False)
        if found is not None and spec.cache is not None and spec.use_cache:
            self.key = fused_replay_key(episodes, map_keys, found[0], found[1], config)
            self.hit = spec.cache.get_json("replays", self.key)
        # a cached replay needs no fused policy: the fusion's labels alone (cheap) go to the output
        self.fusion = fuse_episodes(episodes, config.policy_options, fit_policy=self.hit is None)
        metrics = dict(transported[0].metrics)
        info = {**self.fusion.to_json(), "sources": [cands.demos[i].name for i in order], "map_keys": map_keys}
        metrics["fusion"] = info
        output = None
        if spec.output is not None:
            out_ep = fused_episode(self.fusion, episodes, s.episode, info)
            output = Path(spec.output)
            write_episode(
                output,
                out_ep,
                overwrite=spec.overwrite,
                protect=[p for p in (*(cands.demos[i].path for i in order), s.path) if p is not None],
                format=config.output_format,
                profile=config.profile,
                storage=config.output_storage,
            )
            out_ep.path = output
            metrics["output"] = info["output"] = str(output)
        return _FusedTransport(transported[0].episode, transported[0].result, metrics, output)

    def refit(self, h, episode, d, paired, fitted, sim, scene_params, config, spec):
        if self.hit is not None:
            arrays = spec.cache.get_arrays("replays", self.key) or {}
            return stages.Refit(None, self.key, (dict(self.hit, cache_hit=True), arrays))
        if self.fusion.policy is None:
            raise ValueError(
                f"{d.name}: the fused labels give no policy to replay (needs 3-D positions and velocities)"
            )
        return stages.Refit(self.fusion.policy, self.key, None)

    def finish(self, h, metrics) -> None:
        r = self.cands.ranking
        h.done("library", r, fusion=self.fusion, transports=r.transports, demos=self.cands.demos)


@dataclass
class _FusedTransport:
    """The transport stage's outcome with fusion: the best source's transported episode and result,
    the row, and the fused episode's output path."""

    episode: Episode
    result: object
    metrics: dict
    output: Path | None


def select_pairs(
    pairs,
    config: PipelineConfig | dict | None = None,
    cache=None,
    use_cache: bool = True,
    top_k: int = 3,
    executor=None,
    hooks=None,
) -> tuple[list[tuple[Path, Path]], dict[str, dict]]:
    """``pt batch --select best``: of the (demonstration, scene) ``pairs``, keep per scene the pair of
    the demonstration ranked first for it (:func:`rank`; its map is fitted through ``cache``, so the
    batch's own fit of that pair is a cache hit).

    Returns (pairs kept, in the order of the scenes' first pair; {scene path: ranking JSON}). A scene
    with one demonstration keeps it unranked; a scene whose ranking fails (a file that cannot be
    read, keypoints that do not pair) keeps all its pairs, which then fail or succeed on their own,
    and its entry is ``{"error": message}``. ``executor``, ``hooks``: as for :func:`rank`.
    """
    config = PipelineConfig.from_json(config)
    by_scene: dict[Path, list[Path]] = {}
    for d, s in pairs:
        by_scene.setdefault(Path(s), []).append(Path(d))
    kept, rankings = [], {}
    for scene, demos in by_scene.items():
        if len(demos) == 1:
            kept.append((demos[0], scene))
            continue
        try:
            ds = [ingest_cached(d, config.keypoints, task=config.task, profile=config.profile) for d in demos]
            sc = ingest_cached(scene, config.keypoints, task=config.task, profile=config.profile)
            task = tasks.resolve(config.task, ds[0].episode.task)
            cands = rank(
                ds,
                sc,
                config.for_task(task),
                cache,
                use_cache,
                top_k=top_k,
                task_name=task.name,
                hooks=hooks,
                executor=executor,
            )
        except (ValueError, FileNotFoundError) as exc:
            kept += [(d, scene) for d in demos]
            rankings[str(scene)] = {"error": " ".join(str(exc).split())}
            continue
        kept.append((demos[cands.ranking.best], scene))
        rankings[str(scene)] = cands.ranking.to_json()
    return kept, rankings
