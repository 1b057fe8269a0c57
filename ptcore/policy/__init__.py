"""Policies fitted on (transported) demonstration labels: :class:`GPPolicy`, a GP dynamical system
on (position, phase) with epistemic + transported-label velocity uncertainty."""

from ptcore.policy.gp_policy import GPPolicy, PolicyOutput, Rollout, slerp

__all__ = ["GPPolicy", "PolicyOutput", "Rollout", "slerp"]
