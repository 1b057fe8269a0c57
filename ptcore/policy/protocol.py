"""What the replay needs of a policy: the contract every policy kind implements.

:func:`ptcore.sim.replay.replay` drives a fitted policy through two things only, written down
here as :class:`typing.Protocol` classes (structural: a policy does not inherit from them):

- :class:`ReplayPolicy`: ``predict(x, phase, orientation=None, gripper=None)`` at one query
  (x (3,), a scalar phase, the robot's current orientation (4,) x, y, z, w and gripper opening)
  or at M queries ((M, 3), (M,)), returning a :class:`PolicyCommand`; and the start of the
  motion it was fitted on: ``start_position_`` (3,) m, ``start_orientation_`` (4,) xyzw or None,
  ``start_gripper_`` (float m or None) and ``duration_`` (s, the nominal time from phase 0 to 1).
- :class:`PolicyCommand`: what ``predict`` returns, float64 arrays with M rows (the replay reads
  row 0 of a one-query call). :data:`COMMAND_SHAPES` lists the shapes and
  :func:`check_command` checks them.
- ``predict_tick(x, phase, orientation=None, gripper=None)`` (optional): the one-query command as
  a :class:`TickCommand`, bit for bit the row of ``predict``'s; the replay calls it at every tick
  where a policy has it (:class:`ptcore.policy.GPPolicy` does) and :func:`tick_command` of
  ``predict``'s result where not.
- :class:`ObservingPolicy` (optional): ``observe(t, keypoints=None)`` is called at every policy
  tick before ``predict``, with the camera's keypoints when a frame arrived; ``updates_`` (a
  sequence, one entry per map update) is counted into the replay's metrics.

The replay's law: the attractor is x_d = x_ref + ``attractor_delta``, moving on with
``velocity`` until the next tick; ``stiffness``/``damping`` are the Cartesian gains (symmetric
positive definite), the rotational gains are scaled by ``stiffness_scale``; the phase integrates
``phase_rate``. A policy must bring the robot to rest at its goal: at ``end_position_``-like
states at phase 1 its ``velocity`` is ~0 (the sweep in ``tests/test_policy_contract.py`` checks
every kind). :class:`ptcore.policy.GPPolicy`, :class:`ptcore.policy.TransportedPolicy`,
:class:`ptcore.OnlinePolicy` and the fused policy of :func:`ptcore.library.fuse` implement it; a
learned policy does by providing the same members.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol, runtime_checkable

import numpy as np

__all__ = [
    "COMMAND_SHAPES",
    "ObservingPolicy",
    "PolicyCommand",
    "ReplayPolicy",
    "TickCommand",
    "check_command",
    "tick_command",
]

#: field -> shape after the leading M, and whether the field may be None
COMMAND_SHAPES: dict[str, tuple[tuple[int, ...], bool]] = {
    "velocity": ((3,), False),  # commanded velocity, m/s
    "attractor_delta": ((3,), False),  # x_d - x_ref, m
    "phase_rate": ((), False),  # ds/dt, 1/s
    "orientation": ((4,), True),  # desired x, y, z, w (None: hold the current one)
    "stiffness": ((3, 3), False),  # Cartesian stiffness, N/m, SPD
    "damping": ((3, 3), False),  # Cartesian damping, N s/m, SPD
    "stiffness_scale": ((), False),  # factor on the rotational gains (1 = not lowered)
    "gripper": ((), True),  # desired opening, m (None: no gripper command)
    "uncertainty": ((), False),  # normalised total std in [0, 1], logged
}


@runtime_checkable
class PolicyCommand(Protocol):
    """What :meth:`ReplayPolicy.predict` returns at M queries (:data:`COMMAND_SHAPES`)."""

    velocity: np.ndarray
    attractor_delta: np.ndarray
    phase_rate: np.ndarray
    orientation: np.ndarray | None
    stiffness: np.ndarray
    damping: np.ndarray
    stiffness_scale: np.ndarray
    gripper: np.ndarray | None
    uncertainty: np.ndarray


class TickCommand:
    """One query's command as the replay's tick reads it: ``velocity`` (3,) and ``stiffness``,
    ``damping`` (3, 3) float64 arrays (new at every query: the replay's log keeps them),
    ``attractor_delta`` and ``orientation`` (xyzw, or None) sequences of floats, ``phase_rate``,
    ``stiffness_scale``, ``gripper`` (or None) and ``uncertainty`` floats; the meanings of
    :data:`COMMAND_SHAPES`."""

    __slots__ = (
        "velocity",
        "attractor_delta",
        "phase_rate",
        "orientation",
        "stiffness",
        "damping",
        "stiffness_scale",
        "gripper",
        "uncertainty",
    )

    def __init__(
        self,
        velocity,
        attractor_delta,
        phase_rate,
        orientation,
        stiffness,
        damping,
        stiffness_scale,
        gripper,
        uncertainty,
    ):
        self.velocity, self.attractor_delta, self.phase_rate = velocity, attractor_delta, phase_rate
        self.orientation, self.stiffness, self.damping = orientation, stiffness, damping
        self.stiffness_scale, self.gripper, self.uncertainty = stiffness_scale, gripper, uncertainty


def tick_command(out) -> TickCommand:
    """Row 0 of a :class:`PolicyCommand` as a :class:`TickCommand` (the same numbers)."""
    return TickCommand(
        out.velocity[0],
        out.attractor_delta[0],
        float(out.phase_rate[0]),
        None if out.orientation is None else out.orientation[0],
        out.stiffness[0],
        out.damping[0],
        float(out.stiffness_scale[0]),
        None if out.gripper is None else float(out.gripper[0]),
        float(out.uncertainty[0]),
    )


@runtime_checkable
class ReplayPolicy(Protocol):
    """A fitted policy the replay can run (module docstring). ``isinstance(p, ReplayPolicy)`` is
    True for a fitted policy of any kind (an unfitted one lacks the trailing-underscore members)."""

    @property
    def start_position_(self) -> np.ndarray: ...

    @property
    def start_orientation_(self) -> np.ndarray | None: ...

    @property
    def start_gripper_(self) -> float | None: ...

    @property
    def duration_(self) -> float: ...

    def predict(self, x, phase, orientation=None, gripper=None) -> PolicyCommand: ...


@runtime_checkable
class ObservingPolicy(ReplayPolicy, Protocol):
    """A policy that follows a keypoint stream during the replay (module docstring)."""

    @property
    def updates_(self) -> Sequence: ...

    def observe(self, t: float, keypoints=None): ...


def check_command(out, m: int = 1, name: str = "predict") -> None:
    """Raise a one-line ValueError naming the field when ``out`` is not a :class:`PolicyCommand`
    of ``m`` float64 rows with :data:`COMMAND_SHAPES` and finite values."""
    for field, (shape, optional) in COMMAND_SHAPES.items():
        if not hasattr(out, field):
            raise ValueError(f"{name}: the command has no field {field!r}")
        v = getattr(out, field)
        if v is None:
            if optional:
                continue
            raise ValueError(f"{name}: {field} is None (it is required)")
        if not isinstance(v, np.ndarray) or v.dtype != np.float64:
            raise ValueError(
                f"{name}: {field} must be a float64 array, got {type(v).__name__} {getattr(v, 'dtype', '')}"
            )
        if v.shape != (m, *shape):
            raise ValueError(f"{name}: {field} has shape {v.shape}, expected {(m, *shape)}")
        if not np.all(np.isfinite(v)):
            raise ValueError(f"{name}: {field} has non-finite values")
