"""The policy at one query, the replay's per-tick path: the same numbers as the batched
:meth:`GPPolicy.predict` (to rounding, ~1e-12 relative) at a fraction of the cost.

Per query: five numpy calls on the N labels (the kernel row, written into buffers laid out once),
one matrix-vector product with every channel's weights, the variance's sum and gradient, one
affine map to the channels' units; everything on 3-6 numbers then runs on Python floats (numpy
costs ~1 us a call on arrays that small), and the only arrays made are the result's. The sums
over the labels and the 3-6 number sums keep the array form's calls and order of operations, so
they round alike: a replay through contact amplifies even the last bit."""

from __future__ import annotations

import math

import numpy as np
from scipy.linalg import cho_solve

from ptcore._threads import single_threaded
from ptcore.policy._algebra import _slerp_one, _solve_spd3, _spd_one
from ptcore.policy._outputs import GRAD_PEAK as _GRAD_PEAK
from ptcore.policy._outputs import PolicyOutput
from ptcore.policy.protocol import TickCommand


class _OneQuery:
    """What :func:`predict_one` reads at every query, laid out once per fitted GP.

    ``B`` = [alpha | (K + noise)^-1 | velocity_var | 1] (N, C + N + 4): one matrix-vector product
    with the kernel row gives every channel's mean, the weights (K + noise)^-1 k of the variance and
    its gradient, and the label-variance weights' sums. The explicit inverse (from the Cholesky
    factor, symmetrised) costs N^2 floats once; its rounding (~cond eps, cond <= 1 + N / noise) is
    far below what a variance in [0, 1] resolves."""

    def __init__(self, policy):
        gp = policy.gp_
        self.gp, self.alpha = gp, gp.alpha_
        self.U = np.ascontiguousarray(gp.U_)
        n, c = gp.alpha_.shape
        self.half_U_sq = 0.5 * (self.U * self.U).sum(1)  # |u_i|^2 / 2 (halving is exact)
        with single_threaded():
            inv = cho_solve(gp.chol_, np.eye(n), check_finite=False)
        self.B = np.ascontiguousarray(
            np.hstack([gp.alpha_, 0.5 * (inv + inv.T), policy.velocity_var_, np.ones((n, 1))])
        )
        self.n_channels = c
        self.w = slice(c, c + n)
        self.length_scales = policy.length_scales_
        self.length_scale_values = tuple(policy.length_scales_.tolist())
        self.scale, self.mean = policy.channel_scale_, policy.channel_mean_
        ch = policy.channels_
        span = lambda name: slice(*ch[name]) if name in ch else None
        self.vel, self.support = span("velocity"), ch["support"][0]
        self.rate = ch["phase_rate"][0]
        self.orientation, self.stiffness, self.damping = span("orientation"), span("stiffness"), span("damping")
        self.gripper = ch["gripper"][0] if "gripper" in ch else None
        v_scale = policy.channel_scale_[self.vel]
        self.v_scale_sq = v_scale**2
        self.v_scale_sq_values = tuple(self.v_scale_sq.tolist())
        self.v_scale_sq_sum = float(self.v_scale_sq.sum())
        self.has_label_var = bool(np.any(policy.velocity_var_))
        # per-query buffers: the kernel row, its scratch, the product with B, the variance weights
        self.k = np.empty(n)
        self.k_tmp = np.empty(n)
        self.r = np.empty(c + n + 4)
        self.kw = np.empty(n)
        self.y = np.empty(c)


def _kernel_row(c: _OneQuery, u: np.ndarray, uu: float) -> np.ndarray:
    """exp(-|u - u_i|^2 / 2) over the labels into ``c.k``, with the rounding of
    ptcore.kernels.SEKernel (|u|^2 + |u_i|^2 - 2 u.u_i, clipped at 0), every term halved (exact)."""
    k, tmp = c.k, c.k_tmp
    np.add(c.half_U_sq, 0.5 * uu, out=tmp)
    np.dot(c.U, u, out=k)
    np.subtract(k, tmp, out=k)  # -d2 / 2
    np.minimum(k, 0.0, out=k)
    return np.exp(k, out=k)


def _query(policy, x: np.ndarray, s: float, orientation, gripper) -> tuple:
    """Every output of one query, as Python floats and lists (the velocity and damping as the
    arrays D vel was computed from): the work :func:`predict_one` and :func:`predict_tick` share."""
    c = policy._one_query_cache()
    x0, x1, x2 = x.tolist()
    l0, l1, l2, l3 = c.length_scale_values
    u0, u1, u2, u3 = x0 / l0, x1 / l1, x2 / l2, s / l3
    u = np.array((u0, u1, u2, u3))
    k = _kernel_row(c, u, u0 * u0 + u1 * u1 + u2 * u2 + u3 * u3)
    r = np.dot(k, c.B, out=c.r)
    C = c.n_channels
    y = np.multiply(r[:C], c.scale, out=c.y)
    y += c.mean  # every channel, in its own units
    kw = np.multiply(k, r[c.w], out=c.kw)  # k_i ((K + noise)^-1 k)_i
    kw_sum = float(kw.sum())
    g0, g1, g2, g3 = (kw @ c.U).tolist()  # sum_i kw_i u_i
    var = min(max(1.0 - kw_sum, 0.0), 1.0)
    # grad var = -2 sum_i dk_i/du w_i, dk_i/du = -k_i (u - u_i)
    g0, g1, g2, g3 = (
        2.0 * (kw_sum * u0 - g0),
        2.0 * (kw_sum * u1 - g1),
        2.0 * (kw_sum * u2 - g2),
        2.0 * (kw_sum * u3 - g3),
    )
    yv = y.tolist()
    v = c.vel.start
    gp_vel = yv[v : v + 3]
    a = -(policy.stabilization / _GRAD_PEAK)
    stab = [a * g0, a * g1, a * g2]
    vel = [gp_vel[0] + stab[0], gp_vel[1] + stab[1], gp_vel[2] + stab[2]]
    nominal_rate = 1.0 / policy.duration_
    rate = yv[c.rate] - (policy.phase_stabilization * nominal_rate / _GRAD_PEAK) * g3
    support = min(max(yv[c.support], 0.0), 1.0)
    epistemic = [var * vs for vs in c.v_scale_sq_values]
    label_var = _label_var(policy, c, r, u)
    total = [epistemic[0] + label_var[0], epistemic[1] + label_var[1], epistemic[2] + label_var[2]]
    uncertainty = math.sqrt(min(max((total[0] + total[1] + total[2]) / c.v_scale_sq_sum, 0.0), 1.0))
    k_scale = 1.0
    if policy.lower_stiffness and uncertainty > policy.uncertainty_threshold:  # the rule only where it lowers
        k_scale = _stiffness_scale(policy, uncertainty)
    K = _gain(yv, c.stiffness, policy.stiffness_min_eig_, policy.default_stiffness_, k_scale)
    D = _gain(yv, c.damping, policy.damping_min_eig_, policy.default_damping_, math.sqrt(k_scale))
    vel_a, D_a = np.array(vel), np.array(D)
    delta = _attractor_delta(K, D_a @ vel_a, policy.attractor_limit)
    q = None if c.orientation is None else _orientation(yv, c.orientation, orientation, support)
    g = None if c.gripper is None else _gripper(yv[c.gripper], gripper, support)
    return vel_a, gp_vel, stab, delta, rate, support, q, K, D_a, k_scale, g, epistemic, label_var, total, uncertainty


def predict_one(policy, x: np.ndarray, s: float, orientation=None, gripper=None) -> PolicyOutput:
    """:meth:`GPPolicy.predict` at one query (x (3,), s), the same numbers (to rounding: ~1e-12 relative)
    at a fraction of the cost: a replay asks 100 times a simulated second. One product of the
    kernel row with :class:`_OneQuery`'s matrix gives the channels' means, the variance weights
    and the label-variance weights; the 3 x 3 algebra runs on scalars (the eigen-decomposition
    of the SPD projection only when an eigenvalue needs clipping)."""
    vel, gp_vel, stab, delta, rate, support, q, K, D, k_scale, g, epistemic, label_var, total, unc = _query(
        policy, x, s, orientation, gripper
    )
    return PolicyOutput(
        velocity=vel[None],
        gp_velocity=np.array((gp_vel,)),
        stabilization=np.array((stab,)),
        attractor_delta=np.array((delta,)),
        phase_rate=np.array((rate,)),
        support=np.array((support,)),
        orientation=None if q is None else np.array((q,)),
        stiffness=np.array((K,)),
        damping=D[None],
        stiffness_scale=np.array((k_scale,)),
        gripper=None if g is None else np.array((g,)),
        epistemic_var=np.array((epistemic,)),
        label_var=np.array((label_var,)),
        total_var=np.array((total,)),
        uncertainty=np.array((unc,)),
    )


def predict_tick(policy, x: np.ndarray, s: float, orientation=None, gripper=None) -> TickCommand:
    """:func:`predict_one`'s command, bit for bit, as the replay's tick reads it (a
    :class:`ptcore.policy.protocol.TickCommand`): no arrays for the fields a replay does not read."""
    vel, _, _, delta, rate, _, q, K, D, k_scale, g, _, _, _, unc = _query(policy, x, s, orientation, gripper)
    return TickCommand(vel, delta, rate, q, np.array(K), D, k_scale, g, unc)


def _stiffness_scale(policy, uncertainty: float) -> float:
    """``GPPolicy.stiffness_scale`` of one uncertainty above the threshold, on floats (the same
    operations: clip, then the linear rule)."""
    frac = min(max((1.0 - uncertainty) / (1.0 - policy.uncertainty_threshold), 0.0), 1.0)
    f = policy.min_stiffness_fraction
    return f + (1 - f) * frac


def _label_var(policy, c: _OneQuery, r: np.ndarray, u: np.ndarray) -> list:
    """The transported labels' velocity variance at the query (3 floats): the kernel weights'
    normalised sums, as ``GPPolicy._label_var`` computes them."""
    if not c.has_label_var:
        return [0.0, 0.0, 0.0]
    v0, v1, v2, total = r[-4:].tolist()
    if total > 1e-200:
        return [v0 / total, v1 / total, v2 / total]
    return policy._label_var(u[None])[0].tolist()  # every weight underflows far from the labels: the log-space form


def _gain(yv: list, span: slice | None, min_eig: float, default: np.ndarray, factor: float) -> list:
    """A stiffness or damping matrix (3 x 3 nested lists): the SPD projection of the channel's
    upper triangle (or the default without one), times ``factor``."""
    M = default.tolist() if span is None else _spd_one(yv[span.start : span.stop], min_eig)
    if factor != 1.0:
        M = [[factor * m for m in row] for row in M]
    return M


def _attractor_delta(K: list, Dv: np.ndarray, limit: float) -> list:
    """K^-1 (D vel) for one symmetric positive definite K (3 x 3 nested lists), clipped to +-limit
    per axis. D vel comes as numpy's product (BLAS may fuse its multiply-adds: a sum on floats
    would round differently, and a replay through contact amplifies that)."""
    x0, x1, x2 = _solve_spd3(K, Dv.tolist())
    return [min(max(x0, -limit), limit), min(max(x1, -limit), limit), min(max(x2, -limit), limit)]


def _orientation(yv: list, span: slice, current, support: float) -> list:
    """The commanded xyzw (4 floats): the GP's unit quaternion, slerped from the current one (an
    array (4,), a list or None) by the support."""
    q = yv[span.start : span.stop]
    norm = max(math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]), 1e-12)
    q = [v / norm for v in q]
    if current is not None:
        if type(current) is list:
            q0 = current
        elif type(current) is np.ndarray and current.shape == (4,):
            q0 = current.tolist()
        else:
            q0 = np.asarray(current, dtype=np.float64).reshape(4).tolist()
        q = _slerp_one(q0, q, support)
    return q


def _gripper(g: float, current, support: float) -> float:
    """The commanded opening: the GP's, plus the current one where the support is low."""
    if current is not None:
        g = g + (1.0 - support) * (current if isinstance(current, float) else float(np.reshape(current, -1)[0]))
    return g
