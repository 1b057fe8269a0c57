"""The generated sample dataset: ``data/<task>/demonstration.mcap`` and ``data/<task>/scene_<k>.mcap``.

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

from ptcore.sim import experts, scenes

RATE_HZ = 20.0
LABEL_T0 = 0.1  # the camera observation is at t = 0, the motion starts after it
DEPTH_QUANTUM = 2.0**-13  # 0.12 mm steps, like a depth sensor's quantisation; compresses ~3x
# rounding steps allowed per label value: a few ulp per operation times the 10-20 operations that make
# a label from the scene parameters (eigh of a 3x3 is backward-stable in ||K||)
REGENERATION_ULPS = 64

# Scene variations per task: (description, scene_params overrides, far outside the demonstration?)
SCENES: dict[str, list[tuple[str, dict, bool]]] = {
    "reshelving": [
        ("box moved 8 cm and yawed 20 deg", {"box": {"position": [0.5, -0.12], "yaw_deg": 20.0}}, False),
        ("shelf moved 6 cm and yawed -15 deg", {"shelf": {"position": [0.6, 0.23], "yaw_deg": -15.0}}, False),
        (
            "box and shelf moved, yawed -25 / 10 deg",
            {"box": {"position": [0.4, -0.22], "yaw_deg": -25.0}, "shelf": {"position": [0.5, 0.17], "yaw_deg": 10.0}},
            False,
        ),
        (
            "box yawed 45 deg, shelf raised to 18 cm and yawed 20 deg",
            {
                "box": {"position": [0.52, -0.08], "yaw_deg": 45.0},
                "shelf": {"position": [0.57, 0.26], "yaw_deg": 20.0, "height": 0.18},
            },
            False,
        ),
        (
            "far: box yawed 90 deg and moved 25 cm, shelf moved 12 cm and yawed 35 deg",
            {"box": {"position": [0.63, 0.0], "yaw_deg": 90.0}, "shelf": {"position": [0.47, 0.31], "yaw_deg": 35.0}},
            True,
        ),
    ],
    "dressing": [
        ("elbow flexed 40 deg", {"elbow_deg": 40.0}, False),
        (
            "shoulder moved and raised 2 cm, arm yawed -100 deg",
            {"shoulder": [0.55, 0.28, 0.22], "yaw_deg": -100.0},
            False,
        ),
        (
            "shoulder moved, arm yawed -80 deg, elbow 35 deg, wrist 15 deg",
            {"shoulder": [0.46, 0.32, 0.18], "yaw_deg": -80.0, "elbow_deg": 35.0, "wrist_deg": 15.0},
            False,
        ),
        (
            "elbow flexed 60 deg, arm yawed -95 deg",
            {"shoulder": [0.48, 0.3, 0.2], "yaw_deg": -95.0, "elbow_deg": 60.0},
            False,
        ),
        (
            "far: elbow flexed 100 deg, shoulder moved 10 cm, arm yawed -100 deg",
            {"shoulder": [0.4, 0.32, 0.2], "yaw_deg": -100.0, "elbow_deg": 100.0},
            True,
        ),
    ],
    "cleaning": [
        ("tilted 10 deg along u and raised", {"surface": {"slope_deg": [10.0, 0.0], "height": 0.07}}, False),
        ("raised 6 cm", {"surface": {"height": 0.10}}, False),
        ("curved: 5 cm cylindrical bulge", {"surface": {"curvature": 0.05}}, False),
        (
            "bumpy: four 1.5-2.5 cm bumps",
            {
                "surface": {
                    "bumps": [
                        [-0.08, -0.06, 0.02, 0.03],
                        [0.06, 0.05, 0.025, 0.035],
                        [0.1, -0.07, 0.015, 0.025],
                        [-0.07, 0.07, 0.018, 0.03],
                    ]
                }
            },
            False,
        ),
        ("far: tilted 25 deg along u and raised 9 cm", {"surface": {"slope_deg": [25.0, 0.0], "height": 0.13}}, True),
        (
            "moved 5 cm, yawed 20 deg, tilted 12 deg along v, curved and bumpy",
            {
                "surface": {
                    "center": [0.58, 0.05],
                    "yaw_deg": 20.0,
                    "slope_deg": [0.0, 12.0],
                    "height": 0.08,
                    "curvature": 0.03,
                    "bumps": [[0.05, 0.0, 0.02, 0.03]],
                }
            },
            True,
        ),
    ],
}

_DESCRIPTIONS = {
    "reshelving": "Pick the tagged box (tag 0) from the table and place it in the tagged shelf slot (tag 1).",
    "dressing": (
        "Pull a sleeve (the ring tool) from beyond the hand along hand, wrist, elbow to the shoulder of a mannequin "
        "arm (tags 10-13)."
    ),
    "cleaning": (
        "Wipe the surface in a zig-zag in contact, tool along the surface normal; the surface is seen as /scene/points."
    ),
}


def observation(task: str, params: dict, stamp: float = 0.0):
    """(CameraFrame, [PointCloud], ground truth) of the scene ``params``."""
    from ptcore.episodes import PointCloud

    model, data = scenes.compile_scene(task, params)
    frame = scenes.render_observation(task, params, stamp=stamp, model=model, data=data, depth_quantum=DEPTH_QUANTUM)
    gt = scenes.ground_truth(task, params, model, data)
    clouds = []
    if task == "cleaning":
        pts = scenes.surface_point_cloud(params["surface"], frame, stride=4)
        clouds.append(PointCloud(stamp=stamp, points=pts.astype(np.float32).astype(np.float64), frame_id="base"))
    return frame, clouds, gt


def _metadata(task: str, role: str, params: dict, gt: dict, description: str, far: bool) -> dict:
    import mujoco

    return {
        "scene_params": params,
        "ground_truth": gt,
        "description": description,
        "task_description": _DESCRIPTIONS[task],
        "far_from_demonstration": far,
        "generator": "scripts/make_sample_data.py (ptcore.sim.sample_data)",
        "mujoco": mujoco.__version__,
        "camera_frame_id": "camera",
        "depth_quantum_m": DEPTH_QUANTUM,
    }


def demonstration_episode(task: str):
    from ptcore.episodes import Episode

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
    from ptcore.episodes import Episode

    description, overrides, far = SCENES[task][k]
    params = scenes.resolve_scene_params(task, overrides)
    frame, clouds, gt = observation(task, params)
    meta = _metadata(task, "scene", params, gt, description, far)
    meta["scene_index"] = k
    return Episode(path=None, role="scene", task=task, metadata=meta, cameras=[frame], point_clouds=clouds)


def make_sample_data(out_dir: str | Path, tasks=scenes.TASKS, log=print) -> list[Path]:
    """Write the whole dataset under ``out_dir`` (replacing existing files atomically)."""
    from ptcore.episodes import write_episode

    out_dir = Path(out_dir)
    written = []
    for task in tasks:
        episodes = [("demonstration.mcap", demonstration_episode(task))]
        episodes += [(f"scene_{k}.mcap", scene_episode(task, k)) for k in range(len(SCENES[task]))]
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
