"""The policy at one query, the replay's per-tick path: the same numbers as the batched
:meth:`GPPolicy.predict` (to rounding, ~1e-12 relative) at a fraction of the cost.

Per query, on the labels near the query's phase: the kernel row (three numpy calls into buffers
laid out once), one matrix-vector product with every channel's weights (in the channels' units),
one for the variance's sum and gradient, the channels' means added; everything on 3-6 numbers then
runs on Python floats (numpy costs ~1 us a call on arrays that small), and the only arrays made are
the result's.

The labels near the phase: the kernel is a product over the four coordinates, so a label more than
:data:`PHASE_BAND` phase length scales away has a kernel value below 2^-64 whatever its position.
The labels are kept sorted by phase and a query reads only the contiguous rows within the band
(about half of a demonstration's labels at the default phase length scale): the product with the
weights, the largest part of a query and of its memory traffic, costs that much less. Every sum
the band leaves out is a sum of terms below 2^-64 times the weights (``|alpha|`` <= ~1e3,
``|(K + noise)^-1|`` <= 1 / noise): ~1e-13 of a channel's scale at most, below the one-query
path's agreement with the batch path (~1e-12). Only the label variance is a ratio of such sums; where
the band's kernel sum is too small for the left-out terms to be negligible in it (a query far from
every label), the query reads every label."""

from __future__ import annotations

import bisect
import math

import numpy as np
from scipy.linalg import cho_solve

from ptcore._threads import single_threaded
from ptcore.policy._algebra import _slerp_one, _solve_spd3, _spd_one
from ptcore.policy._outputs import GRAD_PEAK as _GRAD_PEAK
from ptcore.policy._outputs import PolicyOutput
from ptcore.policy.protocol import TickCommand

#: phase length scales beyond which a label's kernel value is below 2^-64 (exp(-d^2 / 2) = 2^-64)
PHASE_BAND = math.sqrt(2.0 * 64.0 * math.log(2.0))
#: a band whose kernel sum is below this times the number of labels reads every label instead:
#: the left-out kernel values (< 2^-64 each) are then below 2^-40 of the band's, in the label
#: variance's normalised weights too
_FAR_SUM = 2.0**-24


class _OneQuery:
    """What :func:`predict_one` reads at every query, laid out once per fitted GP.

    ``Uc`` = [U | -|U|^2 / 2 | -1] (N, 6): its product with [u, 1, |u|^2 / 2] is the kernel's
    exponent at every label. ``B`` = [alpha * channel scale | velocity_var | 1 | (K + noise)^-1]
    (N, C + 4 + N): its product with the kernel row gives every channel's mean (less the channel
    mean), the label-variance weights' sums and the weights (K + noise)^-1 k of the variance and its
    gradient; ``U1`` = [U | 1] (N, 5): its product with those weights times the kernel row gives the
    gradient's sums and the variance's at once. The explicit inverse (from the Cholesky factor,
    symmetrised) costs N^2 floats once; its rounding (~cond eps, cond <= 1 + N / noise) is far below
    what a variance in [0, 1] resolves. Labels (the rows, and the inverse's columns) in phase order,
    for the bands of :meth:`band`."""

    def __init__(self, policy):
        gp = policy.gp_
        self.gp, self.alpha = gp, gp.alpha_
        n, c = gp.alpha_.shape
        order = np.argsort(gp.U_[:, 3], kind="stable")  # the demonstration's labels come sorted already
        self.U = np.ascontiguousarray(gp.U_[order])
        self.Uc = np.ascontiguousarray(np.hstack([self.U, -0.5 * (self.U * self.U).sum(1)[:, None], -np.ones((n, 1))]))
        with single_threaded():
            inv = cho_solve(gp.chol_, np.eye(n), check_finite=False)
        inv = 0.5 * (inv + inv.T)
        alpha = gp.alpha_[order] * policy.channel_scale_
        self.B = np.ascontiguousarray(
            np.hstack([alpha, policy.velocity_var_[order], np.ones((n, 1)), inv[np.ix_(order, order)]])
        )
        self.U1 = np.ascontiguousarray(np.hstack([self.U, np.ones((n, 1))]))
        self.n_labels = n
        self.phases = self.U[:, 3].tolist()  # ascending, in phase length scales
        self.far_sum = n * _FAR_SUM
        self._bands: dict = {}
        self.n_channels = c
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
        # per-query buffers: the kernel row, k times (K + noise)^-1 k, the product with B, the
        # channels in their units
        self.k = np.empty(n)
        self.kw = np.empty(n)
        self.r = np.empty(c + 4 + n)
        self.y = np.empty(c)

    def band(self, u_phase: float) -> _Band:
        """The labels within :data:`PHASE_BAND` of the phase ``u_phase`` (in length scales)."""
        ph = self.phases
        return self.rows(bisect.bisect_left(ph, u_phase - PHASE_BAND), bisect.bisect_right(ph, u_phase + PHASE_BAND))

    def rows(self, lo: int, hi: int) -> _Band:
        """The labels lo:hi (views, made once per range)."""
        b = self._bands.get((lo, hi))
        if b is None:
            b = self._bands[lo, hi] = _Band(self, lo, hi)
        return b


class _Band:
    """Views of the rows lo:hi of :class:`_OneQuery`'s arrays and buffers (a contiguous range of
    labels in phase order; ``w`` the columns of their inverse in ``B``); ``full``: every label.
    The rows of ``B`` are whole: numpy copies a strided block before a product with it."""

    __slots__ = ("full", "Uc", "B", "U1", "w", "k", "kw")

    def __init__(self, c: _OneQuery, lo: int, hi: int):
        n = hi - lo
        self.full = lo == 0 and hi == c.n_labels
        self.Uc, self.B, self.U1 = c.Uc[lo:hi], c.B[lo:hi], c.U1[lo:hi]
        w0 = c.n_channels + 4
        self.w = slice(w0 + lo, w0 + hi)
        self.k, self.kw = c.k[:n], c.kw[:n]


def _kernel_row(b: _Band, uc: np.ndarray) -> np.ndarray:
    """exp(-|u - u_i|^2 / 2) over the band's labels into its buffer, the exponent as
    ptcore.kernels.SEKernel forms it (u.u_i - |u_i|^2 / 2 - |u|^2 / 2, clipped at 0) in one product
    with ``uc`` = [u, 1, |u|^2 / 2]."""
    k = np.dot(b.Uc, uc, out=b.k)
    np.minimum(k, 0.0, out=k)
    return np.exp(k, out=k)


def _query(policy, x: np.ndarray, s: float, orientation, gripper) -> tuple:
    """Every output of one query, as Python floats and lists (the velocity and damping as the
    arrays D vel was computed from): the work :func:`predict_one` and :func:`predict_tick` share."""
    c = policy._one_query_cache()
    x0, x1, x2 = x.tolist()
    l0, l1, l2, l3 = c.length_scale_values
    u0, u1, u2, u3 = x0 / l0, x1 / l1, x2 / l2, s / l3
    uc = np.array((u0, u1, u2, u3, 1.0, 0.5 * (u0 * u0 + u1 * u1 + u2 * u2 + u3 * u3)))
    band = c.band(u3)
    k = _kernel_row(band, uc)
    C = c.n_channels
    r = np.dot(k, band.B, out=c.r)
    if not band.full and r[C + 3] < c.far_sum:  # far from every label: the band's sums are not enough
        band = c.rows(0, c.n_labels)
        k = _kernel_row(band, uc)
        r = np.dot(k, band.B, out=c.r)
    y = np.add(r[:C], c.mean, out=c.y)  # every channel, in its own units
    kw = np.multiply(k, r[band.w], out=band.kw)  # k_i ((K + noise)^-1 k)_i
    g0, g1, g2, g3, kw_sum = np.dot(kw, band.U1).tolist()  # sum_i kw_i u_i, sum_i kw_i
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
    label_var = _label_var(policy, c, r, uc[:4])
    total = [epistemic[0] + label_var[0], epistemic[1] + label_var[1], epistemic[2] + label_var[2]]
    uncertainty = math.sqrt(min(max((total[0] + total[1] + total[2]) / c.v_scale_sq_sum, 0.0), 1.0))
    k_scale = 1.0
    if policy.lower_stiffness and uncertainty > policy.uncertainty_threshold:  # the rule only where it lowers
        k_scale = _stiffness_scale(policy, uncertainty)
    K = _gain(yv, c.stiffness, policy.stiffness_min_eig_, policy.default_stiffness_, k_scale)
    D = _gain(yv, c.damping, policy.damping_min_eig_, policy.default_damping_, math.sqrt(k_scale))
    delta = _attractor_delta(K, D, vel, policy.attractor_limit)
    q = None if c.orientation is None else _orientation(yv, c.orientation, orientation, support)
    g = None if c.gripper is None else _gripper(yv[c.gripper], gripper, support)
    vel = np.array(vel)
    return vel, gp_vel, stab, delta, rate, support, q, K, D, k_scale, g, epistemic, label_var, total, uncertainty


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
        damping=np.array((D,)),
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
    return TickCommand(vel, delta, rate, q, np.array(K), np.array(D), k_scale, g, unc)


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
    C = c.n_channels
    v0, v1, v2, total = r[C : C + 4].tolist()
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


def _attractor_delta(K: list, D: list, vel: list, limit: float) -> list:
    """K^-1 (D vel) for one symmetric positive definite K and a damping D (3 x 3 nested lists) and
    a velocity (3 floats), clipped to +-limit per axis."""
    v0, v1, v2 = vel
    Dv = [row[0] * v0 + row[1] * v1 + row[2] * v2 for row in D]
    x0, x1, x2 = _solve_spd3(K, Dv)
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
