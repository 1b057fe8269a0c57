"""What one replay returns (:class:`ReplayResult`) and how it is written (npz, JSON)."""

from __future__ import annotations

import json
from dataclasses import dataclass, field

import numpy as np

from ptcore.io import OutputGuard, atomic_write_text


@dataclass
class ReplayResult:
    """Outcome of one replay.

    task, success, metrics (flat dict of numbers, includes ``success``);
    t (T,) s at the policy rate; positions (T, 3) and orientations (T, 4) xyzw of the tcp;
    attractors (T, 3) the commanded attractor at each tick; phases (T,); gripper (T,) commanded
    opening (NaN without a gripper); uncertainty (T,) the policy's normalised total std;
    stiffness, damping (T, 3, 3) commanded at each tick (after stiffness lowering);
    sim_seconds, wall_seconds; controller (``native`` or ``reference``).

    At ``record_rate`` (R samples, same clock as ``t``: 0 when the policy starts): record_t (R,),
    qpos (R, nq), qvel (R, nv) of the whole model; force_t (R,) and forces (R, 3): the contact force
    on the robot and its tool, world frame, summed over contacts between robot geoms and the rest
    (``mj_contactForce``); and those contacts one by one, flat (C of them): contact_tick (C,) the
    index into record_t, contact_t (C,), contact_pos (C, 3), contact_force (C, 3) on the robot,
    world frame, contact_geom (C, 2) (robot geom id, other geom id); body_names (B,) and
    body_pos (R, B, 3), body_quat (R, B, 4) xyzw: every body's world pose, for a viewer. Contacts
    and body poses are those of the step that ended at the sample (as the controller and the
    metrics see them; qpos is the state that step reached, 1 ms later).

    A moving scene adds mocap_pos (R, nmocap, 3) and mocap_quat (R, nmocap, 4) xyzw at the record
    instants (the displaced bodies' poses, which qpos does not hold); a keypoint camera adds
    keypoint_t (K,), keypoints (K, N, 3) and keypoint_ids (N,) of the frames it observed, and
    map_update_t (U,): the frames after which the policy's count of map updates (``updates_``) grew.
    """

    task: str
    success: bool
    metrics: dict
    t: np.ndarray
    positions: np.ndarray
    orientations: np.ndarray
    attractors: np.ndarray
    phases: np.ndarray
    gripper: np.ndarray
    uncertainty: np.ndarray
    sim_seconds: float = 0.0
    wall_seconds: float = 0.0
    extra: dict = field(default_factory=dict)
    controller: str = "reference"
    stiffness: np.ndarray = field(default_factory=lambda: np.zeros((0, 3, 3)))
    damping: np.ndarray = field(default_factory=lambda: np.zeros((0, 3, 3)))
    record_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    qpos: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    qvel: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    force_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    forces: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    contact_tick: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    contact_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    contact_pos: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    contact_force: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    contact_geom: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), dtype=np.int64))
    body_names: tuple = ()
    body_pos: np.ndarray = field(default_factory=lambda: np.zeros((0, 0, 3)))
    body_quat: np.ndarray = field(default_factory=lambda: np.zeros((0, 0, 4)))
    mocap_pos: np.ndarray = field(default_factory=lambda: np.zeros((0, 0, 3)))
    mocap_quat: np.ndarray = field(default_factory=lambda: np.zeros((0, 0, 4)))
    keypoint_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    keypoints: np.ndarray = field(default_factory=lambda: np.zeros((0, 0, 3)))
    keypoint_ids: tuple = ()
    map_update_t: np.ndarray = field(default_factory=lambda: np.zeros(0))

    MOVING_ARRAYS = ("mocap_pos", "mocap_quat", "keypoint_t", "keypoints", "map_update_t")  # saved when not empty
    ARRAYS = (
        "t",
        "positions",
        "orientations",
        "attractors",
        "phases",
        "gripper",
        "uncertainty",
        "stiffness",
        "damping",
        "record_t",
        "qpos",
        "qvel",
        "force_t",
        "forces",
        "contact_tick",
        "contact_t",
        "contact_pos",
        "contact_force",
        "contact_geom",
        "body_pos",
        "body_quat",
    )

    def to_json(self) -> dict:
        return {
            "task": self.task,
            "success": bool(self.success),
            **{k: v for k, v in self.metrics.items() if k != "success"},
        }

    def save_npz(self, path) -> None:
        with OutputGuard(overwrite=True).file(path, suffix=".npz") as tmp, open(tmp, "wb") as f:
            # compressed: the body poses of a still scene repeat; names as a unicode array (no pickle)
            moving = {k: getattr(self, k) for k in self.MOVING_ARRAYS if getattr(self, k).size}
            if self.keypoint_ids:
                moving["keypoint_ids"] = np.array([str(i) for i in self.keypoint_ids], dtype=str)
            np.savez_compressed(
                f,
                body_names=np.array(self.body_names, dtype=str),
                **{k: getattr(self, k) for k in self.ARRAYS},
                **moving,
            )


def write_json(data: dict, path) -> None:
    """Write JSON atomically through the output guard (temporary file beside it, then renamed)."""
    atomic_write_text(path, json.dumps(data, indent=2))
