"""A GP dynamical-system policy on (position, phase), after the paper's real-robot section.

The paper (Sec. "Real Robot Validation") learns "the desired attractor position, orientation,
stiffness, damping and time-belief update as a function of the current position-time input" with a
non-parametric GP (Franzese et al. 2023, following ILoSA). Here that is one exact GP with a shared
squared-exponential kernel on z = (x / l_x, s / l_s) whose channels are

  velocity (3)     zero prior mean: far from every label the commanded motion goes to zero;
  phase rate (1)   the time-belief update ds/dt (labels 1 / demo duration), zero prior: far away
                   the phase stops advancing;
  support (1)      labels 1, zero prior: ~1 on the labels, ~0 far away (used to blend
                   orientation and gripper commands with the current ones);
  orientation (4)  sign-continuous quaternions, zero prior (the desired orientation is the current
                   one slerped towards the normalised mean by the support);
  stiffness (6), damping (6)  upper-triangle entries, prior mean = the label mean;
  gripper (1)      zero prior, blended with the current opening by the support.

Commanded velocity = GP mean + a stabilising term pulling the state towards low epistemic
variance (ILoSA's variance-gradient force): v_stab = -gamma * d sigma^2 / dx, and likewise the
phase belief is pulled towards the phase at which the data explain the current position. Both are
zero far from the labels, where the gradient of the (saturated) variance vanishes.

Velocity uncertainty (the paper's Eq. for Sigma_xdot): total = epistemic (this GP) + transported-
label variance (the transport's ``velocity_var``, interpolated at the query with normalised kernel
weights; at the labels it is the label's own variance). Optionally stiffness is lowered where the
total normalised uncertainty exceeds a threshold (SIMPLe/ILoSA's safety rule).

Shapes: M query points; N labels after subsampling.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ptcore._validation import check_fitted
from ptcore.policy._algebra import (
    TRIU,
    _continuous_quats,
    _size,
    _spd,
    _sym_from_triu,
    slerp,
)
from ptcore.policy._gp import SharedKernelGP
from ptcore.policy._gp_policy_state import load_policy, save_policy
from ptcore.policy._one_query import _OneQuery, predict_one, predict_tick
from ptcore.policy._outputs import GRAD_PEAK as _GRAD_PEAK
from ptcore.policy._outputs import PolicyOutput, Rollout
from ptcore.policy.protocol import TickCommand

_DEFAULT_DAMPING = 2.0 * np.sqrt(600.0 * 2.0)  # critical damping of the default stiffness, unit mass x 2


class GPPolicy:
    """GP dynamical-system policy with inputs (position, phase).

    Parameters
    ----------
    length_scale:        position length scale l_x, metres
    phase_length_scale:  phase length scale l_s (phase runs 0 -> 1 over a demonstration)
    noise:               likelihood noise variance relative to each channel's prior variance
    max_labels:          labels are subsampled evenly to at most this many (exact GP is O(N^3))
    stabilization:       peak speed (m/s) of the pull towards the labels; 0 disables it
    phase_stabilization: peak phase correction as a multiple of the nominal phase rate
    attractor_limit:     bound on |x_d - x| per axis, metres (ILoSA's attractor_lim)
    lower_stiffness:     lower stiffness where the normalised total uncertainty exceeds
                         ``uncertainty_threshold`` (linearly, down to ``min_stiffness_fraction``
                         at uncertainty 1); damping is scaled by the square root
    default_stiffness, default_damping: (3, 3) used when no stiffness/damping labels are given
    """

    def __init__(
        self,
        length_scale: float = 0.1,
        phase_length_scale: float = 0.03,
        noise: float = 1e-3,
        max_labels: int = 300,
        stabilization: float = 0.1,
        phase_stabilization: float = 1.0,
        attractor_limit: float = 0.05,
        lower_stiffness: bool = True,
        uncertainty_threshold: float = 0.5,
        min_stiffness_fraction: float = 0.2,
        default_stiffness: np.ndarray | float = 600.0,
        default_damping: np.ndarray | float = _DEFAULT_DAMPING,
    ):
        self.length_scale = length_scale
        self.phase_length_scale = phase_length_scale
        self.noise = noise
        self.max_labels = max_labels
        self.stabilization = stabilization
        self.phase_stabilization = phase_stabilization
        self.attractor_limit = attractor_limit
        self.lower_stiffness = lower_stiffness
        self.uncertainty_threshold = uncertainty_threshold
        self.min_stiffness_fraction = min_stiffness_fraction
        self.default_stiffness = default_stiffness
        self.default_damping = default_damping

    def __getstate__(self):
        state = dict(self.__dict__)
        state.pop("_one_query", None)  # derived from the fitted state, rebuilt on the next query
        return state

    # ------------------------------------------------------------------ fitting
    def fit(
        self,
        positions,
        velocities,
        phases=None,
        stamps=None,
        orientations=None,
        stiffness=None,
        damping=None,
        gripper=None,
        velocity_var=None,
        label_noise=None,
    ) -> GPPolicy:
        """Fit on labels of one or more demonstrations (pass lists of arrays for several).

        positions (M, 3) m; velocities (M, 3) m/s; phases (M,) in [0, 1] or stamps (M,) s (phase
        = normalised time; without either, evenly spaced with a 10 s duration); orientations
        (M, 4) xyzw; stiffness, damping (M, 3, 3) or (3, 3); gripper (M,); velocity_var (M, 3)
        transported-label variance; label_noise (M,) >= 0 extra likelihood noise of each label,
        relative to the channels' prior variance like ``noise`` (a label with more counts less;
        several labels at one input combine as a product of Gaussians). Returns self.
        """
        demos = self._as_demos(
            positions, velocities, phases, stamps, orientations, stiffness, damping, gripper, velocity_var, label_noise
        )
        has = {
            k: all(d[k] is not None for d in demos)
            for k in ("orientations", "stiffness", "damping", "gripper", "velocity_var", "label_noise")
        }
        for k in has:
            if not has[k] and any(d[k] is not None for d in demos):
                raise ValueError(f"{k}: given for some demonstrations but not all")
        cols = self._subsample_labels(demos, has)
        X = np.concatenate(cols["positions"])
        S = np.concatenate(cols["phases"])
        V = np.concatenate(cols["velocities"])
        rate = np.concatenate(cols["rate"])
        n = len(X)

        channels: dict[str, tuple[int, int]] = {}
        blocks, scales, means = [], [], []

        def add(name, Y, scale, mean):
            start = sum(b.shape[1] for b in blocks)
            channels[name] = (start, start + Y.shape[1])
            scale = np.broadcast_to(np.asarray(scale, dtype=np.float64), (Y.shape[1],)).copy()
            mean = np.broadcast_to(np.asarray(mean, dtype=np.float64), (Y.shape[1],)).copy()
            blocks.append((Y - mean) / scale)
            scales.append(scale)
            means.append(mean)

        v_scale = np.maximum(np.sqrt((V**2).mean(0)), max(1e-3, 0.1 * np.sqrt((V**2).mean())))
        add("velocity", V, v_scale, 0.0)
        add("phase_rate", rate[:, None], rate.max(), 0.0)
        add("support", np.ones((n, 1)), 1.0, 0.0)
        if has["orientations"]:
            add("orientation", np.concatenate(cols["orientations"]), 1.0, 0.0)
        for k in ("stiffness", "damping"):
            if has[k]:
                Y = np.concatenate(cols[k])[:, TRIU[0], TRIU[1]]
                mean = Y.mean(0)
                add(k, Y, np.maximum(Y.std(0), 1e-3 * np.abs(mean).max() + 1e-9), mean)
        if has["gripper"]:
            G = np.concatenate(cols["gripper"])[:, None]
            add("gripper", G, max(np.abs(G).max(), 1e-6), 0.0)

        self.length_scales_ = np.array([self.length_scale] * 3 + [self.phase_length_scale], dtype=np.float64)
        U = np.column_stack([X, S]) / self.length_scales_
        self.gp_ = SharedKernelGP().fit(
            U, np.hstack(blocks), self.noise, np.concatenate(cols["label_noise"]) if has["label_noise"] else None
        )
        self.channels_ = channels
        self.channel_scale_ = np.concatenate(scales)
        self.channel_mean_ = np.concatenate(means)
        self.X_ = X
        self.phases_ = S
        self.velocities_ = V
        self.velocity_var_ = np.concatenate(cols["velocity_var"]) if has["velocity_var"] else np.zeros_like(V)
        self.duration_ = float(1.0 / rate.mean())
        self.n_labels_ = n
        self.stiffness_min_eig_ = self._min_eig(cols["stiffness"]) if has["stiffness"] else 1.0
        self.damping_min_eig_ = self._min_eig(cols["damping"]) if has["damping"] else 1.0
        self.default_stiffness_ = self._as_matrix(self.default_stiffness)
        self.default_damping_ = self._as_matrix(self.default_damping)
        first = int(np.argmin(S))
        self.start_position_ = X[first].copy()
        self.end_position_ = X[np.argmax(S)].copy()
        self.start_orientation_ = np.concatenate(cols["orientations"])[first].copy() if has["orientations"] else None
        self.start_gripper_ = float(np.concatenate(cols["gripper"])[first]) if has["gripper"] else None
        return self

    def _subsample_labels(self, demos, has) -> dict[str, list[np.ndarray]]:
        """Every demonstration's labels evenly thinned to at most ``max_labels`` in all, per column."""
        total = sum(len(d["positions"]) for d in demos)
        keep_frac = min(1.0, self.max_labels / total)
        cols = {
            k: []
            for k in (
                "positions",
                "phases",
                "velocities",
                "rate",
                "orientations",
                "stiffness",
                "damping",
                "gripper",
                "velocity_var",
                "label_noise",
            )
        }
        for d in demos:
            m = len(d["positions"])
            n = max(2, int(round(m * keep_frac)))
            idx = np.unique(np.round(np.linspace(0, m - 1, n)).astype(int))
            cols["positions"].append(d["positions"][idx])
            cols["phases"].append(d["phases"][idx])
            cols["velocities"].append(d["velocities"][idx])
            cols["rate"].append(np.full(len(idx), 1.0 / d["duration"]))
            for k in ("orientations", "stiffness", "damping", "gripper", "velocity_var", "label_noise"):
                if has[k]:
                    cols[k].append(d[k][idx])
        return cols

    def fit_episode(self, episode, velocity_var=None) -> GPPolicy:
        """Fit on an :class:`ptcore.episodes.Episode` (a demonstration or a transported one)."""
        ep = episode
        if ep.positions is None or ep.velocities is None:
            raise ValueError(
                f"episode {getattr(ep, 'path', '')}: needs /ee/pose positions and velocities to fit a policy"
            )
        return self.fit(
            ep.positions,
            ep.velocities,
            stamps=ep.stamps,
            orientations=ep.orientations,
            stiffness=ep.stiffness,
            damping=ep.damping,
            gripper=ep.gripper,
            velocity_var=velocity_var if velocity_var is not None else ep.velocity_var,
        )

    @staticmethod
    def _min_eig(mats) -> float:
        w = np.linalg.eigvalsh(np.concatenate(mats))
        return float(max(w.min(), 1e-3 * w.max(), 1e-6))

    @staticmethod
    def _as_matrix(v) -> np.ndarray:
        v = np.asarray(v, dtype=np.float64)
        return v * np.eye(3) if v.ndim == 0 else v.reshape(3, 3)

    @staticmethod
    def _as_demos(
        positions, velocities, phases, stamps, orientations, stiffness, damping, gripper, velocity_var, label_noise=None
    ):
        multi = isinstance(positions, (list, tuple))
        n = len(positions) if multi else 1

        def part(v, i, name):
            if v is None:
                return None
            if multi:
                if not isinstance(v, (list, tuple)) or len(v) != n:
                    raise ValueError(f"{name}: expected a list of {n} arrays like positions")
                return v[i]
            return v

        demos = []
        for i in range(n):
            P = np.asarray(part(positions, i, "positions"), dtype=np.float64)
            if P.ndim != 2 or P.shape[1] != 3 or len(P) < 2:
                raise ValueError(f"positions: expected (M, 3) with M >= 2, got {P.shape}")
            m = len(P)

            def arr(v, name, shape, m=m):
                if v is None:
                    return None
                a = np.asarray(v, dtype=np.float64)
                if shape == (3, 3) and a.shape == (3, 3):
                    a = np.broadcast_to(a, (m, 3, 3)).copy()
                if a.shape != (m,) + shape:
                    raise ValueError(f"{name}: expected shape {(m,) + shape}, got {a.shape}")
                if not np.all(np.isfinite(a)):
                    raise ValueError(f"{name}: contains NaN or inf")
                return a

            if not np.all(np.isfinite(P)):
                raise ValueError("positions: contains NaN or inf")
            V = arr(part(velocities, i, "velocities"), "velocities", (3,))
            if V is None:
                raise ValueError("velocities: required")
            ph = arr(part(phases, i, "phases"), "phases", ())
            st = arr(part(stamps, i, "stamps"), "stamps", ())
            if ph is None:
                if st is not None:
                    if np.any(np.diff(st) <= 0):
                        raise ValueError("stamps: must be strictly increasing")
                    duration = st[-1] - st[0]
                    ph = (st - st[0]) / duration
                else:
                    duration = 10.0
                    ph = np.linspace(0.0, 1.0, m)
            else:
                duration = (st[-1] - st[0]) if st is not None else 10.0
            q = arr(part(orientations, i, "orientations"), "orientations", (4,))
            ln = arr(part(label_noise, i, "label_noise"), "label_noise", ())
            if ln is not None and np.any(ln < 0):
                raise ValueError("label_noise: must be >= 0")
            demos.append(
                dict(
                    positions=P,
                    velocities=V,
                    phases=ph,
                    duration=float(duration),
                    orientations=None if q is None else _continuous_quats(q),
                    stiffness=arr(part(stiffness, i, "stiffness"), "stiffness", (3, 3)),
                    damping=arr(part(damping, i, "damping"), "damping", (3, 3)),
                    gripper=arr(part(gripper, i, "gripper"), "gripper", ()),
                    velocity_var=arr(part(velocity_var, i, "velocity_var"), "velocity_var", (3,)),
                    label_noise=ln,
                )
            )
        return demos

    # --------------------------------------------------------------- prediction
    def _check_fitted(self):
        check_fitted(self, "gp_")

    def _channel(self, Y: np.ndarray, name: str) -> np.ndarray | None:
        if name not in self.channels_:
            return None
        a, b = self.channels_[name]
        return Y[:, a:b] * self.channel_scale_[a:b] + self.channel_mean_[a:b]

    def predict(self, x, phase, orientation=None, gripper=None) -> PolicyOutput:
        """Policy at positions x (M, 3) or (3,) and phases (M,) or scalar.

        orientation (M, 4) / gripper (M,): the robot's current ones; the commanded ones are
        blended from them towards the GP's by the support (so far from the data nothing rotates).
        """
        self._check_fitted()
        x = np.asarray(x, dtype=np.float64)
        if (
            x.size == 3
            and _size(phase) == 1
            and (orientation is None or _size(orientation) == 4)
            and (gripper is None or _size(gripper) == 1)
        ):
            return self._predict_one(
                x.reshape(3),
                phase if isinstance(phase, float) else float(np.reshape(phase, -1)[0]),
                orientation,
                gripper,
            )
        return self._predict_batch(x, phase, orientation, gripper)

    def _predict_batch(self, x, phase, orientation=None, gripper=None) -> PolicyOutput:
        x = np.atleast_2d(np.asarray(x, dtype=np.float64))
        m = len(x)
        s = np.broadcast_to(np.asarray(phase, dtype=np.float64), (m,))
        U = np.column_stack([x, s]) / self.length_scales_
        Y, var, _, grad_var = self.gp_.predict(
            U, return_var=True, return_grad=True, return_grad_mean=False
        )  # standardised

        gp_vel = self._channel(Y, "velocity")
        v_scale = self.channel_scale_[slice(*self.channels_["velocity"])]
        stab = -(self.stabilization / _GRAD_PEAK) * grad_var[:, :3]
        vel = gp_vel + stab
        nominal_rate = 1.0 / self.duration_
        rate = (
            self._channel(Y, "phase_rate")[:, 0]
            - (self.phase_stabilization * nominal_rate / _GRAD_PEAK) * grad_var[:, 3]
        )
        support = np.clip(self._channel(Y, "support")[:, 0], 0.0, 1.0)

        epistemic = var[:, None] * v_scale**2
        label_var = self._label_var(U)
        total = epistemic + label_var
        # normalised by the summed prior variance (a per-axis ratio would blow up on an axis the
        # demonstration hardly moves along)
        uncertainty = np.sqrt(np.clip(total.sum(1) / (v_scale**2).sum(), 0.0, 1.0))
        k_scale = self.stiffness_scale(uncertainty)

        K = self._channel(Y, "stiffness")
        K = (
            _spd(_sym_from_triu(K), self.stiffness_min_eig_)
            if K is not None
            else np.broadcast_to(self.default_stiffness_, (m, 3, 3)).copy()
        )
        D = self._channel(Y, "damping")
        D = (
            _spd(_sym_from_triu(D), self.damping_min_eig_)
            if D is not None
            else np.broadcast_to(self.default_damping_, (m, 3, 3)).copy()
        )
        K = K * k_scale[:, None, None]
        D = D * np.sqrt(k_scale)[:, None, None]
        delta = np.clip(np.linalg.solve(K, (D @ vel[:, :, None]))[:, :, 0], -self.attractor_limit, self.attractor_limit)

        q = self._channel(Y, "orientation")
        if q is not None:
            norm = np.linalg.norm(q, axis=1, keepdims=True)
            q_gp = q / np.maximum(norm, 1e-12)
            if orientation is not None:
                cur = np.atleast_2d(np.asarray(orientation, dtype=np.float64))
                q = slerp(np.broadcast_to(cur, (m, 4)), q_gp, support)
            else:
                q = q_gp
        g = self._channel(Y, "gripper")
        if g is not None:
            g = g[:, 0]
            if gripper is not None:
                g = g + (1.0 - support) * np.broadcast_to(np.asarray(gripper, dtype=np.float64), (m,))
        return PolicyOutput(
            velocity=vel,
            gp_velocity=gp_vel,
            stabilization=stab,
            attractor_delta=delta,
            phase_rate=rate,
            support=support,
            orientation=q,
            stiffness=K,
            damping=D,
            stiffness_scale=k_scale,
            gripper=g,
            epistemic_var=epistemic,
            label_var=label_var,
            total_var=total,
            uncertainty=uncertainty,
        )

    def stiffness_scale(self, uncertainty: np.ndarray) -> np.ndarray:
        """(M,) factor on the stiffness for normalised total uncertainties (M,): 1 up to
        ``uncertainty_threshold``, then linearly down to ``min_stiffness_fraction`` at 1 (all ones
        without ``lower_stiffness``); damping takes its square root."""
        uncertainty = np.asarray(uncertainty, dtype=np.float64)
        if not self.lower_stiffness:
            return np.ones(uncertainty.shape)
        th = self.uncertainty_threshold
        frac = np.clip((1.0 - uncertainty) / (1.0 - th), 0.0, 1.0)
        return np.where(uncertainty > th, self.min_stiffness_fraction + (1 - self.min_stiffness_fraction) * frac, 1.0)

    def _predict_one(self, x: np.ndarray, s: float, orientation=None, gripper=None) -> PolicyOutput:
        """:meth:`predict` at one query (x (3,), s): :func:`ptcore.policy._one_query.predict_one`."""
        return predict_one(self, x, s, orientation, gripper)

    def predict_tick(self, x: np.ndarray, phase: float, orientation=None, gripper=None) -> TickCommand:
        """The replay's per-tick query: :meth:`predict`'s command at one fitted query (x (3,)
        float64, a float phase, the current orientation xyzw (4,) and opening), bit for bit, as a
        :class:`ptcore.policy.protocol.TickCommand` (no arrays for what the replay does not read)."""
        return predict_tick(self, x, phase, orientation, gripper)

    def _one_query_cache(self) -> _OneQuery:
        c = getattr(self, "_one_query", None)
        if c is None or c.gp is not self.gp_ or c.alpha is not self.gp_.alpha_:
            c = self._one_query = _OneQuery(self)
        return c

    def _label_var(self, U: np.ndarray) -> np.ndarray:
        # Normalised kernel weights (Nadaraya-Watson) in log space: far from all labels this tends
        # to the nearest label's variance instead of underflowing to 0/0.
        if not np.any(self.velocity_var_):
            return np.zeros((len(U), 3))
        d2 = ((U[:, None, :] - self.gp_.U_[None, :, :]) ** 2).sum(-1)
        w = np.exp(-0.5 * (d2 - d2.min(1, keepdims=True)))
        return (w @ self.velocity_var_) / w.sum(1, keepdims=True)

    def velocity(self, x, phase) -> tuple[np.ndarray, np.ndarray]:
        """Just the dynamical system: (commanded velocity (M, 3), phase rate (M,))."""
        out = self.predict(x, phase)
        return out.velocity, out.phase_rate

    def total_velocity_std(self, x, phase) -> np.ndarray:
        """sqrt(epistemic + transported-label variance) at (x, s): (M, 3) m/s."""
        return np.sqrt(self.predict(x, phase).total_var)

    # ------------------------------------------------------------------ rollout
    def rollout(
        self, x0, phase0: float = 0.0, dt: float = 0.01, duration: float | None = None, orientation0=None
    ) -> Rollout:
        """Integrate x' = v(x, s), s' = rate(x, s) (explicit Euler, s clipped to [0, 1]) from x0.

        duration defaults to 1.5 demo durations. Returns a :class:`Rollout`."""
        self._check_fitted()
        T = 1.5 * self.duration_ if duration is None else float(duration)
        n = int(np.ceil(T / dt)) + 1
        x = np.asarray(x0, dtype=np.float64).reshape(3).copy()
        s = float(phase0)
        q = None if orientation0 is None else np.asarray(orientation0, dtype=np.float64).reshape(4)
        P, S, Vs, Q, STD = (np.empty((n, 3)), np.empty(n), np.empty((n, 3)), [], np.empty((n, 3)))
        for i in range(n):
            out = self.predict(x, s, orientation=q)
            P[i], S[i], Vs[i], STD[i] = x, s, out.velocity[0], np.sqrt(out.total_var[0])
            if out.orientation is not None:
                q = out.orientation[0]
                Q.append(q)
            x = x + dt * out.velocity[0]
            s = float(np.clip(s + dt * out.phase_rate[0], 0.0, 1.0))
        return Rollout(
            t=np.arange(n) * dt,
            positions=P,
            phases=S,
            velocities=Vs,
            orientations=np.array(Q) if Q else None,
            total_std=STD,
        )

    def vector_field(self, center, extent: float | tuple = 0.2, n: int = 21, phase: float = 0.5, axes=(0, 1)) -> dict:
        """Velocity field on an n x n grid in the plane of ``axes`` through ``center`` (3,).

        Returns dict(grid (n, n, 3), velocity (n, n, 3), total_std (n, n, 3), epistemic_std,
        label_std, axes) for plotting (quiver of velocity[..., axes])."""
        self._check_fitted()
        c = np.asarray(center, dtype=np.float64).reshape(3)
        ext = np.broadcast_to(np.asarray(extent, dtype=np.float64), (2,))
        a = np.linspace(-ext[0] / 2, ext[0] / 2, n)
        b = np.linspace(-ext[1] / 2, ext[1] / 2, n)
        A, B = np.meshgrid(a, b, indexing="xy")
        G = np.repeat(c[None], n * n, axis=0)
        G[:, axes[0]] += A.ravel()
        G[:, axes[1]] += B.ravel()
        out = self.predict(G, phase)
        shape = (n, n, 3)
        return dict(
            grid=G.reshape(shape),
            velocity=out.velocity.reshape(shape),
            total_std=np.sqrt(out.total_var).reshape(shape),
            epistemic_std=np.sqrt(out.epistemic_var).reshape(shape),
            label_std=np.sqrt(out.label_var).reshape(shape),
            axes=tuple(axes),
        )

    # -------------------------------------------------------------- persistence
    _PARAMS = (
        "length_scale",
        "phase_length_scale",
        "noise",
        "max_labels",
        "stabilization",
        "phase_stabilization",
        "attractor_limit",
        "lower_stiffness",
        "uncertainty_threshold",
        "min_stiffness_fraction",
    )

    def save(self, directory, overwrite: bool = False) -> Path:
        """Write ``policy.npz`` (arrays) and ``policy.json`` (parameters) as directory ``directory``,
        atomically: both files appear together or not at all. An existing saved policy there is
        replaced only with ``overwrite``; a folder holding anything else is never replaced."""
        self._check_fitted()
        return save_policy(self, directory, overwrite)

    @classmethod
    def load(cls, directory) -> GPPolicy:
        """Read a policy written by :meth:`save` (predictions bit-identical); a missing, truncated,
        modified or inconsistent file is a one-line ValueError naming it."""
        return load_policy(cls, directory)
