import itertools
import json
from pathlib import Path

import numpy as np
import pytest


def _square(n=6):
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return np.column_stack([np.cos(t), np.sin(t)])


def _rot(th):
    return np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])


def test_rank_sources_prefers_the_source_shaped_like_the_scene():
    from ptcore.library import rank_sources

    target = _square() @ _rot(0.4).T + [2.0, 1.0]
    path = np.column_stack([np.linspace(-0.8, 0.8, 40), 0.3 * np.sin(np.linspace(0, 3, 40))])
    warp = lambda p, a: p + a * np.column_stack([p[:, 1] ** 2, np.sin(2 * p[:, 0])])
    sources = [{"keypoints": warp(_square(), a), "positions": warp(path, a)} for a in (0.3, 0.0, 0.15, 0.45)]
    r = rank_sources(sources, target, top_k=3, map_options={"lengthscale": 1.0}, names=list("abcd"))
    assert r.best == 1 and r.candidates[0].name == "b"  # the undistorted copy: gamma alone maps it
    assert r.candidates[0].affine_rmse < 1e-9
    assert [c.fitted for c in r.candidates] == [True, True, True, False]  # d (most distorted) pre-screened out
    assert r.candidates[-1].index == 3 and "pre-screen" in r.candidates[-1].reason
    fitted = r.candidates[:3]
    assert all(a.score <= b.score for a, b in itertools.pairwise(fitted))
    assert r.candidates[0].score < 0.5 * r.candidates[2].score
    data = json.loads(json.dumps(r.to_json()))
    assert data["order"] == r.order and data["candidates"][0]["rank"] == 1
    with pytest.raises(ValueError, match=r"sources\[1\].keypoints"):
        rank_sources([_square(), _square(5)], target)
    with pytest.raises(ValueError, match="sources"):
        rank_sources([], target)


def test_fuse_weights_by_transported_std_and_reports_disagreement():
    from ptcore.library import fuse

    t = np.linspace(0, 1, 50)
    a = np.column_stack([t, 0 * t, 0 * t + 0.2])
    b = a + [0, 0.02, 0] * np.sin(np.pi * t)[:, None]  # differs in the middle, agrees at the ends
    c = a + [0, 0.5, 0]  # far off, but very uncertain
    std = lambda s: np.full((50, 3), s)
    sets = [
        {
            "positions": x,
            "position_std": std(s),
            "velocities": np.gradient(x, axis=0) * 49 / 5,
            "stamps": 5 * t,
            "velocity_var": std(s) ** 2,
        }
        for x, s in ((a, 1e-3), (b, 1e-3), (c, 10.0))
    ]
    f = fuse(sets)
    assert f.weights[2].max() < 1e-3 and f.weights[0].mean() == pytest.approx(0.5, abs=0.01)
    np.testing.assert_allclose(f.positions[[0, -1]], a[[0, -1]], atol=1e-3)  # the third set counts for ~nothing
    np.testing.assert_allclose(f.positions[25, 1], 0.01, atol=1e-3)  # the mean of a and b
    two = fuse(sets[:2])  # a and b: they disagree by 2 cm in the middle, not at the ends
    assert two.disagreement[25, 1] == pytest.approx(0.01, abs=1e-3) and two.disagreement[0, 1] < 1e-4
    # the fused policy's label variance: where the sets' velocities disagree (b's y velocity is
    # largest at the ends, zero in the middle)
    pol = two.policy
    mid, end = pol.predict(two.positions[25], 0.5), pol.predict(two.positions[0], 0.0)
    assert end.label_var[0, 1] > 10 * mid.label_var[0, 1]
    json.dumps(f.to_json())
    # same timing in both sets: the DTW re-timing keeps the phases (up to the matching's steps)
    np.testing.assert_allclose(fuse(sets[:2], align="dtw", fit_policy=False).positions, two.positions, atol=2e-3)
    with pytest.raises(ValueError, match=r"transported\[1\].positions"):
        fuse([sets[0], {"positions": np.zeros((5, 2))}])
    with pytest.raises(ValueError, match="align"):
        fuse(sets, align="nope")


def test_policy_label_noise_counts_a_noisy_label_less():
    from ptcore.policy import GPPolicy

    t = np.linspace(0, 1, 50)
    X = np.column_stack([0.3 * t, 0 * t, 0 * t + 0.2])
    V1, V2 = np.tile([0.1, 0, 0], (50, 1)), np.tile([0.1, 0.05, 0], (50, 1))
    equal = GPPolicy().fit([X, X], [V1, V2], phases=[t, t]).predict(X[25], 0.5).gp_velocity[0, 1]
    weighted = GPPolicy().fit([X, X], [V1, V2], phases=[t, t], label_noise=[np.full(50, 1e-3), np.full(50, 1.0)])
    assert equal == pytest.approx(0.025, abs=1e-3)
    assert weighted.predict(X[25], 0.5).gp_velocity[0, 1] < 0.002
    with pytest.raises(ValueError, match="label_noise"):
        GPPolicy().fit(X, V1, label_noise=-np.ones(50))


@pytest.mark.reference
def test_frames_library_methods(reference_dir):
    from ptcore.bench.frames import evaluate, load_reach_target

    demos = load_reach_target(reference_dir / "frames2d" / "reach_target.npz")
    info = {}
    res, _ = evaluate(demos, ["gp", "gp_select", "gp_fused"], repetitions=2, seed=0, k_fused=7, info=info)
    assert len(res["gp_fused"]["frechet"]) == 9 and len(res["gp_fused"]["ood_final_position"]) == 18
    med = {m: {k: float(np.median(v)) for k, v in per.items()} for m, per in res.items()}
    # fusing 7 demonstrations averages their ends: below the single-demonstration floor (~3.55)
    assert med["gp_fused"]["final_position"] < 3.0
    assert med["gp_fused"]["frechet"] < 0.8 * med["gp"]["frechet"]
    assert med["gp_select"]["frechet"] < med["gp"]["frechet"]
    # ordered by its leave-one-out error in the library, the selected demo ends where the others do:
    # below the single-demonstration floor too (4.03 when ordered by the map's score alone)
    assert med["gp_select"]["final_position"] < 2.5
    assert info["fused_k"] == {j: 7 for j in range(9)}


def _deviation(path, reference):
    """Mean distance from each point of path to the nearest point of reference."""
    return float(np.mean(np.min(np.linalg.norm(path[:, None] - reference[None], axis=2), axis=1)))


@pytest.mark.slow
def test_sample_reshelving_library_select_and_fuse_replay():
    from ptcore import pipeline, tasks
    from ptcore.episodes import read_episode
    from ptcore.pipeline.library_data import (
        demonstration_library,
        fuse_transported,
        rank_library,
        transport_library,
    )
    from ptcore.policy import GPPolicy
    from ptcore.sim.replay import replay
    from ptcore.tasks.reshelving import expert as experts
    from ptcore.tasks.reshelving.unit import LIBRARY_SOURCES as RESHELVING_SOURCES

    lib = demonstration_library("reshelving", RESHELVING_SOURCES)
    assert len(lib) >= 3
    opts = tasks.policy_options("reshelving")
    placement_disagrees = {}
    for k in range(5):
        scene = read_episode(f"data/reshelving/scene_{k}.mcap")
        params = scene.metadata["scene_params"]
        kt = pipeline.ingest(scene, keypoints="given", task="reshelving").keypoints
        r = rank_library(lib, kt, "reshelving", top_k=len(lib))
        expert = experts.demonstrate(params).positions  # what the expert itself does in this scene
        transported = transport_library(lib, kt, "reshelving", r.order)
        runs = []
        for labels, _ in transported:
            policy = GPPolicy(**opts).fit(**{n: v for n, v in labels.items() if v is not None})
            result = replay(policy, "reshelving", scene_params=params)
            runs.append((result, _deviation(result.positions, expert)))
        assert runs[0][0].success, f"scene_{k}: selected source {r.candidates[0].name} fails"
        # the ranking agrees with the replays: the chosen source's motion is at least as close to
        # the expert's own in this scene as the last-ranked one's, and places the box as well (1 mm)
        assert runs[0][1] <= runs[-1][1] + 1e-3, (k, [d for _, d in runs])
        errors = [res.metrics["position_error"] for res, _ in runs]
        if errors[0] > min(errors) + 1e-3:
            placement_disagrees[k] = errors
        fusion = fuse_transported(transported, "reshelving")
        fused = replay(fusion.policy, "reshelving", scene_params=params)
        assert fused.success, f"scene_{k}: fused policy fails ({fused.metrics})"
        assert fused.metrics["position_error"] < 0.015
    # Known disagreement on the redesigned map (exact GP, lengthscale floors): on scene_0 the
    # rank-1 source shelf_right_yaw_25 (score 0.077 against default's 0.111) places the box at
    # 6.7 mm, default at 5.5 mm (measured 2026-12-16; before the redesign all three were 6.6-6.8 mm).
    # No other scene may disagree.
    assert set(placement_disagrees) <= {0}, placement_disagrees


def test_bench_library_command(tmp_path):
    from ptcore.cli import main

    out = tmp_path / "library.json"
    assert (
        main(
            [
                "bench",
                "library",
                "--size",
                "6",
                "--top-k",
                "2",
                "3",
                "--repeat",
                "1",
                "--workers",
                "2",
                "--dense",
                "25",
                "--json",
                str(out),
            ]
        )
        == 0
    )
    data = json.loads(out.read_text())
    assert data["size"] == 6 and data["top_k"] == 2 and len(data["ranking"]["candidates"]) == 6
    assert [r["top_k"] for r in data["runs"]] == [2, 3] and data["workers"] == 2
    assert all(r["same_ranking"] and r["concurrent_seconds"] > 0 for r in data["runs"])
    assert data["dense"]["keypoints"] == 25 and data["dense"]["same_ranking"] and data["pool_start_seconds"] > 0
    assert data["full_best_rank_in_selection"] >= 1 and data["seconds"] > 0
    assert sum(c["fitted"] for c in data["ranking"]["candidates"]) == 2


@pytest.fixture(scope="module")
def reshelving_library(tmp_path_factory):
    """The three scripted-expert reshelving demonstrations as MCAP files in one folder."""
    from ptcore.episodes import write_episode
    from ptcore.pipeline.library_data import demonstration_episodes
    from ptcore.tasks.reshelving.unit import LIBRARY_SOURCES as RESHELVING_SOURCES

    folder = tmp_path_factory.mktemp("library")
    for name, ep in demonstration_episodes("reshelving", RESHELVING_SOURCES):
        write_episode(folder / f"{name}.mcap", ep)
    return folder


@pytest.mark.slow
@pytest.mark.parametrize("scene", ["scene_1", "scene_3"])
def test_generalize_library_select_best_replays(prefect_server, reshelving_library, tmp_path, scene):
    from ptcore.cli import main

    out, js = tmp_path / "out.mcap", tmp_path / "metrics.json"
    args = [
        "generalize",
        str(reshelving_library),
        f"data/reshelving/{scene}.mcap",
        "-o",
        str(out),
        "--select",
        "best",
        "--replay",
        "--keypoints",
        "given",
        "--cache",
        str(tmp_path / "cache"),
        "--json",
        str(js),
    ]
    assert main(args) == 0
    m = json.loads(js.read_text())
    assert m["replay_success"] is True and out.is_file()
    ranking = m["library"]
    assert len(ranking["candidates"]) == 3 and [c["rank"] for c in ranking["candidates"]] == [1, 2, 3]
    for c in ranking["candidates"]:
        assert {
            "rank",
            "name",
            "score",
            "keypoint_rmse",
            "position_std",
            "displacement_std",
            "det_positive_fraction",
            "affine_rmse",
            "reason",
        } <= set(c)
        assert c["fitted"] and c["score"] > 0 and c["det_positive_fraction"] == 1.0
    scores = [c["score"] for c in ranking["candidates"]]
    assert scores == sorted(scores)
    best = ranking["candidates"][0]
    assert m["selected"] == best["name"] and m["demo"] == best["name"]
    assert m["keypoint_rmse"] == pytest.approx(best["keypoint_rmse"], rel=1e-6)  # the map that was ranked
    assert m["library_ranking"].startswith(f"1. {best['name']}: score")
    # the output guard: the same command again without --overwrite refuses and keeps the file
    size = out.stat().st_size
    assert main(args) == 1 and out.stat().st_size == size


@pytest.mark.slow
def test_generalize_library_fuse_replays(reshelving_library, tmp_path):
    from ptcore.cli import main

    out, js = tmp_path / "out.mcap", tmp_path / "metrics.json"
    demos = sorted(reshelving_library.glob("*.mcap"))
    assert (
        main(
            [
                "generalize",
                *map(str, demos[:2]),
                "data/reshelving/scene_2.mcap",
                "-o",
                str(out),
                "--select",
                "fuse",
                "--fuse-k",
                "2",
                "--replay",
                "--keypoints",
                "given",
                "--cache",
                "none",
                "--json",
                str(js),
                "--no-prefect",
            ]
        )
        == 0
    )
    m = json.loads(js.read_text())
    assert m["replay_success"] is True and m["select"] == "fuse"
    assert m["fusion"]["k"] == 2 and set(m["fusion"]["sources"]) == set(map(str, demos[:2]))
    assert m["fusion"]["sources"][0] == m["selected"] == m["library"]["candidates"][0]["name"]
    assert 0 < m["fusion"]["disagreement_mean"] < 0.05
    assert m["replay_position_error"] < 0.015
    with pytest.raises(SystemExit) as exc:  # argparse: one line, exit status 2
        main(
            [
                "generalize",
                str(reshelving_library),
                "data/reshelving/scene_2.mcap",
                "-o",
                str(tmp_path / "x.mcap"),
                "--select",
                "nope",
            ]
        )
    assert exc.value.code == 2
    assert not (tmp_path / "x.mcap").exists()
    # a scene of another task: one line before any fit, nothing written
    assert (
        main(
            [
                "generalize",
                str(reshelving_library),
                "data/dressing/scene_0.mcap",
                "-o",
                str(tmp_path / "x.mcap"),
                "--keypoints",
                "given",
                "--cache",
                "none",
                "--no-prefect",
            ]
        )
        == 1
    )
    assert not (tmp_path / "x.mcap").exists()


@pytest.mark.slow
def test_batch_select_best_runs_one_pair_per_scene_from_the_ranking_cache(prefect_server, reshelving_library, tmp_path):
    from ptcore.cli import main
    from ptcore.pipeline import read_summary

    out, cache = tmp_path / "out", tmp_path / "cache"
    scenes = ["data/reshelving/scene_1.mcap", "data/reshelving/scene_3.mcap"]
    args = [
        "batch",
        str(reshelving_library),
        "--scenes",
        *scenes,
        "-o",
        str(out),
        "--select",
        "best",
        "--replay",
        "--keypoints",
        "given",
        "--cache",
        str(cache),
        "--no-rerun",
        "--workers",
        "1",
    ]
    assert main(args) == 0
    rankings = json.loads((out / "library.json").read_text())["rankings"]
    assert set(rankings) == set(scenes)
    rankings = {str(Path(k).resolve()): v for k, v in rankings.items()}
    rows = read_summary(out / "summary.csv")
    assert len(rows) == 2 and all(r["status"] == "ok" and r["replay_success"] == "True" for r in rows)
    for r in rows:
        ranking = rankings[str(Path(r["scene"]).resolve())]
        assert len(ranking["candidates"]) == 3
        assert str(Path(r["demo"]).resolve()) == str(Path(ranking["candidates"][0]["name"]).resolve())
        assert r["cache_hit"] == "True"  # the pair's map is the one fitted for the ranking
    # again without --overwrite: refused before any work, the files kept
    before = (out / "library.json").read_text()
    assert main(args) == 1 and (out / "library.json").read_text() == before


def test_generalize_library_hooks_see_the_ranking_in_the_metrics(reshelving_library, tmp_path):
    """The Rerun logger's metrics view gets the ranking (the hooks see it before the row is returned)."""
    from ptcore.pipeline import Hooks, generalize_library

    class Seen(Hooks):
        wraps_stages = False

        def __init__(self):
            self.stages, self.metrics = [], None

        def done(self, stage, value, **context):
            self.stages.append(stage)
            if stage == "metrics":
                self.metrics = dict(value)

    for select in ("best", "fuse"):
        seen = Seen()
        res = generalize_library(
            sorted(reshelving_library.glob("*.mcap")),
            "data/reshelving/scene_2.mcap",
            tmp_path / f"{select}.mcap",
            {"keypoints": "given"},
            select=select,
            fuse_k=2,
            hooks=seen,
        )
        assert seen.stages[-1] == "metrics" and {"ingest", "keypoints", "fit", "transport"} <= set(seen.stages)
        lines = seen.metrics["library_ranking"].splitlines()
        assert len(lines) == 3 and lines[0].startswith(f"1. {res.ranking.candidates[0].name}: score")
        assert seen.metrics["selected"] == res.metrics["selected"] == res.ranking.candidates[0].name
        assert (tmp_path / f"{select}.mcap").is_file()
        assert (res.fusion is not None) == (select == "fuse")
        assert res.pair.map is not None and res.pair.map.keypoint_rmse == pytest.approx(
            res.ranking.candidates[0].keypoint_rmse, rel=1e-6
        )


def _library_sources(k=6, seed=0):
    rng = np.random.default_rng(seed)
    S0 = rng.normal(size=(16, 3))
    X = np.cumsum(rng.normal(size=(60, 3)) * 0.05, 0)
    target = S0 @ np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1.0]]).T + 1.0
    return [{"keypoints": S0 + 0.05 * rng.normal(size=S0.shape), "positions": X} for _ in range(k)], target


def test_rank_sources_fits_concurrently_with_the_same_ranking():
    from concurrent.futures import ThreadPoolExecutor

    from ptcore.library import fit_pool, rank_sources

    sources, target = _library_sources()
    seq = rank_sources(sources, target, top_k=4)
    with fit_pool(2) as pool:
        procs = rank_sources(sources, target, top_k=4, executor=pool)
    with ThreadPoolExecutor(3) as threads:
        thr = rank_sources(sources, target, top_k=4, executor=threads)
    for other in (procs, thr):
        assert other.order == seq.order
        np.testing.assert_allclose(
            [c.score for c in other.candidates[:4]], [c.score for c in seq.candidates[:4]], rtol=1e-9
        )
        assert sorted(other.transports) == sorted(seq.transports)  # the maps come back from the workers
        i = seq.best
        np.testing.assert_allclose(
            other.transports[i][0].predict(target), seq.transports[i][0].predict(target), atol=1e-12
        )
    with pytest.raises(ValueError, match="executor"):
        rank_sources(sources, target, executor=object())
    with fit_pool(1) as pool, pytest.raises(ValueError, match="fit: cannot be sent"):
        rank_sources(sources, target, top_k=2, executor=pool, fit=lambda i, S, T: None)  # a lambda does not pickle
    with pytest.raises(ValueError, match="workers"):
        fit_pool(0)


def test_generalize_library_ranking_fits_run_in_worker_processes(reshelving_library, tmp_path):
    """The pipeline's ranking with an executor: the top-k fit stages run at once, each fitting in a
    worker process through the map cache (its events name the workers' pids); the same ranking."""
    import os

    from ptcore.library import fit_pool
    from ptcore.pipeline import MapCache, generalize_library

    demos = sorted(reshelving_library.glob("*.mcap"))
    cfg = {"keypoints": "given", "replay": False}
    seq = generalize_library(demos, "data/reshelving/scene_2.mcap", None, cfg, MapCache(tmp_path / "a"), top_k=3)
    cache = MapCache(tmp_path / "b")
    with fit_pool(2) as pool:
        conc = generalize_library(demos, "data/reshelving/scene_2.mcap", None, cfg, cache, top_k=3, executor=pool)
    assert conc.ranking.order == seq.ranking.order
    np.testing.assert_allclose(
        [c.score for c in conc.ranking.candidates], [c.score for c in seq.ranking.candidates], rtol=1e-9
    )
    pids = [e["pid"] for e in cache.events("fit")]
    assert len(pids) == 3 and os.getpid() not in pids  # every ranking fit in a worker, none here
    assert conc.metrics["cache_hit"] is True  # the chosen pair's own fit reads the worker's map


def test_library_flow_fits_are_concurrent_task_runs_in_the_worker_pool(prefect_server, reshelving_library, tmp_path):
    import os
    import time

    from prefect.client.orchestration import get_client
    from prefect.client.schemas.filters import TaskRunFilter, TaskRunFilterName

    from ptcore.cli import main
    from ptcore.pipeline import MapCache

    cache, js = tmp_path / "cache", tmp_path / "m.json"
    assert (
        main(
            [
                "generalize",
                str(reshelving_library),
                "data/reshelving/scene_4.mcap",
                "-o",
                str(tmp_path / "o.mcap"),
                "--keypoints",
                "given",
                "--cache",
                str(cache),
                "--workers",
                "2",
                "--json",
                str(js),
            ]
        )
        == 0
    )
    m = json.loads(js.read_text())
    assert [c["fitted"] for c in m["library"]["candidates"]] == [True, True, True] and m["cache_hit"] is True
    pids = {e["pid"] for e in MapCache(cache).events("fit")}
    assert len(MapCache(cache).events("fit")) == 3 and os.getpid() not in pids  # fitted by the pool's workers
    deadline = time.monotonic() + 30  # task runs reach the server as events, a moment after the flow returns
    with get_client(sync_client=True) as client:
        while True:
            runs = client.read_task_runs(
                task_run_filter=TaskRunFilter(name=TaskRunFilterName(any_=["fit library/scene_4"]))
            )
            if (
                len(runs) >= 4 and all(r.state.is_completed() and r.end_time for r in runs)
            ) or time.monotonic() > deadline:
                break
            time.sleep(0.5)
    assert len(runs) == 4 and all(r.state.is_completed() for r in runs)  # 3 for the ranking, the chosen pair's
    spans = sorted((r.start_time, r.end_time) for r in runs)[:3]
    assert spans[1][0] < spans[0][1]  # the second ranking fit's task run started before the first one ended


@pytest.mark.slow
def test_fused_replay_is_cached_and_the_output_is_the_fused_episode(reshelving_library, tmp_path):
    from ptcore import tasks
    from ptcore.episodes import read_episode
    from ptcore.pipeline import MapCache, generalize_library
    from ptcore.policy import GPPolicy
    from ptcore.sim.replay import replay

    demos = sorted(reshelving_library.glob("*.mcap"))
    cache = MapCache(tmp_path / "cache")
    cfg = {"keypoints": "given", "replay": True}
    first = generalize_library(
        demos, "data/reshelving/scene_2.mcap", tmp_path / "a.mcap", cfg, cache, select="fuse", fuse_k=3
    )
    again = generalize_library(
        demos, "data/reshelving/scene_2.mcap", tmp_path / "b.mcap", cfg, cache, select="fuse", fuse_k=3
    )
    m1, m2 = first.metrics, again.metrics
    assert m1["replay_success"] is True and m1["replay_cache_hit"] is False and m2["replay_cache_hit"] is True
    assert again.fusion.policy is None  # a cached replay fits no fused policy
    for k in ("replay_position_error", "replay_success", "replay_sim_seconds"):
        assert m2[k] == m1[k]
    assert m1["replay_position_error"] < 0.015
    # another fusion option (fewer sources) is another key: replayed, not read
    two = generalize_library(demos, "data/reshelving/scene_2.mcap", None, cfg, cache, select="fuse", fuse_k=2)
    assert two.metrics["replay_cache_hit"] is False
    # -o holds the fused labels (not the rank-1 source's episode), with the fusion in its metadata
    ep = read_episode(tmp_path / "a.mcap")
    assert m1["output"] == m1["fusion"]["output"] == str(tmp_path / "a.mcap")
    assert ep.metadata["fusion"]["sources"] == m1["fusion"]["sources"] and len(m1["fusion"]["map_keys"]) == 3
    np.testing.assert_allclose(ep.positions, first.fusion.positions, atol=1e-9)
    np.testing.assert_allclose(ep.position_std, first.fusion.position_std, atol=1e-9)
    assert (
        np.abs(
            ep.positions
            - first.pair.transported.positions[
                np.linspace(0, len(first.pair.transported.positions) - 1, len(ep.positions)).astype(int)
            ]
        ).max()
        > 1e-3
    )
    np.testing.assert_allclose(np.linalg.norm(ep.orientations, axis=1), 1.0, atol=1e-9)
    assert ep.velocity_var.shape == ep.positions.shape and np.all(ep.velocity_var > 0)
    # and it is a demonstration a user can replay as it is (the fused mean labels refitted)
    res = replay(
        GPPolicy(**tasks.policy_options("reshelving")).fit_episode(ep),
        "reshelving",
        scene_params=ep.metadata["scene_params"],
    )
    assert res.success and res.metrics["position_error"] < 0.015


def _rrd_entities(path) -> dict[str, dict]:
    """{entity (without the leading /): {column: list of values}} of a recording, chunks concatenated."""
    from rerun.chunk import RrdReader

    out: dict[str, dict] = {}
    for chunk in RrdReader(path).stream().to_chunks():
        cols = out.setdefault(chunk.entity_path.lstrip("/"), {})
        b = chunk.to_record_batch()
        for name in b.schema.names:
            if name != "time":  # durations: not needed here
                cols.setdefault(name, []).extend(b.column(name).to_pylist())
    return out


@pytest.mark.parametrize("select", ["fuse", "best"])
def test_rerun_view_shows_the_ranking_the_candidates_paths_and_the_fusion(reshelving_library, tmp_path, select):
    pytest.importorskip("rerun")
    from ptcore.pipeline import generalize_library
    from ptcore.viz.rerun_log import RerunHooks, RerunSink, pair_prefix

    path = tmp_path / "lib.rrd"
    hooks = RerunHooks(RerunSink.from_args(path=path))
    try:
        res = generalize_library(
            sorted(reshelving_library.glob("*.mcap")),
            "data/reshelving/scene_2.mcap",
            None,
            {"keypoints": "given", "replay": False},
            None,
            select=select,
            fuse_k=3,
            hooks=hooks,
        )
    finally:
        hooks.close()
    got = _rrd_entities(path)
    P = pair_prefix(res.pair.name).lstrip("/")
    cands = res.ranking.candidates
    # the scores per candidate as bars in rank order, the table with each one's reason
    bars = got[f"{P}/library/scores/score"]
    np.testing.assert_allclose(bars["BarChart:values"][-1][0]["buffer"], [c.score for c in cands], rtol=1e-6)
    np.testing.assert_allclose(bars["BarChart:abscissa"][-1][0]["buffer"], np.array([1.0, 2.0, 3.0]) - 0.32, atol=1e-6)
    for part in ("keypoint_rmse", "position_std", "displacement_std", "affine_rmse"):
        np.testing.assert_allclose(
            got[f"{P}/library/scores/{part}"]["BarChart:values"][-1][0]["buffer"],
            [getattr(c, part) for c in cands],
            rtol=1e-6,
        )
    table = got[f"{P}/library/table"]["TextDocument:text"][-1][0]
    assert all(c.name in table and c.reason in table for c in cands)
    # every candidate's transported path in the 3-D view, the selected one thickest
    radii = {}
    for c in cands:
        e = got[f"{P}/world/library/rank_{c.rank}"]
        strip = np.array(e["LineStrips3D:strips"][-1][0])
        np.testing.assert_allclose(strip, res.ranking.transports[c.index][1].positions, atol=1e-6)
        radii[c.rank] = e["LineStrips3D:radii"][-1][0]
        assert ("selected" in e["LineStrips3D:labels"][-1][0]) == (c.rank == 1)
    assert radii[1] > max(radii[2], radii[3])
    fused = f"{P}/world/library/fused/path"
    if select == "best":
        assert fused not in got and f"{P}/plots/fusion/disagreement" not in got
        return
    # the fused path, coloured by where the sources disagree; the disagreement on the time line
    f = res.fusion
    np.testing.assert_allclose(np.array(got[fused]["LineStrips3D:strips"][-1][0]), f.positions, atol=1e-6)
    series = np.array(got[f"{P}/plots/fusion/disagreement"]["Scalars:scalars"], float).ravel()
    np.testing.assert_allclose(series, np.linalg.norm(f.disagreement, axis=1), rtol=1e-6)
    assert series.max() > 5 * series.min()  # large where the demonstrations part, small where they meet
    w = sum(np.array(got[f"{P}/plots/fusion/weight/rank_{r}"]["Scalars:scalars"], float).ravel() for r in (1, 2, 3))
    np.testing.assert_allclose(w, 1.0, atol=1e-6)
    # the fused policy's own uncertainty along the path: the label std is large where the sources'
    # velocities disagree (it carries their spread), and small where they agree
    out = f.policy.predict(f.positions, f.phases)
    u = np.array(got[f"{P}/plots/fusion/policy_uncertainty"]["Scalars:scalars"], float).ravel()
    np.testing.assert_allclose(u, out.uncertainty, rtol=1e-5, atol=1e-7)
    label_std = np.array(got[f"{P}/plots/fusion/policy_label_std"]["Scalars:scalars"], float).ravel()
    v_spread = np.linalg.norm(np.stack([a["velocities"] for a in f.aligned]).std(0), axis=1)
    assert label_std.max() > 3 * label_std.min()
    assert np.corrcoef(label_std, v_spread)[0, 1] > 0.5
    assert f"{P}/world/library/fused/policy_uncertainty" in got


def test_leave_one_out_errors_put_the_typical_ending_first():
    """Four demos of one motion end at the same place relative to the keypoints, a fifth ends 0.3
    further: transported to each other's keypoints it misses their ends by 0.3 (and they miss its by
    0.3/4 on average); ordered by that error the unusual one is never chosen, though its map is as good."""
    from ptcore.library import leave_one_out_errors, rank_sources

    rng = np.random.default_rng(1)
    base = _square()
    path = np.column_stack([np.linspace(-0.8, 0.8, 30), 0.2 * np.sin(np.linspace(0, 3, 30))])
    sources = []
    for k in range(5):
        R, t = _rot(0.3 * k), rng.normal(size=2)
        end_shift = np.array([0.3, 0.0]) if k == 4 else np.zeros(2)
        p = path + np.linspace(0, 1, 30)[:, None] * end_shift
        sources.append({"keypoints": base @ R.T + t, "positions": p @ R.T + t})
    err = leave_one_out_errors(sources, map_options={"lengthscale": 1.0})
    np.testing.assert_allclose(err[4], 0.3, rtol=0.05)
    np.testing.assert_allclose(err[:4], 0.3 / 4, rtol=0.05)
    target = base @ _rot(1.3).T + [3.0, 1.0]
    # the scene's keypoints are a rigid copy: every map is gamma alone, the scores all but equal
    plain = rank_sources(sources, target, top_k=0, map_options={"lengthscale": 1.0})
    ranked = rank_sources(sources, target, top_k=0, map_options={"lengthscale": 1.0}, source_error=err)
    assert ranked.candidates[-1].index == 4 and ranked.best != 4
    assert ranked.candidates[0].library_error == pytest.approx(0.075, rel=0.05)
    assert ranked.candidates[0].reason.startswith("library error 0.07")
    assert all(c.library_error is None for c in plain.candidates)
    # errors within the tolerance fall back to the map's score
    tied = rank_sources(
        sources, target, top_k=0, map_options={"lengthscale": 1.0}, source_error=err, source_error_tolerance=1.0
    )
    assert tied.order == plain.order
    with pytest.raises(ValueError, match="source_error"):
        rank_sources(sources, target, source_error=[1.0, 2.0])
    with pytest.raises(ValueError, match="at least 2"):
        leave_one_out_errors(sources[:1])
    with pytest.raises(ValueError, match=r"sources\[1\].keypoints"):
        leave_one_out_errors([sources[0], {"keypoints": _square(5), "positions": path}])
