"""The generated sample dataset: ``data/<task>/demonstration.mcap`` and ``data/<task>/scene_<k>.mcap``.

Each registered simulated task (:class:`ptcore.sim.task.SimTask`) gives its sample scenes, its
description and what an observation records beside the camera image; this module writes them.

Everything is deterministic (no random numbers; MuJoCo renders the same pixels on the same
machine and driver). ``scripts/make_sample_data.py`` is the command line.

Deterministic is not bit-identical across machines: OpenBLAS picks its kernels by CPU (or by
``OPENBLAS_CORETYPE``), and e.g. ``np.linalg.eigh`` in :func:`ptcore.sim.experts.critical_damping` or
the spline solve of the dressing path round differently with the Haswell kernels than with the
SkylakeX ones (1-4 ulp on an AMD EPYC against the committed data); numpy's SIMD transcendentals
differ by 1-4 ulp between AVX2, AVX-512 and baseline loops. :func:`regeneration_bounds` gives, per
label array, how far a regeneration on another machine may be from the committed one.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ptcore.episodes import Episode, write_episode
from ptcore.sim import experts, scenes
from ptcore.sim.task import UnitTable, sim_task, sim_tasks

RATE_HZ = 20.0
LABEL_T0 = 0.1  # the camera observation is at t = 0, the motion starts after it
DEPTH_QUANTUM = 2.0**-13  # 0.12 mm steps, like a depth sensor's quantisation; compresses ~3x
# rounding steps allowed per label value: a few ulp per operation times the 10-20 operations that make
# a label from the scene parameters (eigh of a 3x3 is backward-stable in ||K||)
REGENERATION_ULPS = 64

# The scenes per task are the unit's ``sample_scenes`` (:class:`ptcore.sim.task.SimTask`): (description,
# scene_params overrides, far outside the demonstration?)
SCENES = UnitTable("sample_scenes")


def observation(task, params: dict, stamp: float = 0.0):
    """(CameraFrame, [PointCloud] the unit records beside it, ground truth) of the scene ``params``."""
    unit = sim_task(task)
    model, data = scenes.compile_scene(unit, params)
    frame = scenes.render_observation(unit, params, stamp=stamp, model=model, data=data, depth_quantum=DEPTH_QUANTUM)
    gt = scenes.ground_truth(unit, params, model, data)
    return frame, unit.point_clouds(params, frame), gt


def _metadata(task: str, role: str, params: dict, gt: dict, description: str, far: bool) -> dict:
    # mujoco is heavy and must load after ptcore.sim.gl has chosen MUJOCO_GL
    import mujoco

    return {
        "scene_params": params,
        "ground_truth": gt,
        "description": description,
        "task_description": sim_task(task).sample_description,
        "far_from_demonstration": far,
        "generator": "scripts/make_sample_data.py (ptcore.sim.sample_data)",
        "mujoco": mujoco.__version__,
        "camera_frame_id": "camera",
        "depth_quantum_m": DEPTH_QUANTUM,
    }


def demonstration_episode(task: str):
    params = scenes.default_scene_params(task)
    frame, clouds, gt = observation(task, params)
    L = experts.demonstrate(task, params, rate_hz=RATE_HZ, t0=LABEL_T0)
    meta = _metadata(task, "demonstration", params, gt, "demonstration in the default scene", False)
    meta.update(
        {
            "rate_hz": RATE_HZ,
            "tool": L.info["tool"],
            "phases": L.phases,
            "expert": L.info,
            "tcp": "tool centre point of ptcore.sim.panda (tcp site) for the tool named in `tool`",
        }
    )
    return Episode(
        path=None,
        role="demonstration",
        task=task,
        metadata=meta,
        stamps=L.stamps,
        positions=L.positions,
        orientations=L.orientations,
        velocities=L.velocities,
        angular_velocities=L.angular_velocities,
        stiffness=L.stiffness,
        damping=L.damping,
        gripper=L.gripper,
        cameras=[frame],
        point_clouds=clouds,
    )


def scene_episode(task: str, k: int):
    description, overrides, far = sim_task(task).sample_scenes[k]
    params = scenes.resolve_scene_params(task, overrides)
    frame, clouds, gt = observation(task, params)
    meta = _metadata(task, "scene", params, gt, description, far)
    meta["scene_index"] = k
    return Episode(path=None, role="scene", task=task, metadata=meta, cameras=[frame], point_clouds=clouds)


def make_sample_data(out_dir: str | Path, tasks=None, log=print) -> list[Path]:
    """Write the dataset of ``tasks`` (default: every registered simulated task) under ``out_dir``
    (replacing existing files atomically)."""
    out_dir = Path(out_dir)
    written = []
    for task in tuple(sim_tasks()) if tasks is None else tasks:
        episodes = [("demonstration.mcap", demonstration_episode(task))]
        episodes += [(f"scene_{k}.mcap", scene_episode(task, k)) for k in range(len(sim_task(task).sample_scenes))]
        for name, ep in episodes:
            path = write_episode(out_dir / task / name, ep, overwrite=True)
            written.append(path)
            log(f"wrote {path} ({path.stat().st_size / 1e3:.0f} kB)")
    return written


def regeneration_bounds(reference) -> dict[str, float]:
    """Largest difference (absolute, per label array) between a regeneration on another machine and
    ``reference`` (an Episode or Labels), following each array's computation:

    - stamps, positions, orientations, gripper: REGENERATION_ULPS ulp of the array's largest value;
    - velocities are central differences of the 1 kHz positions, (p[i+1] - p[i-1]) / 2 dt: a rounding
      difference dp of the positions becomes dp / dt, 1000 times larger;
    - stiffness is k_iso I + (k_along - k_iso) min(|v| / v_ref, 1) u u^T: Lipschitz in v with constant
      3 (k_along - k_iso) / v_ref;
    - damping is 2 sqrt(K): d sqrt(K) <= dK / (2 sqrt(lambda_min)), lambda_min >= k_normal.

    Each term adds the array's own REGENERATION_ULPS ulp.
    """
    eps = np.finfo(float).eps

    def ulps(a) -> float:
        return REGENERATION_ULPS * eps * float(np.abs(np.asarray(a, dtype=float)).max(initial=0.0))

    dp = ulps(reference.positions)
    dv = dp * experts.DENSE_HZ + ulps(reference.velocities)
    dk = 3.0 * (experts.K_ALONG - experts.K_ISO) / experts.V_REF * dv + ulps(reference.stiffness)
    dd = dk / np.sqrt(experts.K_NORMAL) + ulps(reference.damping)
    bounds = {
        "stamps": ulps(reference.stamps),
        "positions": dp,
        "orientations": ulps(reference.orientations),
        "velocities": dv,
        "stiffness": dk,
        "damping": dd,
    }
    if getattr(reference, "gripper", None) is not None:
        bounds["gripper"] = ulps(reference.gripper)
    return bounds


def regeneration_differences(fresh, reference) -> dict[str, tuple[float, float]]:
    """name -> (largest |fresh - reference|, its bound from :func:`regeneration_bounds`) per label array."""
    out = {}
    for name, bound in regeneration_bounds(reference).items():
        a, b = getattr(fresh, name), getattr(reference, name)
        if a is None or np.shape(a) != np.shape(b):
            out[name] = (float("inf"), bound)
        else:
            out[name] = (float(np.abs(np.asarray(a, float) - np.asarray(b, float)).max(initial=0.0)), bound)
    return out
