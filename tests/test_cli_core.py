"""The pt entry point, pt demo and the core benchmark's helpers."""

import numpy as np
import pytest

from ptcore.cli import main
from ptcore.curves import resample_by_arc_length


def test_pt_demo_writes_a_picture(tmp_path, capsys):
    assert main(["demo", "--example", "2d", "--out", str(tmp_path)]) == 0
    png = tmp_path / "transport_2d.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert png.stat().st_size > 20_000
    assert "det J > 0 on 100.0%" in capsys.readouterr().out


def test_cli_reports_bad_input_in_one_line(capsys):
    assert main(["demo", "--method", "nope"]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("pt demo: error: method: unknown transport method 'nope'")
    assert "\n" not in err


def test_resample_by_arc_length():
    pts = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 0.0], [1.0, 3.0]])  # length 4, one repeated point
    out = resample_by_arc_length(pts, 5)
    np.testing.assert_allclose(out, [[0, 0], [1, 0], [1, 1], [1, 2], [1, 3]], atol=1e-12)
    ring = resample_by_arc_length(np.array([[0.0, 0], [1, 0], [1, 1], [0, 1]]), 4, closed=True)
    np.testing.assert_allclose(ring, [[0, 0], [1, 0], [1, 1], [0, 1]], atol=1e-12)
    with pytest.raises(ValueError, match="points"):
        resample_by_arc_length(np.zeros((1, 2)), 3)


def test_bench_core_runs_on_reference_data(reference_dir, tmp_path, capsys):
    import json

    out = tmp_path / "core.json"
    assert main(["bench", "core", "--data", str(reference_dir), "--repeat", "1", "--json", str(out)]) == 0
    res = json.loads(out.read_text())
    cleaning = [c for c in res["cases"] if c["group"] == "cleaning"]
    assert len(cleaning) == 3 and all(c["n_keypoints"] == 400 and c["keypoint_rmse"] < 1e-3 for c in cleaning)
    # the authors' SVGP plan: 3.4-5.9 deg (median) from ours on the three targets
    assert all(2.0 < c["median_angle_to_rollout_deg"] < 7.0 for c in cleaning)
    assert len([c for c in res["cases"] if c["group"] == "surfaces2d"]) == 10
    assert "machine:" in capsys.readouterr().out


def test_atomic_output_gives_ordinary_permissions_and_leaves_nothing_on_error(tmp_path):
    import os

    from ptcore.io import atomic_output, atomic_write_text

    out = atomic_write_text(tmp_path / "a.txt", "x")
    mask = os.umask(0)
    os.umask(mask)
    assert (out.stat().st_mode & 0o777) == (0o666 & ~mask)
    with pytest.raises(FileExistsError):
        atomic_write_text(out, "y", overwrite=False)
    with pytest.raises(RuntimeError):
        with atomic_output(tmp_path / "b.txt") as tmp:
            tmp.write_text("partial")
            raise RuntimeError("boom")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.txt"]
    assert out.read_text() == "x"
