"""Behaviour cloning on ``pt generate`` datasets: does the generated data teach a policy? (docs/learn.md)

    data.py      the robomimic dataset read back with h5py; the observation and action vectors
    scenes.py    the scenes' keypoints (extracted from their renderings, cached) and the held-out seeds
    model.py     BCModel: an MLP in torch on the CPU (fixed seeds, the training curve)
    policy.py    LearnedPolicy: the policy kind the replay drives (ptcore.sim.replay)
    train.py     train_lowdim: episodes -> LearnedPolicy
    evaluate.py  the replay on held-out scenes; Wilson's 95 % interval
    source.py    dataset size 1: the source demonstration replayed in its own scene and recorded
    report.py    the figure (success vs dataset size) and the Rerun recording

``pt bench learn`` (:mod:`ptcore.bench.learn`) runs the grid of generators x dataset sizes.
"""

from ptcore.learn.data import EpisodeArrays, features, read_robomimic
from ptcore.learn.evaluate import binomial_interval, evaluate, summarize
from ptcore.learn.model import BCConfig, BCModel
from ptcore.learn.policy import LearnedPolicy, StartRegressor
from ptcore.learn.scenes import EVAL_WORD, SceneKeypoints, eval_seeds
from ptcore.learn.train import train_lowdim

__all__ = [
    "EpisodeArrays",
    "features",
    "read_robomimic",
    "binomial_interval",
    "evaluate",
    "summarize",
    "BCConfig",
    "BCModel",
    "LearnedPolicy",
    "StartRegressor",
    "EVAL_WORD",
    "SceneKeypoints",
    "eval_seeds",
    "train_lowdim",
]
