"""The stages of one generalisation, as functions on typed values, in the order :func:`ptcore.pipeline.run` calls them:

ingest(path, config)                         -> Episode      read + validate
keypoints(episode, config, task)             -> Ingested     the episode's keypoints
pair(demo, scene, config)                    -> Paired       ordered, equal-length source / target
fit(paired, config, cache)                   -> Fitted       PolicyTransport, from the cache when possible
transport(demo, scene, paired, fitted, ...)  -> Transported  every label through phi (+ the MCAP written)
refit(episode, task, scene_params, config)   -> Refit        a GP policy on the labels (or the cached replay)
online(demo, paired, fitted, config)         -> Refit        or: the demonstration's policy pushed through the
                                                             map, re-transported online (ptcore.online)
replay(refit, task, scene_params, config)    -> Replayed     MuJoCo replay of the policy, metrics, trajectory
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

import ptcore
from ptcore.episodes import Episode, read_episode, write_episode
from ptcore.io import jsonable
from ptcore.keypoints import extract_pair
from ptcore.keypoints.apriltag import keypoint_groups
from ptcore.online import OnlinePolicy, points_in_order
from ptcore.pipeline.cache import MapCache, cache_key, content_key
from ptcore.pipeline.config import PipelineConfig
from ptcore.pipeline.keypoints import episode_name, extract_keypoints, pair_keypoints, resolve_keypoint_method
from ptcore.policy import GPPolicy
from ptcore.rotations import project_to_so3
from ptcore.sim.moving import DEFAULT_CAMERA_RATE
from ptcore.transport import UNITS_FACTOR, PolicyTransport, check_keypoint_scales
from ptcore.types import Keypoints

__all__ = [
    "Ingested",
    "Paired",
    "Fitted",
    "Transported",
    "Refit",
    "Replayed",
    "ingest",
    "keypoints",
    "pair",
    "fit",
    "transport",
    "refit",
    "online",
    "PairedOnlinePolicy",
    "replay",
    "transport_episode",
    "transport_metrics",
    "replay_metrics_row",
]

# metadata that belongs to the scene an episode was recorded in, not to the skill
_SCENE_KEYS = (
    "scene_params",
    "ground_truth",
    "velocities_computed",
    "angular_velocities_computed",
    "resampled_topics",
    "tag_size",
)


@dataclass
class Ingested:
    """An episode read, validated and reduced to its keypoints (``method`` says which extractor)."""

    path: Path | None
    episode: Episode
    keypoints: Keypoints
    method: str

    @property
    def name(self) -> str:
        return str(self.path) if self.path is not None else f"<{self.episode.role}>"


@dataclass
class Paired:
    source: Keypoints
    target: Keypoints


@dataclass
class Fitted:
    map: PolicyTransport
    cache_key: str
    cache_hit: bool
    fit_seconds: float


@dataclass
class Transported:
    episode: Episode
    result: Any  # ptcore.TransportResult
    metrics: dict


@dataclass
class Refit:
    policy: GPPolicy | None  # None when the replay came from the cache
    key: str | None
    cached: tuple[dict, dict] | None


@dataclass
class Replayed:
    metrics: dict
    trajectory: dict
    result: Any = None  # ptcore.sim.replay.ReplayResult (None when cached)


# ----------------------------------------------------------------------------- ingest, keypoints, pair, fit


def ingest(path_or_episode, config: PipelineConfig | None = None) -> Episode:
    """Read and validate an episode (through the recording profile when the config names one)."""
    if isinstance(path_or_episode, Episode):
        ep = path_or_episode
    elif config is not None and config.profile is not None:
        ep = read_episode(path_or_episode, profile=config.profile)
    else:
        ep = read_episode(path_or_episode)
    ep.validate(episode_name(ep))
    return ep


def keypoints(episode: Episode, config: PipelineConfig, task=None) -> Ingested:
    """The episode's keypoints by the configured method, the task's recipe under the user's options."""
    method, opts = resolve_keypoint_method(episode, config.keypoints.method, config.keypoints.options, task)
    if method == "dino":  # correspondences between two images: extracted per pair in pair()
        return Ingested(
            path=episode.path,
            episode=episode,
            method=method,
            keypoints=Keypoints(ids=[], points=np.zeros((0, 3)), source="dino"),
        )
    kp = extract_keypoints(episode, method, opts, task)
    name = episode_name(episode)
    if len(kp) == 0:
        raise ValueError(f"{name}: {method}: no keypoints found")
    if not np.all(np.isfinite(kp.points)):
        raise ValueError(f"{name}: {method}: NaN or inf in the keypoints")
    return Ingested(path=episode.path, episode=episode, keypoints=kp, method=method)


def pair(d: Ingested, s: Ingested, config: PipelineConfig) -> Paired:
    if d.method != s.method:
        raise ValueError(f"{s.name}: keypoints by {s.method!r} cannot pair with the demonstration's {d.method!r}")
    if d.method == "dino":
        src, tgt = extract_pair(d.episode, s.episode, "dino", dict(config.keypoint_options))
    else:
        src, tgt = pair_keypoints(d.keypoints, s.keypoints, d.method, config.keypoint_options, names=(d.name, s.name))
    return Paired(src, tgt)


def _map_key(config: PipelineConfig, task_name: str | None) -> dict:
    key = config.map_config()
    if task_name:
        key["task"] = task_name
    if config.profile is not None:
        key["profile"] = config.profile_hash()
    return key


def fit(
    paired: Paired,
    config: PipelineConfig,
    cache: MapCache | None = None,
    use_cache: bool = True,
    task_name: str | None = None,
) -> Fitted:
    """Fit (or load) the map; the cache key holds the keypoints, the map config, the task and the profile."""
    t0 = time.perf_counter()
    key_cfg = _map_key(config, task_name)  # the map config, plus what else decides the keypoints
    S, T = paired.source.points, paired.target.points
    groups = keypoint_groups(paired.source.ids) if paired.source.source == "apriltag" else None
    if groups is not None and key_cfg.get("rotation") == "auto":
        key_cfg["groups"] = groups  # which keypoints are one observation decides the rotation
    if cache is not None:
        tp, key, hit = cache.fit(S, T, key_cfg, use_cache=use_cache, groups=groups)
    else:
        mc = config.map_config()
        tp = PolicyTransport(
            method=mc["method"], scale=mc["scale"], rotation=mc["rotation"], seed=mc["seed"], **mc["options"]
        ).fit(S, T, groups=groups)
        key, hit = cache_key(S, T, key_cfg), False
    return Fitted(tp, key, bool(hit), float(time.perf_counter() - t0))


def units_note(paired: Paired, demo: Ingested, scene: Ingested) -> str | None:
    """A note when the paired keypoints' spreads differ by ``UNITS_FACTOR`` or more (a units mistake)."""
    factor = check_keypoint_scales(paired.source.points, paired.target.points, warn=False)
    if factor is None or factor < UNITS_FACTOR:
        return None
    return (
        f"{demo.name} / {scene.name}: the keypoints' spreads differ by a factor {factor:.3g}: keypoints in "
        "different units (millimetres against metres?)"
    )


# ----------------------------------------------------------------------------- transport


def transport_episode(
    tp, demo: Episode, source: Keypoints, target: Keypoints, scene: Episode | None = None, info: dict | None = None
):
    """(Episode, TransportResult): every label of ``demo`` pushed through the fitted map ``tp``.

    Same time stamps; positions, orientations, velocities (+ angular, rotated by polar(J)),
    stiffness, damping transported; gripper copied; ``position_std`` and ``velocity_var`` added;
    ``keypoints`` = [source, target] (the pair the map was fitted on). Metadata: the demonstration's
    (minus its scene), the scene's ``scene_params`` / ``ground_truth``, and ``transport`` (``info``).
    """
    name = episode_name(demo)
    if demo.positions is None or demo.stamps is None:
        raise ValueError(f"{name}: /ee/pose: the demonstration has no pose labels to transport")
    out = tp.transport(
        demo.positions,
        velocities=demo.velocities,
        orientations=demo.orientations,
        stiffness=demo.stiffness,
        damping=demo.damping,
    )
    angular = None
    if demo.angular_velocities is not None:
        Jr = project_to_so3(out.jacobian)
        angular = np.einsum("mij,mj->mi", Jr, demo.angular_velocities)
    meta = {k: v for k, v in demo.metadata.items() if k not in _SCENE_KEYS}
    if scene is not None:
        for k in ("scene_params", "ground_truth", "tag_size"):
            if k in scene.metadata:
                meta[k] = scene.metadata[k]
    meta["transport"] = jsonable(
        {
            "demonstration": str(demo.path) if demo.path else None,
            "scene": str(scene.path) if scene is not None and scene.path else None,
            "keypoint_messages": ["source", "target"],
            **(info or {}),
        }
    )
    t0 = float(demo.stamps[0]) if len(demo.stamps) else 0.0

    def kp_at(kp: Keypoints) -> Keypoints:
        return Keypoints(ids=list(kp.ids), points=kp.points, frame_id=kp.frame_id, source=kp.source, stamp=t0)

    ep = Episode(
        path=None,
        role="demonstration",
        task=demo.task,
        metadata=meta,
        stamps=demo.stamps,
        positions=out.positions,
        orientations=out.orientations,
        velocities=out.velocities,
        angular_velocities=angular,
        stiffness=out.stiffness,
        damping=out.damping,
        gripper=None if demo.gripper is None else demo.gripper.copy(),
        position_std=out.position_std,
        velocity_var=out.velocity_var,
        keypoints=[kp_at(source), kp_at(target)],
    )
    return ep, out


def transport_metrics(tp, out) -> dict:
    """Keypoint RMSE (property i), det J > 0 fraction (property ii) and the uncertainty of the transport."""
    std_norm = np.linalg.norm(out.position_std, axis=1) if len(out.position_std) else np.zeros(1)
    vv = out.velocity_var if out.velocity_var is not None else np.zeros((1, 3))
    return {
        "n_keypoints": int(len(tp.source_)),
        "n_labels": int(len(out.positions)),
        "keypoint_rmse": float(tp.keypoint_rmse),
        "det_positive_fraction": float(out.det_positive_fraction),
        "jacobian_det_min": float(np.min(out.jacobian_det)) if len(out.jacobian_det) else float("nan"),
        "position_std_mean": float(np.mean(std_norm)),
        "position_std_max": float(np.max(std_norm)),
        "velocity_var_mean": float(np.mean(np.sum(vv, axis=1))),
        "rotation": bool(getattr(tp, "rotation_used_", tp.rotation is True)),
        "rotation_reason": str(getattr(tp, "rotation_reason_", "")),
        # whether the residual folded and was made a composition of steps with det J > 0
        "map_constraint": str(getattr(tp.residual_, "constraint_", "off")) if tp.residual_ is not None else "off",
        # labels far beyond the keypoints, and how far the rotation of gamma moves them there
        "n_far_labels": int(out.n_far),
        "far_affine_shift_max": float(np.max(out.affine_shift[out.far_from_keypoints]))
        if out.n_far and out.affine_shift is not None
        else 0.0,
    }


def pair_name(demo_path, scene_path) -> str:
    """``<demo label>/<scene stem>``; the demo label is its folder for ``demonstration.mcap``."""
    d = Path(demo_path)
    label = d.parent.name if d.stem == "demonstration" and d.parent.name else d.stem
    return f"{label}/{Path(scene_path).stem}"


def transport(
    d: Ingested,
    s: Ingested,
    paired: Paired,
    fitted: Fitted,
    config: PipelineConfig,
    output=None,
    overwrite: bool = True,
) -> Transported:
    """The transported episode, its TransportResult and the summary row; writes it to ``output``
    (an MCAP file, or a rosbag2 folder with ``config.output_format="ros2"``)."""
    if d.episode.role != "demonstration" or d.episode.positions is None:
        raise ValueError(f"{d.name}: not a demonstration (needs /ee/pose labels)")
    tp, key = fitted.map, fitted.cache_key
    name = pair_name(d.path or "demo", s.path or "scene")
    info = {"cache_key": key, "keypoints": d.method, "map": config.map_config(), "ptcore_version": ptcore.__version__}
    try:
        ep, out = transport_episode(tp, d.episode, paired.source, paired.target, s.episode, info)
    except ValueError as exc:  # a label the map cannot take (NaN, a non-symmetric stiffness): name the file
        text = str(exc)
        raise ValueError(text if text.startswith(d.name) else f"{d.name}: {text}") from None
    metrics = {
        "pair": name,
        "task": d.episode.task,
        "demo": d.name,
        "scene": s.name,
        "status": "ok",
        "keypoints": d.method,
        "method": config.method,
        **transport_metrics(tp, out),
        "cache_hit": fitted.cache_hit,
        "cache_key": key[:16],
        "fit_seconds": fitted.fit_seconds,
    }
    ep.metadata["transport"].update(
        {k: metrics[k] for k in ("keypoint_rmse", "det_positive_fraction", "position_std_max")}
    )
    if output is not None:
        output = Path(output)
        write_episode(
            output,
            ep,
            overwrite=overwrite,
            protect=[p for p in (d.path, s.path) if p is not None],
            format=config.output_format,
            profile=config.profile,
            storage=config.output_storage,
        )
        ep.path = output
        metrics["output"] = str(output)
    return Transported(ep, out, metrics)


# ----------------------------------------------------------------------------- refit, replay


def _replay_key(episode: Episode, scene: str, scene_params, config: PipelineConfig) -> str:
    params = {
        "task": scene,
        "scene_params": scene_params,
        "policy": config.policy_options,
        "replay": config.replay_options,
        "seed": int(config.seed),
    }
    if not config.seed:
        del params["seed"]  # the key of a seed-0 replay is the one it always was
    return content_key(
        "replay",
        {
            f: getattr(episode, f)
            for f in (
                "stamps",
                "positions",
                "orientations",
                "velocities",
                "stiffness",
                "damping",
                "gripper",
                "velocity_var",
            )
        },
        params,
    )


def refit(
    episode: Episode, scene: str, scene_params: dict | None, config: PipelineConfig, cache: MapCache | None = None
) -> Refit:
    """A GP policy on the episode's labels (with their velocity variance), unless its replay is cached."""
    key = None
    if cache is not None:
        key = _replay_key(episode, scene, scene_params, config)
        hit = cache.get_json("replays", key)
        if hit is not None:
            return Refit(None, key, (dict(hit, cache_hit=True), cache.get_arrays("replays", key) or {}))
    return Refit(GPPolicy(**config.policy_options).fit_episode(episode), key, None)


class PairedOnlinePolicy:
    """An online policy as the replay drives it: ``observe(t, keypoints)`` with a camera's
    :class:`~ptcore.types.Keypoints` (ids) hands the policy their points in the order of the source
    keypoints its map was fitted on. A frame that lacks one of them is skipped (``n_unpaired_``);
    everything else is the wrapped policy's."""

    def __init__(self, policy, source: Keypoints):
        self.policy = policy
        self.source_ids = [str(i) for i in source.ids]
        self.n_unpaired_ = 0

    def observe(self, t, keypoints=None):
        if keypoints is None:
            return self.policy.observe(t)
        points = points_in_order(keypoints, self.source_ids)
        if points is None:
            self.n_unpaired_ += 1
            return self.policy.observe(t)
        return self.policy.observe(t, points)

    def __getattr__(self, name):
        return getattr(self.policy, name)


def online(demo: Episode, paired: Paired, fitted: Fitted, config: PipelineConfig, options: dict | None = None) -> Refit:
    """The online policy: a GP policy on the demonstration's own labels, pushed forward through the
    fitted map and re-transported as keypoints come (:class:`ptcore.online.OnlinePolicy`, paired to
    the camera's keypoints by :class:`PairedOnlinePolicy`; ``options``: its keyword arguments).
    ``blend_time`` defaults to one period of the replay's camera (``camera_rate``, 20 Hz unless
    set): each frame's map has taken over before the next frame arrives. A longer switch is
    restarted by every frame and the commanded map then trails the keypoints by about half of it
    (the OnlinePolicy's own default, 0.2 s, trails a box on a 5 cm/s conveyor by 5 mm; the
    fingers have 5 mm on each side). Nothing of it is cached (its replay depends on the stream)."""
    if demo.positions is None:
        raise ValueError(f"{episode_name(demo)}: /ee/pose: the demonstration has no pose labels for a policy")
    source_policy = GPPolicy(**config.policy_options).fit_episode(demo)
    options = dict(options or {})
    options.setdefault("blend_time", 1.0 / float(config.replay_options.get("camera_rate") or DEFAULT_CAMERA_RATE))
    policy = OnlinePolicy(source_policy, paired.source.points, fitted.map, **options)
    return Refit(PairedOnlinePolicy(policy, paired.source), None, None)


def replay_metrics_row(res) -> dict:
    """The numbers of a ReplayResult as a flat JSON row."""
    metrics = {"success": bool(res.success)}
    for k, v in res.metrics.items():
        if isinstance(v, (bool, np.bool_)):
            metrics[k] = bool(v)
        elif isinstance(v, (int, float, np.integer, np.floating)):
            metrics[k] = float(v)
    metrics["sim_seconds"] = float(res.sim_seconds)
    metrics["wall_seconds"] = float(res.wall_seconds)
    return metrics


#: the note of a pair whose scene recording has no simulated scene (a real recording): transported only
NO_SCENE_NOTE = "the scene recording has no simulated scene to replay in (no metadata 'scene_params'): transported only"


def scene_for_replay(task, s: Ingested, required: bool = True) -> tuple[str, dict] | None:
    """(simulated scene, scene_params) to replay ``task`` in the scene of ``s`` (its metadata rebuilds it).

    A recording without ``scene_params`` (a real robot's) has none: a ValueError naming the file, or
    None when not ``required`` (the pipeline then transports only, with :data:`NO_SCENE_NOTE`)."""
    scene_params = s.episode.metadata.get("scene_params")
    if not isinstance(scene_params, dict):
        if not required:
            return None
        raise ValueError(f"{s.name}: metadata has no 'scene_params' to rebuild the scene for the replay")
    return task.simulator.scene, scene_params


def replay_trajectory(res) -> dict:
    """The arrays of a replay that the summary, the cache and the Rerun view keep: the policy-rate path,
    and at the record rate (t = 0 when the policy starts) the contact force on the robot, the model's
    state and the individual contacts, with the commanded attractor and stiffness at those times."""
    f = np.asarray
    traj = {
        "t": f(res.t, float),
        "positions": f(res.positions, float),
        "orientations": f(res.orientations, float),
        "uncertainty": f(res.uncertainty, float),
        "force_t": f(res.force_t, float),
        "forces": f(res.forces, float),
        "record_t": f(res.record_t, float),
        "qpos": f(res.qpos, float),
        "contact_t": f(res.contact_t, float),
        "contact_pos": f(res.contact_pos, float),
        "contact_force": f(res.contact_force, float),
    }
    for k in ("mocap_pos", "mocap_quat", "keypoint_t", "keypoints", "map_update_t"):  # a moving scene's
        v = getattr(res, k, None)
        if v is not None and np.size(v):
            traj[k] = f(v, float)
    if getattr(res, "keypoint_ids", ()):
        traj["keypoint_ids"] = np.array([str(i) for i in res.keypoint_ids], dtype=str)
    t, rt = traj["t"], traj["record_t"]
    if len(t) and len(rt):
        tick = np.clip(np.searchsorted(t, rt, side="right") - 1, 0, len(t) - 1)  # the tick in force at each record
        traj["attractor"] = f(res.attractors, float)[tick]
        if len(res.stiffness):
            traj["stiffness"] = f(res.stiffness, float)[tick]
    return traj


def replay(
    r: Refit, scene: str, scene_params: dict | None, config: PipelineConfig, cache: MapCache | None = None, video=None
) -> Replayed:
    """Replay the refitted policy in the simulated ``scene`` (metrics, trajectory with the contact-force series)."""
    if r.cached is not None:
        return Replayed(*r.cached)
    from ptcore.sim.replay import replay as sim_replay  # MuJoCo: deferred until a replay runs

    options = dict(config.replay_options)
    if callable(getattr(r.policy, "observe", None)) and config.keypoint_options:
        # the camera's keypoints by the recipe the pair's keypoints were taken with
        options.setdefault("keypoint_options", dict(config.keypoint_options))
    res = sim_replay(r.policy, scene, scene_params, seed=int(config.seed), video=video, **options)
    metrics = replay_metrics_row(res)
    traj = replay_trajectory(res)
    if cache is not None and r.key is not None and video is None:
        cache.put_json("replays", r.key, metrics, traj)
    return Replayed(dict(metrics, cache_hit=False), traj, res)
