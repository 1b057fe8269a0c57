"""Policy transportation: fit phi = gamma + psi(gamma) on paired keypoints and transport labels.

phi(x)      = gamma(x) + psi(gamma(x)),      gamma(x) = A (x - mean S) + mean T
J(x)        = A + J_psi(gamma(x)) A
x_hat       = phi(x)                          position, with the posterior std of psi
x_dot_hat   = J(x) x_dot                      velocity, variance Var(J_psi) (A x_dot)^2
R_hat       = polar(J) R                      orientation
K_hat       = polar(J) K polar(J)^T           stiffness, damping likewise
"""

from __future__ import annotations

import copy
import inspect
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from ptcore import map_state
from ptcore._validation import as_count, as_points, as_quaternions, as_rows, as_spd_matrices, check_fitted
from ptcore.affine import AffineMap, choose_rotation
from ptcore.maps import ResidualModel, residual_class
from ptcore.maps.gamma_basis import GammaBasis
from ptcore.maps.gamma_gls import check_gamma_fit, fit_gamma
from ptcore.maps.selection import exact_gp, suggest
from ptcore.rotations import matrix_to_quat, project_to_so3, quat_to_matrix

#: a label farther than this times the keypoints' RMS radius from every keypoint is "far"
FAR_FACTOR = 1.0

# The authors' GP (scikit-learn's GaussianProcessRegressor, alpha=1e-10): ConstantKernel(0.1) *
# RBF(length_scale=[0.1], bounds) + WhiteKernel(1e-7, fixed), on the inputs and outputs as given.
_PAPER_GP = dict(
    method="gp",
    rotation=False,
    scale=False,
    isotropic=True,
    normalize=False,
    lengthscale=0.1,
    signal_std=float(np.sqrt(0.1)),
    signal_var_bounds=(1e-5, 1e5),
    noise_std=float(np.sqrt(1e-7)),
    optimize_noise=False,
    invertible=False,
)

#: Named configurations, applied with :func:`preset` / :meth:`PolicyTransport.from_preset`.
#: ``"transport"``: the PolicyTransport arguments; ``"keypoints"``: the tag keypoint recipe
#: (``recipe="paper"``: :func:`ptcore.keypoints.apriltag.paper_tag_keypoints` with its
#: ``square_factor``; ``recipe="centres"``: the tag centres only, i.e. ``center_only=True``).
#: The paper configurations reproduce the authors' planned rollouts in the public robot data:
#: reshelving to < 1e-6 m and < 1e-4 deg, dressing to 1-3 cm (docs/benchmarks.md).
PRESETS: dict[str, dict] = {
    "paper-reshelving": {
        "transport": {**_PAPER_GP, "lengthscale_bounds": (0.1, 0.5)},
        "keypoints": {"recipe": "paper", "square_factor": 2.0},
    },
    "paper-dressing": {
        "transport": {**_PAPER_GP, "lengthscale_bounds": (0.05, 0.15)},
        "keypoints": {"recipe": "centres", "center_only": True},
    },
}


def preset(name: str) -> dict:
    """A copy of ``PRESETS[name]``: ``{"transport": {...}, "keypoints": {...}}``."""
    if name not in PRESETS:
        raise ValueError(f"preset: unknown preset {name!r}; choose one of {sorted(PRESETS)}")
    entry = PRESETS[name]
    return {"transport": dict(entry["transport"]), "keypoints": dict(entry["keypoints"])}


#: source and target keypoint sets whose spreads differ by this factor or more are a units mistake
#: (millimetres against metres is 1000, centimetres 100); on real data the factor stays below 2: 1.12
#: (cleaning, 9 robot surfaces), 1.48 (reshelving tags, 10 targets), 1.28 (dressing), 1.81 (the 2-D
#: frames, 72 pairs), 1.49 / 1.02 (the 2-D / 3-D surfaces), 1.19 (the sample scenes)
UNITS_FACTOR = 10.0


def check_keypoint_scales(source: np.ndarray, target: np.ndarray, warn: bool = True) -> float | None:
    """Warn (UserWarning) when the keypoint sets' spreads (RMS distance from their centroid) differ by
    :data:`UNITS_FACTOR` or more: keypoints in different units (millimetres against metres) give a
    map that fits (gamma has no scale) and transports nonsense. Returns the factor (None for a
    single point or a set without spread); ``warn=False`` only measures it."""
    source, target = np.asarray(source, float), np.asarray(target, float)
    rs = float(np.sqrt(np.mean(np.sum((source - source.mean(axis=0)) ** 2, axis=1))))
    rt = float(np.sqrt(np.mean(np.sum((target - target.mean(axis=0)) ** 2, axis=1))))
    size = max(1.0, float(np.abs(source).max()), float(np.abs(target).max()))
    if len(source) < 2 or not (np.isfinite(rs) and np.isfinite(rt)) or min(rs, rt) <= 1e-9 * size:
        return None  # a single point, or points that coincide up to rounding: no spread to compare
    factor = max(rs, rt) / min(rs, rt)
    if warn and factor >= UNITS_FACTOR:
        warnings.warn(
            f"source / target keypoints: spreads {rs:.4g} and {rt:.4g} (RMS distance from their centroid, "
            f"in the units given) differ by a factor {factor:.3g} (about 10^{np.log10(factor):.0f}): keypoints "
            "in different units (millimetres against metres?); give both in metres",
            UserWarning,
            stacklevel=3,
        )
    return factor


@dataclass
class TransportResult:
    """Transported labels for M queries in d dimensions; fields not asked for are None.

    positions (M, d), position_std (M, d), velocities (M, d), velocity_var (M, d),
    orientations (M, 4) xyzw, stiffness (M, d, d), damping (M, d, d),
    jacobian (M, d, d) = d phi / d x, jacobian_det (M,);
    keypoint_distance (M,): distance of each label to the nearest source keypoint;
    affine_shift (M,): how far the rotation (and scale) of gamma moves each label, beyond the
    translation, ``|gamma(x) - (x + mean T - mean S)|``; far_from_keypoints (M,) bool: the label is
    farther from every keypoint than the keypoints' RMS radius (:data:`FAR_FACTOR` x it), where
    gamma's rotation is an extrapolation (a summary should show these labels and their shift).
    """

    positions: np.ndarray
    position_std: np.ndarray
    jacobian: np.ndarray
    jacobian_det: np.ndarray
    velocities: np.ndarray | None = None
    velocity_var: np.ndarray | None = None
    orientations: np.ndarray | None = None
    stiffness: np.ndarray | None = None
    damping: np.ndarray | None = None
    keypoint_distance: np.ndarray | None = None
    affine_shift: np.ndarray | None = None
    far_from_keypoints: np.ndarray | None = None

    @property
    def n_far(self) -> int:
        """Number of labels beyond the keypoints' extent (see :meth:`PolicyTransport.transport`)."""
        return int(np.sum(self.far_from_keypoints)) if self.far_from_keypoints is not None else 0

    @property
    def det_positive_fraction(self) -> float:
        """Fraction of labels where det J > 0 (the paper's property (ii), checked a posteriori)."""
        return float(np.mean(self.jacobian_det > 0)) if len(self.jacobian_det) else 1.0


@dataclass
class PushedLabels:
    """Labels pushed through the map's Jacobian at their points (see :func:`push_labels`); fields not
    asked for are None. ``rotation`` (M, d, d) = polar(J), computed when a rule needs it."""

    velocities: np.ndarray | None = None
    velocity_var: np.ndarray | None = None
    orientations: np.ndarray | None = None
    stiffness: np.ndarray | None = None
    damping: np.ndarray | None = None
    rotation: np.ndarray | None = None


def push_labels(
    J, A, jpsi_var=None, velocities=None, orientations=None, stiffness=None, damping=None, rotation=None
) -> PushedLabels:
    """The label rules of the module docstring at M points where the map has Jacobian J (M, d, d).

    A (d, d): gamma's matrix (or (M, d, d), one per point); jpsi_var (M, d, d): element-wise variance of
    J_psi (None: a map without uncertainty); velocities (M, d); orientations (M, 4) xyzw; stiffness, damping (M, d, d);
    rotation: polar(J) when the caller has it already.
    Validation is the caller's: :meth:`PolicyTransport.transport` (labels) and
    :class:`ptcore.policy.TransportedPolicy` (a policy's outputs) both push through here.
    """
    out = PushedLabels()
    if velocities is not None:
        out.velocities = np.einsum("mij,mj->mi", J, velocities)
        if jpsi_var is None:
            out.velocity_var = np.zeros_like(out.velocities)
        else:
            av = velocities @ A.T if A.ndim == 2 else (A @ velocities[:, :, None])[:, :, 0]
            out.velocity_var = np.einsum("mij,mj->mi", jpsi_var, av**2)
    if orientations is not None or stiffness is not None or damping is not None:
        Jr = out.rotation = project_to_so3(J) if rotation is None else rotation
        if orientations is not None:
            out.orientations = matrix_to_quat(Jr @ quat_to_matrix(orientations))
        if stiffness is not None:
            out.stiffness = Jr @ stiffness @ np.swapaxes(Jr, -1, -2)
        if damping is not None:
            out.damping = Jr @ damping @ np.swapaxes(Jr, -1, -2)
    return out


def pull_orientations(rotation, orientations) -> np.ndarray:
    """Inverse of the orientation rule: xyzw quaternions (M, 4) in the target frame -> the source
    orientations that :func:`push_labels` sends to them, polar(J)^T R, for rotation = polar(J) (M, 3, 3)."""
    return matrix_to_quat(np.swapaxes(rotation, -1, -2) @ quat_to_matrix(orientations))


class PolicyTransport:
    """The transportation map phi from source to target keypoints, and label transport.

    Parameters
    ----------
    method : "affine" | "gp" | "svgp" | "lwt" | "enn" | "auto"
        The residual regressor psi ("affine": none, phi = gamma; "auto": the exact GP up to
        :data:`ptcore.maps.auto.CROSSOVER` keypoints, the SVGP above).
    scale : bool
        Fit an isotropic scale in gamma (Umeyama).
    rotation : bool | "auto"
        Fit the rotation in gamma (Kabsch); else gamma is a translation (and scale). "auto": only
        where the keypoints determine it (:func:`ptcore.affine.choose_rotation`; pass ``groups``
        to :meth:`fit` for keypoints that come in groups, e.g. a tag's centre and corners).
    seed : int
        Seed of every random choice (initialisations, samples).
    **options
        Passed to the residual model (e.g. ``lengthscale``, ``noise_std``, ``max_iter`` for "gp").

    Fitted attributes: ``affine_`` (:class:`AffineMap`), ``residual_`` (a ResidualModel or None),
    ``source_``, ``target_`` (N, d), ``keypoint_rmse_``, ``rotation_used_`` (bool) and
    ``rotation_reason_`` (one line, for a summary); ``constraint_`` (one line: the residual's
    invertibility constraint, e.g. ``"no fold (...)"`` or ``"constrained: 3 steps ..."``).
    """

    def __init__(self, method: str = "gp", scale: bool = False, rotation: bool | str = True, seed: int = 0, **options):
        if not (isinstance(rotation, (bool, np.bool_)) or rotation == "auto"):
            raise ValueError(f"rotation: expected True, False or 'auto', got {rotation!r}")
        if method != "affine":
            _check_options(method, residual_class(method), options)  # fail early on an unknown method or option
            check_gamma_fit(options.get("gamma_fit", "kabsch"))
        elif options:
            raise ValueError(f"{next(iter(options))}: unknown option of transport method 'affine' (it has none)")
        if not isinstance(scale, (bool, np.bool_)):
            raise ValueError(f"scale: expected True or False, got {scale!r}")
        as_count("seed", seed, minimum=0)
        self.method = method
        self.scale = scale
        self.rotation = rotation
        self.seed = seed
        self.options = options

    @classmethod
    def from_preset(cls, name: str, **overrides) -> PolicyTransport:
        """An unfitted map configured as ``PRESETS[name]["transport"]``, updated by ``overrides``."""
        return cls(**{**preset(name)["transport"], **overrides})

    # ------------------------------------------------------------------ fitting
    def fit(self, source, target, groups=None, check_points=None) -> PolicyTransport:
        """source, target: (N, d) paired keypoints, d in {2, 3}, N >= 1 -> self.

        groups: optional (N,) labels of keypoints observed together (used by ``rotation="auto"``).
        check_points: optional (P, d) source-space points (e.g. the labels' positions) where the
        residual's invertibility constraint (methods gp, svgp, auto) must keep det J > 0, beyond its
        own check points around the keypoints; ignored by methods without one."""
        S = as_points("source", source, min_rows=1)
        T = as_points("target", target, min_rows=1)
        if S.shape != T.shape:
            raise ValueError(
                f"target: {T.shape[0]} keypoints of dimension {T.shape[1]} do not pair with the "
                f"{S.shape[0]} source keypoints of dimension {S.shape[1]}"
            )
        check_keypoint_scales(S, T)
        if self.rotation == "auto":
            self.rotation_used_, self.rotation_reason_ = choose_rotation(S, T, groups, self.scale)
        else:
            self.rotation_used_ = bool(self.rotation)
            self.rotation_reason_ = f"rotation {'on' if self.rotation_used_ else 'off'}: as configured"
        self.affine_ = AffineMap(rotation=self.rotation_used_, scale=self.scale).fit(S, T)
        centred = S - S.mean(axis=0)
        self.keypoint_radius_ = float(np.sqrt(np.mean(np.sum(centred**2, axis=1))))
        self.residual_ = None
        if self.method != "affine":
            gS = self.affine_(S)
            model_cls = residual_class(self.method)
            extra = {}
            takes = inspect.signature(model_cls.fit).parameters
            if check_points is not None and "check_points" in takes:
                extra["check_points"] = self.affine_(as_points("check_points", check_points, dim=S.shape[1]))
            if "source" in takes:  # what depends on S alone, shared by the fits of one demonstration
                extra["source"] = (S, (self.affine_.A_, self.affine_.source_mean_, self.affine_.target_mean_))
            self.residual_ = model_cls(seed=self.seed, **self.options).fit(gS, T - gS, **extra)
            # "gls": gamma re-estimated given the residual's kernel and noise (ptcore.maps.gamma_gls)
            self.affine_ = fit_gamma(self.affine_, self.residual_, S, T, self.options.get("gamma_fit", "kabsch"))
        self.source_, self.target_ = S, T
        self.keypoint_rmse_ = float(np.sqrt(np.mean(np.sum((self.predict(S) - T) ** 2, axis=1))))
        return self

    def refit(self, target) -> PolicyTransport:
        """Warm refit to new target keypoints (N, d) paired with the same source -> self.

        gamma is estimated again (Kabsch / Umeyama, with the rotation choice of the fit kept: a
        re-choice mid-stream would be a jump); the residual keeps every hyperparameter (and the
        SVGP its inducing points) and redoes only its solve. gamma is a similarity, so its change
        carries gamma(S) by a similarity too, and the residual's input frame (the keypoints' own
        principal frame) moves with it: the kernel matrix at gamma(S), hence its Cholesky factor,
        is unchanged and the exact GP's refit is alpha = K^-1 z, O(N^2 d). Methods "gp", "svgp",
        "auto" and "affine" refit; the others raise a ValueError. Nothing is changed when the
        refit fails. Refitting to the fitted target gives the fitted map back."""
        self._check_fitted()
        T = as_points("target", target, dim=self.dim)
        S = self.source_
        if T.shape != S.shape:
            raise ValueError(
                f"target: {T.shape[0]} keypoints do not pair with the {S.shape[0]} source keypoints of the map"
            )
        residual = self.residual_
        if residual is not None and not _can_refit(residual):
            raise ValueError(
                f"refit: transport method {self.method!r} has no warm refit (gp, svgp, auto and affine "
                "have); fit a new map"
            )
        old = self.affine_
        affine = AffineMap(rotation=self.rotation_used_, scale=self.scale).fit(S, T)
        if residual is not None:
            gS = affine(S)
            same = (
                np.array_equal(affine.A_, old.A_)
                and np.array_equal(affine.target_mean_, old.target_mean_)
                and np.array_equal(affine.source_mean_, old.source_mean_)
            )
            # gamma_new(gamma_old^-1(g)) = A_new A_old^-1 (g - mean T_old) + mean T_new
            motion = None if same else (affine.A_ @ np.linalg.inv(old.A_), old.target_mean_, affine.target_mean_)
            residual.refit(gS, T - gS, motion)
            affine = fit_gamma(affine, residual, S, T, self.options.get("gamma_fit", "kabsch"))
        self.affine_, self.target_ = affine, T
        self.keypoint_rmse_ = float(np.sqrt(np.mean(np.sum((self.predict(S) - T) ** 2, axis=1))))
        return self

    def copy(self) -> PolicyTransport:
        """A fitted copy that a :meth:`refit` of either leaves the other unchanged (arrays are shared:
        fit and refit replace them, never write into them)."""
        self._check_fitted()
        out = copy.copy(self)
        if self.residual_ is not None:
            out.residual_ = copy.copy(self.residual_)
            if hasattr(out.residual_, "model_"):  # "auto": the chosen model is the one refitted
                out.residual_.model_ = copy.copy(out.residual_.model_)
        return out

    @property
    def constraint_(self) -> str:
        """The residual's invertibility constraint in one line ("off" where it has none)."""
        self._check_fitted()
        return getattr(self.residual_, "constraint_", "off")

    @property
    def keypoint_rmse(self) -> float:
        """RMSE of phi(S) against T, sqrt(mean_i |phi(s_i) - t_i|^2) (property (i))."""
        self._check_fitted()
        return self.keypoint_rmse_

    @property
    def dim(self) -> int:
        self._check_fitted()
        return self.source_.shape[1]

    def _check_fitted(self):
        check_fitted(self, "affine_", "fit(source, target)")

    # --------------------------------------------------------------- map queries
    def predict(self, x, return_std: bool = False):
        """x (M, d) -> phi(x) (M, d) [, std (M, d)]."""
        x = as_points("x", x, dim=self.dim)
        g = self.affine_(x)
        if self.residual_ is None:
            return (g, np.zeros_like(g)) if return_std else g
        if return_std:
            mean, std = self.residual_.predict(g, return_std=True)
            return g + mean, std
        return g + self.residual_.predict(g)

    def jacobian(self, x, return_var: bool = False):
        """x (M, d) -> J (M, d, d) = d phi / d x [, element-wise variance (M, d, d)]."""
        x = as_points("x", x, dim=self.dim)
        A = self.affine_.A_
        m, d = x.shape
        if self.residual_ is None:
            J = np.broadcast_to(A, (m, d, d)).copy()
            return (J, np.zeros_like(J)) if return_var else J
        g = self.affine_(x)
        if return_var:
            jpsi, jpsi_var = self.residual_.jacobian(g, return_var=True)
            # Var(J_psi A)_ij = sum_k Var(J_psi)_ik A_kj^2 (independent entries, as the paper's formula)
            return A + jpsi @ A, jpsi_var @ (A * A)
        return A + self.residual_.jacobian(g) @ A

    def sample(self, x, n: int = 10, seed: int | None = 0) -> np.ndarray:
        """x (M, d) -> (n, M, d) joint posterior samples of phi(x)."""
        x = as_points("x", x, dim=self.dim)
        n = as_count("n", n)
        if seed is not None:
            as_count("seed", seed, minimum=0)
        g = self.affine_(x)
        if self.residual_ is None:
            return np.broadcast_to(g, (n, *g.shape)).copy()
        rng = np.random.default_rng(self.seed if seed is None else seed)
        return g[None] + self.residual_.sample(g, n, rng)

    # ----------------------------------------------------------- label transport
    def transport(self, positions, velocities=None, orientations=None, stiffness=None, damping=None) -> TransportResult:
        """Transport M policy labels at once (see the module docstring for the equations).

        positions (M, d); velocities (M, d); orientations (M, 4) unit quaternions x, y, z, w
        (d == 3); stiffness, damping (M, d, d) or (d, d) symmetric PSD.
        """
        d = self.dim
        x = as_points("positions", positions, dim=d)
        m = len(x)
        xdot = as_rows("velocities", velocities, m, (d,)) if velocities is not None else None
        if orientations is not None:
            if d != 3:
                raise ValueError("orientations: only supported for 3D maps (d == 3)")
            quats = as_quaternions("orientations", orientations, m)
        K = as_spd_matrices("stiffness", stiffness, m, d) if stiffness is not None else None
        D = as_spd_matrices("damping", damping, m, d) if damping is not None else None

        A = self.affine_.A_
        g = self.affine_(x)
        if self.residual_ is None:
            pos, std = g, np.zeros_like(g)
            jpsi = np.zeros((m, d, d))
            jpsi_var = np.zeros((m, d, d))
        else:
            mean, std, jpsi, jpsi_var = self.residual_.predict_with_jacobian(g)
            pos = g + mean
        J = A + jpsi @ A
        out = TransportResult(positions=pos, position_std=std, jacobian=J, jacobian_det=np.linalg.det(J))
        out.keypoint_distance = cKDTree(self.source_).query(x)[0]
        out.affine_shift = np.linalg.norm(g - (x - self.affine_.source_mean_ + self.affine_.target_mean_), axis=1)
        out.far_from_keypoints = out.keypoint_distance > FAR_FACTOR * max(self.keypoint_radius_, 1e-12)
        pushed = push_labels(
            J,
            A,
            jpsi_var,
            velocities=xdot,
            orientations=quats if orientations is not None else None,
            stiffness=K,
            damping=D,
        )
        out.velocities, out.velocity_var = pushed.velocities, pushed.velocity_var
        out.orientations, out.stiffness, out.damping = pushed.orientations, pushed.stiffness, pushed.damping
        return out

    # ---------------------------------------------------------------- persistence
    def save(self, path, overwrite: bool = False) -> Path:
        """Write the fitted map to directory ``path`` (``map.json`` + ``arrays.npz``), atomically.

        An existing ``path`` is replaced only with ``overwrite`` and only if it holds a saved map
        (the format: :mod:`ptcore.map_state`)."""
        self._check_fitted()
        return map_state.save(self, path, overwrite)

    @classmethod
    def load(cls, path) -> PolicyTransport:
        """Read a map written by :meth:`save`; its predictions are bit-identical.

        A missing, truncated, modified or inconsistent file is a one-line ValueError naming it."""
        return map_state.load(cls, path)

    def __repr__(self) -> str:
        fitted = f", fitted on {len(self.source_)} keypoints" if hasattr(self, "source_") else ""
        return f"PolicyTransport(method={self.method!r}, scale={self.scale}, rotation={self.rotation}{fitted})"

    def suggest_keypoints(
        self, candidates, k: int, along, criterion: str = "position", gamma_uncertainty: bool = False
    ):
        """The k candidate source keypoints (C, d) that most lower the map's integrated posterior
        variance along the points ``along`` (M, d; the demonstration's positions), chosen greedily
        with the hyperparameters fixed -> :class:`ptcore.maps.selection.KeypointSuggestion` (the order
        and the expected std after each addition).

        criterion: ``"position"`` (Var phi, the transported positions' std) or ``"jacobian"``
        (Var J_phi, on which velocity, orientation, stiffness and damping depend). Needs the exact
        GP map ("gp", or "auto" below its crossover). See :mod:`ptcore.maps.selection`.

        gamma_uncertainty: also count how much gamma's parameters (translation, rotation, scale as
        fitted) would still move: they enter the GP as a linear mean with a vague Gaussian prior
        (:mod:`ptcore.maps.gamma_basis`), so the choice spreads keypoints to pin gamma down too
        (criterion ``"position"`` only)."""
        self._check_fitted()
        model = exact_gp(self.residual_)
        d = self.dim
        C = as_points("candidates", candidates, dim=d, min_rows=1)
        X = as_points("along", along, dim=d, min_rows=1)
        A = self.affine_.A_
        if not isinstance(gamma_uncertainty, (bool, np.bool_)):
            raise ValueError(f"gamma_uncertainty: expected True or False, got {gamma_uncertainty!r}")
        basis = GammaBasis.from_affine(self.affine_, model.x_scale_) if gamma_uncertainty else None
        out = suggest(
            model,
            self.affine_(C),
            self.affine_(X),
            k,
            criterion,
            jacobian_weights=np.sum(A * A, axis=1),
            gamma_basis=basis,
            keypoints=self.affine_(self.source_) if gamma_uncertainty else None,
        )
        out.points = C[out.order]  # the source keypoints, not gamma of them
        return out


def _can_refit(residual) -> bool:
    model = getattr(residual, "model_", residual)  # "auto" refits the model it chose
    return type(model).refit is not ResidualModel.refit


def _check_options(method: str, model_cls: type, options: dict) -> None:
    """Options must be keyword arguments of the residual model (``seed`` is PolicyTransport's own)."""
    params = inspect.signature(model_cls.__init__).parameters
    if any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values()):
        model_cls(**options)  # it passes options on and checks them itself (construction is cheap)
        return
    known = sorted(k for k in params if k not in ("self", "seed"))
    for key in options:
        if key not in known:
            raise ValueError(f"{key}: unknown option of transport method {method!r} (options: {', '.join(known)})")


__all__ = [
    "PolicyTransport",
    "TransportResult",
    "ResidualModel",
    "PRESETS",
    "preset",
    "PushedLabels",
    "push_labels",
    "pull_orientations",
]
