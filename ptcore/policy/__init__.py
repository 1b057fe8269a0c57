"""Policies fitted on (transported) demonstration labels: :class:`GPPolicy`, a GP dynamical system
on (position, phase) with epistemic + transported-label velocity uncertainty; and
:class:`TransportedPolicy`, a fitted policy pushed through a transportation map without a refit.
:class:`ReplayPolicy` (:mod:`ptcore.policy.protocol`) is what the replay needs of any policy."""

from ptcore.policy.gp_policy import GPPolicy, PolicyOutput, Rollout, slerp
from ptcore.policy.protocol import COMMAND_SHAPES, ObservingPolicy, PolicyCommand, ReplayPolicy, check_command
from ptcore.policy.transported import TransportedOutput, TransportedPolicy

__all__ = [
    "GPPolicy",
    "PolicyOutput",
    "Rollout",
    "slerp",
    "TransportedPolicy",
    "TransportedOutput",
    "ReplayPolicy",
    "ObservingPolicy",
    "PolicyCommand",
    "COMMAND_SHAPES",
    "check_command",
]
