"""Evaluate a learned policy on held-out scenes with the pipeline's replay, and the binomial interval.

Each scene: its parameters drawn from the task's scene distribution by its seed, its keypoints
extracted from its rendering (:class:`ptcore.learn.scenes.SceneKeypoints`), the task model compiled
as every replay compiles it (``ptcore.sim.replay.task_model``), the policy bound to that robot and
those keypoints, and ``ptcore.sim.replay.replay`` run with the task's replay options: the same scene
builder, impedance controller and task metrics as the transported policy's replay. A scene whose
keypoints cannot be extracted, or whose regressed start the arm cannot reach, is a failure with its
reason (the policy cannot act there), never dropped.

Interval: Wilson's score interval (``scipy.stats.binomtest(...).proportion_ci(method="wilson")``),
95 %: it keeps its coverage near 95 % at 20-50 trials and success rates near 0 or 1, where the
normal approximation does not and Clopper-Pearson's exact interval is conservative.
"""

from __future__ import annotations

import time

import numpy as np
from scipy.stats import binomtest

from ptcore import tasks
from ptcore.pipeline.config import PipelineConfig

__all__ = ["binomial_interval", "evaluate", "summarize"]


def binomial_interval(successes: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Wilson's score interval of ``successes`` out of ``n`` (module docstring); (0, 1) for n = 0."""
    if n <= 0:
        return 0.0, 1.0
    ci = binomtest(int(successes), int(n)).proportion_ci(confidence_level=confidence, method="wilson")
    return float(ci.low), float(ci.high)


def evaluate(policy, task: str, seeds, keypoints, progress=None) -> list[dict]:
    """One row per seed: ``seed``, ``success``, ``reason`` (None on success), ``metrics``, ``wall_s``."""
    from ptcore.sim.replay import replay, task_model

    t = tasks.resolve(task)
    sim = t.simulator.scene
    options = dict(PipelineConfig.from_json({}).for_task(t).replay_options)
    options.pop("record_rate", None)
    rows = []
    for i, seed in enumerate(seeds):
        t0 = time.perf_counter()
        row = {"seed": int(seed), "success": False, "reason": None, "metrics": {}}
        params = keypoints.params(seed)
        try:
            kp = keypoints.of_seed(seed)
        except ValueError as exc:
            row["reason"] = f"keypoints: {' '.join(str(exc).split())[:200]}"
        else:
            model, data, robot = task_model(sim, params)
            policy.reset(robot, kp)
            try:
                res = replay(
                    policy,
                    sim,
                    params,
                    model_data=(model, data, robot),
                    seed=int(seed) % 2**31,
                    record_rate=None,
                    **options,
                )
            except ValueError as exc:  # the regressed start out of the arm's reach (IK)
                row["reason"] = "unreachable start" if str(exc).startswith("IK") else f"replay: {exc}"
            else:
                row["success"] = bool(res.success)
                row["metrics"] = {k: float(v) for k, v in res.metrics.items() if np.isscalar(v)}
                if not res.success:
                    from ptcore.generate import failure_reason

                    row["reason"] = failure_reason(res.metrics)
        row["wall_s"] = time.perf_counter() - t0
        rows.append(row)
        if progress is not None:
            progress(i, row)
    return rows


def summarize(rows: list[dict]) -> dict:
    """success_rate, ci_low, ci_high, n_eval, the metrics' medians (``median_<key>``, over the scenes
    that ran) and the failure reasons (reason -> count)."""
    n = len(rows)
    k = sum(bool(r["success"]) for r in rows)
    lo, hi = binomial_interval(k, n)
    out = {"success_rate": k / n if n else 0.0, "ci_low": lo, "ci_high": hi, "n_eval": n, "successes": k}
    keys = sorted({key for r in rows for key in r["metrics"] if key not in ("success", "wall_seconds", "sim_seconds")})
    for key in keys:
        vals = [r["metrics"][key] for r in rows if key in r["metrics"] and np.isfinite(r["metrics"][key])]
        out[f"median_{key}"] = float(np.median(vals)) if vals else None
    reasons: dict = {}
    for r in rows:
        if r["reason"]:
            reasons[r["reason"]] = reasons.get(r["reason"], 0) + 1
    out["failure_reasons"] = reasons
    return out
