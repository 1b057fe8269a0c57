"""Online re-transport: a policy that follows moving target keypoints without refitting the policy.

The paper's discussion: "the transportation policy can be updated inexpensively online since only
the label [...] and the (cheap) linear transformation needs to be recomputed. However, the fitting
of the transported policy makes it challenging to perform the generalization online." Here the
policy is never refitted: :class:`OnlinePolicy` pushes the SOURCE policy through the current map
(:class:`ptcore.policy.TransportedPolicy`), and each keypoint observation only warm-refits the map
(:meth:`ptcore.PolicyTransport.refit`: gamma again, the residual's hyperparameters kept, one solve).

Switching maps. A new map starts a switch from the previous push-forward (``from``) to the new
one (``to``): over ``blend_time`` seconds every commanded output is the blend
``(1 - w) from + w to`` (orientation by slerp), with the weight w rising linearly from 0 to 1.
Between two policy ticks dt apart, at the same state (x, s), the switch therefore changes the
commanded velocity by at most

    |v(t + dt) - v(t)| <= (dt / blend_time) * |v_to(x, s) - v_from(x, s)|

(dt / blend_time of the jump that switching at once would make; the linear ramp has the smallest
maximum slope of any blend from 0 to 1 in that time), and likewise the attractor offset, the
stiffness and the damping. An observation that arrives during a switch starts a new one from the
map refitted to the keypoints being commanded, ``(1 - w) T_from + w T_to`` (one more refit). For
a gamma without rotation that map is exactly the blend of the two maps (phi is then linear in its
targets); the push-forward is not linear in the map, so the restart moves the command by a term
of second order in |T_to - T_from|: for the sample reshelving policy with keypoints moving at
5 cm/s, observed at 33 Hz, blend_time 0.1 s, about 5 % of a tick's change, a quarter of that at
half the speed (tests/test_online.py). For keypoints moving steadily the commanded map lags the
observations by about ``blend_time / 2`` (a switch is restarted at every observation).

The moving map. The push-forward of a map that changes in time, x(t) = phi_t(y(t)), moves with
velocity J y_dot + d phi_t / dt: besides the source policy's velocity pushed through J, the
velocity of the map itself at the source point. During a switch the commanded map moves from
phi_from to phi_to over ``blend_time``, and the commanded velocity carries that motion,
``(phi_to(y) - phi_from(y)) / blend_time`` at y = phi_from^-1(x) (the attractor offset follows
from the velocity as the push-forward's does). Without it the robot trails a scene that moves
steadily by its speed over the policy's stabilisation gain: 2-3 cm behind a box on a 5 cm/s
conveyor (docs/moving.md). A still scene's switches (keypoint noise) add their jitter's rate.

A refit that folds the map on the source policy's labels (det J <= 0 at any of them) is rejected:
the last good map stays and ``n_rejected_`` counts it.
"""

from __future__ import annotations

import time
from dataclasses import fields, replace

import numpy as np

from ptcore._validation import as_number, check_fitted
from ptcore.policy.gp_policy import slerp
from ptcore.policy.transported import Pulled, TransportedOutput, TransportedPolicy

# outputs blended linearly between the two push-forwards (orientation by slerp, converged by "and")
_LINEAR = (
    "velocity",
    "gp_velocity",
    "stabilization",
    "attractor_delta",
    "phase_rate",
    "support",
    "stiffness",
    "damping",
    "stiffness_scale",
    "gripper",
    "epistemic_var",
    "label_var",
    "total_var",
    "uncertainty",
    "source_position",
    "position_std",
    "jacobian",
)


class OnlinePolicy:
    """A source policy pushed through a map that is warm-refitted as target keypoints arrive.

    Parameters
    ----------
    source_policy : fitted :class:`ptcore.policy.GPPolicy` on the source demonstration
    source_keypoints : (N, 3) the source keypoints the map was fitted on (checked against it)
    transport : :class:`ptcore.PolicyTransport` fitted on the first target observation; its
        method must have a warm refit ("gp", "svgp", "auto", "affine"). It is not modified (the
        policy refits copies).
    blend_time : seconds over which a new map takes over (module docstring); 0 switches at once
    newton_tol, newton_max_iter : of the push-forwards' inverse (:class:`TransportedPolicy`)
    map_velocity : add the velocity of the commanded map during a switch to the commanded
        velocity (module docstring, "The moving map"; default). Off, a switch changes the command
        by at most dt / blend_time of the jump per tick (the switch bound), and the robot trails a
        steadily moving scene.

    Attributes: ``t_`` (the clock, s), ``transport_`` (the map being switched to, or in use),
    ``transport_from_`` (the map being switched from, None when none is), ``blend_weight_`` (w of
    the switch), ``target_`` (N, 3) the keypoints of ``transport_``, ``n_rejected_`` (folding refits rejected),
    ``updates_`` (one ``(t, refit seconds, keypoint RMSE)`` per accepted observation), and like GPPolicy
    ``start_position_``, ``start_orientation_``, ``start_gripper_``, ``duration_`` (of the first map).
    """

    def __init__(
        self,
        source_policy,
        source_keypoints,
        transport,
        blend_time: float = 0.2,
        newton_tol: float = 1e-10,
        newton_max_iter: int = 20,
        map_velocity: bool = True,
    ):
        check_fitted(transport, "affine_", "PolicyTransport.fit(source, target)")
        S = np.asarray(source_keypoints, dtype=np.float64)
        if S.shape != transport.source_.shape or not np.allclose(S, transport.source_, rtol=0, atol=1e-9):
            raise ValueError(
                f"source_keypoints: {S.shape} do not match the {transport.source_.shape} source keypoints "
                "the transport was fitted on"
            )
        self.source_policy = source_policy
        self.source_keypoints = S
        self.blend_time = as_number("blend_time", blend_time, strict=False)
        self.newton_tol = newton_tol
        self.newton_max_iter = newton_max_iter
        self.map_velocity = bool(map_velocity)
        first = transport.copy()
        first.refit(transport.target_)  # fails early on a method without a warm refit; the same map
        self._to = self._push(first)
        self._from = None
        self._t_switch = 0.0
        self.t_ = 0.0
        self.n_rejected_ = 0
        self.updates_: list[tuple[float, float, float]] = []
        self._start = self._to  # the replay starts where the first map puts the source start

    def _push(self, tp) -> TransportedPolicy:
        return TransportedPolicy(
            self.source_policy, tp, newton_tol=self.newton_tol, newton_max_iter=self.newton_max_iter
        )

    # ------------------------------------------------------------- attributes
    @property
    def transport_(self):
        return self._to.transport

    @property
    def transport_from_(self):
        """The map being switched from, or None when no switch is under way at ``t_``."""
        return None if self._from is None or self._weight(self.t_) >= 1.0 else self._from.transport

    @property
    def target_(self) -> np.ndarray:
        return self._to.transport.target_

    @property
    def duration_(self) -> float:
        return self.source_policy.duration_

    @property
    def start_gripper_(self):
        return self.source_policy.start_gripper_

    @property
    def start_position_(self) -> np.ndarray:
        return self._start.start_position_

    @property
    def start_orientation_(self):
        return self._start.start_orientation_

    @property
    def blend_weight_(self) -> float:
        """w of the switch under way at ``t_`` (1 when none is)."""
        return self._weight(self.t_)

    def _weight(self, t: float) -> float:
        if self._from is None:
            return 1.0
        if self.blend_time <= 0:
            return 1.0
        return float(np.clip((t - self._t_switch) / self.blend_time, 0.0, 1.0))

    # ------------------------------------------------------------- observations
    def observe(self, t, target_keypoints=None) -> OnlinePolicy:
        """Advance the clock to ``t`` (s, not before the last); with ``target_keypoints`` (N, 3),
        paired with the source keypoints, warm-refit the map and start switching to it -> self.

        NaN / inf or wrong-shaped keypoints are a one-line ValueError; a refit that folds the map
        on the source labels is rejected (``n_rejected_``)."""
        t = as_number("t", t, lower=-np.inf)
        if t < self.t_:
            raise ValueError(f"t: {t:g} s is before the last observation's {self.t_:g} s (the clock only advances)")
        T = None
        if target_keypoints is not None:
            T = np.asarray(target_keypoints, dtype=np.float64)
            if T.shape != self.source_keypoints.shape:
                raise ValueError(
                    f"target_keypoints: shape {T.shape}, expected {self.source_keypoints.shape} "
                    "(one target per source keypoint, in the same order)"
                )
            if not np.all(np.isfinite(T)):
                bad = int(np.argwhere(~np.isfinite(T))[0][0])
                raise ValueError(f"target_keypoints: keypoint {bad} is NaN or inf")
        self.t_ = t
        w = self._weight(t)
        if self._from is not None and w >= 1.0:
            self._from = None  # the switch is over
        if T is None:
            return self
        t0 = time.perf_counter()
        current = self._to.transport
        new = current.copy().refit(T)
        if not self._unfolded(new):
            self.n_rejected_ += 1
            return self
        if self._from is not None:  # restart from the keypoints being commanded
            blended = (1.0 - w) * self._from.transport.target_ + w * current.target_
            start = current.copy().refit(blended)
            self._from = self._push(start)
        elif self.blend_time > 0:
            self._from = self._to
        self._to = self._push(new)
        self._t_switch = t
        self.updates_.append((t, float(time.perf_counter() - t0), float(new.keypoint_rmse_)))
        return self

    def _unfolded(self, tp) -> bool:
        """det J > 0 at every label of the source policy (J = A + J_psi(gamma(x)) A)."""
        X = self.source_policy.X_
        A = tp.affine_.A_
        if tp.residual_ is None:
            return bool(np.linalg.det(A) > 0)
        _, jpsi = tp.residual_.mean_and_jacobian(tp.affine_(X))
        return bool(np.all(np.linalg.det(A + jpsi @ A) > 0))

    # ------------------------------------------------------------- where to look next
    def suggest_keypoints(
        self, candidates, k: int = 1, phase=None, criterion: str = "position", gamma_uncertainty: bool = False
    ):
        """The k candidate source keypoints (C, 3) that most lower the current map's expected
        uncertainty along the source policy's labels still ahead (phase >= ``phase``; None: all of them)
        -> :class:`ptcore.maps.selection.KeypointSuggestion` (:meth:`PolicyTransport.suggest_keypoints`
        on ``transport_``). The keypoint set of :meth:`observe` stays the same: a chosen keypoint joins
        the map when it is fitted again with it (a new OnlinePolicy)."""
        X = self.source_policy.X_
        if phase is not None:
            ahead = np.asarray(self.source_policy.phases_) >= as_number("phase", phase, lower=-np.inf)
            X = X[ahead] if ahead.any() else X[-1:]
        return self.transport_.suggest_keypoints(
            candidates, k, along=X, criterion=criterion, gamma_uncertainty=gamma_uncertainty
        )

    def _with_map_velocity(self, both: TransportedOutput, m: int) -> TransportedOutput:
        """The push-forwards of a switch (rows 0..m-1 from, m..2m-1 to, at the same states x) with the
        velocity of the commanded map added (module docstring, "The moving map"): a point y of the
        source moves from phi_from(y) to phi_to(y) over ``blend_time``; at the y_from = phi_from^-1(x)
        of the robot's state that is J_to(y_to) (y_from - y_to) / blend_time to first order in the
        change (exact where the map is affine between y_to and y_from). The attractor offset is recomputed from the
        velocity as :meth:`TransportedPolicy.push` computes it."""
        if not self.map_velocity:
            return both
        ya, yb = both.source_position[:m], both.source_position[m:]
        v_map = (both.jacobian[m:] @ (ya - yb)[:, :, None])[:, :, 0] / self.blend_time
        vel = both.velocity + np.vstack([v_map, v_map])
        limit = self.source_policy.attractor_limit
        delta = np.clip(np.linalg.solve(both.stiffness, both.damping @ vel[:, :, None])[:, :, 0], -limit, limit)
        return replace(both, velocity=vel, attractor_delta=delta)

    # ------------------------------------------------------------- prediction
    def predict(self, x, phase, orientation=None, gripper=None) -> TransportedOutput:
        """The policy at ``t_`` (see :meth:`observe`), like :meth:`ptcore.policy.GPPolicy.predict`:
        x (M, 3) or (3,), phase (M,) or scalar, the robot's current orientation / gripper."""
        w = self._weight(self.t_)
        if self._from is None or w >= 1.0:
            return self._to.predict(x, phase, orientation=orientation, gripper=gripper)
        # both push-forwards, their source states stacked through one call of the source policy
        pulled = Pulled.stack([self._from.pull(x, orientation), self._to.pull(x, orientation)])
        m = len(pulled.y) // 2

        def twice(v):
            return None if v is None else np.tile(np.broadcast_to(np.asarray(v, dtype=np.float64), (m,)), 2)

        out = self.source_policy.predict(pulled.y, twice(phase), orientation=pulled.orientation, gripper=twice(gripper))
        both = self._with_map_velocity(self._to.push(pulled, out), m)
        return blend_outputs(_rows(both, slice(0, m)), _rows(both, slice(m, 2 * m)), w)


def _rows(out: TransportedOutput, rows: slice) -> TransportedOutput:
    return TransportedOutput(
        **{f.name: None if getattr(out, f.name) is None else getattr(out, f.name)[rows] for f in fields(out)}
    )


def blend_outputs(a: TransportedOutput, b: TransportedOutput, w: float) -> TransportedOutput:
    """(1 - w) a + w b field by field (orientation: slerp; converged: both)."""
    out = {}
    for name in _LINEAR:
        va, vb = getattr(a, name), getattr(b, name)
        out[name] = None if va is None or vb is None else (1.0 - w) * va + w * vb
    if a.orientation is not None and b.orientation is not None:
        out["orientation"] = slerp(a.orientation, b.orientation, np.full(len(a.orientation), w))
    else:
        out["orientation"] = b.orientation
    out["converged"] = a.converged & b.converged
    return TransportedOutput(**out)


__all__ = ["OnlinePolicy", "blend_outputs"]


def points_in_order(keypoints, ids) -> np.ndarray | None:
    """The points (N, 3) of a :class:`ptcore.types.Keypoints` frame in the order of ``ids`` (the
    source keypoints' ids the map was fitted on; compared as strings), or None when the frame lacks
    one of them (an occluded tag: the frame cannot update a map fitted on all of them)."""
    index = {str(i): k for k, i in enumerate(keypoints.ids)}
    order = [index.get(str(i)) for i in ids]
    if any(k is None for k in order):
        return None
    return keypoints.points[order]


def keypoint_stream(frames, ids, t0: float | None = None) -> tuple[list[tuple[float, np.ndarray]], int]:
    """A recording's keypoint frames as the stream :meth:`OnlinePolicy.observe` takes.

    frames: :class:`ptcore.types.Keypoints` with their ``stamp`` (s), e.g. ``Episode.keypoints``
    (every ``/scene/keypoints`` message of an MCAP or rosbag2 recording, read by
    :func:`ptcore.episodes.read_episode`); ids: the source keypoints' ids, in the map's order;
    t0: the stamp of time 0 (default: the first frame's). Returns (``[(t, points (N, 3))]`` in stamp
    order, the number of frames skipped because they lack one of ``ids``)::

        stream, _ = keypoint_stream(read_episode("scene.mcap").keypoints, paired.source.ids)
        for t, points in stream:
            policy.observe(t, points)
    """
    frames = sorted(frames, key=lambda kp: float(kp.stamp))
    if not frames:
        raise ValueError("frames: no keypoint frames (a recording without /scene/keypoints messages?)")
    t0 = float(frames[0].stamp) if t0 is None else float(t0)
    stream, skipped = [], 0
    for kp in frames:
        points = points_in_order(kp, ids)
        if points is None:
            skipped += 1
            continue
        stream.append((float(kp.stamp) - t0, points))
    return stream, skipped
