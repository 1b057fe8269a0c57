import numpy as np
import pytest

pytestmark = pytest.mark.reference


def test_dense_grid_keeps_the_surface(reference_dir):
    from ptcore.bench.svgp_scaling import dense_grid

    src = np.load(reference_dir / "robot" / "cleaning" / "source.npz")["source_points"]
    np.testing.assert_allclose(dense_grid(src, 20, 20), src, atol=1e-12)  # same nodes
    fine = dense_grid(src, 20, 39)  # every other node is an original one
    np.testing.assert_allclose(fine.reshape(39, 39, 3)[::2, ::2].reshape(-1, 3), src, atol=1e-12)
    with pytest.raises(ValueError, match="grid"):
        dense_grid(src[:10], 20, 5)


def test_scaling_cli_runs_small(tmp_path, reference_dir, capsys):
    from ptcore.cli import main

    rc = main(
        [
            "bench",
            "svgp-scaling",
            "--sides",
            "10,12",
            "--data",
            str(reference_dir),
            "--out",
            str(tmp_path),
            "--json",
            str(tmp_path / "s.json"),
        ]
    )
    assert rc == 0
    text = capsys.readouterr().out
    assert "| 100 |" in text and "| 144 |" in text
    assert (tmp_path / "svgp_scaling.png").is_file()
