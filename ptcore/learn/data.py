"""Training data for behaviour cloning, read back from a ``pt generate`` dataset through its format.

:func:`read_robomimic` opens ``DATASET/robomimic/dataset.hdf5`` with h5py as robomimic does
(``swmr=True, libver="latest"``; the demos are external links into ``parts/``) and returns the
successful episodes in dataset order (``demo_0``, ``demo_1``, ...), each with the low-dimensional
observations, the commanded actions and the scene seed it was generated in.

Observation and action of the low-dimensional policy (:func:`features`):

    observation  eef_pos (3), eef_quat (4, x y z w, on the hemisphere of ``reference_quat``), gripper
                 opening (1), the episode's clock t (1, s; the policy keeps its own clock), the scene's
                 keypoints relative to the tcp (3 K: the extracted target keypoints, in the source
                 demonstration's order, minus eef_pos: where the box or the surface is from the hand,
                 the feature a reach or a wipe depends on; with eef_pos beside it nothing is lost)
    action       eq_pos - eef_pos (3), the equilibrium's velocity (3, from eq_pos of the next frame),
                 eq_quat (4, same hemisphere), stiffness and damping matrices (9 + 9), gripper command (1)

The equilibrium is predicted relative to the measured pose (the spring's stretch), so that the same
motion in another place is the same action; the clock disambiguates poses that a demonstration
visits twice (a wiping stroke going and coming back).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

__all__ = [
    "EpisodeArrays",
    "read_robomimic",
    "features",
    "observation_floor",
    "observation_noise",
    "OBS_KEYS",
    "ACTION_LAYOUT",
    "align_quat",
]

OBS_KEYS = ("eef_pos", "eef_quat", "gripper")
ACTION_LAYOUT = {"eq_delta": 3, "eq_vel": 3, "eq_quat": 4, "stiffness": 9, "damping": 9, "gripper_cmd": 1}


@dataclass
class EpisodeArrays:
    """One successful episode as the learner sees it (float64 copies of the file's float32 arrays).

    seed: the scene seed (robomimic ``demo_<k>.attrs["seed"]``; None for the source demonstration's own
    scene); key: the keypoint cache's key of its scene; fps: the recording rate."""

    name: str
    seed: int | None
    key: str
    fps: float
    timestamps: np.ndarray
    obs: dict = field(default_factory=dict)
    actions: dict = field(default_factory=dict)
    images: dict = field(default_factory=dict)  # camera -> (T, H, W, 3) uint8 (read only when asked for)

    @property
    def length(self) -> int:
        return int(len(self.timestamps))


def _demo_order(name: str) -> int:
    return int(name.split("_", 1)[1])


def read_robomimic(path, limit: int | None = None, source_key: str | None = None, cameras=()) -> list[EpisodeArrays]:
    """The first ``limit`` successful episodes of the robomimic file ``path`` (``mask/success``; all of
    them when None), read with h5py. ``source_key``: the keypoint key of every episode (the source
    demonstration's own scene) instead of its seed; ``cameras``: the RGB frames to read too
    (``obs/<camera>_image``)."""
    import h5py  # optional heavy dependency: only the learner reads HDF5

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no robomimic dataset (pt generate ... --format robomimic)")
    out = []
    with h5py.File(path, "r", swmr=True, libver="latest") as f:
        if "data" not in f:
            raise ValueError(f"{path}: no 'data' group (not a robomimic file)")
        data = f["data"]
        fps = float(json.loads(data.attrs["env_args"]).get("env_kwargs", {}).get("rate_hz", 20.0))
        names = sorted(data.keys(), key=_demo_order)
        if "mask" in f and "success" in f["mask"]:
            ok = {n.decode() if isinstance(n, bytes) else str(n) for n in f["mask/success"][()]}
            names = [n for n in names if n in ok]
        for name in names[:limit]:
            g = data[name]
            seed = int(g.attrs["seed"]) if source_key is None else None
            missing = [k for k in (*OBS_KEYS, *(f"{c}_image" for c in cameras)) if k not in g["obs"]]
            if missing or "action_dict" not in g:
                raise ValueError(f"{path}: data/{name} lacks obs/{missing[0] if missing else ''} or action_dict")
            out.append(
                EpisodeArrays(
                    name=name,
                    seed=seed,
                    key=source_key if source_key is not None else str(seed),
                    fps=fps,
                    timestamps=np.asarray(g["timestamps"][()], np.float64),
                    obs={k: np.asarray(g["obs"][k][()], np.float64) for k in OBS_KEYS},
                    actions={k: np.asarray(v[()], np.float64) for k, v in g["action_dict"].items()},
                    images={c: np.asarray(g["obs"][f"{c}_image"][()], np.uint8) for c in cameras},
                )
            )
    return out


def align_quat(q: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """``q`` (..., 4) with each quaternion's sign flipped onto the hemisphere of ``reference`` (4,)."""
    q = np.array(q, dtype=np.float64, copy=True)
    flip = (q @ np.asarray(reference, np.float64)) < 0
    q[flip] *= -1.0
    return q


MAX_KEYPOINTS = 32


def keypoint_subset(n: int, max_points: int = MAX_KEYPOINTS) -> np.ndarray:
    """Indices of at most ``max_points`` of ``n`` keypoints, evenly spaced in the extractor's order: a surface
    grid of 400 nodes would make a 1,200-column input (most of a cleaning policy's training time) of
    points that say the same thing 13 times over; AprilTag corners (a few dozen) are kept whole."""
    return np.unique(np.linspace(0, n - 1, min(n, max_points)).round().astype(int))


def observation(eef_pos, eef_quat, gripper, t, keypoints, reference_quat) -> np.ndarray:
    """The observation vector(s) of :func:`features`: rows of [eef_pos, eef_quat, gripper, t, keypoints -
    eef_pos] (the keypoints of :func:`keypoint_subset`)."""
    eef_pos, t = np.atleast_2d(eef_pos), np.reshape(t, (-1, 1))
    n = len(eef_pos)
    pts = np.asarray(keypoints, float).reshape(-1, 3)
    pts = pts[keypoint_subset(len(pts))]
    kp = (pts[None] - eef_pos[:, None, :]).reshape(n, -1)
    q = align_quat(np.atleast_2d(eef_quat), reference_quat)
    return np.hstack([eef_pos, q, np.reshape(gripper, (n, 1)), t, kp])


def observation_floor(n_keypoints: int) -> np.ndarray:
    """The smallest spread each observation column is standardised by: 1 cm for positions and keypoints,
    0.02 for a quaternion component (~2 deg), 5 mm of finger opening, 1 s of clock. A column that barely
    varies in the training set (the orientation of a demonstration that keeps it, the keypoints of one
    scene) would otherwise be divided by its tiny std, and a millimetre off the data in closed loop
    would be tens of standard deviations: the network's input far outside anything it was fitted on."""
    return np.concatenate([np.full(3, 0.01), np.full(4, 0.02), [0.005], [1.0], np.full(3 * n_keypoints, 0.01)])


def observation_noise(n_keypoints: int) -> tuple[np.ndarray, tuple, tuple]:
    """The training noise of the observation columns (noise injection, :class:`ptcore.learn.BCConfig`) and
    its link to the actions: 5 mm on the tcp position, with the equilibrium's offset corrected by as much
    (the perturbed pose is taught to return to the demonstrated equilibrium), 0.01 on the quaternion, 5 mm
    on the finger opening and 1 mm on the keypoints, with the actions unchanged; the keypoints' columns
    (relative to the tcp) move with the tcp's noise (the third element). Without it the
    policy copies its own past (the finger opening follows the last gripper command, the tcp the last
    equilibrium) and a first small error in closed loop runs away."""
    noise = np.concatenate([np.full(3, 0.005), np.full(4, 0.01), [0.005], [0.0], np.full(3 * n_keypoints, 0.001)])
    moved = tuple((i, 9 + 3 * k + i, -1.0) for k in range(n_keypoints) for i in range(3))  # keypoints - eef_pos
    return noise, tuple((i, i, 1.0) for i in range(3)), moved


def features(ep: EpisodeArrays, keypoints: np.ndarray, reference_quat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(observations (T, 9 + 3K), actions (T, 29)) of one episode (module docstring)."""
    a = ep.actions
    pos, eq = ep.obs["eef_pos"], a["eq_pos"]
    X = observation(pos, ep.obs["eef_quat"], ep.obs["gripper"][:, 0], ep.timestamps, keypoints, reference_quat)
    nxt = np.vstack([eq[1:], eq[-1:]])  # the equilibrium one frame on: its velocity (zero at the last frame)
    vel = (nxt - eq) * ep.fps
    Y = np.hstack(
        [
            eq - pos,
            vel,
            align_quat(a["eq_quat"], reference_quat),
            a["stiffness_matrix"],
            a["damping_matrix"],
            a["gripper_cmd"],
        ]
    )
    return X, Y
