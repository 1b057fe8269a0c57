"""One generated episode as the dataset writers take it (LeRobot, robomimic, MCAP).

A `RecordedEpisode` is what `pt generate` records while it replays a transported policy at the
recording rate: the cameras' frames, the robot's low-dimensional state, the commanded action, the
simulator's full state and the outcome. Every per-step array has the same first length T, the
number of recorded frames; per-step arrays are float32 except `states` (float64, MuJoCo's own
precision) and images (uint8). Dataset writers turn it into their own layout and never change it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

# The low-dimensional observation keys a simulated arm task records, with their widths. A task may
# add its own keys (e.g. "keypoints": the scene's keypoints, flattened); writers keep every key.
LOW_DIM_KEYS = {
    "joint_pos": 7,  # rad
    "joint_vel": 7,  # rad/s
    "eef_pos": 3,  # m, robot base frame
    "eef_quat": 4,  # x, y, z, w
    "eef_vel": 6,  # linear m/s then angular rad/s, base frame
    "gripper": 1,  # opening, m (0 for a tool without fingers)
}

# The commanded action, in the order a writer concatenates it into one "action" vector.
ACTION_KEYS = {
    "eq_pos": 3,  # the impedance controller's equilibrium position, m
    "eq_quat": 4,  # its orientation, x, y, z, w
    "stiffness": 6,  # translational then rotational diagonal stiffness (N/m, Nm/rad)
    "damping": 6,  # the same for damping
    "gripper_cmd": 1,  # commanded opening, m
}


@dataclass
class RecordedEpisode:
    """task:           the task's name
    index:          the generator's number for this attempt, unique in its dataset over all runs and stable
                    under resume (the writers number each split 0, 1, ... themselves and record this beside it)
    seed:           the seed of the scene drawn from the task's scene distribution
    source:         the source demonstration (file name)
    success:        the replay's task success
    failure_reason: why it failed (None on success), a short stable string usable as a count key
    fps:            the recording rate, Hz
    timestamps:     (T,) float64 seconds from the episode's start
    images:         camera name -> (T, H, W, 3) uint8 RGB
    depth:          camera name -> (T, H, W) float32 metres (may be empty)
    low_dim:        observation key -> (T, k) float32 (LOW_DIM_KEYS and the task's own)
    actions:        action key -> (T, k) float32 (ACTION_KEYS; extra keys such as "joint_torque" allowed)
    states:         (T, nq + nv) float64 MuJoCo qpos then qvel (robomimic's "states")
    metrics:        the task's replay metrics
    label_std:      (T,) float32 the transported labels' position std at the commanded point, m
    env_args:       the simulator's description for robomimic's data.attrs["env_args"]
    """

    task: str
    index: int
    seed: int
    source: str
    success: bool
    failure_reason: str | None
    fps: float
    timestamps: np.ndarray
    images: dict[str, np.ndarray] = field(default_factory=dict)
    depth: dict[str, np.ndarray] = field(default_factory=dict)
    low_dim: dict[str, np.ndarray] = field(default_factory=dict)
    actions: dict[str, np.ndarray] = field(default_factory=dict)
    states: np.ndarray | None = None
    metrics: dict[str, float] = field(default_factory=dict)
    label_std: np.ndarray | None = None
    env_args: dict = field(default_factory=dict)

    @property
    def length(self) -> int:
        return int(len(self.timestamps))

    def action_vector(self) -> tuple[np.ndarray, list[str]]:
        """The actions concatenated in their key order, (T, sum k) float32, and a name per column."""
        names = [f"{key}_{i}" for key, a in self.actions.items() for i in range(np.shape(a)[1])]
        return np.concatenate([np.asarray(a, np.float32) for a in self.actions.values()], axis=1), names

    def state_vector(self) -> tuple[np.ndarray, list[str]]:
        """The low-dimensional observation concatenated in key order, (T, sum k) float32, and column names."""
        names = [f"{key}_{i}" for key, a in self.low_dim.items() for i in range(np.shape(a)[1])]
        return np.concatenate([np.asarray(a, np.float32) for a in self.low_dim.values()], axis=1), names

    def validate(self) -> None:
        """Raise ValueError naming the field whose length or dtype is off."""
        n = self.length
        for group in ("images", "depth", "low_dim", "actions"):
            for key, a in getattr(self, group).items():
                if len(a) != n:
                    raise ValueError(f"episode {self.index}: {group}[{key!r}] has {len(a)} frames, timestamps {n}")
        for key, a in self.images.items():
            if a.dtype != np.uint8 or a.ndim != 4 or a.shape[-1] != 3:
                raise ValueError(
                    f"episode {self.index}: images[{key!r}] must be (T, H, W, 3) uint8, got {a.shape} {a.dtype}"
                )
        if self.states is not None and len(self.states) != n:
            raise ValueError(f"episode {self.index}: states has {len(self.states)} frames, timestamps {n}")
