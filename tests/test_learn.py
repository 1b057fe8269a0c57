"""Behaviour cloning on generated datasets (ptcore.learn, pt bench learn): the interval, the held-out
seeds, the reader, the model, and the command end to end on a tiny generated dataset."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ptcore.learn import BCConfig, BCModel, binomial_interval, eval_seeds, features, read_robomimic
from ptcore.learn.data import ACTION_LAYOUT, observation
from ptcore.learn.policy import LearnedPolicy, StartRegressor

REPO = Path(__file__).resolve().parents[1]


def _wilson(k: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    # Wilson's score interval written out (E. B. Wilson 1927), independent of scipy's implementation
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return centre - half, centre + half


@pytest.mark.parametrize("k,n", [(0, 10), (7, 20), (20, 20), (45, 50), (1, 3)])
def test_the_interval_is_wilsons_on_known_counts(k, n):
    lo, hi = binomial_interval(k, n)
    elo, ehi = _wilson(k, n)
    assert lo == pytest.approx(max(elo, 0.0), abs=1e-9) and hi == pytest.approx(min(ehi, 1.0), abs=1e-9)
    assert lo <= k / n <= hi


def test_the_interval_matches_published_values():
    # four-decimal values of the formula: 0 of 10 -> (0, 0.2775); 7 of 20 -> (0.1812, 0.5671)
    assert binomial_interval(0, 10) == pytest.approx((0.0, 0.2775), abs=5e-5)
    assert binomial_interval(7, 20) == pytest.approx((0.1812, 0.5671), abs=5e-5)
    assert binomial_interval(0, 0) == (0.0, 1.0)


def test_eval_seeds_are_disjoint_from_generation_seeds():
    from ptcore.generate import scene_seed

    for seed in (0, 1, 7):
        gen = {scene_seed(seed, i) for i in range(20000)}
        ev = eval_seeds(seed, 500)
        assert len(set(ev)) == 500 and not gen & set(ev)
    # a seed a dataset holds is dropped even if the evaluation draw produced it
    first = eval_seeds(3, 5)
    assert first[0] not in eval_seeds(3, 5, exclude=[first[0]])
    assert eval_seeds(3, 5, exclude=[first[0]])[:4] == first[1:]


def test_the_model_fits_a_toy_dataset():
    # a smooth map of 3 inputs to 2 outputs: standardised targets start at MSE ~1 (the untrained net predicts
    # ~their mean); 1500 Adam steps of a 64 x 64 MLP fit it to under 2 % of the targets' variance on held-out
    # points, a 50x decrease; a model that does not learn (or a broken standardisation) stays near 1
    rng = np.random.default_rng(0)
    X = rng.uniform(-1, 1, (2000, 3))
    Y = np.column_stack([np.sin(2 * X[:, 0]) + X[:, 1] ** 2, 3.0 * X[:, 2] - X[:, 0] * X[:, 1]]) * 0.05 + 10.0
    Xv = rng.uniform(-1, 1, (300, 3))
    Yv = np.column_stack([np.sin(2 * Xv[:, 0]) + Xv[:, 1] ** 2, 3.0 * Xv[:, 2] - Xv[:, 0] * Xv[:, 1]]) * 0.05 + 10.0
    m = BCModel(BCConfig(hidden=(64, 64), steps=1500, batch=128, lr=3e-3, seed=0, log_every=100)).fit(X, Y, Xv, Yv)
    first, last = m.curve_[0], m.curve_[-1]
    assert first["loss"] > 0.1
    assert last["val_loss"] < 0.02 and m.loss(Xv, Yv) < 0.02
    assert first["loss"] / last["loss"] > 50
    assert m.predict(Xv[0]).shape == (2,)
    # fixed seeds: the same fit again gives the same curve (same process, same BLAS)
    m2 = BCModel(BCConfig(hidden=(64, 64), steps=200, batch=128, lr=3e-3, seed=0)).fit(X, Y)
    m3 = BCModel(BCConfig(hidden=(64, 64), steps=200, batch=128, lr=3e-3, seed=0)).fit(X, Y)
    assert m2.curve_[-1]["loss"] == pytest.approx(m3.curve_[-1]["loss"], rel=1e-5)


def test_the_dataset_is_read_through_h5py(tmp_path):
    import h5py

    from ptcore.datasets import open_writers
    from ptcore.datasets.synthetic import synthetic_episode

    eps = [synthetic_episode(i, length=9, cameras=(), depth=False) for i in range(3)]
    eps.append(synthetic_episode(3, length=9, cameras=(), depth=False, success=False))
    for e in eps:
        e.actions["stiffness_matrix"] = np.tile(np.eye(3).ravel() * 500, (9, 1)).astype(np.float32)
        e.actions["damping_matrix"] = np.tile(np.eye(3).ravel() * 40, (9, 1)).astype(np.float32)
    with open_writers(tmp_path, formats=("robomimic",), fps=20) as w:
        for e in eps:
            w.add_episode(e)
    path = tmp_path / "robomimic" / "dataset.hdf5"
    got = read_robomimic(path)
    assert [g.name for g in got] == ["demo_0", "demo_1", "demo_2"]  # the failure is not a training episode
    assert len(read_robomimic(path, limit=2)) == 2
    with h5py.File(path, "r") as f:
        for g in got:
            grp = f["data"][g.name]
            assert g.seed == int(grp.attrs["seed"])
            np.testing.assert_array_equal(g.obs["eef_pos"], grp["obs/eef_pos"][()].astype(np.float64))
            np.testing.assert_array_equal(g.actions["eq_pos"], grp["action_dict/eq_pos"][()].astype(np.float64))
    X, Y = features(got[0], np.zeros((4, 3)), np.array([0, 0, 0, 1.0]))
    assert X.shape == (9, 3 + 4 + 1 + 1 + 12) and Y.shape == (9, 29)
    np.testing.assert_allclose(X[:, 9:12], -got[0].obs["eef_pos"])  # keypoints relative to the tcp
    np.testing.assert_allclose(Y[:, :3], got[0].actions["eq_pos"] - got[0].obs["eef_pos"])
    np.testing.assert_allclose(Y[:-1, 3:6], np.diff(got[0].actions["eq_pos"], axis=0) * 20.0, rtol=1e-9)


def test_bad_arguments_are_one_line_errors_before_any_work(tmp_path):
    for extra, word in (
        (["--policy", "cnn"], "--policy"),
        (["--steps", "0"], "--steps"),
        (["--sizes", "0,10"], "--sizes"),
        (["--generators", "gp,mimic"], "--generators"),
        (["--eval", "0"], "--eval"),
        (["--train-seed", "-1"], "--train-seed"),
    ):
        cmd = [
            sys.executable,
            "-m",
            "ptcore.cli",
            "bench",
            "learn",
            "--task",
            "reshelving",
            "--data",
            str(tmp_path),
            *extra,
        ]
        p = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=120)
        assert p.returncode == 2, p.stderr
        lines = [line for line in p.stderr.splitlines() if line.strip()]
        assert len(lines) == 1 and word in lines[0], p.stderr
    assert not any(tmp_path.iterdir())


def test_the_command_runs_end_to_end_on_a_tiny_generated_dataset(tmp_path):
    out = tmp_path / "learn.json"
    cmd = [
        sys.executable,
        "-m",
        "ptcore.cli",
        "bench",
        "learn",
        "--task",
        "reshelving",
        "--sizes",
        "1,2",
        "--generators",
        "gp,none",
        "--eval",
        "2",
        "--steps",
        "40",
        "--workers",
        "1",
        "--data",
        str(tmp_path / "data"),
        "--json",
        str(out),
    ]
    p = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    result = json.loads(out.read_text())
    keys = {"task", "generator", "size", "policy", "success_rate", "ci_low", "ci_high", "n_eval", "train_s", "eval_s"}
    assert len(result["rows"]) == 4
    for r in result["rows"]:
        assert keys <= set(r), keys - set(r)
        assert r["n_eval"] == 2 and 0.0 <= r["ci_low"] <= r["success_rate"] <= r["ci_high"] <= 1.0
        assert any(k.startswith("median_") for k in r)
        assert [sc["seed"] for sc in r["scenes"]] == result["eval_seeds"]
        assert sum(sc["success"] for sc in r["scenes"]) == round(r["success_rate"] * r["n_eval"])
    assert {(r["generator"], r["size"]) for r in result["rows"]} == {("gp", 1), ("gp", 2), ("none", 1), ("none", 2)}
    # the evaluation scenes are none of the generated dataset's scenes
    root = Path(result["data"])
    train = {e.seed for e in read_robomimic(root / "gp" / "robomimic" / "dataset.hdf5")}
    assert len(train) >= 2 and not train & set(result["eval_seeds"])
    assert result["transported"]["n_eval"] == 2
    assert (root / "learn_reshelving.png").is_file() and (root / "learn_reshelving.rrd").is_file()
    assert result["curves"]["gp/2"][-1]["step"] == 40
    assert result["train_seed"] == 0 and all(r["train_seed"] == 0 for r in result["rows"])  # default: --seed
    # a rerun reuses the dataset: no new attempt; another training seed trains another network on the same
    # episodes and evaluates it on the same scenes
    before = json.loads((root / "gp" / "stats.json").read_text())["attempts"]
    out1 = tmp_path / "learn_train1.json"
    rerun = [*cmd[:-2], "--no-baseline", "--train-seed", "1", "--json", str(out1)]
    p = subprocess.run(rerun, cwd=REPO, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-2000:]
    assert "generating" not in p.stdout
    assert json.loads((root / "gp" / "stats.json").read_text())["attempts"] == before
    again = json.loads(out1.read_text())
    assert again["seed"] == 0 and again["train_seed"] == 1 and all(r["train_seed"] == 1 for r in again["rows"])
    assert again["eval_seeds"] == result["eval_seeds"]
    # the first logged loss is the mean over the first steps: another initialisation and other minibatches
    # give another value (equal to float precision only by accident)
    first = [c[0]["loss"] for c in (result["curves"]["gp/2"], again["curves"]["gp/2"])]
    assert abs(first[0] - first[1]) > 1e-6 * max(abs(first[0]), 1e-12), first


def test_noise_injection_teaches_the_way_back():
    # y = -x (an equilibrium offset that pulls a displaced x back to 0) observed only at x = 0: with 1 cm of input
    # noise and the corrective link (the target moves by -1 x the noise) the net learns y(x) = -x around the data:
    # at x = +-1 cm within 30 % of -+1 cm; the same noise without the link teaches y = 0 there (within 3 mm)
    X = np.zeros((500, 1))
    Y = np.zeros((500, 1))
    cfg = dict(hidden=(32, 32), steps=800, batch=128, lr=3e-3, seed=0, noise=(0.01,))
    noisy = BCModel(BCConfig(**cfg, link=((0, 0, 1.0),))).fit(X, Y, x_floor=np.array([0.01]))
    unlinked = BCModel(BCConfig(**cfg)).fit(X, Y, x_floor=np.array([0.01]))
    for x in (0.01, -0.01):
        assert noisy.predict(np.array([x]))[0] == pytest.approx(-x, rel=0.3)
        assert abs(unlinked.predict(np.array([x]))[0]) < 0.003


def test_a_surface_grid_is_subsampled_evenly_and_tags_are_kept_whole():
    from ptcore.learn.data import keypoint_subset

    idx = keypoint_subset(400)
    assert len(idx) == 32 and idx[0] == 0 and idx[-1] == 399 and np.all(np.diff(idx) > 0)
    np.testing.assert_array_equal(keypoint_subset(18), np.arange(18))


def test_the_learned_policy_meets_the_replay_policy_contract():
    # the contract of every policy the replay runs (ptcore.policy.protocol): the members, and one
    # query's command of float64 rows with the declared shapes; a model fitted for a few steps on
    # random data is enough (the contract is about the shape of what comes out, not its quality)
    from ptcore.policy import ReplayPolicy, check_command
    from ptcore.sim.replay import task_model

    model, data, robot = task_model("reshelving")
    rng = np.random.default_rng(0)
    keypoints = rng.uniform(-0.2, 0.2, (4, 3)) + [0.5, 0.0, 0.1]
    obs = observation(robot.tcp_position(), robot.tcp_quat(), 0.04, 0.0, keypoints, [1.0, 0.0, 0.0, 0.0])
    n_act = sum(ACTION_LAYOUT.values())
    X = obs + 0.01 * rng.normal(size=(64, len(obs)))
    Y = rng.normal(size=(64, n_act))
    bc = BCModel(BCConfig(hidden=(16,), steps=5, batch=16, seed=0)).fit(X, Y)
    start = StartRegressor().fit(keypoints.ravel()[None].repeat(2, 0), np.tile([0.5, 0, 0.3, 1.0, 0, 0, 0], (2, 1)))
    policy = LearnedPolicy(bc, start, 5.0, [1.0, 0.0, 0.0, 0.0], gripper=True).reset(robot, keypoints)
    assert isinstance(policy, ReplayPolicy)
    out = policy.predict(robot.tcp_position(), 0.1)
    check_command(out, 1, "LearnedPolicy.predict")
    assert np.allclose(np.linalg.norm(out.orientation, axis=1), 1.0)
    assert np.all(np.linalg.eigvalsh(out.stiffness[0]) > 0) and np.all(np.linalg.eigvalsh(out.damping[0]) > 0)
