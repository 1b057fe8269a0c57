"""The policy at one query, the replay's per-tick path: the same numbers as the batched
:meth:`GPPolicy.predict` (to rounding, ~1e-12 relative) at a fraction of the cost."""

from __future__ import annotations

import math

import numpy as np
from scipy.linalg import cho_solve

from ptcore._threads import single_threaded
from ptcore.policy._algebra import _slerp_one, _solve_spd3, _spd_one
from ptcore.policy._outputs import GRAD_PEAK as _GRAD_PEAK
from ptcore.policy._outputs import PolicyOutput


class _OneQuery:
    """What :meth:`predict_one` reads at every query, laid out once per fitted GP.

    ``B`` = [alpha | (K + noise)^-1 | velocity_var | 1] (N, C + N + 4): one matrix-vector product
    with the kernel row gives every channel's mean, the weights (K + noise)^-1 k of the variance and
    its gradient, and the label-variance weights' sums. The explicit inverse (from the Cholesky
    factor, symmetrised) costs N^2 floats once; its rounding (~cond eps, cond <= 1 + N / noise) is
    far below what a variance in [0, 1] resolves."""

    def __init__(self, policy):
        gp = policy.gp_
        self.gp, self.alpha = gp, gp.alpha_
        self.U = np.ascontiguousarray(gp.U_)
        self.U_sq = (self.U * self.U).sum(1)
        n, c = gp.alpha_.shape
        with single_threaded():
            inv = cho_solve(gp.chol_, np.eye(n), check_finite=False)
        self.B = np.ascontiguousarray(
            np.hstack([gp.alpha_, 0.5 * (inv + inv.T), policy.velocity_var_, np.ones((n, 1))])
        )
        self.w = slice(c, c + n)
        self.lv = slice(c + n, c + n + 3)
        self.length_scales = policy.length_scales_
        self.scale, self.mean = policy.channel_scale_, policy.channel_mean_
        ch = policy.channels_
        span = lambda name: slice(*ch[name]) if name in ch else None
        self.vel, self.support = span("velocity"), ch["support"][0]
        self.rate = ch["phase_rate"][0]
        self.orientation, self.stiffness, self.damping = span("orientation"), span("stiffness"), span("damping")
        self.gripper = ch["gripper"][0] if "gripper" in ch else None
        v_scale = policy.channel_scale_[self.vel]
        self.v_scale_sq = v_scale**2
        self.v_scale_sq_sum = float(self.v_scale_sq.sum())
        self.has_label_var = bool(np.any(policy.velocity_var_))


def predict_one(policy, x: np.ndarray, s: float, orientation=None, gripper=None) -> PolicyOutput:
    """:meth:`GPPolicy.predict` at one query (x (3,), s), the same numbers (to rounding: ~1e-12 relative)
    at a fraction of the cost: a replay asks 100 times a simulated second. One product of the
    kernel row with :class:`_OneQuery`'s matrix gives the channels' means, the variance weights
    and the label-variance weights; the 3 x 3 algebra runs on scalars (the eigen-decomposition
    of the SPD projection only when an eigenvalue needs clipping)."""
    c = policy._one_query_cache()
    u = np.empty(4)
    u[:3] = x
    u[3] = s
    u /= c.length_scales
    # the kernel as ptcore.kernels.SEKernel evaluates it (|u|^2 + |u_i|^2 - 2 u.u_i), for the same rounding
    d2 = (u * u).sum() + c.U_sq - 2.0 * (c.U @ u)
    k = np.exp(-0.5 * np.maximum(d2, 0.0, out=d2), out=d2)
    r = k @ c.B
    C = len(c.scale)
    y = r[:C] * c.scale + c.mean  # every channel, in its own units
    kw = k * r[c.w]  # k_i ((K + noise)^-1 k)_i
    kw_sum = float(kw.sum())
    var = min(max(1.0 - kw_sum, 0.0), 1.0)
    grad_var = 2.0 * (kw_sum * u - kw @ c.U)  # -2 sum_i dk_i/du w_i, dk_i/du = -k_i (u - u_i)
    gp_vel = y[c.vel]
    stab = -(policy.stabilization / _GRAD_PEAK) * grad_var[:3]
    vel = gp_vel + stab
    nominal_rate = 1.0 / policy.duration_
    rate = float(y[c.rate]) - (policy.phase_stabilization * nominal_rate / _GRAD_PEAK) * float(grad_var[3])
    support = min(max(float(y[c.support]), 0.0), 1.0)
    epistemic = var * c.v_scale_sq
    if not c.has_label_var:
        label_var = np.zeros(3)
    elif r[-1] > 1e-200:
        label_var = r[c.lv] / r[-1]  # the kernel weights normalised: what _label_var computes
    else:  # every weight underflows far from the labels: _label_var's log-space form
        label_var = policy._label_var(u[None])[0]
    total = epistemic + label_var
    uncertainty = math.sqrt(min(max(float(total.sum()) / c.v_scale_sq_sum, 0.0), 1.0))
    k_scale = 1.0
    if policy.lower_stiffness and uncertainty > policy.uncertainty_threshold:  # the rule only where it lowers
        k_scale = float(policy.stiffness_scale(uncertainty))
    K = (
        _spd_one(y[c.stiffness], policy.stiffness_min_eig_)
        if c.stiffness is not None
        else policy.default_stiffness_.copy()
    )
    D = _spd_one(y[c.damping], policy.damping_min_eig_) if c.damping is not None else policy.default_damping_.copy()
    K *= k_scale
    D *= math.sqrt(k_scale)
    lim = policy.attractor_limit
    delta = np.minimum(np.maximum(_solve_spd3(K, D @ vel), -lim), lim)

    q = None
    if c.orientation is not None:
        q = y[c.orientation]
        q = q / max(math.sqrt(float(q @ q)), 1e-12)
        if orientation is not None:
            q = _slerp_one(np.asarray(orientation, dtype=np.float64).reshape(4), q, support)
        q = q[None]
    g = None
    if c.gripper is not None:
        g = float(y[c.gripper])
        if gripper is not None:
            g = g + (1.0 - support) * (gripper if isinstance(gripper, float) else float(np.reshape(gripper, -1)[0]))
        g = np.array([g])
    return PolicyOutput(
        velocity=vel[None],
        gp_velocity=gp_vel[None],
        stabilization=stab[None],
        attractor_delta=delta[None],
        phase_rate=np.array([rate]),
        support=np.array([support]),
        orientation=q,
        stiffness=K[None],
        damping=D[None],
        stiffness_scale=np.array([k_scale]),
        gripper=g,
        epistemic_var=epistemic[None],
        label_var=label_var[None],
        total_var=total[None],
        uncertainty=np.array([uncertainty]),
    )
