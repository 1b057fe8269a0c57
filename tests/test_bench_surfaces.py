import json

import numpy as np
import pytest

pytestmark = pytest.mark.reference


def test_surfaces_on_two_cases(reference_dir):
    from ptcore.bench.surfaces import evaluate, load_cases

    cases = load_cases(reference_dir / "surfaces2d")
    assert len(cases) == 10 and cases[0]["demo"].shape == (200, 2) and cases[0]["source"].shape == (20, 2)
    res, outputs = evaluate(cases[:2], ["gp", "lwt", "affine", "le", "kmp"], repeat=1)
    assert np.all(res["lwt"]["det_positive"] == 1.0) and np.all(res["lwt"]["keypoint_rmse"] < 1e-3)
    assert np.all(res["gp"]["keypoint_rmse"] < 0.2 * res["affine"]["keypoint_rmse"])
    assert np.all(np.isnan(res["le"]["det_positive"]))  # no Jacobian for trajectory methods
    assert np.all(res["kmp"]["keypoint_rmse"] < 0.1)
    assert outputs["gp"][0]["trajectory"].shape == (200, 2)


def test_surfaces_cli_json_and_figures(tmp_path, reference_dir):
    from ptcore.cli import main

    out = tmp_path / "s.json"
    rc = main(
        [
            "bench",
            "surfaces",
            "--cases",
            "1,9",
            "--methods",
            "gp,lwt,le,kmp",
            "--repeat",
            "1",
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
    assert set(summary["medians"]["gp"]) == {"keypoint_rmse", "seconds", "det_positive"}
    assert "det_positive" not in summary["medians"]["le"]
    assert summary["medians"]["lwt"]["det_positive"] == 1.0
    assert summary["rank"]["det_positive"]["lwt"] == 1
    for name in ("surfaces_comparison.png", "surfaces_cases.png"):
        assert (tmp_path / "figs" / name).stat().st_size > 10_000
