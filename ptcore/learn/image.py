"""The image policy: a small CNN on the 84 x 84 camera frames and the robot's state, behaviour-cloned like
the low-dimensional policy (the same actions, loss, optimiser and noise injection with corrective labels).

Observation: the RGB frames of the dataset's cameras (``scene`` and ``hand`` by default: robomimic's
``obs/<camera>_image``, read back with h5py by :func:`ptcore.learn.data.read_robomimic`) and the
proprioceptive part of the low-dimensional observation (eef_pos, eef_quat, finger opening, clock: the
first 9 columns of :func:`ptcore.learn.data.observation`; no keypoints: where the box or the surface
is, the policy has to see).

Network (:class:`ImageBCModel`): per camera three 3 x 3 / 5 x 5 convolutions with stride 2 (84 -> 40
-> 19 -> 9) and a spatial softmax (each channel's expected image coordinates: robomimic's visual core
ends in one too), the cameras' features and the standardised state through an MLP to the action of
:data:`ptcore.learn.data.ACTION_LAYOUT`. Training: random shifts of up to ``shift`` px (DrQ's
augmentation, every frame of a minibatch its own), the state's noise with the corrective label on the
equilibrium offset (as the low-dimensional policy), AdamW, cosine-decayed; seeded. The images are
held as uint8 in memory (100 reshelving episodes of ~244 frames from two cameras: ~1.0 GB), and once more
padded by ``shift`` px for the training.

Closed loop (:class:`ImagePolicy`): the replay queries the policy at its tick rate; the cameras are
rendered at the recording rate (``rate``, the dataset's fps), by the renderer the recorder of
``pt generate`` uses (``ptcore.sim.observation``: same cameras, size and GL settings, so the frames are
the ones the dataset holds), and the CNN features are held between frames while the head sees the
measured state at every tick. The start pose is regressed on the scene's keypoints, as for the
low-dimensional policy (every generated episode starts at its transported start; the image policy
acts from there).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace

import numpy as np

from ptcore.learn.data import EpisodeArrays, features, observation, observation_floor, observation_noise
from ptcore.learn.model import adamw_cosine, numpy_layers
from ptcore.learn.policy import LearnedPolicy
from ptcore.learn.train import fit_start, training_record

__all__ = ["ImageConfig", "ImageBCModel", "ImagePolicy", "train_image", "CAMERAS", "padded_frames", "shifted_frames"]

CAMERAS = ("scene", "hand")
N_STATE = 9  # eef_pos, eef_quat, finger opening, clock: the low-dimensional observation without keypoints
NO_KEYPOINTS = np.zeros((0, 3))


@dataclass
class ImageConfig:
    """cameras: the dataset's cameras the policy sees; channels: the convolutions' widths; hidden: the
    head's; steps, batch, lr, weight_decay, seed, log_every, threads: as :class:`ptcore.learn.BCConfig`;
    shift: the random-shift augmentation (px); noise / link: the state's training noise and its
    corrective link (None: :func:`ptcore.learn.data.observation_noise` without keypoints)."""

    cameras: tuple = CAMERAS
    channels: tuple = (32, 32, 32)
    hidden: tuple = (256, 256)
    steps: int = 3000
    batch: int = 64
    lr: float = 1e-3
    weight_decay: float = 1e-4
    seed: int = 0
    log_every: int = 100
    threads: int = 1
    shift: int = 4
    noise: tuple | None = None
    link: tuple = ()

    def __post_init__(self):
        if int(self.steps) < 1 or int(self.batch) < 1 or not self.lr > 0 or not self.cameras:
            raise ValueError(
                f"ImageConfig: steps, batch, lr and cameras must be positive / non-empty, got {self.steps}, "
                f"{self.batch}, {self.lr}, {self.cameras!r}"
            )


def _network(n_cameras: int, d_state: int, d_out: int, cfg: ImageConfig):
    """(encoder, head) torch modules: encoder (B, C, H, W, 3) float in [0, 1] -> (B, C * 2 * channels[-1])."""
    import torch  # optional heavy dependency: only the image policy needs it

    class SpatialSoftmax(torch.nn.Module):
        """Each channel's softmax over the image, and its expected (x, y) in [-1, 1]."""

        def forward(self, f):
            b, c, h, w = f.shape
            p = torch.softmax(f.reshape(b, c, h * w), dim=-1).reshape(b, c, h, w)
            ys = torch.linspace(-1.0, 1.0, h, dtype=f.dtype)
            xs = torch.linspace(-1.0, 1.0, w, dtype=f.dtype)
            return torch.cat([(p.sum(2) * xs).sum(-1), (p.sum(3) * ys).sum(-1)], dim=1)

    class Encoder(torch.nn.Module):
        def __init__(self):
            super().__init__()
            a, b, c = (int(x) for x in cfg.channels)
            self.cams = torch.nn.ModuleList(
                torch.nn.Sequential(
                    torch.nn.Conv2d(3, a, 5, stride=2),
                    torch.nn.ReLU(),
                    torch.nn.Conv2d(a, b, 3, stride=2),
                    torch.nn.ReLU(),
                    torch.nn.Conv2d(b, c, 3, stride=2),
                    SpatialSoftmax(),
                )
                for _ in range(n_cameras)
            )
            # the frames arrive pixel-interleaved (H, W, 3), as the dataset holds them: NCHW views with
            # channels-last strides, which oneDNN's CPU convolutions take without a copy (the
            # forward-backward pass ~20-30 % faster than on contiguous NCHW here)
            self.to(memory_format=torch.channels_last)

        def forward(self, images):
            """images (B, C, H, W, 3) float in [0, 1] -> (B, C * 2 * channels[-1])."""
            return torch.cat([net(images[:, i].permute(0, 3, 1, 2)) for i, net in enumerate(self.cams)], dim=1)

    layers, d = [], n_cameras * 2 * int(cfg.channels[-1]) + d_state
    for h in cfg.hidden:
        layers += [torch.nn.Linear(d, int(h)), torch.nn.ReLU()]
        d = int(h)
    layers.append(torch.nn.Linear(d, d_out))
    return Encoder(), torch.nn.Sequential(*layers)


def padded_frames(images: np.ndarray, shift: int):
    """The frames (N, C, H, W, 3) uint8 as a torch tensor, padded by ``shift`` px on each side with their
    edge pixels (once for the whole training set: a crop is then a slice)."""
    import torch

    pad = max(int(shift), 0)
    if pad:
        images = np.pad(images, ((0, 0), (0, 0), (pad, pad), (pad, pad), (0, 0)), mode="edge")
    return torch.as_tensor(np.ascontiguousarray(images, np.uint8))


def shifted_frames(padded, idx, shift: int, gen):
    """The frames ``idx`` of :func:`padded_frames` (B, C, H, W, 3) float in [0, 1], every frame moved by its
    own random offset of up to ``shift`` px, the border repeated (DrQ's augmentation: the crop at that
    offset of the frame padded with its edge pixels)."""
    import torch

    if shift <= 0:
        return padded[idx].float() / 255.0
    b, c = len(idx), padded.shape[1]
    h, w = padded.shape[2] - 2 * shift, padded.shape[3] - 2 * shift
    off = torch.randint(0, 2 * shift + 1, (b * c, 2), generator=gen).reshape(b, c, 2).tolist()
    out = torch.empty((b, c, h, w, 3), dtype=torch.uint8)
    for i, n in enumerate(idx.tolist()):
        for j, (oy, ox) in enumerate(off[i]):
            out[i, j] = padded[n, j, oy : oy + h, ox : ox + w]
    return out.float() / 255.0


class ImageBCModel:
    """The image policy's network, fitted as scikit-learn's estimators are (``fit`` returns self, fitted
    state in trailing-underscore attributes). ``encode(frames)`` gives the cameras' features of one
    instant, ``head(features, state)`` the action (numpy weights: the tick rate's queries)."""

    def __init__(self, config: ImageConfig | None = None):
        self.config = config or ImageConfig()

    def fit(self, images, X, Y, val=None, x_floor=None):
        """images (N, C, H, W, 3) uint8; X (N, 9) state; Y (N, a) actions; val: (images, X, Y) held out."""
        import torch  # optional heavy dependency: only training needs it

        cfg = self.config
        X, Y = np.asarray(X, np.float64), np.asarray(Y, np.float64)
        if len(images) != len(X) or len(X) != len(Y) or not len(X):
            raise ValueError(f"ImageBCModel.fit: {len(images)} frames, {len(X)} states, {len(Y)} actions")
        self.x_mean_, self.x_std_ = X.mean(0), X.std(0)
        floor = np.full(X.shape[1], 1e-8) if x_floor is None else np.asarray(x_floor, float)
        self.x_std_ = np.maximum(np.where(self.x_std_ > 1e-8, self.x_std_, 0.0), floor)
        self.x_std_ = np.where(self.x_std_ > 0, self.x_std_, 1.0)
        self.y_mean_, s = Y.mean(0), Y.std(0)
        self.y_std_ = np.where(s > 1e-8, s, 1.0)
        torch.set_num_threads(int(cfg.threads))
        torch.manual_seed(int(cfg.seed))
        gen = torch.Generator().manual_seed(int(cfg.seed))
        enc, head = _network(images.shape[1], X.shape[1], Y.shape[1], cfg)
        params = [*enc.parameters(), *head.parameters()]
        opt, sched = adamw_cosine(params, cfg)
        imgs = padded_frames(images, int(cfg.shift))  # (N, C, H + 2 shift, W + 2 shift, 3) uint8
        xt = torch.as_tensor((X - self.x_mean_) / self.x_std_, dtype=torch.float32)
        yt = torch.as_tensor((Y - self.y_mean_) / self.y_std_, dtype=torch.float32)
        noise = None if cfg.noise is None else torch.as_tensor(np.asarray(cfg.noise, float), dtype=torch.float32)
        x_scale = torch.as_tensor(self.x_std_, dtype=torch.float32)
        y_scale = torch.as_tensor(self.y_std_, dtype=torch.float32)
        self.curve_, window, t0 = [], [], time.perf_counter()
        for step in range(1, int(cfg.steps) + 1):
            idx = torch.randint(0, len(xt), (min(int(cfg.batch), len(xt)),), generator=gen)
            ib = shifted_frames(imgs, idx, int(cfg.shift), gen)
            xb, yb = xt[idx], yt[idx]
            if noise is not None:
                n = torch.randn(xb.shape, generator=gen) * noise
                xb = xb + n / x_scale
                yb = yb.clone()
                for i, j, c in cfg.link:
                    yb[:, j] -= c * n[:, i] / y_scale[j]
            loss = torch.nn.functional.mse_loss(head(torch.cat([enc(ib), xb], dim=1)), yb)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            sched.step()
            window.append(float(loss.detach()))
            if step % int(cfg.log_every) == 0 or step == int(cfg.steps):
                row = {"step": step, "loss": float(np.mean(window)), "wall_s": time.perf_counter() - t0}
                if val is not None:
                    row["val_loss"] = self._loss(enc, head, *val)
                self.curve_.append(row)
                window = []
        enc.eval()
        self.encoder_ = enc
        self.layers_ = numpy_layers(head)
        self.train_s_ = time.perf_counter() - t0
        return self

    def _loss(self, enc, head, images, X, Y) -> float:
        import torch

        with torch.no_grad():
            out = []
            for i in range(0, len(X), 256):  # in chunks: a validation set of thousands of frames
                ib = torch.as_tensor(images[i : i + 256]).float() / 255.0
                xb = torch.as_tensor((X[i : i + 256] - self.x_mean_) / self.x_std_, dtype=torch.float32)
                out.append(head(torch.cat([enc(ib), xb], dim=1)).numpy())
        r = np.vstack(out) - (np.asarray(Y) - self.y_mean_) / self.y_std_
        return float(np.mean(r**2))

    def encode(self, frames) -> np.ndarray:
        """The cameras' features (F,) of one instant's frames (C, H, W, 3) uint8."""
        import torch

        with torch.no_grad():
            ib = torch.as_tensor(np.asarray(frames, np.uint8)[None]).float() / 255.0
            return self.encoder_(ib)[0].numpy().astype(np.float64)

    def head(self, feats: np.ndarray, state: np.ndarray) -> np.ndarray:
        h = np.concatenate([feats, (np.ravel(state) - self.x_mean_) / self.x_std_])
        for i, (W, b) in enumerate(self.layers_):
            h = h @ W + b
            if i < len(self.layers_) - 1:
                h = np.maximum(h, 0.0)
        return h * self.y_std_ + self.y_mean_


class ImagePolicy(LearnedPolicy):
    """A :class:`LearnedPolicy` whose observation is the rendered cameras and the measured state (module
    docstring). rate: the cameras' frame rate (the dataset's fps); size: their resolution."""

    def __init__(self, model: ImageBCModel, start, duration, reference_quat, gripper, rate=20.0, size=84):
        super().__init__(model, start, duration, reference_quat, gripper)
        self.rate, self.size = float(rate), int(size)
        self._camera = None

    def reset(self, robot, keypoints) -> ImagePolicy:
        # heavy, imported on first use: the recorder's renderer (loads MuJoCo's GL)
        from ptcore.sim.observation import OffscreenCamera, camera_name, no_multisampling

        super().reset(robot, keypoints)
        self.close()
        no_multisampling(robot.model)  # as the recorder renders the dataset's frames
        self._camera = OffscreenCamera(robot.model, self.size)
        self._names = [camera_name(c, robot.prefix) for c in self.model.config.cameras]
        self._frames = np.empty((len(self._names), self.size, self.size, 3), np.uint8)
        self._feats, self._next_frame = None, -math.inf
        return self

    def close(self) -> None:
        if self._camera is not None:
            self._camera.close()
            self._camera = None

    def _action(self, pos, quat, g, t) -> np.ndarray:
        now = float(self.robot.data.time)
        if self._feats is None or now >= self._next_frame - 1e-9:
            for i, name in enumerate(self._names):
                self._camera.render(self.robot.data, name, self._frames[i], None)
            self._feats = self.model.encode(self._frames)
            self._next_frame = (math.floor(now * self.rate + 1e-9) + 1) / self.rate
        state = observation(pos, quat, g, t, NO_KEYPOINTS, self.reference_quat)[0]
        return self.model.head(self._feats, state)


def _arrays(episodes: list[EpisodeArrays], cameras, reference) -> tuple:
    Xs, Ys, Is = [], [], []
    for ep in episodes:
        missing = [c for c in cameras if c not in ep.images]
        if missing:
            raise ValueError(f"{ep.name}: no obs/{missing[0]}_image (generate with --cameras {','.join(cameras)})")
        X, Y = features(ep, NO_KEYPOINTS, reference)
        Xs.append(X)
        Ys.append(Y)
        Is.append(np.stack([ep.images[c] for c in cameras], axis=1))
    return Xs, Ys, Is


def train_image(
    episodes: list[EpisodeArrays], keypoints, config: ImageConfig | None = None, has_gripper: bool = True
) -> tuple[ImagePolicy, dict]:
    """The image policy and a training record (``curve``, ``train_s``, ``frames``, ``episodes``), as
    :func:`ptcore.learn.train_lowdim`; ``keypoints`` give the scenes' start-pose regression only."""
    if not episodes:
        raise ValueError("train_image: no episodes to train on")
    config = config or ImageConfig()
    t0 = time.perf_counter()
    reference = episodes[0].obs["eef_quat"][0]
    Xs, Ys, Is = _arrays(episodes, config.cameras, reference)
    val = [i for i in range(len(episodes)) if len(episodes) >= 10 and i % 10 == 9]
    held = None
    if val:  # every 10th episode, when there are 10 or more: the validation curve
        held = (np.concatenate([Is[i] for i in val]), np.vstack([Xs[i] for i in val]), np.vstack([Ys[i] for i in val]))
    if config.noise is None:
        noise, link, _ = observation_noise(0)
        config = replace(config, noise=tuple(noise), link=link)
    frames, size = np.concatenate(Is), int(Is[0].shape[2])
    del Is  # the per-episode copies: the frames are held once (and once more, padded, in the fit)
    model = ImageBCModel(config).fit(frames, np.vstack(Xs), np.vstack(Ys), held, x_floor=observation_floor(0))
    del frames
    K = np.asarray([np.ravel(keypoints.of_key(ep.key)) for ep in episodes])
    start, duration = fit_start(episodes, K, reference)
    policy = ImagePolicy(model, start, duration, reference, has_gripper, rate=episodes[0].fps, size=size)
    return policy, training_record(model, t0, Xs, episodes, val)
