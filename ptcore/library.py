"""A library of demonstrations of one task: rank the sources for a scene, fuse the best few.

The paper transports one demonstration and names the next step: with many recorded, select the
best one by its similarity to the observed target. Here:

``rank_sources``  two stages. The pre-screen fits only gamma (rotation + translation, closed form)
                  from every source's keypoints to the scene's: its keypoint RMSE is the
                  distortion the residual psi would have to absorb. The ``top_k`` sources with
                  the smallest one are then fitted in full (:class:`ptcore.PolicyTransport`) and
                  their labels transported; they are ranked by the full map's keypoint RMSE (the
                  misfit it leaves, which a GP may call noise) plus the transported uncertainty
                  along the labels: the mean position std plus the integrated displacement std
                  ``sum_i |std(J(x_i) dx_i)|`` (the Jacobian variance carried along the path, in
                  length units), a source whose map folds (det J <= 0 on some label) after every
                  one that does not. The rest keep their pre-screen order.
``leave_one_out_errors``  what the keypoints cannot show: where a demonstration ends. Each source is
                  transported to every other source's keypoints and its end compared with that
                  source's own end; the mean is its error on the rest of the library. Passed to
                  ``rank_sources(source_error=...)`` it orders the fitted candidates (the map's
                  score breaks ties within ``source_error_tolerance``): a typical demonstration,
                  whose end the others share, before an unusual one.
``fuse``          k transported label sets on one phase grid (normalised time, optionally
                  refined by DTW onto the first set), combined per phase as a product of
                  Gaussians: each label's position variance is its transported variance plus the
                  between-demonstration variance (the part of the spread no map explains), so a
                  label whose transported std is large counts less. The disagreement between the
                  sets (their weighted spread) is returned per phase and, with a 3-D task, goes
                  into the GP policy's label variance, so the fused policy's total uncertainty
                  is large where the demonstrations disagree. The policy is one
                  :class:`ptcore.policy.GPPolicy` fitted on the union of the aligned label sets,
                  each label with its own likelihood noise (its transported velocity variance):
                  where labels of several sets meet, the GP's posterior is their product of
                  Gaussians; elsewhere a label keeps the policy's noise plus its own.

Shapes: K sources, N keypoints of dimension d, M_k labels of source k, P phase samples.
"""

from __future__ import annotations

import functools
import multiprocessing
import pickle
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, field

import numpy as np

from ptcore._threads import one_thread_per_process
from ptcore._validation import as_points
from ptcore.affine import AffineMap
from ptcore.policy import GPPolicy
from ptcore.transport import PolicyTransport


@dataclass
class SourceScore:
    """The scores of one candidate source (lengths in the keypoints' units).

    affine_rmse: RMSE of gamma(S) against T (pre-screen); fitted: whether the full map was fitted;
    keypoint_rmse, position_std (mean |std| over the labels), displacement_std (sum over the labels
    of |std of J dx|), jacobian_std (mean sqrt(sum Var J)), det_min, det_positive_fraction: from the
    full map (None when not fitted); score: keypoint_rmse + position_std + displacement_std (the
    pre-screen RMSE when not fitted); library_error: the source's error on the rest of the library
    when one was given (:func:`leave_one_out_errors`); rank: 1 = best; reason: one line saying why
    it is where it is.
    """

    index: int
    name: str
    affine_rmse: float
    fitted: bool = False
    keypoint_rmse: float | None = None
    position_std: float | None = None
    displacement_std: float | None = None
    jacobian_std: float | None = None
    det_min: float | None = None
    det_positive_fraction: float | None = None
    score: float = float("nan")
    rank: int = 0
    reason: str = ""
    library_error: float | None = None


@dataclass
class Ranking:
    """Candidates best first (``candidates[0]`` is the choice), and how the ranking was made.

    ``transports`` holds the fitted PolicyTransport and TransportResult of every fully fitted
    candidate by index (not part of the JSON)."""

    candidates: list[SourceScore]
    top_k: int
    method: str
    seconds: float
    transports: dict = field(default_factory=dict, repr=False)

    @property
    def best(self) -> int:
        return self.candidates[0].index

    @property
    def order(self) -> list[int]:
        return [c.index for c in self.candidates]

    def to_json(self) -> dict:
        return {
            "best": self.best,
            "order": self.order,
            "top_k": self.top_k,
            "method": self.method,
            "seconds": self.seconds,
            "candidates": [asdict(c) for c in self.candidates],
        }


def _as_source(i: int, src) -> dict:
    if isinstance(src, dict):
        if "keypoints" not in src:
            raise ValueError(f"sources[{i}]: needs 'keypoints' (N, d)")
        return src
    return {"keypoints": src}


def _displacements(positions: np.ndarray) -> np.ndarray:
    if len(positions) < 2:
        return np.zeros_like(positions)
    return np.gradient(positions, axis=0)


def _fit_map(method: str, seed: int, map_options: dict | None, index: int, S: np.ndarray, T: np.ndarray):
    """The default full fit of :func:`rank_sources` (a module-level function: a process pool pickles it)."""
    return PolicyTransport(method=method, seed=seed, **(map_options or {})).fit(S, T)


def _candidate(fit, index: int, S: np.ndarray, T: np.ndarray, X: np.ndarray, V) -> tuple:
    """Fit one candidate's map and score it along its labels -> (map, TransportResult, scores)."""
    tp = fit(index, S, T)
    out = tp.transport(X, velocities=V)
    # per-label step uncertainty: Var(J dx) for the step dx between labels (units of length)
    _, jvar = tp.jacobian(X, return_var=True)
    scores = {
        "keypoint_rmse": tp.keypoint_rmse,
        "position_std": float(np.mean(np.linalg.norm(out.position_std, axis=1))),
        "displacement_std": float(np.sum(np.sqrt(np.einsum("mij,mj->m", jvar, _displacements(X) ** 2)))),
        "jacobian_std": float(np.mean(np.sqrt(jvar.sum((1, 2))))),
        "det_min": float(out.jacobian_det.min()),
        "det_positive_fraction": out.det_positive_fraction,
    }
    return tp, out, scores


def _prescreen(srcs: list, T: np.ndarray, names: list) -> tuple[list, list]:
    """Each source scored by its gamma residual alone (a rigid fit of its keypoints onto the
    scene's), and the target it pairs with."""
    cands, targets = [], []
    for i, s in enumerate(srcs):
        S = as_points(f"sources[{i}].keypoints", s["keypoints"], min_rows=1)
        Ti = T if s.get("target") is None else as_points(f"sources[{i}].target", s["target"], dim=T.shape[1])
        if S.shape != Ti.shape:
            raise ValueError(f"sources[{i}].keypoints: shape {S.shape} does not pair with the target's {Ti.shape}")
        targets.append(Ti)
        g = AffineMap(rotation=True, scale=False).fit(S, Ti)
        rmse = float(np.sqrt(np.mean(np.sum((g(S) - Ti) ** 2, axis=1))))
        cands.append(SourceScore(index=i, name=names[i], affine_rmse=rmse, score=rmse))
    return cands, targets


def _run_candidates(fitter, jobs: list, executor) -> list:
    """:func:`_candidate` of every job, here or in ``executor`` (a one-line error when ``fitter``
    cannot be sent to its processes)."""
    if executor is None:
        return [_candidate(fitter, *job) for job in jobs]
    futures = [executor.submit(_candidate, fitter, *job) for job in jobs]
    try:
        return [f.result() for f in futures]
    except (pickle.PicklingError, AttributeError, TypeError) as exc:
        if "pickle" not in str(exc):
            raise
        raise ValueError(
            f"fit: cannot be sent to the executor's processes ({' '.join(str(exc).split())}); "
            f"pass a module-level function or a thread executor"
        ) from None


def _reason(c, k: int, fold_tolerance: float) -> str:
    """Why candidate ``c`` is where it is in the ranking (one line)."""
    if not c.fitted:
        return f"pre-screen only: gamma residual {c.affine_rmse:.3g} (not in the {k} smallest)"
    if 1.0 - c.det_positive_fraction > fold_tolerance:
        return (
            f"map folds: det J <= 0 on {1 - c.det_positive_fraction:.1%} of the labels "
            f"(min {c.det_min:.3g}); ranked after the maps that do not"
        )
    reason = (
        f"score {c.score:.3g} = keypoint rmse {c.keypoint_rmse:.3g} + position std "
        f"{c.position_std:.3g} + displacement std {c.displacement_std:.3g} "
        f"(gamma residual {c.affine_rmse:.3g})"
    )
    if c.library_error is not None:
        reason = f"library error {c.library_error:.3g} (ordered by it), " + reason
    return reason


def rank_sources(
    sources,
    target,
    top_k: int = 3,
    method: str = "gp",
    map_options: dict | None = None,
    names=None,
    seed: int = 0,
    fold_tolerance: float = 0.0,
    fit=None,
    executor=None,
    source_error=None,
    source_error_tolerance: float = 0.0,
) -> Ranking:
    """Rank K demonstrations for one scene, best first.

    sources: list of (N, d) keypoint arrays, or dicts with ``keypoints`` (N, d) paired with
        ``target`` and optionally ``positions`` (M, d) labels (without them the keypoints are the
        labels) and ``velocities`` (M, d) (without them the steps between successive positions);
        a dict's own ``target`` (N_k, d) replaces ``target`` for that source (a source whose
        keypoints pair with a different subset of the scene's).
    target: (N, d) scene keypoints. top_k: how many pass the pre-screen to the full fit (0: all).
    map_options: passed to :class:`ptcore.PolicyTransport` (e.g. the task's lengthscale).
    fold_tolerance: a map counts as folding when more than this fraction of labels has det J <= 0.
    fit: optional ``fit(index, source, target) -> fitted PolicyTransport`` used for the full fits
        instead of ``PolicyTransport(method, seed, **map_options).fit(source, target)`` (the
        pipeline passes its cached fit stage).
    executor: optional executor (``submit(fn, *args) -> future``, e.g. a
        :class:`concurrent.futures.ProcessPoolExecutor` from :func:`fit_pool`): the top-k fits and
        their scoring run concurrently in it; with processes ``fit`` must be picklable (the default
        is). The ranking is the same as without.
    source_error: optional (K,) per-source error on the rest of the library (lengths, e.g.
        :func:`leave_one_out_errors`): the fitted candidates that do not fold are then ordered by it,
        errors within ``source_error_tolerance`` of each other by the map's score.
    Returns a :class:`Ranking`.
    """
    t0 = time.perf_counter()
    if not isinstance(sources, (list, tuple)) or not sources:
        raise ValueError("sources: expected a non-empty list of demonstrations")
    T = as_points("target", target, min_rows=1)
    srcs = [_as_source(i, s) for i, s in enumerate(sources)]
    names = list(names) if names is not None else [str(i) for i in range(len(srcs))]
    if len(names) != len(srcs):
        raise ValueError(f"names: {len(names)} names for {len(srcs)} sources")
    if source_error is not None:
        source_error = np.asarray(source_error, dtype=np.float64)
        if source_error.shape != (len(srcs),) or not np.all(np.isfinite(source_error)):
            raise ValueError(f"source_error: expected {len(srcs)} finite values, got shape {source_error.shape}")
    if executor is not None and not callable(getattr(executor, "submit", None)):
        raise ValueError(f"executor: expected an object with submit(fn, *args), got {type(executor).__name__}")
    cands, targets = _prescreen(srcs, T, names)
    pre = sorted(cands, key=lambda c: c.affine_rmse)
    k = len(pre) if top_k <= 0 else min(top_k, len(pre))
    fitter = fit if fit is not None else functools.partial(_fit_map, method, seed, map_options)
    jobs = []
    for c in pre[:k]:
        s = srcs[c.index]
        S = np.asarray(s["keypoints"], dtype=np.float64)
        X = as_points(f"sources[{c.index}].positions", s.get("positions", S), dim=T.shape[1])
        V = s.get("velocities")
        jobs.append((c.index, S, targets[c.index], X, None if V is None else np.asarray(V, dtype=np.float64)))
    done = _run_candidates(fitter, jobs, executor)
    transports = {}
    for c, (tp, out, scores) in zip(pre[:k], done, strict=False):
        c.fitted = True
        for name, value in scores.items():
            setattr(c, name, value)
        # what the map leaves unexplained at the keypoints (a GP may call misfit noise and then
        # report a small std) plus its uncertainty along the labels
        c.score = c.keypoint_rmse + c.position_std + c.displacement_std
        transports[c.index] = (tp, out)
    if source_error is not None:
        for c in cands:
            c.library_error = float(source_error[c.index])
    tol = float(source_error_tolerance)

    def order_key(c):
        folds = 1.0 - c.det_positive_fraction > fold_tolerance
        if source_error is None:
            return (folds, 0.0, c.score)
        return (folds, np.floor(c.library_error / tol) if tol > 0 else c.library_error, c.score)

    fitted = [c for c in pre[:k]]
    fitted.sort(key=order_key)
    ordered = fitted + pre[k:]
    for r, c in enumerate(ordered, 1):
        c.rank = r
        c.reason = _reason(c, k, fold_tolerance)
    return Ranking(candidates=ordered, top_k=k, method=method, seconds=time.perf_counter() - t0, transports=transports)


def _loo_row(fit, j: int, sources: list, ends: list) -> float:
    S, X = sources[j]["keypoints"], sources[j]["positions"]
    errs = []
    for i, other in enumerate(sources):
        if i != j:
            end = fit(j, S, other["keypoints"]).transport(X[-1:]).positions[0]
            errs.append(float(np.linalg.norm(end - ends[i])))
    return float(np.mean(errs))


def leave_one_out_errors(
    sources, method: str = "gp", map_options: dict | None = None, seed: int = 0, executor=None
) -> np.ndarray:
    """(K,) each source's error on the rest of the library: its last label transported by the map from
    its keypoints to each other source's, against that source's own last label, averaged.

    sources: as for :func:`rank_sources` with ``positions`` (M_k, d); every source's keypoints
    (N, d) must pair with every other's (the same keypoint set, as recorded in its own scene).
    K (K-1) small fits, in ``executor`` (one task per source) when given.
    """
    if not isinstance(sources, (list, tuple)) or len(sources) < 2:
        raise ValueError("sources: leave-one-out needs at least 2 demonstrations")
    srcs = []
    for i, s in enumerate(sources):
        s = _as_source(i, s)
        S = as_points(f"sources[{i}].keypoints", s["keypoints"], min_rows=1)
        if srcs and S.shape != srcs[0]["keypoints"].shape:
            raise ValueError(
                f"sources[{i}].keypoints: shape {S.shape}, the first source's is {srcs[0]['keypoints'].shape}"
            )
        if s.get("positions") is None:
            raise ValueError(f"sources[{i}]: needs 'positions' (its labels) for a leave-one-out error")
        srcs.append({"keypoints": S, "positions": as_points(f"sources[{i}].positions", s["positions"], dim=S.shape[1])})
    ends = [s["positions"][-1] for s in srcs]
    fit = functools.partial(_fit_map, method, seed, map_options)
    if executor is None:
        return np.array([_loo_row(fit, j, srcs, ends) for j in range(len(srcs))])
    futures = [executor.submit(_loo_row, fit, j, srcs, ends) for j in range(len(srcs))]
    return np.array([f.result() for f in futures])


def fit_pool(workers: int):
    """A pool of ``workers`` spawned processes, each on one BLAS/OpenMP/torch thread, for
    :func:`rank_sources`'s ``executor`` (use it as a context manager, or ``shutdown()`` it)."""
    if int(workers) < 1:
        raise ValueError(f"workers: must be >= 1 (got {workers})")
    return ProcessPoolExecutor(
        max_workers=int(workers), mp_context=multiprocessing.get_context("spawn"), initializer=one_thread_per_process
    )


# --------------------------------------------------------------------------- fusion
@dataclass
class Fusion:
    """k label sets fused on one phase grid.

    phases (P,); positions (P, d) product-of-Gaussians mean; position_std (P, d) its std;
    disagreement (P, d) weighted std of the sets around it; weights (k, P) normalised precision
    weights (mean over axes); aligned: list of k dicts with the labels resampled on ``phases``
    (``positions``, ``position_std``, ``velocities``, ``velocity_var`` when given);
    between_var (P, d) the between-demonstration variance added to every label's;
    policy: the fitted :class:`ptcore.policy.GPPolicy` (3-D with velocities) or None;
    velocities, velocity_var (P, d): the velocities fused the same way (product of Gaussians of
    each set's velocity variance plus the sets' spread) and their variance plus the sets' weighted
    spread around them (None without velocities in every set); duration: the sets' mean duration
    in seconds (None without stamps).
    """

    phases: np.ndarray
    positions: np.ndarray
    position_std: np.ndarray
    disagreement: np.ndarray
    weights: np.ndarray
    aligned: list
    between_var: np.ndarray
    policy: object = None
    velocities: np.ndarray | None = None
    velocity_var: np.ndarray | None = None
    duration: float | None = None

    def to_json(self) -> dict:
        return {
            "k": len(self.aligned),
            "n_phases": len(self.phases),
            "between_std_mean": np.sqrt(self.between_var).mean(0).tolist(),
            "mean_weight": self.weights.mean(1).tolist(),
            "disagreement_max": float(np.linalg.norm(self.disagreement, axis=1).max()),
            "disagreement_mean": float(np.linalg.norm(self.disagreement, axis=1).mean()),
        }


def _field(t, name):
    if isinstance(t, dict):
        return t.get(name)
    return getattr(t, name, None)


def _resample(values: np.ndarray, phase: np.ndarray, grid: np.ndarray) -> np.ndarray:
    flat = values.reshape(len(values), -1)
    out = np.column_stack([np.interp(grid, phase, flat[:, j]) for j in range(flat.shape[1])])
    return out.reshape((len(grid),) + values.shape[1:])


def _dtw_path(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Indices into b matched to each index of a (DTW on Euclidean costs, a's last match kept)."""
    n, m = len(a), len(b)
    cost = np.linalg.norm(a[:, None, :] - b[None, :, :], axis=2)
    D = np.full((n + 1, m + 1), np.inf)
    D[0, 0] = 0.0
    for i in range(1, n + 1):
        row = cost[i - 1]
        for j in range(1, m + 1):
            D[i, j] = row[j - 1] + min(D[i - 1, j], D[i, j - 1], D[i - 1, j - 1])
    i, j = n, m
    match = np.zeros(n)
    pairs = []
    while i > 0 and j > 0:
        pairs.append((i - 1, j - 1))
        step = np.argmin([D[i - 1, j - 1], D[i - 1, j], D[i, j - 1]])
        if step == 0:
            i, j = i - 1, j - 1
        elif step == 1:
            i -= 1
        else:
            j -= 1
    pairs = np.array(pairs[::-1])
    for ia in range(n):
        match[ia] = pairs[pairs[:, 0] == ia, 1].mean()
    return match


def _between_var(Xs: np.ndarray) -> np.ndarray:
    """(k, P, d) aligned sets -> (P, d) their variance per phase: the spread of the
    demonstrations that no map's std accounts for (0 for one set). Per phase rather than one
    constant: on the frames benchmark a constant let the maps' stds decide near the goal frame,
    where the demos' own spread is small, and fused worse (median area 265 against 233)."""
    if len(Xs) < 2:
        return np.zeros(Xs.shape[1:])
    return Xs.var(0)


def fuse(
    transported,
    phases=None,
    n_phases: int | None = None,
    align: str = "time",
    fit_policy: bool = True,
    policy_options: dict | None = None,
    extra_labels=None,
) -> Fusion:
    """Fuse k transported label sets (best first) into one.

    transported: list of :class:`ptcore.transport.TransportResult` or dicts with ``positions``
        (M_k, d), optional ``position_std`` (M_k, d), ``velocities`` (M_k, d), ``velocity_var``
        (M_k, d), ``stamps`` (M_k,) s.
    phases: optional list of k (M_k,) phases in [0, 1] (default: normalised stamps, else even).
    n_phases: grid size P (default: the first set's length). align: ``time`` (phase = normalised
        time) or ``dtw`` (each set's phase re-timed onto the first set's by DTW of positions).
    fit_policy: fit a GPPolicy on the union (needs d == 3 and velocities); policy_options go to it.
    extra_labels: optional list of k dicts of further GPPolicy labels per set (orientations,
        stiffness, damping, gripper, aligned like the positions).
    Returns a :class:`Fusion`.
    """
    if not isinstance(transported, (list, tuple)) or not transported:
        raise ValueError("transported: expected a non-empty list of transported label sets")
    if align not in ("time", "dtw"):
        raise ValueError(f"align: {align!r} is not one of time, dtw")
    sets = _checked_sets(transported, phases)
    d = sets[0]["positions"].shape[1]
    if align == "dtw" and len(sets) > 1:
        _align_by_dtw(sets)
    P = n_phases or len(sets[0]["positions"])
    grid = np.linspace(0.0, 1.0, P)
    aligned = [_resampled_set(s, grid, extra_labels) for s in sets]
    Xs = np.stack([a["positions"] for a in aligned])  # (k, P, d)
    var = np.stack([a["position_std"] for a in aligned]) ** 2
    between = _between_var(Xs)
    prec = 1.0 / np.maximum(var + between, 1e-300)
    w = prec / prec.sum(0)
    mean = (w * Xs).sum(0)
    fused_std = np.sqrt(1.0 / prec.sum(0))
    disagreement = np.sqrt((w * (Xs - mean) ** 2).sum(0))
    durations = [a["duration"] for a in aligned if a["duration"]]
    fusion = Fusion(
        phases=grid,
        positions=mean,
        position_std=fused_std,
        disagreement=disagreement,
        weights=w.mean(2),
        aligned=aligned,
        between_var=between,
        duration=float(np.mean(durations)) if durations else None,
    )
    if all("velocities" in a for a in aligned):
        v_mean, v_prec, v_disagree = _fused_velocities(aligned)
        fusion.velocities, fusion.velocity_var = v_mean, 1.0 / v_prec.sum(0) + v_disagree
    if fit_policy and d == 3 and all("velocities" in a for a in aligned):
        fusion.policy = _fit_policy(aligned, grid, disagreement, policy_options or {})
    return fusion


def _checked_sets(transported, phases) -> list[dict]:
    """Each transported set's positions, position stds and phases, checked (one-line errors naming the set)."""
    sets = []
    d = None
    for i, t in enumerate(transported):
        X = as_points(f"transported[{i}].positions", _field(t, "positions"), min_rows=2)
        d = X.shape[1] if d is None else d
        if X.shape[1] != d:
            raise ValueError(f"transported[{i}].positions: dimension {X.shape[1]}, the first set's is {d}")
        std = _field(t, "position_std")
        std = np.zeros_like(X) if std is None else np.asarray(std, dtype=np.float64)
        if std.shape != X.shape or not np.all(np.isfinite(std)):
            raise ValueError(f"transported[{i}].position_std: expected finite {X.shape}")
        if phases is not None:
            ph = np.asarray(phases[i], dtype=np.float64)
        elif _field(t, "stamps") is not None:
            st = np.asarray(_field(t, "stamps"), dtype=np.float64)
            ph = (st - st[0]) / (st[-1] - st[0])
        else:
            ph = np.linspace(0.0, 1.0, len(X))
        if ph.shape != (len(X),) or np.any(np.diff(ph) < 0):
            raise ValueError(f"phases[{i}]: expected {len(X)} non-decreasing values")
        sets.append({"positions": X, "position_std": std, "phase": ph, "source": t, "index": i})
    return sets


def _align_by_dtw(sets: list[dict]) -> None:
    """Re-time every set's phase onto the first set's by DTW of the positions (in place)."""
    ref = sets[0]
    for s in sets[1:]:
        match = _dtw_path(s["positions"], ref["positions"])
        # the matched reference phase, made strictly increasing for interpolation
        ph = np.interp(match, np.arange(len(ref["phase"])), ref["phase"])
        s["phase"] = np.maximum.accumulate(ph + 1e-9 * np.arange(len(ph)))
        s["phase"] = (s["phase"] - s["phase"][0]) / max(s["phase"][-1] - s["phase"][0], 1e-12)


def _resampled_set(s: dict, grid: np.ndarray, extra_labels) -> dict:
    """One set's labels resampled on the phase grid, and its duration (None without stamps)."""
    a = {
        "positions": _resample(s["positions"], s["phase"], grid),
        "position_std": _resample(s["position_std"], s["phase"], grid),
    }
    for name in ("velocities", "velocity_var"):
        v = _field(s["source"], name)
        if v is not None:
            a[name] = _resample(np.asarray(v, dtype=np.float64), s["phase"], grid)
    if extra_labels is not None:
        for name, v in (extra_labels[s["index"]] or {}).items():
            if v is not None:
                a[name] = _resample(np.asarray(v, dtype=np.float64), s["phase"], grid)
    st = _field(s["source"], "stamps")
    a["duration"] = float(st[-1] - st[0]) if st is not None else None
    return a


def _fused_velocities(aligned: list) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(P, d) product-of-Gaussians mean velocity, (k, P, d) precisions, (P, d) weighted spread of the sets."""
    V = np.stack([a["velocities"] for a in aligned])  # (k, P, d)
    vvar = np.stack([a.get("velocity_var", np.zeros_like(a["velocities"])) for a in aligned])
    prec = 1.0 / np.maximum(vvar + V.var(0), 1e-300)
    w = prec / prec.sum(0)
    v_mean = (w * V).sum(0)
    return v_mean, prec, (w * (V - v_mean) ** 2).sum(0)


def _fit_policy(aligned: list, grid: np.ndarray, disagreement: np.ndarray, options: dict):
    V = np.stack([a["velocities"] for a in aligned])  # (k, P, 3)
    vvar = np.stack([a.get("velocity_var", np.zeros_like(a["velocities"])) for a in aligned])
    _, _, v_disagree = _fused_velocities(aligned)  # where the sets' velocities disagree
    v_scale2 = np.maximum((V**2).mean((0, 1)), 1e-12)
    durations = [a["duration"] for a in aligned if a["duration"]]
    duration = float(np.mean(durations)) if durations else 10.0
    stamps = grid * duration
    kw = {k: [] for k in ("positions", "velocities", "phases", "stamps", "velocity_var", "label_noise")}
    extra = [n for n in ("orientations", "stiffness", "damping", "gripper") if all(n in a for a in aligned)]
    for n in extra:
        kw[n] = []
    for a, var_k in zip(aligned, vvar, strict=False):
        kw["positions"].append(a["positions"])
        kw["velocities"].append(a["velocities"])
        kw["phases"].append(grid)
        kw["stamps"].append(stamps)
        kw["velocity_var"].append(var_k + v_disagree)
        # the label's own transported variance as likelihood noise, in units of the prior variance
        kw["label_noise"].append((var_k / v_scale2).mean(1))
        for n in extra:
            v = a[n]
            if n == "orientations":  # one quaternion sign per phase across the sets
                v = v * np.sign(np.einsum("pi,pi->p", v, aligned[0][n]) + 1e-12)[:, None]
            kw[n].append(v)
    return GPPolicy(**options).fit(**kw)


__all__ = ["Fusion", "Ranking", "SourceScore", "fit_pool", "fuse", "leave_one_out_errors", "rank_sources"]
