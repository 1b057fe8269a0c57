import json

import numpy as np
import pytest

pytestmark = pytest.mark.reference


@pytest.fixture(scope="module")
def demos(reference_dir):
    from ptcore.bench.frames import load_reach_target

    return load_reach_target(reference_dir / "frames2d" / "reach_target.npz")


def test_frame_keypoints_follow_the_frames(demos):
    from ptcore.bench.frames import frame_keypoints

    d = demos[0]
    kp = frame_keypoints(d["A"], d["b"], 5, 5.0)
    assert kp.shape == (10, 2)
    np.testing.assert_allclose(kp[0], d["b"][0])
    np.testing.assert_allclose(np.linalg.norm(kp[1:5] - d["b"][0], axis=1), 5.0)
    le = frame_keypoints(d["A"], d["b"], 2, 5.0)
    np.testing.assert_allclose(le[3], d["b"][1] + d["A"][1] @ [0, -5.0])
    with pytest.raises(ValueError, match="per-frame"):
        frame_keypoints(d["A"], d["b"], 4)


def test_protocol_on_two_repetitions(demos):
    from ptcore.bench.frames import evaluate

    res, seconds = evaluate(demos, ["gp", "affine", "le", "tpgmm", "dmp"], repetitions=2, m_values=(7,), seed=0)
    assert len(res["gp"]["frechet"]) == 16 and len(res["gp"]["ood_final_angle"]) == 18
    assert len(res["tpgmm_7"]["frechet"]) == 4 and len(res["tpgmm_9"]["ood_final_position"]) == 18
    med = {m: {k: float(np.median(v)) for k, v in per.items()} for m, per in res.items()}
    # the GP transport follows the frames; the affine map alone cannot bend the motion
    assert med["gp"]["frechet"] < 0.7 * med["affine"]["frechet"]
    assert med["gp"]["final_position"] < 0.5 * med["affine"]["final_position"]
    assert med["gp"]["ood_final_angle"] < 0.3  # rad; the published GPT median is 0.094
    assert med["gp"]["final_position"] == pytest.approx(3.5, abs=1.5)  # the single-demo floor ~3.55
    again, _ = evaluate(demos, ["gp"], repetitions=2, m_values=(7,), seed=0, ood=False)
    np.testing.assert_array_equal(again["gp"]["frechet"], res["gp"]["frechet"])


def test_goal_carry_ends_where_the_source_ends_in_its_goal_frame(demos):
    """The carry reference moves the source rigidly with its goal frame, so its final position error
    is the distance between the source's and the target's ends in their goal frames (the floor of
    every single-demonstration transport); the GP, which fits the goal keypoints, sits on it."""
    from ptcore.bench.frames import evaluate

    res, _ = evaluate(demos, ["carry", "gp"], repetitions=1, m_values=(7,), seed=1)
    src = int(np.random.default_rng([1, 0]).integers(0, len(demos)))
    floor = [np.linalg.norm(demos[src]["final_local"] - demos[k]["final_local"]) for k in range(len(demos)) if k != src]
    np.testing.assert_allclose(res["carry"]["final_position"], floor, atol=1e-9)
    # 0.016 units (median) from the carried end, measured over all pairs: within 0.1 units here
    assert np.max(np.abs(np.subtract(res["gp"]["final_position"], floor))) < 0.1


def test_cli_writes_the_json_contract(tmp_path, reference_dir):
    from ptcore.cli import main

    out = tmp_path / "f.json"
    rc = main(
        [
            "bench",
            "frames",
            "--repetitions",
            "1",
            "--methods",
            "gp,le,tpgmm",
            "--m",
            "7",
            "--data",
            str(reference_dir),
            "--out",
            str(tmp_path / "figs"),
            "--json",
            str(out),
        ]
    )
    assert rc == 0
    summary = json.loads(out.read_text())
    assert set(summary) == {"medians", "rank"}
    assert {"gp", "le", "tpgmm_7", "tpgmm_9"} <= set(summary["medians"])
    assert set(summary["medians"]["gp"]) == {
        "frechet",
        "area",
        "dtw",
        "final_position",
        "final_angle",
        "ood_final_position",
        "ood_final_angle",
    }
    assert summary["rank"]["frechet"]["gp"] >= 1
    assert (tmp_path / "figs" / "frames_box_in_distribution.png").stat().st_size > 10_000
    assert (tmp_path / "figs" / "frames_box_ood.png").is_file()


@pytest.mark.slow
def test_frames_gp_medians_hold_the_committed_table(demos):
    """pt bench frames' GP medians at seed 0 (20 repetitions, the paper's protocol) against the row
    committed in docs/benchmarks.md ("The GP's medians now"): a change of the map's defaults or of
    the protocol that moves any of the seven medians by more than 2 % fails here (the table prints
    3 significant digits: its rounding is <= 0.6 % of any entry)."""
    from pathlib import Path

    from ptcore.bench._report import summarize
    from ptcore.bench.frames import METRICS_IN, METRICS_OOD, evaluate

    doc = (Path(__file__).resolve().parents[1] / "docs" / "benchmarks.md").read_text()
    section = doc[doc.index("**The GP's medians now**") :]
    header = next(line for line in section.splitlines() if line.startswith("| seed |"))
    cols = [c.strip() for c in header.strip("|").split("|")][1:]
    row = next(line for line in section.splitlines() if line.startswith("| 0 |"))
    committed = dict(zip(cols, (float(c) for c in row.strip("|").split("|")[1:]), strict=False))
    assert set(cols) == set(METRICS_IN + METRICS_OOD)
    res, _ = evaluate(demos, ["gp"], repetitions=20, m_values=(5,), seed=0)
    medians = summarize(res)["medians"]["gp"]
    drift = {k: medians[k] / committed[k] - 1 for k in cols}
    assert all(abs(v) <= 0.02 for v in drift.values()), drift
