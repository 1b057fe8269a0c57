"""Inputs that were accepted or reported without their file: a scene whose metadata gives tag_size = 0,
and keypoints in millimetres against keypoints in kilometres (a units mistake, said with the scales)."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import warnings
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from ptcore import PolicyTransport, pipeline
from ptcore.episodes import read_episode, write_episode
from ptcore.transport import UNITS_FACTOR, check_keypoint_scales

REPO = Path(__file__).resolve().parents[1]
DATA = REPO / "data" / "reshelving"
DEMO = DATA / "demonstration.mcap"


def pt(*args, timeout=400) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != "MUJOCO_GL"}
    env["PYTHONPATH"] = os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])
    return subprocess.run(
        [sys.executable, "-m", "ptcore.cli", *map(str, args)],
        env=env,
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def _copy(src: Path, dst: Path, **metadata) -> Path:
    ep = read_episode(src)
    ep.metadata.update(metadata)
    ep.path = None
    write_episode(dst, ep)
    return dst


@pytest.mark.parametrize("tag_size", [0, -0.04, {"0": 0.04, "1": 0.0}], ids=["zero", "negative", "one-zero"])
def test_scene_metadata_tag_size_zero_names_the_file(tmp_path, tag_size):
    scene = _copy(DATA / "scene_0.mcap", tmp_path / "scene.mcap", tag_size=tag_size)
    out = tmp_path / "out.mcap"
    res = pt("generalize", DEMO, scene, "-o", out, "--no-prefect", "--cache", tmp_path / "cache")
    assert res.returncode == 1
    last = res.stderr.strip().splitlines()[-1]
    assert last.startswith(f"pt generalize: error: {scene}: metadata tag_size: expected a positive edge length"), last
    assert not out.exists() and sorted(p.name for p in tmp_path.iterdir() if p.name != "cache") == ["scene.mcap"]


def test_units_rule_never_fires_on_real_data(reference_dir):
    """The spreads of the robot data's source and target keypoints (the paper's public recordings)
    and of the sample scenes stay within a factor 2, far below the rule's 10."""
    R = reference_dir / "robot"
    pairs = []
    src = np.load(R / "cleaning" / "source.npz")["source_points"]
    pairs += [(src, np.load(f)["target_points"]) for f in sorted((R / "cleaning").glob("target_*.npz"))]
    for task in ("pnp", "dressing"):
        s = np.load(R / task / "source_tags.npz")["position"]
        pairs += [(s, np.load(f)["position"]) for f in sorted((R / task).glob("target_*.npz"))]
    d = pipeline.ingest(DEMO)
    pairs += [(d.keypoints.points, pipeline.ingest(f).keypoints.points) for f in sorted(DATA.glob("scene_*.mcap"))]
    factors = [check_keypoint_scales(np.asarray(a, float), np.asarray(b, float)) for a, b in pairs]
    assert len(factors) >= 20 and max(factors) < 2.0 < UNITS_FACTOR


def test_units_mistake_warns_with_the_scales(rng):
    S = rng.uniform(0.2, 0.6, (12, 3))
    T = S + np.array([0.05, -0.02, 0.0])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        PolicyTransport(method="affine").fit(S, T)  # same units: silent
        PolicyTransport(method="affine").fit(S, 1.5 * T)  # a real change of scale: silent
    with pytest.warns(UserWarning, match=r"spreads .* differ by a factor 1e\+06 .*millimetres against metres"):
        PolicyTransport(method="affine").fit(S * 1000.0, T / 1000.0)


def test_units_mistake_in_recorded_keypoints_cli(tmp_path):
    """`pt generalize --keypoints given`: the demonstration's recorded keypoints in millimetres, the
    scene's in kilometres: the warning names both spreads; the episode is still written (a warning)."""
    from mcap.reader import make_reader

    def with_keypoints(src, dst, scale):
        ing = pipeline.ingest(src)
        ep = read_episode(src)
        ep.keypoints = [replace(ing.keypoints, points=ing.keypoints.points * scale, source="given")]
        ep.path = None
        write_episode(dst, ep)
        return dst

    demo = with_keypoints(DEMO, tmp_path / "demo_mm.mcap", 1000.0)
    scene = with_keypoints(DATA / "scene_0.mcap", tmp_path / "scene_km.mcap", 1e-3)
    out = tmp_path / "out.mcap"
    res = pt(
        "generalize",
        demo,
        scene,
        "-o",
        out,
        "--keypoints",
        "given",
        "--method",
        "affine",
        "--no-prefect",
        "--cache",
        tmp_path / "cache",
    )
    assert res.returncode == 0, res.stderr[-2000:]
    assert re.search(r"spreads 20\d(\.\d+)? and 0\.000\d+ .* differ by a factor 1\.\d+e\+06", res.stderr), res.stderr
    assert "millimetres against metres" in res.stderr
    with open(out, "rb") as f:
        assert "/ee/pose" in {ch.topic for ch in make_reader(f).get_summary().channels.values()}
    # again, the map now served from the cache (no fit, no warning): the pair's note still says it
    res = pt(
        "generalize",
        demo,
        scene,
        "-o",
        out,
        "--overwrite",
        "--keypoints",
        "given",
        "--method",
        "affine",
        "--no-prefect",
        "--cache",
        tmp_path / "cache",
        "--json",
        tmp_path / "m.json",
    )
    assert res.returncode == 0, res.stderr[-2000:]
    note = f"{demo} / {scene}: the keypoints' spreads differ by a factor 1."
    assert note in res.stdout
    metrics = json.loads((tmp_path / "m.json").read_text())
    assert metrics["cache_hit"] is True and note in metrics["notes"]
