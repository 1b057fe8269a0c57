"""One generation attempt: scene seed -> drawn scene -> rendered -> keypoints extracted -> transported ->
gated -> refitted -> replayed with recording -> a :class:`ptcore.datasets.RecordedEpisode` (or why not).

:func:`attempt` takes a plain job dict (it travels to worker processes and Dask workers) and returns
a plain outcome dict: ``status`` is ``success`` / ``failure`` (replayed; ``episode`` holds the
recording), ``gated`` (rejected by the uncertainty gate, not simulated) or ``rejected`` (no usable
keypoints in the rendered scene, or a transported start out of the arm's reach: the one-line reason in
``detail``). Keypoints always come from the
task's extractor on the rendered camera image and depth (AprilTags in the image, a grid of the
depth's point cloud), never from the simulator's ground truth.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from ptcore import baselines, tasks
from ptcore.datasets import RecordedEpisode
from ptcore.episodes import Episode, write_episode
from ptcore.generate.memory import release_freed_heap
from ptcore.keypoints.apriltag import keypoint_groups
from ptcore.pipeline import stages
from ptcore.pipeline.config import PipelineConfig
from ptcore.pipeline.runner import ingest_cached
from ptcore.policy import GPPolicy
from ptcore.sim import sample_data, scenes
from ptcore.sim.replay import replay, task_model

__all__ = [
    "attempt",
    "scene_params",
    "scene_episode",
    "gate_values",
    "gate_decision",
    "failure_reason",
    "LABEL_METHODS",
]


LABEL_METHODS = tuple(baselines.LABEL_METHODS)  # the label baselines pt generate can run instead of a map


def scene_params(task, scene_seed: int) -> dict:
    """The scene parameters of ``scene_seed`` drawn from ``task``'s scene distribution."""
    return task.generate.scenes.sample(int(scene_seed), scenes.default_scene_params(task.simulator.scene))


def scene_episode(task, params: dict, tag_size=None) -> Episode:
    """The scene as a camera sees it (the sample data's renderer: colour, depth, a cropped point cloud),
    an Episode with ``scene_params`` and the printed tag sizes (``tag_size``: the demonstration's tags)."""
    # heavy, imported on first use: ptcore.sim.observation (loads MuJoCo)
    from ptcore.sim.observation import render_scene_camera

    sim = task.simulator.scene
    model, data = scenes.compile_scene(sim, params)
    frame = render_scene_camera(sim, params, model, data, depth_quantum=sample_data.DEPTH_QUANTUM)
    clouds = task.simulator.point_clouds(params, frame)  # what the scene's observation records beside the image
    meta = {"scene_params": params}
    if tag_size is not None:
        meta["tag_size"] = tag_size
    return Episode(path=None, role="scene", task=task.name, metadata=meta, cameras=[frame], point_clouds=clouds)


def tag_sizes(demo: Episode):
    gt = demo.metadata.get("ground_truth")
    tags = gt.get("tags") if isinstance(gt, dict) else None
    if demo.metadata.get("tag_size") is not None:
        return demo.metadata["tag_size"]
    if tags:
        return {int(k): float(v["size"]) for k, v in tags.items()}
    return None


def gate_values(
    source: np.ndarray, target: np.ndarray, position_std: np.ndarray, jacobian_det: np.ndarray | None
) -> dict:
    """What the gate looks at: the largest transported position std (m, norm over axes), the smallest
    det J over the labels, and the largest keypoint displacement |target - source| (m)."""
    std = np.linalg.norm(position_std, axis=1) if len(position_std) else np.zeros(1)
    return {
        "position_std_max": float(np.max(std)),
        "jacobian_det_min": float(np.min(jacobian_det)) if jacobian_det is not None and len(jacobian_det) else 1.0,
        "keypoint_distance_max": float(np.max(np.linalg.norm(np.asarray(target) - np.asarray(source), axis=1))),
    }


def gate_decision(values: dict, gate: dict) -> str | None:
    """The gate's reason to reject (a stable count key), or None. ``gate``: ``std``, ``det_min``,
    ``distance`` thresholds (None: that test off)."""
    if gate.get("std") is not None and values["position_std_max"] > gate["std"]:
        return "gate: position std"
    if gate.get("det_min") is not None and values["jacobian_det_min"] < gate["det_min"]:
        return "gate: det J"
    if gate.get("distance") is not None and values["keypoint_distance_max"] > gate["distance"]:
        return "gate: keypoint distance"
    return None


def failure_reason(metrics: dict) -> str:
    """Why a replay failed, as a count key: the first of the task's pass/fail metrics that is false
    (``grasp_success``, ``passed_elbow``, ...), else ``task metric`` (a number past its threshold)."""
    for k, v in metrics.items():
        if k != "success" and isinstance(v, (bool, np.bool_)) and not v:
            return f"replay: {k}"
    return "replay: task metric"


_DEMO_MEMO: dict = {}


def _transport(job: dict, task, config: PipelineConfig, demo, scene_ingested):
    """(transported Episode, gate values, transport info) by the job's method."""
    paired = stages.pair(demo, scene_ingested, config)
    src, tgt = paired.source, paired.target
    ep = demo.episode
    method = job["method"]
    if method in LABEL_METHODS:
        groups = keypoint_groups(src.ids) if src.source == "apriltag" else None
        base = baselines.LABEL_METHODS[method](**job.get("method_options", {})).fit(src.points, tgt.points, groups)
        out = base.transport(
            ep.stamps,
            ep.positions,
            ep.orientations,
            ep.velocities,
            ep.angular_velocities,
            ep.stiffness,
            ep.damping,
            ep.gripper,
        )
        tr = Episode(
            path=None,
            role="demonstration",
            task=ep.task,
            metadata={"transport": {"method": method}},
            stamps=ep.stamps,
            positions=out.positions,
            orientations=out.orientations,
            velocities=out.velocities,
            angular_velocities=out.angular_velocities,
            stiffness=out.stiffness,
            damping=out.damping,
            gripper=None if ep.gripper is None else ep.gripper.copy(),
            position_std=out.position_std,
            velocity_var=np.zeros_like(out.positions),
        )
        values = gate_values(src.points, tgt.points, out.position_std, None)
        info = {"segments": len(out.objects), "cut_by": out.cut_by, "objects": out.objects}
        return tr, values, info
    fitted = stages.fit(paired, config, None, False, task.name)
    tr, res = stages.transport_episode(fitted.map, ep, src, tgt, None, {"method": method})
    values = gate_values(src.points, tgt.points, res.position_std, res.jacobian_det)
    info = {"keypoint_rmse": float(fitted.map.keypoint_rmse), "det_positive_fraction": float(res.det_positive_fraction)}
    return tr, values, info


def attempt(job: dict) -> dict:
    """One attempt (module docstring); an unexpected exception is an ``error`` outcome naming it (the run
    goes on; a resumed run tries the attempt again)."""
    release_freed_heap()  # the previous attempt's frames and sent outcome: resident until trimmed
    try:
        return _attempt(job)
    except Exception as exc:  # a bug or a lost resource in one attempt must not end a 1000-attempt run
        text = " ".join(f"{type(exc).__name__}: {exc}".split())
        return {
            "index": int(job["index"]),
            "scene_seed": int(job["scene_seed"]),
            "run_seed": int(job["run_seed"]),
            "attempt": int(job["attempt"]),
            "source": str(job["demo"]),
            "status": "error",
            "reason": f"error: {type(exc).__name__}",
            "detail": text[:500],
            "episode": None,
        }


def _attempt(job: dict) -> dict:
    """One attempt (module docstring). ``job``: index, scene_seed, demo (path), task (name or table),
    config (PipelineConfig JSON, the map method already in it), method, cameras, image_size, rate,
    depth, gate (thresholds), gate_on (False: evaluate the gate, simulate anyway), env (for env_args)."""
    t0, c0 = time.perf_counter(), time.process_time()

    def ended(**fields) -> dict:  # the outcome so far, with the attempt's wall and CPU time until now
        return dict(out, **fields, wall_s=time.perf_counter() - t0, cpu_s=time.process_time() - c0)

    task = tasks.resolve(job["task"])
    config = PipelineConfig.from_json(job["config"]).for_task(task)
    demo = ingest_cached(job["demo"], config.keypoints, config.keypoint_options, task=job["task"])
    if job.get("scene_path"):  # a recorded scene: its own observations; replayed when it can be rebuilt
        scene = stages.ingest(job["scene_path"], config)
        params = scene.metadata.get("scene_params") if task.simulator is not None else None
    else:
        params = scene_params(task, job["scene_seed"])
        scene = scene_episode(task, params, tag_sizes(demo.episode))
    out = {
        "index": int(job["index"]),
        "scene_seed": int(job["scene_seed"]),
        "run_seed": int(job["run_seed"]),
        "attempt": int(job["attempt"]),
        "source": str(job["demo"]),
        "scene_params": params,
        "episode": None,
        **({"scene": job["scene_path"]} if job.get("scene_path") else {}),
    }
    t_render = time.perf_counter()
    try:
        s = stages.keypoints(scene, config, task)
        transported, values, info = _transport(job, task, config, demo, s)
    except ValueError as exc:
        return ended(status="rejected", reason="keypoints", detail=" ".join(str(exc).split()))
    out.update(gate=values, transport=info)
    would_reject = gate_decision(values, job["gate"])
    out["gate_reason"] = would_reject
    if would_reject is not None and job.get("gate_on", True):
        return ended(status="gated", reason=would_reject)
    if job.get("scene_path") and not isinstance(params, dict):  # no simulator, or a scene it cannot rebuild
        target = Path(job["transported_dir"]) / f"{Path(job['scene_path']).stem}.mcap"
        write_episode(target, transported, overwrite=True, protect=[job["scene_path"], job["demo"]])
        return ended(status="transported", reason=None, output=str(target))
    t_transport = time.perf_counter()

    policy = GPPolicy(**config.policy_options).fit_episode(transported)
    sim = task.simulator.scene
    model, data, robot = task_model(sim, params)
    rate = float(job["rate"])
    options = dict(config.replay_options)
    options.pop("record_rate", None)
    duration = options.get("duration") or (1.3 * policy.duration_ + 1.0)
    recorder = _recorder(job, transported, (model, data, robot), duration, rate)
    try:
        res = replay(
            policy,
            sim,
            params,
            model_data=(model, data, robot),
            seed=int(job["scene_seed"]) % 2**31,
            record_rate=rate,
            observer=recorder,
            **options,
        )
    except ValueError as exc:  # the transported start is out of the arm's reach (IK): nothing to record
        text = " ".join(str(exc).split())
        return ended(status="rejected", reason="unreachable start" if text.startswith("IK") else "replay", detail=text)
    finally:
        recorder.close()
    arrays = recorder.arrays()
    metrics = stages.replay_metrics_row(res)
    success = bool(res.success)
    reason = None if success else failure_reason(res.metrics)
    episode = _recorded_episode(job, task, params, values, res, arrays, metrics, reason)
    t_end = time.perf_counter()
    return dict(
        out,
        status="success" if success else "failure",
        reason=reason,
        episode=episode,
        metrics=metrics,
        length=episode.length,
        wall_s=t_end - t0,
        cpu_s=time.process_time() - c0,
        timing={
            "render_s": t_render - t0,
            "transport_s": t_transport - t_render,
            "replay_s": t_end - t_transport,
            "sim_s": float(res.sim_seconds),
        },
    )


def _recorder(job: dict, transported: Episode, model_data, duration: float, rate: float):
    """The observation recorder of the replay: the job's cameras at ``rate``, the labels' uncertainty and phase."""
    from ptcore.sim.observation import ObservationRecorder  # heavy: loads MuJoCo's renderer

    model, data, robot = model_data
    std = np.linalg.norm(transported.position_std, axis=1) if transported.position_std is not None else None
    st = transported.stamps - transported.stamps[0]
    phase = st / st[-1] if len(st) > 1 and st[-1] > 0 else np.zeros(len(st))
    return ObservationRecorder(
        model,
        data,
        robot,
        cameras=job["cameras"],
        size=int(job["image_size"]),
        depth=bool(job.get("depth", True)),
        label_std=std,
        label_phase=phase,
        capacity=int(np.ceil(duration * rate)) + 1,
        tail=job.get("tail", 1.0),
    )


def _recorded_episode(job: dict, task, params, values, res, arrays: dict, metrics: dict, reason) -> RecordedEpisode:
    """The replay's recording as a dataset episode, with the robomimic-style ``env_args`` that rebuild its scene."""
    sim = task.simulator.scene
    rate = float(job["rate"])
    return RecordedEpisode(
        task=task.name,
        index=int(job["index"]),
        seed=int(job["scene_seed"]),
        source=str(job["demo"]),
        success=bool(res.success),
        failure_reason=reason,
        fps=rate,
        metrics=metrics,
        env_args={
            "env_name": f"pt-{sim}",
            "type": "ptcore.sim",
            "env_kwargs": {
                "task": task.name,
                "scene": sim,
                "scene_params": params,
                "scene_seed": int(job["scene_seed"]),
                "run_seed": int(job["run_seed"]),
                "attempt": int(job["attempt"]),
                "method": job["method"],
                "cameras": list(job["cameras"]),
                "image_size": int(job["image_size"]),
                "rate_hz": rate,
                "controller": res.controller,
                "policy_rate_hz": 100.0,
                "gate": values,
                **(job.get("env") or {}),
            },
        },
        **arrays,
    )
