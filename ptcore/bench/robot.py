"""``pt bench robot``: the transportation map on the public real-robot data, against the authors' plans.

Per target of cleaning (0-2), dressing (0-7) and reshelving (0-9) in
``reference-data/robot``, for each configuration:

- ``default``: what the pipeline does with a task today (its keypoint recipe, map options and
  rotation rule: ``rotation="auto"`` for reshelving and dressing, on for cleaning; ``--rotation
  true|false|auto`` forces one): reshelving tag centre + 8 cube corners (5 cm) and ``lengthscale=0.1``;
  dressing the same plus 4 segment points between consecutive tags (``chain="sorted"``, the tags in
  id order) and the task's map options; cleaning the 20 x 20 grid and the
  default GP;
- ``auto``: ``default`` with ``rotation="auto"`` (:func:`ptcore.affine.choose_rotation`, the
  keypoints grouped by tag);
- ``paper``: the authors' configuration (:data:`ptcore.transport.PRESETS`): reshelving and
  dressing ``paper-reshelving`` / ``paper-dressing``; cleaning an SVGP with 100 inducing points
  (theirs was trained 5 epochs in float32; not reproducible to the millimetre).

Columns: keypoint RMSE, fraction of demonstration labels with det J > 0 and the smallest det J,
whether the invertibility constraint changed the map (:mod:`ptcore.maps.invertible`),
and the distance of the transported demonstration to the authors' planned rollout
(``rollout_position`` / ``rollout_quaternion``), median and max, in position (m) and orientation
(degrees). The authors' plans are another implementation's output, not ground truth.
"""

from __future__ import annotations

import json
import time
import warnings
from pathlib import Path

import numpy as np

NAME = "robot"
HELP = "real robot data (cleaning, dressing, reshelving): keypoint RMSE, det J, distance to the authors' plans"

TASK_FOLDERS = {"cleaning": "cleaning", "dressing": "dressing", "reshelving": "pnp"}
CONFIGS = ("default", "auto", "paper")
ROTATIONS = ("task", "true", "false", "auto")  # --rotation: the task's rule, or one forced


def _task(task: str):
    """The built-in task's defaults (map options, keypoint recipe), as the pipeline applies them."""
    from ptcore import tasks

    return tasks.get_task(task)


def add_arguments(p):
    p.add_argument("--data", type=Path, default=None, help="reference data folder (default ../shared/reference-data)")
    p.add_argument("--tasks", default="cleaning,dressing,reshelving", help="comma-separated tasks")
    p.add_argument("--configs", default="default,paper", help="comma-separated configurations: default, paper")
    p.add_argument(
        "--rotation",
        choices=ROTATIONS,
        default="task",
        help="the default configuration's rotation of gamma: task (the pipeline's rule for the task, default) "
        "or forced true / false / auto",
    )
    p.add_argument("--json", type=Path, default=None, help="write the rows as JSON")
    p.add_argument("--markdown", action="store_true", help="print the table as markdown (docs/benchmarks.md)")
    p.add_argument(
        "--map-option",
        "-M",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="map option over the task's own in the default and auto configurations (value as JSON, e.g. "
        "min_lengthscale=null); repeatable",
    )


def tag_poses(npz) -> dict:
    from ptcore.keypoints.apriltag import tag_poses_from_arrays

    return tag_poses_from_arrays(npz["tag_id"], npz["position"], npz["quaternion_xyzw"], npz["tag_size"])


def tag_keypoints_for(task: str, config: str, npz):
    """Keypoints of one recorded tag set under a configuration."""
    from ptcore.keypoints.apriltag import paper_tag_keypoints, tag_keypoints
    from ptcore.transport import preset

    poses = tag_poses(npz)
    if config == "paper":
        recipe = preset(f"paper-{task}")["keypoints"]
        if recipe["recipe"] == "paper":
            return paper_tag_keypoints(poses, recipe["square_factor"])
        return tag_keypoints(poses, center_only=True)
    o = _task(task).keypoints.options
    return tag_keypoints(
        poses, cube_side=o.get("cube_side", 0.05), chain=o.get("chain"), chain_points=int(o.get("chain_points", 0))
    )


def load_case(data: Path, task: str, k: int, config: str = "paper", return_groups: bool = False):
    """(source keypoints (N, 3), target keypoints (N, 3), demo positions (M, 3), demo quaternions
    (M, 4) xyzw, rollout positions (M, 3), rollout quaternions (M, 4) xyzw) of one target
    [, the keypoints' groups (N,): their tag ids, None for the cleaning grid]."""
    from ptcore.keypoints.apriltag import keypoint_groups, pair_tags

    folder = Path(data) / "robot" / TASK_FOLDERS[task]
    tgt = np.load(folder / f"target_{k}.npz")
    if task == "cleaning":
        src = np.load(folder / "source.npz")
        S, T = src["source_points"], tgt["target_points"]
        demo = src
        groups = None
    else:
        demo = np.load(folder / "source_demo.npz")
        ks, kt = pair_tags(
            tag_keypoints_for(task, config, np.load(folder / "source_tags.npz")), tag_keypoints_for(task, config, tgt)
        )
        S, T = ks.points, kt.points
        groups = keypoint_groups(ks.ids)
    out = (S, T, demo["demo_position"], demo["demo_quaternion"], tgt["rollout_position"], tgt["rollout_quaternion"])
    return (*out, groups) if return_groups else out


def n_targets(data: Path, task: str) -> int:
    return len(list((Path(data) / "robot" / TASK_FOLDERS[task]).glob("target_*.npz")))


def rotation_for(task: str, config: str, rotation: str = "task") -> bool | str:
    """The rotation of gamma of a configuration: ``auto`` always "auto"; ``default`` the task's own rule
    (``rotation="task"``, as the pipeline applies it) or the forced ``true`` / ``false`` / ``auto``."""
    if config == "auto":
        return "auto"
    if rotation == "task":
        return _task(task).map.rotation
    return {"true": True, "false": False, "auto": "auto"}[rotation]


def transport_for(task: str, config: str, rotation: str = "task", map_options: dict | None = None):
    """The transport of one configuration; ``map_options`` (``--map-option``) go over the task's own
    map options in ``default`` and ``auto`` (not in ``paper``, the authors' configuration)."""
    from ptcore import PolicyTransport

    if config == "paper":
        if task == "cleaning":
            return PolicyTransport(method="svgp", n_inducing=100)
        return PolicyTransport.from_preset(f"paper-{task}")
    options = {**_task(task).map.options, **(map_options or {})}
    return PolicyTransport(method="gp", rotation=rotation_for(task, config, rotation), **options)


def _option(text: str) -> tuple[str, object]:
    """``KEY=VALUE`` of ``--map-option`` -> (key, value as JSON, else the string)."""
    key, eq, value = text.partition("=")
    if not eq or not key.strip():
        raise ValueError(f"--map-option {text!r}: expected KEY=VALUE")
    try:
        return key.strip(), json.loads(value)
    except json.JSONDecodeError:
        return key.strip(), value


def quat_angle_deg(q1: np.ndarray, q2: np.ndarray) -> np.ndarray:
    """Rotation angle (degrees) between unit quaternions (M, 4), either sign."""
    dot = np.abs(np.sum(np.asarray(q1) * np.asarray(q2), axis=-1))
    return np.degrees(2.0 * np.arccos(np.clip(dot, 0.0, 1.0)))


def evaluate(
    data: Path, task: str, k: int, config: str, rotation: str = "task", map_options: dict | None = None
) -> dict:
    S, T, X, Q, P_ref, Q_ref, groups = load_case(data, task, k, "paper" if config == "paper" else "default", True)
    tp = transport_for(task, config, rotation, map_options)
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # e.g. an SVGP stopping early: the row shows the result
        tp.fit(S, T, groups=groups)
        out = tp.transport(X, orientations=Q)
    seconds = time.perf_counter() - t0
    dp = np.linalg.norm(out.positions - P_ref, axis=1)
    dq = quat_angle_deg(out.orientations, Q_ref)
    return {
        "task": task,
        "target": k,
        "config": config,
        "n_keypoints": len(S),
        "n_labels": len(X),
        "keypoint_rmse": tp.keypoint_rmse,
        "det_positive": out.det_positive_fraction,
        "min_det": float(out.jacobian_det.min()),
        "position_median": float(np.median(dp)),
        "position_max": float(dp.max()),
        "angle_median": float(np.median(dq)),
        "angle_max": float(dq.max()),
        "seconds": seconds,
        "rotation_used": tp.rotation_used_,
        "rotation_reason": tp.rotation_reason_,
        "constraint": tp.constraint_,
        "n_far": out.n_far,
        "max_far_shift": float(out.affine_shift[out.far_from_keypoints].max(initial=0.0)),
    }


def run(args) -> int:
    from ptcore.bench._common import machine_info, print_machine
    from ptcore.bench._report import default_reference_dir

    data = args.data or default_reference_dir()
    if not (Path(data) / "robot").is_dir():
        raise FileNotFoundError(f"{data}: reference data with a robot/ folder not found (pass --data)")
    tasks = [t.strip() for t in args.tasks.split(",") if t.strip()]
    configs = [c.strip() for c in args.configs.split(",") if c.strip()]
    for t in tasks:
        if t not in TASK_FOLDERS:
            raise ValueError(f"--tasks: unknown task {t!r}; choose from {sorted(TASK_FOLDERS)}")
    for c in configs:
        if c not in CONFIGS:
            raise ValueError(f"--configs: unknown configuration {c!r}; choose from {list(CONFIGS)}")
    map_options = dict(_option(text) for text in args.map_option)
    print_machine()
    rotation = getattr(args, "rotation", "task")
    if map_options:
        print(f"map options over the tasks' own (default, auto): {map_options}")
    rows = [
        evaluate(data, t, k, c, rotation, map_options)
        for t in tasks
        for k in range(n_targets(data, t))
        for c in configs
    ]
    head = [
        "task",
        "target",
        "config",
        "N",
        "keypoint RMSE [m]",
        "det J>0",
        "min det J",
        "plan dist. median / max [cm]",
        "plan angle median / max [deg]",
        "rotation",
        "far labels (max shift [cm])",
        "fit+transport [s]",
        "det J constraint",
    ]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        lines.append(
            f"| {r['task']} | {r['target']} | {r['config']} | {r['n_keypoints']} | {r['keypoint_rmse']:.2e} | "
            f"{100 * r['det_positive']:.1f} % | {r['min_det']:.3f} | "
            f"{100 * r['position_median']:.2f} / {100 * r['position_max']:.2f} | "
            f"{r['angle_median']:.2f} / {r['angle_max']:.2f} | {'on' if r['rotation_used'] else 'off'} | "
            f"{r['n_far']} ({100 * r['max_far_shift']:.1f}) | {r['seconds']:.2f} | "
            f"{r['constraint'].split(' (')[0].replace('constrained: ', '')} |"
        )
    text = "\n".join(lines)
    if args.markdown:
        print(text)
    else:
        # rich is heavy: only a terminal report needs it
        from rich.console import Console
        from rich.markdown import Markdown

        Console(width=160).print(Markdown(text))
    if args.json:
        from ptcore.io import atomic_write_text

        atomic_write_text(args.json, json.dumps({"machine": machine_info(), "rows": rows}, indent=2))
        print(f"wrote {args.json}")
    return 0
