"""``pt keypoints suggest`` (JSON, Rerun view read back by Rerun's own reader), the unchanged
``pt keypoints EPISODE`` command, and OnlinePolicy.suggest_keypoints."""

import json
from pathlib import Path

import numpy as np
import pytest

from ptcore.cli import main

DATA = Path(__file__).resolve().parents[1] / "data"
DEMO, SCENE = DATA / "cleaning" / "demonstration.mcap", DATA / "cleaning" / "scene_5.mcap"


def test_suggest_command_writes_json_and_a_rerun_view(tmp_path, capsys):
    from rerun.chunk import RrdReader

    out, rrd = tmp_path / "s.json", tmp_path / "s.rrd"
    rc = main(["keypoints", "suggest", str(DEMO), str(SCENE), "--budget", "6", "--json", str(out), "--rerun", str(rrd)])
    assert rc == 0
    text = capsys.readouterr().out
    assert "16 keypoints observed, 384 candidates" in text and len(text.strip().splitlines()) == 2 + 6
    data = json.loads(out.read_text())
    assert data["task"] == "cleaning" and len(data["observed"]) == 16 and len(data["chosen"]) == 6
    assert not set(data["chosen"]) & set(data["observed"]) and len(data["gain"]) == len(data["candidates"]) == 384
    std = np.array(data["expected_std"])
    assert std.shape == (7,) and np.all(np.diff(std) <= 0) and std[-1] < std[0]
    # the first chosen is the candidate with the largest expected reduction
    assert data["chosen"][0] == data["candidates"][int(np.argmax(data["gain"]))]
    entities = {chunk.entity_path.lstrip("/") for chunk in RrdReader(rrd).stream().to_chunks()}
    for e in (
        "suggest/world/candidates",
        "suggest/world/chosen",
        "suggest/world/observed",
        "suggest/world/demo/before",
        "suggest/world/demo/after",
        "suggest/plots/std/before",
        "suggest/plots/std/after",
        "suggest/plots/expected_std",
    ):
        assert e in entities, e
    # an existing output is refused before any work
    rc = main(["keypoints", "suggest", str(DEMO), str(SCENE), "--budget", "6", "--json", str(out)])
    assert rc == 1 and "already exists" in capsys.readouterr().err


def test_suggest_with_gammas_uncertainty(tmp_path, capsys):
    """--gamma-uncertainty: the JSON says so, and the expected std (psi's and gamma's) is above psi's alone."""
    runs = {}
    for flag in ([], ["--gamma-uncertainty"]):
        out = tmp_path / f"s{len(flag)}.json"
        assert main(["keypoints", "suggest", str(DEMO), str(SCENE), "--budget", "4", "--json", str(out), *flag]) == 0
        runs[bool(flag)] = json.loads(out.read_text())
    capsys.readouterr()
    assert runs[True]["gamma_uncertainty"] and not runs[False]["gamma_uncertainty"]
    assert runs[True]["expected_std"][0] > runs[False]["expected_std"][0]
    assert np.all(np.diff(runs[True]["expected_std"]) <= 0) and runs[True]["observed"] == runs[False]["observed"]


def test_the_episode_command_is_unchanged(tmp_path, capsys):
    out = tmp_path / "k.json"
    assert main(["keypoints", str(SCENE), "--method", "grid", "--grid-size", "5", "--json", str(out), "--quiet"]) == 0
    assert len(json.loads(out.read_text())["ids"]) == 25


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["--budget", "0"], "--budget: expected an integer >= 1"),
        (["--budget", "385"], "--budget: 385 keypoints asked for, but there are only 384 candidates"),
        (["--budget", "3", "--start", "400"], "--start: 400 keypoints observed leaves no candidates"),
        (["--budget", "3", "--observed", "1,2,nope"], "--observed: nope: not keypoint ids"),
        (["--budget", "3", "--method", "lwt"], "--method: keypoint suggestion needs the exact GP map"),
        (
            ["--budget", "3", "--criterion", "jacobian", "--gamma-uncertainty"],
            "--gamma-uncertainty: only with criterion 'position'",
        ),
    ],
)
def test_suggest_bad_input_is_one_line(capsys, argv, needle):
    rc = main(["keypoints", "suggest", str(DEMO), str(SCENE), *argv, "--quiet"])
    err = capsys.readouterr().err.strip()
    assert rc == 1 and needle in err and "\n" not in err


def test_online_policy_asks_for_the_next_keypoint():
    """OnlinePolicy.suggest_keypoints: the current map's suggestion along the labels still ahead."""
    from ptcore import OnlinePolicy, PolicyTransport
    from ptcore.policy import GPPolicy

    rng = np.random.default_rng(0)
    u, v = np.meshgrid(np.linspace(-0.2, 0.2, 8), np.linspace(-0.2, 0.2, 8))
    grid = np.column_stack([u.ravel(), v.ravel(), np.zeros(64)])
    S = grid[::3]
    T = S + 0.01 * np.column_stack([np.sin(5 * S[:, 1]), np.cos(5 * S[:, 0]), S[:, 0]])
    t = np.linspace(0, 1, 120)
    X = np.column_stack([0.18 * np.cos(np.pi * t), 0.18 * np.sin(np.pi * t), 0.01 + 0 * t])
    policy = GPPolicy().fit(X, np.gradient(X, axis=0) / (t[1] - t[0]) / 5.0, phases=t)
    tp = PolicyTransport(method="gp").fit(S, T)
    op = OnlinePolicy(policy, S, tp)
    op.observe(0.5, T + 1e-4 * rng.standard_normal(T.shape))
    cand = np.delete(grid, np.arange(0, 64, 3), axis=0)
    late = policy.phases_ >= 0.8
    out = op.suggest_keypoints(cand, 3, phase=0.8)
    ref = op.transport_.suggest_keypoints(cand, 3, along=policy.X_[late])
    np.testing.assert_array_equal(out.order, ref.order)
    np.testing.assert_allclose(out.std, ref.std, rtol=1e-12)
    assert len(op.suggest_keypoints(cand, 2).order) == 2  # phase None: the whole demonstration
    # gamma's uncertainty passes through to the transport's suggestion
    out = op.suggest_keypoints(cand, 3, phase=0.8, gamma_uncertainty=True)
    ref = op.transport_.suggest_keypoints(cand, 3, along=policy.X_[late], gamma_uncertainty=True)
    assert out.gamma_uncertainty and not op.suggest_keypoints(cand, 1).gamma_uncertainty
    np.testing.assert_array_equal(out.order, ref.order)
    np.testing.assert_allclose(out.std, ref.std, rtol=1e-12)


def test_bench_suggest_orders_are_checked(tmp_path, capsys):
    rc = main(["bench", "suggest", "--orders", "suggest-gamma,nope", "--out", str(tmp_path / "b")])
    err = capsys.readouterr().err.strip()
    assert rc == 1 and "--orders: unknown order 'nope'" in err and "\n" not in err
