"""A fitted policy pushed through a transportation map, without refitting it.

With phi the map from the source scene to the target scene and f the policy fitted on the SOURCE
demonstration, the transported policy at a target position x is

    y       = phi^-1(x)                        Newton iterations, see TransportedPolicy.inverse
    v_hat   = J(y) f(y)                        velocity (the label rule x_dot_hat = J x_dot)
    R_hat   = polar(J(y)) R_f(y)               orientation; the robot's current R is pulled back
                                               to polar(J)^T R before f sees it
    K_hat   = polar(J) K_f polar(J)^T          stiffness, damping likewise

by the rules of :func:`ptcore.transport.push_labels`, the code that transports the labels. Its
uncertainty is f's (the velocity variances pushed through J) plus the map's: the variance of
J(y) f(y) through Var(J_psi), as the transport's ``velocity_var``, in ``label_var``; and the map's
position std at y in ``position_std``. Stiffness lowering uses the total, as a refitted policy's does.

On the transported labels it equals the policy refitted on them (the pipeline's GPPolicy on
``transport_episode``) to within the two GPs' own residuals at the labels; for a rigid motion
(phi = gamma, rotation and translation) exactly, because the GP policy's kernel is isotropic in
position. Where the map is refitted to moving keypoints, this policy follows it with no refit of f.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ptcore._validation import as_count, as_number, as_points, check_fitted
from ptcore.policy.gp_policy import PolicyOutput
from ptcore.rotations import project_to_so3
from ptcore.transport import pull_orientations, push_labels

_MAX_HALVINGS = 12  # step halvings of one damped Newton iteration before the row is given up
# |h| below this times newton_tol where no step decreases it is psi's round-off, not a failure: an
# ill-conditioned residual GP (the dressing tags' after a refit to noisy keypoints, alpha ~ 1e5)
# evaluates psi to +-5e-10 m
_STALL_FACTOR = 1e3


@dataclass
class TransportedOutput(PolicyOutput):
    """:class:`ptcore.policy.PolicyOutput` of a :class:`TransportedPolicy`, plus

    source_position: (M, 3) y = phi^-1(x), where the source policy was evaluated
    position_std:    (M, 3) posterior std of phi at y (metres; 0 for an affine map)
    jacobian:        (M, 3, 3) J(y) = d phi / dx at y
    converged:       (M,) bool, False where Newton failed and y = gamma^-1(x) (see ``inverse``)
    """

    source_position: np.ndarray | None = None
    position_std: np.ndarray | None = None
    jacobian: np.ndarray | None = None
    converged: np.ndarray | None = None


@dataclass
class Pulled:
    """Target states pulled back to the source (:meth:`TransportedPolicy.pull`), M rows: y (M, 3),
    orientation (M, 4) or None (the current one in the source frame), jacobian J(y) and rotation
    polar(J) (M, 3, 3), affine (M, 3, 3) gamma's A per row, jpsi_var (M, 3, 3) or None,
    position_std (M, 3), converged (M,). Rows of several maps can be stacked (:meth:`stack`) and
    sent through the source policy in one call."""

    y: np.ndarray
    orientation: np.ndarray | None
    jacobian: np.ndarray
    rotation: np.ndarray
    affine: np.ndarray
    jpsi_var: np.ndarray | None
    position_std: np.ndarray
    converged: np.ndarray

    @staticmethod
    def stack(parts: list[Pulled]) -> Pulled:
        def cat(name, fill=None):
            vals = [getattr(p, name) for p in parts]
            if all(v is None for v in vals):
                return None
            return np.concatenate([v if v is not None else fill(p) for v, p in zip(vals, parts, strict=False)])

        return Pulled(
            y=cat("y"),
            orientation=cat("orientation"),
            jacobian=cat("jacobian"),
            rotation=cat("rotation"),
            affine=cat("affine"),
            jpsi_var=cat("jpsi_var", lambda p: np.zeros_like(p.jacobian)),
            position_std=cat("position_std"),
            converged=cat("converged"),
        )


class TransportedPolicy:
    """The push-forward f_hat(x) = J(phi^-1(x)) f(phi^-1(x)) of a fitted source policy (module docstring).

    Parameters
    ----------
    source_policy : a fitted :class:`ptcore.policy.GPPolicy` on the source demonstration's labels
    transport : a fitted 3-D :class:`ptcore.PolicyTransport` from the source to the target scene
        (read at every query: a :meth:`~ptcore.PolicyTransport.refit` in place is followed)
    newton_tol : |phi(y) - x| at which the inverse has converged, in the map's units (metres)
    newton_max_iter : Newton iterations before giving up

    Attributes like GPPolicy's, for the replay: ``start_position_``, ``start_orientation_``,
    ``start_gripper_``, ``end_position_`` (the source policy's pushed forward through the current
    map), ``duration_``.
    """

    def __init__(self, source_policy, transport, newton_tol: float = 1e-10, newton_max_iter: int = 20):
        check_fitted(source_policy, "gp_", "GPPolicy.fit")
        check_fitted(transport, "affine_", "PolicyTransport.fit(source, target)")
        if transport.dim != 3:
            raise ValueError(f"transport: a policy needs a 3-D map, this one is {transport.dim}-D")
        self.source_policy = source_policy
        self.transport = transport
        self.newton_tol = as_number("newton_tol", newton_tol)
        self.newton_max_iter = as_count("newton_max_iter", newton_max_iter)

    # ------------------------------------------------------------- attributes
    @property
    def duration_(self) -> float:
        return self.source_policy.duration_

    @property
    def start_gripper_(self):
        return self.source_policy.start_gripper_

    @property
    def start_position_(self) -> np.ndarray:
        return self.transport.predict(self.source_policy.start_position_[None])[0]

    @property
    def end_position_(self) -> np.ndarray:
        return self.transport.predict(self.source_policy.end_position_[None])[0]

    @property
    def start_orientation_(self):
        q = self.source_policy.start_orientation_
        if q is None:
            return None
        tp = self.transport
        J = tp.jacobian(self.source_policy.start_position_[None])
        return push_labels(J, tp.affine_.A_, orientations=np.asarray(q, dtype=np.float64)[None]).orientations[0]

    # ---------------------------------------------------------------- inverse
    def inverse(self, x):
        """Target points x (M, 3) or (3,) -> (y (M, 3) with phi(y) = x, converged (M,) bool).

        Newton's method on h(g) = g + psi(g) - x in gamma's image g = gamma(y) (so y = gamma^-1(g)),
        started at g = x, i.e. y = gamma^-1(x), the exact answer far from the keypoints where psi
        vanishes. Each step solves (I + J_psi(g)) dg = -h(g) and is halved until |h| decreases
        (damped Newton); the iteration has converged when |h| <= ``newton_tol``, or the correction
        |dg| is, or |h| <= 1e3 ``newton_tol`` and no step decreases it (psi's own round-off: an
        ill-conditioned residual GP evaluates to +-5e-10 m). Where det J > 0 along the way the iteration converges
        quadratically (a few steps for the tag tasks). Where it does not reach ``newton_tol`` in
        ``newton_max_iter`` steps, or I + J_psi is singular, or no halving decreases |h| (the
        map folds, det J <= 0, between y and the start), the row falls back to y = gamma^-1(x)
        and is flagged ``converged=False``. A fold makes the preimage not unique: Newton returns
        the one it reaches from gamma^-1(x) (``predict``'s ``jacobian`` tells det J there)."""
        x = self._points(x)
        y, converged, _ = self._inverse(x)
        return y, converged

    def _inverse_matrix(self, aff) -> np.ndarray:
        """(A^-1)^T of gamma, kept while the map's gamma is the same object (a refit replaces it)."""
        cached = getattr(self, "_a_inv", None)
        if cached is None or cached[0] is not aff:
            cached = self._a_inv = (aff, np.linalg.inv(aff.A_).T)
        return cached[1]

    def _points(self, x) -> np.ndarray:
        return as_points("x", np.atleast_2d(np.asarray(x, dtype=np.float64)), dim=3)

    def _inverse(self, x: np.ndarray):
        """(y, converged, (mean, std, J_psi, Var J_psi) of psi at gamma(y) or None for an affine map)."""
        tp = self.transport
        aff, res = tp.affine_, tp.residual_
        m = len(x)
        if res is None:
            g = x
            converged = np.ones(m, dtype=bool)
            final = None
        else:
            g = x.copy()
            mean, jac = res.mean_and_jacobian(g)
            r = g + mean - x
            nr = np.sqrt(np.sum(r * r, axis=1))
            tol = self.newton_tol
            failed = np.zeros(m, dtype=bool)
            small_step = np.zeros(m, dtype=bool)  # converged by the size of the correction
            open_ = nr > tol
            eye = np.eye(3)
            for _ in range(self.newton_max_iter):
                if not open_.any():
                    break
                todo = np.flatnonzero(open_)
                rows = slice(None) if len(todo) == m else todo  # a view when every row iterates (M = 1)
                try:
                    step = np.linalg.solve(eye + jac[rows], r[rows][:, :, None])[:, :, 0]
                except np.linalg.LinAlgError:  # I + J_psi exactly singular somewhere: give those rows up
                    bad = todo[np.linalg.det(eye + jac[todo]) == 0]
                    bad = bad if len(bad) else todo
                    failed[bad], open_[bad] = True, False
                    continue
                # a correction below the tolerance has converged: |h| is then at the round-off of psi,
                # where no step decreases it
                tiny = np.sqrt(np.sum(step * step, axis=1)) <= tol
                if tiny.any():
                    done = todo[tiny]
                    g[done] -= step[tiny]
                    small_step[done], open_[done] = True, False
                    todo, step = todo[~tiny], step[~tiny]
                    rows = todo
                    if len(todo) == 0:
                        continue
                lam = 1.0
                for _ in range(_MAX_HALVINGS):
                    gt = g[rows] - lam * step
                    mt, jt = res.mean_and_jacobian(gt)
                    rt = gt + mt - x[rows]
                    nt = np.sqrt(np.sum(rt * rt, axis=1))
                    ok = nt < nr[rows]
                    if ok.all():  # the usual case: every full (or equally halved) step decreases |h|
                        g[rows], mean[rows], jac[rows], r[rows], nr[rows] = gt, mt, jt, rt, nt
                        open_[todo] = nt > tol
                        todo = todo[:0]
                        break
                    acc = todo[ok]
                    g[acc], mean[acc], jac[acc], r[acc], nr[acc] = gt[ok], mt[ok], jt[ok], rt[ok], nt[ok]
                    open_[acc] = nt[ok] > tol
                    todo, step = todo[~ok], step[~ok]
                    # stalled at psi's round-off (a full step that does not decrease |h| there): done
                    stalled = nr[todo] <= _STALL_FACTOR * tol
                    if stalled.any():
                        small_step[todo[stalled]], open_[todo[stalled]] = True, False
                        todo, step = todo[~stalled], step[~stalled]
                    rows = todo
                    if len(todo) == 0:
                        break
                    lam = 0.5 * lam
                failed[todo], open_[todo] = True, False  # no halving decreased |h|
            converged = ((nr <= self.newton_tol) | small_step) & ~failed
            if not converged.all():
                g[~converged] = x[~converged]  # gamma^-1(x)
            final = res.predict_with_jacobian(g)
        y = (g - aff.target_mean_) @ self._inverse_matrix(aff) + aff.source_mean_
        return y, converged, final

    # ------------------------------------------------------------- prediction
    def predict(self, x, phase, orientation=None, gripper=None) -> TransportedOutput:
        """The transported policy at target positions x (M, 3) or (3,) and phases (M,) or scalar.

        orientation (M, 4) / (4,) xyzw, gripper (M,): the robot's current ones, as for
        :meth:`ptcore.policy.GPPolicy.predict` (the orientation is pulled back to the source frame
        for the source policy). Returns a :class:`TransportedOutput` (PolicyOutput's fields, same
        meaning, in the target frame)."""
        pulled = self.pull(x, orientation)
        out = self.source_policy.predict(pulled.y, phase, orientation=pulled.orientation, gripper=gripper)
        return self.push(pulled, out)

    def pull(self, x, orientation=None) -> Pulled:
        """Stage 1 of :meth:`predict`: target states -> where the source policy is asked (``Pulled``)."""
        x = self._points(x)
        m = len(x)
        A = self.transport.affine_.A_
        y, converged, final = self._inverse(x)
        if final is None:
            std, jpsi_var = np.zeros_like(x), None
            J = np.broadcast_to(A, (m, 3, 3)).copy()
        else:
            _, std, jpsi, jpsi_var = final
            J = A + jpsi @ A
        Jr = project_to_so3(J)
        q_src = None
        if orientation is not None:
            q_src = pull_orientations(Jr, np.broadcast_to(np.asarray(orientation, dtype=np.float64), (m, 4)))
        return Pulled(
            y=y,
            orientation=q_src,
            jacobian=J,
            rotation=Jr,
            affine=np.broadcast_to(A, (m, 3, 3)),
            jpsi_var=jpsi_var,
            position_std=std,
            converged=converged,
        )

    def push(self, pulled: Pulled, out) -> TransportedOutput:
        """Stage 2 of :meth:`predict`: the source policy's output at ``pulled.y`` -> the target frame."""
        src = self.source_policy
        J, Jr = pulled.jacobian, pulled.rotation
        # the source's stiffness came lowered by its own uncertainty: lower by the total instead
        k_src = out.stiffness_scale
        safe = np.where(k_src > 0, k_src, 1.0)
        pushed = push_labels(
            J,
            pulled.affine,
            pulled.jpsi_var,
            velocities=out.velocity,
            orientations=out.orientation,
            stiffness=out.stiffness / safe[:, None, None],
            damping=out.damping / np.sqrt(safe)[:, None, None],
            rotation=Jr,
        )
        vel = pushed.velocities
        JJ = J * J  # Var((J v)_i) = sum_j J_ij^2 Var(v_j) for independent axes
        epistemic = (JJ @ out.epistemic_var[:, :, None])[:, :, 0]
        label_var = (JJ @ out.label_var[:, :, None])[:, :, 0] + pushed.velocity_var
        total = epistemic + label_var
        a, b = src.channels_["velocity"]
        prior = (JJ @ src.channel_scale_[a:b] ** 2).sum(1)
        uncertainty = np.sqrt(np.clip(total.sum(1) / prior, 0.0, 1.0))
        k_scale = src.stiffness_scale(uncertainty)
        K = pushed.stiffness * k_scale[:, None, None]
        D = pushed.damping * np.sqrt(k_scale)[:, None, None]
        limit = src.attractor_limit
        delta = np.clip(np.linalg.solve(K, (D @ vel[:, :, None]))[:, :, 0], -limit, limit)
        return TransportedOutput(
            velocity=vel,
            gp_velocity=(J @ out.gp_velocity[:, :, None])[:, :, 0],
            stabilization=(J @ out.stabilization[:, :, None])[:, :, 0],
            attractor_delta=delta,
            phase_rate=out.phase_rate,
            support=out.support,
            orientation=pushed.orientations,
            stiffness=K,
            damping=D,
            stiffness_scale=k_scale,
            gripper=out.gripper,
            epistemic_var=epistemic,
            label_var=label_var,
            total_var=total,
            uncertainty=uncertainty,
            source_position=pulled.y,
            position_std=pulled.position_std,
            jacobian=J,
            converged=pulled.converged,
        )

    def __repr__(self) -> str:
        return f"TransportedPolicy({self.source_policy.__class__.__name__}, {self.transport!r})"


__all__ = ["TransportedPolicy", "TransportedOutput", "Pulled"]
