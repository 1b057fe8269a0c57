"""The image policy (ptcore.learn.image): the replay's policy contract with rendered cameras, the frames
read back through h5py, the network's fit, and ``pt bench learn --policy image`` end to end on a tiny dataset."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ptcore.learn.data import ACTION_LAYOUT, read_robomimic
from ptcore.learn.image import ImageBCModel, ImageConfig, ImagePolicy
from ptcore.learn.policy import StartRegressor

REPO = Path(__file__).resolve().parents[1]
N_ACT = sum(ACTION_LAYOUT.values())


def _tiny(steps: int, **kw) -> ImageConfig:
    return ImageConfig(channels=(8, 8, 8), hidden=(32,), steps=steps, batch=16, seed=0, log_every=10, **kw)


def test_the_image_policy_meets_the_replay_policy_contract():
    # the contract of every policy the replay runs (ptcore.policy.protocol), with the cameras rendered from the
    # simulated robot's own model; a network fitted for a few steps on random frames is enough (the contract is
    # about the shape of what comes out)
    import mujoco

    from ptcore.policy import ReplayPolicy, check_command
    from ptcore.sim.replay import task_model

    model, data, robot = task_model("reshelving")
    mujoco.mj_forward(model, data)  # the replay's state is forwarded before the policy's first tick
    rng = np.random.default_rng(0)
    frames = rng.integers(0, 256, (32, 2, 84, 84, 3), dtype=np.uint8)
    X, Y = rng.normal(size=(32, 9)), rng.normal(size=(32, N_ACT))
    net = ImageBCModel(_tiny(3)).fit(frames, X, Y)
    keypoints = rng.uniform(-0.2, 0.2, (4, 3)) + [0.5, 0.0, 0.1]
    start = StartRegressor().fit(keypoints.ravel()[None].repeat(2, 0), np.tile([0.5, 0, 0.3, 1.0, 0, 0, 0], (2, 1)))
    policy = ImagePolicy(net, start, 5.0, [1.0, 0.0, 0.0, 0.0], gripper=True).reset(robot, keypoints)
    try:
        assert isinstance(policy, ReplayPolicy)
        out = policy.predict(robot.tcp_position(), 0.1)
        check_command(out, 1, "ImagePolicy.predict")
        assert np.allclose(np.linalg.norm(out.orientation, axis=1), 1.0)
        # the frames are the scene's: a rendered image is not blank, and the two cameras see different things
        f = policy._frames
        assert f.std() > 5.0 and np.abs(f[0].astype(int) - f[1]).mean() > 5.0
        # between two frame instants (20 Hz) the features are held; at the next one the cameras render again
        feats = policy._feats.copy()
        data.time += 0.01
        policy.predict(robot.tcp_position(), 0.1)
        np.testing.assert_array_equal(policy._feats, feats)
        assert policy._next_frame == pytest.approx(0.05)
    finally:
        policy.close()


def test_the_network_learns_what_the_frames_show():
    # the action is the horizontal position (in [-1, 1]) of a bright square in the first camera; the state says
    # nothing about it. 300 steps of the tiny CNN bring the held-out error well under the targets' variance
    # (the untrained net predicts ~their mean: MSE ~1 in standardised units); a net that ignored the images
    # could not go below ~1
    rng = np.random.default_rng(1)

    def frames(n):
        x = rng.integers(4, 70, n)
        img = np.zeros((n, 2, 84, 84, 3), np.uint8)
        for i, c in enumerate(x):
            img[i, 0, 30:44, c : c + 10] = 255
        y = np.zeros((n, N_ACT))
        y[:, 0] = (x - 37) / 33.0
        return img, rng.normal(size=(n, 9)) * 0.01, y

    train, held = frames(400), frames(100)
    net = ImageBCModel(_tiny(300, lr=3e-3, shift=0)).fit(*train, val=held)
    assert net.curve_[0]["loss"] > 0.02  # 28 of the 29 targets are constant: the mean over all columns is ~1/29
    assert net.curve_[-1]["val_loss"] < 0.25 * net.curve_[0]["val_loss"]
    pred = np.array([net.head(net.encode(held[0][i]), held[1][i])[0] for i in range(20)])
    assert np.corrcoef(pred, held[2][:20, 0])[0, 1] > 0.8


def test_the_image_command_runs_end_to_end_on_a_tiny_generated_dataset(tmp_path):
    import h5py

    out = tmp_path / "learn.json"
    cmd = [sys.executable, "-m", "ptcore.cli", "bench", "learn", "--task", "reshelving", "--policy", "image"]
    cmd += ["--sizes", "2", "--generators", "gp", "--eval", "1", "--steps", "20", "--workers", "1", "--no-baseline"]
    cmd += ["--data", str(tmp_path / "data"), "--json", str(out), "--rerun", ""]
    p = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=900)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    result = json.loads(out.read_text())
    (row,) = result["rows"]
    assert row["policy"] == "image" and row["n_eval"] == 1 and row["episodes"] == 2
    assert result["curves"]["gp/2"][-1]["step"] == 20
    # the training frames came from the dataset's cameras, read back with h5py
    path = Path(result["data"]) / "gp-image" / "robomimic" / "dataset.hdf5"
    eps = read_robomimic(path, limit=2, cameras=("scene", "hand"))
    with h5py.File(path, "r") as f:
        img = f["data"][eps[0].name]["obs/scene_image"][()]
    assert img.shape[1:] == (84, 84, 3) and img.dtype == np.uint8
    np.testing.assert_array_equal(eps[0].images["scene"], img)
