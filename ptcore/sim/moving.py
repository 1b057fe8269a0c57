"""Moving scenes: task objects moved while a replay runs, and the camera's keypoint stream.

A scene motion is JSON (it travels in ``replay_options`` / ``--replay.scene_motion``)::

    {"moves": [move, ...]}

with each move one of

- a conveyor: ``{"body": "box", "velocity": [vx, vy, vz], "start": 0.0, "stop": null}`` -- the
  body (it needs a free joint) is carried at the constant velocity (m/s) from ``start`` (s) until
  ``stop`` or until the robot holds it (both finger pads touching it), whichever comes first;
  from then on it is left to the physics (it follows the gripper that holds it, not the belt).
  Kinematic: its free joint's position and velocity are set at every simulation step;
- a displacement: ``{"body": "shelf", "translation": [dx, dy, dz], "yaw_deg": a, "start": t0,
  "duration": T, "pivot": [x, y, z]}`` -- the body (a child of the world without joints; it is
  made a mocap body when the model is built) is translated and rotated about the vertical through
  ``pivot`` (default: the body's origin) by a smoothstep profile over [t0, t0 + T], then held.

Times are on the replay's clock (t = 0 when the policy starts, after the settle). Everything is
deterministic: the motion is a function of time and of the contacts of the simulation.

:data:`VARIANTS` are named motions of the sample scenes (``pt replay --moving NAME``), each from the
unit of the task it moves (``SimTask.variants``).

:class:`KeypointCamera` gives the keypoints a camera would report at a rate: the task's keypoint
recipe (the unit's ``keypoints``: tag centre, cube corners, chain points) applied to the tags' poses in
the simulation, optionally with seeded Gaussian noise on the tag corners (the pose is then
re-estimated from the noisy corners). It is ground truth plus noise, not a detection of rendered
AprilTags. A tag on a body the robot holds keeps the pose it had when the grasp began: the
keypoints describe the scene, not the load in the hand.
"""

from __future__ import annotations

import copy
import dataclasses
import json
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace

import numpy as np
from scipy.spatial.transform import Rotation

from ptcore.sim.scenes import tag_corners, tag_size
from ptcore.sim.task import sim_task, sim_tasks

__all__ = [
    "DEFAULT_CAMERA_RATE",
    "VARIANTS",
    "Variant",
    "SceneMotion",
    "KeypointCamera",
    "check_scene_motion",
    "motion_from_text",
    "apply_scene_motion",
    "holding",
]

DEFAULT_CAMERA_RATE = 20.0  # Hz of the keypoint camera for a policy that observes (replay's camera_rate)

_CONVEYOR_KEYS = {"body", "velocity", "start", "stop"}
_DISPLACE_KEYS = {"body", "translation", "yaw_deg", "start", "duration", "pivot"}


@dataclass(frozen=True)
class Variant:
    """A named moving scene: the task it applies to, what moves, and the motion."""

    task: str
    description: str
    motion: dict


class _Variants(Mapping):
    """Every registered task's moving variants by name (each unit's ``variants``), read when asked."""

    def _table(self) -> dict[str, Variant]:
        return {name: v for unit in sim_tasks().values() for name, v in unit.variants.items()}

    def __getitem__(self, name: str) -> Variant:
        return self._table()[name]

    def __iter__(self):
        return iter(self._table())

    def __len__(self) -> int:
        return len(self._table())


VARIANTS: Mapping[str, Variant] = _Variants()


def motion_from_text(text: str) -> tuple[str | None, dict]:
    """(variant name or None, motion) from a :data:`VARIANTS` name, a JSON file or a JSON string."""
    if text in VARIANTS:
        return text, copy.deepcopy(VARIANTS[text].motion)
    path = Path(text)
    if text.endswith(".json") or path.is_file():
        try:
            data = json.loads(path.read_text())
        except FileNotFoundError:
            raise FileNotFoundError(f"--moving: {path}: no such motion file") from None
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise ValueError(f"--moving: {path}: not a JSON motion ({exc})") from None
    else:
        try:
            data = json.loads(text)
        except json.JSONDecodeError:
            raise ValueError(
                f"--moving: {text!r} is neither a variant ({', '.join(sorted(VARIANTS))}), "
                "a JSON file nor a JSON motion"
            ) from None
    try:
        check_scene_motion(data)
    except ValueError as exc:
        raise ValueError(f"--moving: {exc}") from None
    return None, data


def check_scene_motion(motion) -> dict:
    """``motion`` if it is a well-formed scene motion (module docstring); else a one-line ValueError."""
    where = "scene_motion"
    if not isinstance(motion, dict) or set(motion) - {"moves"} or not isinstance(motion.get("moves"), list):
        raise ValueError(f'{where}: expected {{"moves": [...]}}, got {motion!r}'[:300])
    seen = set()
    for k, m in enumerate(motion["moves"]):
        w = f"{where}.moves[{k}]"
        if not isinstance(m, dict) or not isinstance(m.get("body"), str):
            raise ValueError(f"{w}: expected a table with a body name")
        if m["body"] in seen:
            raise ValueError(f"{w}: body {m['body']!r} moves twice")
        seen.add(m["body"])
        conveyor = "velocity" in m
        allowed = _CONVEYOR_KEYS if conveyor else _DISPLACE_KEYS
        extra = set(m) - allowed
        if extra:
            raise ValueError(
                f"{w}: unknown keys {sorted(extra)} (a {'conveyor' if conveyor else 'displacement'} "
                f"takes {', '.join(sorted(allowed))})"
            )
        for key, n in (("velocity", 3), ("translation", 3), ("pivot", 3)):
            if key in m and m[key] is not None:
                v = np.asarray(m[key], dtype=float) if _numbers(m[key]) else None
                if v is None or v.shape != (n,) or not np.all(np.isfinite(v)):
                    raise ValueError(f"{w}.{key}: expected {n} finite numbers, got {m[key]!r}")
        for key in ("start", "stop", "duration", "yaw_deg"):
            if m.get(key) is not None and not (isinstance(m[key], (int, float)) and np.isfinite(m[key])):
                raise ValueError(f"{w}.{key}: expected a finite number, got {m[key]!r}")
        if not conveyor:
            if "translation" not in m and "yaw_deg" not in m:
                raise ValueError(f"{w}: a displacement needs translation and/or yaw_deg (a conveyor: velocity)")
            if m.get("duration") is not None and m["duration"] < 0:
                raise ValueError(f"{w}.duration: must be >= 0 s, got {m['duration']!r}")
        if m.get("stop") is not None and m["stop"] < m.get("start", 0.0):
            raise ValueError(f"{w}.stop: before start")
    return motion


def _numbers(v) -> bool:
    return isinstance(v, (list, tuple)) and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v)


def apply_scene_motion(spec, motion: dict) -> None:
    """Prepare the scene ``spec`` (a ``mujoco.MjSpec``) for ``motion``: displaced bodies become mocap bodies."""
    check_scene_motion(motion)
    for k, m in enumerate(motion["moves"]):
        body = spec.body(m["body"])
        if body is None:
            raise ValueError(f"scene_motion.moves[{k}]: the scene has no body {m['body']!r}")
        if "velocity" in m:
            continue
        if body.parent.name != spec.worldbody.name or body.first_joint() is not None:
            raise ValueError(
                f"scene_motion.moves[{k}]: body {m['body']!r} must be a child of the world without "
                "joints to be displaced (a free body moves as a conveyor: give velocity)"
            )
        body.mocap = True


def holding(data, pads: np.ndarray, geoms: np.ndarray) -> bool:
    """Whether every finger pad in ``pads`` touches one of ``geoms`` (contact distance < 1 mm)."""
    if not len(pads) or not data.ncon:
        return False
    g = data.contact.geom
    near = data.contact.dist < 1e-3
    a, b = np.isin(g[:, 0], pads) & np.isin(g[:, 1], geoms), np.isin(g[:, 1], pads) & np.isin(g[:, 0], geoms)
    touching = set(g[near & a, 0].tolist()) | set(g[near & b, 1].tolist())
    return len(touching) == len(pads)


def _pads(model, prefix: str) -> np.ndarray:
    return np.array([g for g in range(model.ngeom) if model.geom(g).name.startswith(f"{prefix}pad_")], dtype=np.int64)


def _body_geoms(model, body: int) -> np.ndarray:
    return np.flatnonzero(model.geom_bodyid == body).astype(np.int64)


def _yaw_quat(deg: float) -> np.ndarray:
    a = np.deg2rad(deg) / 2
    return np.array([np.cos(a), 0.0, 0.0, np.sin(a)])


def _quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product of two wxyz quaternions (MuJoCo's order)."""
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array(
        [
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ]
    )


def _smoothstep(x: float) -> float:
    x = min(max(x, 0.0), 1.0)
    return x * x * (3.0 - 2.0 * x)


class SceneMotion:
    """The moves of a scene motion bound to a compiled model: :meth:`step` sets the state at time t.

    ``held_t_`` {body: the time the robot first held it (conveyor bodies), NaN before}."""

    def __init__(self, motion: dict, model, data, prefix: str = "panda/"):
        import mujoco  # deferred: the variants and the motion checks are read without MuJoCo (the CLI's help)

        check_scene_motion(motion)
        self.motion, self.model, self.data = motion, model, data
        self.pads = _pads(model, prefix)
        self.conveyors, self.displaced = [], []
        for k, m in enumerate(motion["moves"]):
            try:
                b = model.body(m["body"]).id
            except KeyError:
                raise ValueError(f"scene_motion.moves[{k}]: the model has no body {m['body']!r}") from None
            if "velocity" in m:
                j = int(model.body_jntadr[b])
                if j < 0 or model.jnt_type[j] != mujoco.mjtJoint.mjJNT_FREE:
                    raise ValueError(f"scene_motion.moves[{k}]: body {m['body']!r} has no free joint to be carried")
                qa, da = int(model.jnt_qposadr[j]), int(model.jnt_dofadr[j])
                self.conveyors.append(
                    dict(
                        name=m["body"],
                        qadr=qa,
                        dadr=da,
                        geoms=_body_geoms(model, b),
                        v=np.asarray(m["velocity"], float),
                        start=float(m.get("start", 0.0)),
                        stop=None if m.get("stop") is None else float(m["stop"]),
                        p0=data.qpos[qa : qa + 3].copy(),
                        q0=data.qpos[qa + 3 : qa + 7].copy(),
                        held=False,
                    )
                )
            else:
                mid = int(model.body_mocapid[b])
                if mid < 0:
                    raise ValueError(
                        f"scene_motion.moves[{k}]: body {m['body']!r} is not a mocap body "
                        "(build the model with the motion: task_model(..., scene_motion=...))"
                    )
                p0, q0 = data.mocap_pos[mid].copy(), data.mocap_quat[mid].copy()
                pivot = p0 if m.get("pivot") is None else np.asarray(m["pivot"], float)
                self.displaced.append(
                    dict(
                        name=m["body"],
                        mid=mid,
                        p0=p0,
                        q0=q0,
                        pivot=pivot,
                        d=np.asarray(m.get("translation", [0.0, 0.0, 0.0]), float),
                        yaw=float(m.get("yaw_deg", 0.0)),
                        start=float(m.get("start", 0.0)),
                        duration=float(m.get("duration", 0.0) or 0.0),
                    )
                )
        self.held_t_ = {c["name"]: float("nan") for c in self.conveyors}

    def step(self, t: float) -> None:
        d = self.data
        for c in self.conveyors:
            if c["held"]:
                continue
            if holding(d, self.pads, c["geoms"]):
                c["held"] = True
                self.held_t_[c["name"]] = float(t)
                continue
            end = c["stop"] if c["stop"] is not None else np.inf
            tau = min(max(t - c["start"], 0.0), end - c["start"])
            qa, da = c["qadr"], c["dadr"]
            d.qpos[qa : qa + 3] = c["p0"] + c["v"] * tau
            d.qpos[qa + 3 : qa + 7] = c["q0"]
            d.qvel[da : da + 3] = c["v"] if c["start"] <= t < end else 0.0
            d.qvel[da + 3 : da + 6] = 0.0
        for m in self.displaced:
            s = _smoothstep((t - m["start"]) / m["duration"]) if m["duration"] > 0 else float(t >= m["start"])
            a = np.deg2rad(s * m["yaw"])
            c, sn = np.cos(a), np.sin(a)
            R = np.array([[c, -sn, 0.0], [sn, c, 0.0], [0.0, 0.0, 1.0]])
            d.mocap_pos[m["mid"]] = m["pivot"] + R @ (m["p0"] - m["pivot"]) + s * m["d"]
            d.mocap_quat[m["mid"]] = _quat_mul(_yaw_quat(s * m["yaw"]), m["q0"])


class KeypointCamera:
    """The task's keypoints observed in the running simulation (module docstring: ground truth +
    optional Gaussian noise of ``noise`` metres per tag-corner coordinate, seeded).

    ``observe(t)`` -> :class:`ptcore.types.Keypoints` (``stamp`` = t, ids and order as the recipe gives them)."""

    def __init__(
        self,
        task,
        model,
        data,
        prefix: str = "panda/",
        noise: float = 0.0,
        seed: int = 0,
        options: dict | None = None,
    ):
        unit = sim_task(task)
        if not unit.tag_ids or unit.keypoints is None:
            raise ValueError(f"camera_rate: task {unit.name!r} has no tags to observe keypoints from")
        if not (np.isfinite(noise) and noise >= 0):
            raise ValueError(f"keypoint_noise: must be >= 0 metres, got {noise!r}")
        recipe = unit.keypoints  # the unit's recipe (a KeypointConfig) under ``options``
        self.recipe = dataclasses.replace(recipe, options={**recipe.options, **(options or {})})
        self.simulator = unit
        self.model, self.data, self.noise = model, data, float(noise)
        self.rng = np.random.default_rng(seed)
        self.pads = _pads(model, prefix)
        self.tags = []
        for tag_id in sorted(unit.tag_ids.values()):
            sid = model.site(f"tag_{tag_id}").id
            body = int(model.site_bodyid[sid])
            self.tags.append(
                dict(
                    id=int(tag_id), site=sid, size=tag_size(model, tag_id), geoms=_body_geoms(model, body), frozen=None
                )
            )

    def _pose(self, tag):
        d = self.data
        p, R = d.site_xpos[tag["site"]].copy(), d.site_xmat[tag["site"]].reshape(3, 3).copy()
        if self.noise > 0:
            local = tag_corners(np.zeros(3), np.eye(3), tag["size"])
            seen = tag_corners(p, R, tag["size"]) + self.rng.normal(0.0, self.noise, (4, 3))
            p = seen.mean(0)
            U, _, Vt = np.linalg.svd(local.T @ (seen - p))
            D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
            R = Vt.T @ D @ U.T
        return {"position": p.tolist(), "quaternion": Rotation.from_matrix(R).as_quat().tolist(), "size": tag["size"]}

    def observe(self, t: float):
        tags = {}
        for tag in self.tags:
            if tag["frozen"] is None and holding(self.data, self.pads, tag["geoms"]):
                tag["frozen"] = self._pose(tag)
            tags[str(tag["id"])] = tag["frozen"] if tag["frozen"] is not None else self._pose(tag)
        episode = SimpleNamespace(path="<simulation camera>", metadata={"ground_truth": {"tags": tags}})
        kp = self.simulator.ground_truth_keypoints(episode, self.recipe)
        kp.stamp = float(t)
        return kp
