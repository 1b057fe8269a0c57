"""Transport, refit, replay for one (demonstration, scene) pair of episodes.

1. keypoints of both episodes: ``ptcore.keypoints.extract`` when it is available (``keypoints=
   "extract"``), else the episodes' ``/scene/keypoints``, else keypoints built from the metadata
   ``ground_truth`` (``"given"``): tag centres (+ the corners of a cube of the tag's side for
   reshelving, as in the paper), or for cleaning a grid on the surface's height function;
2. :class:`ptcore.PolicyTransport` from demonstration to scene keypoints, applied to every label
   (positions, velocities, orientations, stiffness, damping; gripper openings are kept);
3. :class:`ptcore.policy.GPPolicy` fitted on the transported labels with their velocity variance;
4. :func:`ptcore.sim.replay.replay` in the scene rebuilt from its ``scene_params``.

``transport=False`` skips 1-2: the demonstration's policy is replayed as is in the new scene.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ptcore import tasks as _tasks

from ptcore.types import Keypoints

# Transport settings per task (the authors' kernels: RBF ~0.1 m for the tag tasks).
# per-task defaults (map and policy options) live in ptcore/tasks.py, shared with ptcore.pipeline
CUBE_SIDE = {"reshelving": None, "dressing": None, "cleaning": False}  # None: the tag's own side; False: centre only


@dataclass
class PairResult:
    """ReplayResult plus what the transport did: keypoint_rmse, det_positive_fraction,
    the transported label positions (M, 3) and the policy."""

    replay: object
    keypoint_rmse: float | None
    det_positive_fraction: float | None
    labels: dict
    policy: object
    keypoint_source: str

    def to_json(self) -> dict:
        out = self.replay.to_json()
        out["transport"] = self.keypoint_rmse is not None
        if self.keypoint_rmse is not None:
            out["keypoint_rmse"] = self.keypoint_rmse
            out["det_positive_fraction"] = self.det_positive_fraction
        out["keypoints"] = self.keypoint_source
        out["sim_seconds"] = self.replay.sim_seconds
        out["wall_seconds"] = self.replay.wall_seconds
        return out


def given_keypoints(episode, task: str | None = None) -> Keypoints:
    """Keypoints from an episode's metadata ``ground_truth`` (in base)."""
    task = task or episode.task
    gt = episode.metadata.get("ground_truth")
    if not isinstance(gt, dict):
        raise ValueError(f"{episode.path}: metadata has no 'ground_truth' to take keypoints from")
    if task == "cleaning":
        from ptcore.sim.scenes import surface_height_local, surface_to_base

        try:
            s = gt["surface"]["params"]
        except (KeyError, TypeError) as exc:
            raise ValueError(f"{episode.path}: ground_truth has no surface params") from exc
        lu, lv = s["size"][0] / 2, s["size"][1] / 2
        uu, vv = np.meshgrid(np.linspace(-0.9 * lu, 0.9 * lu, 10), np.linspace(-0.9 * lv, 0.9 * lv, 8))
        x, y = surface_to_base(s, uu.ravel(), vv.ravel())
        z = surface_height_local(s, uu.ravel(), vv.ravel())
        ids = [f"u{i}v{j}" for j in range(8) for i in range(10)]
        return Keypoints(ids=ids, points=np.column_stack([x, y, z]), source="given")
    from scipy.spatial.transform import Rotation

    from ptcore.keypoints.apriltag import tag_keypoints

    tags = gt.get("tags") or {}
    if not tags:
        raise ValueError(f"{episode.path}: ground_truth has no tags")
    poses = {}
    for tag_id, t in tags.items():
        T = np.eye(4)
        T[:3, :3] = Rotation.from_quat(t["quaternion"]).as_matrix()
        T[:3, 3] = t["position"]
        poses[tag_id] = (T, float(t["size"]))
    cube = CUBE_SIDE.get(task, False)
    from ptcore.keypoints import TASK_DEFAULTS

    opts = TASK_DEFAULTS.get(task, ("", {}))[1]
    kp = tag_keypoints(poses, cube_side=None if cube is None else 0.05, center_only=cube is False,
                       chain=opts.get("chain"), chain_points=opts.get("chain_points", 0))
    return Keypoints(ids=kp.ids, points=kp.points, source="given", extra=kp.extra)


def episode_keypoints(episode, task: str, mode: str = "auto") -> Keypoints:
    """Keypoints of ``episode``: mode ``extract`` | ``recorded`` | ``given`` | ``auto`` (first that works)."""
    if mode not in ("auto", "extract", "recorded", "given"):
        raise ValueError(f"keypoints: {mode!r} is not one of auto, extract, recorded, given")
    if mode in ("auto", "extract"):
        try:
            from ptcore import keypoints as kp_module

            extract = getattr(kp_module, "extract")
        except (ImportError, AttributeError):
            if mode == "extract":
                raise ValueError("keypoints: ptcore.keypoints.extract is not available in this build")
        else:
            try:
                return extract(episode)
            except Exception as exc:  # noqa: BLE001 - fall back, but say why
                if mode == "extract":
                    raise
                warnings.warn(f"{episode.path}: keypoint extraction failed ({exc}); using recorded/given keypoints", stacklevel=2)
    if mode in ("auto", "recorded") and episode.keypoints:
        return episode.keypoints[-1]
    if mode == "recorded":
        raise ValueError(f"{episode.path}: no /scene/keypoints recorded")
    return given_keypoints(episode, task)


def pair_keypoints(source: Keypoints, target: Keypoints) -> tuple[np.ndarray, np.ndarray]:
    """Match by id; (N, 3), (N, 3)."""
    index = {str(i): k for k, i in enumerate(target.ids)}
    ks, kt = [], []
    for k, i in enumerate(source.ids):
        if str(i) in index:
            ks.append(k)
            kt.append(index[str(i)])
    if not ks:
        raise ValueError("keypoints: no ids common to the demonstration and the scene")
    return source.points[ks], target.points[kt]


def demo_labels(episode) -> dict:
    ep = episode
    for name in ("positions", "velocities", "stamps"):
        if getattr(ep, name) is None:
            raise ValueError(f"{ep.path}: demonstration has no {name} (/ee/pose)")
    return dict(
        positions=ep.positions, velocities=ep.velocities, stamps=ep.stamps, orientations=ep.orientations,
        stiffness=ep.stiffness, damping=ep.damping, gripper=ep.gripper,
    )


def transport_labels(labels: dict, source: np.ndarray, target: np.ndarray, task: str, seed: int = 0):
    """(transported labels dict with velocity_var, fitted PolicyTransport, TransportResult)."""
    from ptcore import PolicyTransport

    tp = PolicyTransport(method="gp", seed=seed, **_tasks.map_options(task)).fit(source, target)
    out = tp.transport(labels["positions"], velocities=labels["velocities"], orientations=labels["orientations"],
                       stiffness=labels["stiffness"], damping=labels["damping"])
    new = dict(labels)
    new.update(positions=out.positions, velocities=out.velocities, velocity_var=out.velocity_var)
    for k in ("orientations", "stiffness", "damping"):
        if labels.get(k) is not None:
            new[k] = getattr(out, k)
    return new, tp, out


def run_pair(
    demo,
    scene,
    transport: bool = True,
    keypoints: str = "auto",
    seed: int = 0,
    video=None,
    policy_options: dict | None = None,
    duration: float | None = None,
) -> PairResult:
    """demo, scene: :class:`ptcore.episodes.Episode` or paths of MCAP files."""
    from ptcore.episodes import read_episode
    from ptcore.policy import GPPolicy
    from ptcore.sim.replay import replay

    demo = read_episode(demo) if isinstance(demo, (str, Path)) else demo
    scene = read_episode(scene) if isinstance(scene, (str, Path)) else scene
    task = scene.task or demo.task
    if demo.task and scene.task and demo.task != scene.task:
        raise ValueError(f"{scene.path}: task {scene.task!r} differs from the demonstration's {demo.task!r}")
    scene_params = scene.metadata.get("scene_params")
    if not isinstance(scene_params, dict):
        raise ValueError(f"{scene.path}: metadata has no 'scene_params' to rebuild the scene")
    labels = demo_labels(demo)
    rmse = detpos = None
    source_name = "none"
    if transport:
        ks = episode_keypoints(demo, task, keypoints)
        kt = episode_keypoints(scene, task, keypoints)
        source_name = f"{ks.source}/{kt.source}"
        S, T = pair_keypoints(ks, kt)
        labels, tp, out = transport_labels(labels, S, T, task, seed=seed)
        rmse, detpos = tp.keypoint_rmse, out.det_positive_fraction
    policy = GPPolicy(**_tasks.policy_options(task, policy_options)).fit(**{k: v for k, v in labels.items() if v is not None})
    result = replay(policy, task, scene_params=scene_params, seed=seed, video=video, duration=duration)
    return PairResult(replay=result, keypoint_rmse=rmse, det_positive_fraction=detpos, labels=labels, policy=policy,
                      keypoint_source=source_name)
