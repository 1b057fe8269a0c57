"""Train a low-dimensional behaviour-cloning policy on episodes read from a dataset.

``train_lowdim(episodes, keypoints, config)``: the observation/action pairs of every frame
(:func:`ptcore.learn.data.features`), every 10th episode held out for the validation curve when
there are 10 or more (then trained on all of them for the policy: the curve is a diagnostic), the MLP
fitted (:class:`ptcore.learn.model.BCModel`), the start pose regressed on the keypoints, and a
:class:`ptcore.learn.policy.LearnedPolicy` returned with the training curve.
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from ptcore.learn.data import EpisodeArrays, features, keypoint_subset, observation_floor, observation_noise
from ptcore.learn.model import BCConfig, BCModel
from ptcore.learn.policy import LearnedPolicy, StartRegressor

__all__ = ["train_lowdim", "training_arrays"]


def training_arrays(episodes: list[EpisodeArrays], keypoints, reference_quat) -> tuple[list, list, np.ndarray]:
    """(per-episode observations, per-episode actions, per-episode keypoints (E, 3K)) of ``episodes``;
    ``keypoints``: a :class:`ptcore.learn.scenes.SceneKeypoints` (or anything with ``of_key``)."""
    Xs, Ys, Ks = [], [], []
    for ep in episodes:
        kp = keypoints.of_key(ep.key)
        X, Y = features(ep, kp, reference_quat)
        Xs.append(X)
        Ys.append(Y)
        Ks.append(np.ravel(kp))
    return Xs, Ys, np.asarray(Ks)


def fit_start(episodes: list[EpisodeArrays], K: np.ndarray, reference_quat) -> tuple[StartRegressor, float]:
    """The start pose regressed on the scenes' keypoints ``K`` (one row per episode; quaternions on the
    hemisphere of ``reference_quat``) and the policies' duration (the longest episode's)."""
    starts = np.array([np.concatenate([ep.obs["eef_pos"][0], ep.obs["eef_quat"][0]]) for ep in episodes])
    starts[:, 3:] *= np.where(starts[:, 3:] @ reference_quat < 0, -1.0, 1.0)[:, None]
    return StartRegressor().fit(K, starts), max(float(ep.timestamps[-1]) for ep in episodes)


def training_record(model, t0: float, Xs: list, episodes: list, val: list) -> dict:
    """What a training run reports: the loss curve, the wall time since ``t0``, frames and episodes."""
    return {
        "curve": model.curve_,
        "train_s": time.perf_counter() - t0,
        "frames": int(sum(len(x) for x in Xs)),
        "episodes": len(episodes),
        "validation_episodes": len(val),
    }


def train_lowdim(
    episodes: list[EpisodeArrays], keypoints, config: BCConfig | None = None, has_gripper: bool = True
) -> tuple[LearnedPolicy, dict]:
    """The policy and a training record (``curve``, ``train_s``, ``frames``, ``episodes``)."""
    if not episodes:
        raise ValueError("train_lowdim: no episodes to train on")
    config = config or BCConfig()
    t0 = time.perf_counter()
    reference = episodes[0].obs["eef_quat"][0]
    Xs, Ys, K = training_arrays(episodes, keypoints, reference)
    val = [i for i in range(len(episodes)) if len(episodes) >= 10 and i % 10 == 9]
    X_val = np.vstack([Xs[i] for i in val]) if val else None
    Y_val = np.vstack([Ys[i] for i in val]) if val else None
    n_kp = len(keypoint_subset(K.shape[1] // 3))
    floor = observation_floor(n_kp)
    if config.noise is None:
        noise, link, moved = observation_noise(n_kp)
        config = replace(config, noise=tuple(noise), link=link, input_link=moved)
    model = BCModel(config).fit(np.vstack(Xs), np.vstack(Ys), X_val, Y_val, x_floor=floor)
    start, duration = fit_start(episodes, K, reference)
    policy = LearnedPolicy(model, start, duration, reference, has_gripper)
    return policy, training_record(model, t0, Xs, episodes, val)
