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
from ptcore.learn.image import ImageBCModel, ImageConfig, ImagePolicy, _network, padded_frames, shifted_frames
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


def test_random_shifts_are_crops_of_the_frames_padded_with_their_edges():
    # DrQ's augmentation written out the slow way (each frame as float, padded by replicating its edge,
    # cropped at its own offset, the offsets drawn as the fit draws them): the slices of the frames padded
    # once must be those crops exactly (integers / 255 either way: no rounding can differ)
    import torch

    rng = np.random.default_rng(2)
    images = rng.integers(0, 256, (7, 2, 12, 12, 3), dtype=np.uint8)
    idx = torch.tensor([3, 0, 6, 3, 5])
    shift = 3
    off = torch.randint(0, 2 * shift + 1, (len(idx) * 2, 2), generator=torch.Generator().manual_seed(5))
    flat = torch.as_tensor(np.moveaxis(images[idx.numpy()], -1, 2)).float().reshape(-1, 3, 12, 12) / 255.0
    padded = torch.nn.functional.pad(flat, (shift,) * 4, mode="replicate")
    want = torch.stack([padded[i, :, oy : oy + 12, ox : ox + 12] for i, (oy, ox) in enumerate(off.tolist())])
    want = want.reshape(len(idx), 2, 3, 12, 12).permute(0, 1, 3, 4, 2)
    got = shifted_frames(padded_frames(images, shift), idx, shift, torch.Generator().manual_seed(5))
    assert got.shape == (5, 2, 12, 12, 3)
    torch.testing.assert_close(got, want, rtol=0, atol=0)
    plain = torch.as_tensor(images[idx.numpy()]).float() / 255.0
    assert (got != plain).any()  # the frames did move
    torch.testing.assert_close(shifted_frames(padded_frames(images, 0), idx, 0, None), plain, rtol=0, atol=0)


def test_the_encoder_reads_the_pixel_interleaved_frames_as_each_cameras_image():
    # the encoder takes (B, C, H, W, 3) as the dataset holds the frames; each camera's convolutions must see
    # that camera's (3, H, W) image, not a transposed or another camera's one: the same modules applied to
    # explicit contiguous NCHW copies give the same features (to float rounding: other conv algorithms)
    import torch

    torch.manual_seed(0)
    enc, _ = _network(2, 9, 29, ImageConfig(channels=(8, 8, 8)))
    x = torch.rand(4, 2, 84, 84, 3)
    x[:, 1, :40] = 0.0  # the cameras differ, and no image is its own transpose
    with torch.no_grad():
        got = enc(x)
        want = torch.cat([net(x[:, i].permute(0, 3, 1, 2).contiguous()) for i, net in enumerate(enc.cams)], 1)
        swapped = torch.cat([net(x[:, 1 - i].permute(0, 3, 2, 1).contiguous()) for i, net in enumerate(enc.cams)], 1)
    assert got.shape == (4, 2 * 2 * 8)
    torch.testing.assert_close(got, want, rtol=1e-4, atol=1e-5)
    assert (got - swapped).abs().max() > 1e-2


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
