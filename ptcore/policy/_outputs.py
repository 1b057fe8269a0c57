"""What a policy returns: its commands at a batch of queries and a rollout."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

GRAD_PEAK = np.sqrt(2.0) * np.exp(-0.5)  # max over r of |d/dr (1 - exp(-r^2))| in scaled units


@dataclass
class PolicyOutput:
    """What the policy commands at M queries (x, s). Arrays are (M, ...) float64.

    velocity:          (M, 3) commanded velocity = gp_velocity + stabilization, m/s
    gp_velocity:       (M, 3) GP posterior mean of the velocity labels
    stabilization:     (M, 3) pull towards the labels (minus gradient of the epistemic variance)
    attractor_delta:   (M, 3) x_d - x = K^-1 D velocity, clipped: under the impedance law
                       F = K (x_d - x) - D xdot the steady-state velocity is then ``velocity``
    phase_rate:        (M,) ds/dt, 1/s
    support:           (M,) ~1 on the labels, ~0 far from them
    orientation:       (M, 4) desired xyzw, or None without orientation labels
    stiffness, damping:(M, 3, 3) (after the optional uncertainty lowering; the defaults without labels)
    stiffness_scale:   (M,) factor applied to the stiffness (1 = not lowered)
    gripper:           (M,) desired opening, or None
    epistemic_var:     (M, 3) GP posterior variance of the velocity, (m/s)^2
    label_var:         (M, 3) transported-label velocity variance at the query, (m/s)^2
    total_var:         (M, 3) epistemic_var + label_var (the paper's sum)
    uncertainty:       (M,) normalised total std in [0, 1] (1 = prior level)
    """

    velocity: np.ndarray
    gp_velocity: np.ndarray
    stabilization: np.ndarray
    attractor_delta: np.ndarray
    phase_rate: np.ndarray
    support: np.ndarray
    orientation: np.ndarray | None
    stiffness: np.ndarray | None
    damping: np.ndarray | None
    stiffness_scale: np.ndarray
    gripper: np.ndarray | None
    epistemic_var: np.ndarray
    label_var: np.ndarray
    total_var: np.ndarray
    uncertainty: np.ndarray


@dataclass
class Rollout:
    """An integrated trajectory of the policy: t (T,), positions (T, 3), phases (T,),
    velocities (T, 3), orientations (T, 4) or None, total_std (T, 3)."""

    t: np.ndarray
    positions: np.ndarray
    phases: np.ndarray
    velocities: np.ndarray
    orientations: np.ndarray | None = None
    total_std: np.ndarray | None = None
    extra: dict = field(default_factory=dict)
