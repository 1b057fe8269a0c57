import pickle

import numpy as np
import pytest

from ptcore import metrics


def test_curve_measures_on_known_curves():
    x = np.linspace(0, 10, 11)
    a = np.column_stack([x, np.zeros_like(x)])
    b = a + [0.0, 2.0]
    assert metrics.frechet(a, b) == pytest.approx(2.0)
    assert metrics.area(a, b) == pytest.approx(20.0, rel=1e-6)  # 10 x 2 rectangle
    assert metrics.dtw(a, b) == pytest.approx(11 * 2.0)  # 11 matched pairs, 2 apart
    with pytest.raises(ValueError, match="curves"):
        metrics.frechet(a, b[:, :1])


def test_goal_frame_errors():
    R = np.array([[0.0, -1.0], [1.0, 0.0]])  # goal frame rotated by 90 degrees
    b = np.array([10.0, 5.0])
    traj = np.array([[10.0, 0.0], [10.0, 2.0], [10.0, 3.0], [10.0, 4.0], [10.0, 5.0]])  # arrives moving +y
    assert metrics.final_position_error(traj, np.zeros(2), R, b) == pytest.approx(0.0)
    assert metrics.final_position_error(traj, np.array([1.0, 0.0]), R, b) == pytest.approx(1.0)
    # +y in the world is +x in the goal frame: approach angle 0
    assert metrics.approach_angle(traj, R, lag=4) == pytest.approx(0.0)
    assert metrics.final_angle_error(traj, np.pi / 2, R) == pytest.approx(np.pi / 2)
    assert metrics.angle_difference(3.0, -3.0) == pytest.approx(2 * np.pi - 6.0)  # wrapped


def test_mann_whitney_ranking_counts_one_sided_wins():
    rng = np.random.default_rng(0)
    res = {
        "good": rng.normal(1, 0.1, 40),
        "mid": rng.normal(2, 0.1, 40),
        "mid2": rng.normal(2, 0.1, 40),
        "bad": rng.normal(3, 0.1, 40),
    }
    pts = metrics.mann_whitney_points(res)
    assert pts == {"good": 3, "mid": 1, "mid2": 1, "bad": 0}  # mid and mid2: same distribution, no win
    rank = metrics.mann_whitney_rank(res)
    assert rank["good"] == 1 and rank["bad"] == max(rank.values())
    assert metrics.rank_from_points({"a": 2, "b": 2, "c": 0}) == {"a": 1, "b": 1, "c": 2}
    assert metrics.mann_whitney_rank(res, lower_is_better=False)["bad"] == 1
    # NaNs are dropped, and identical constants give no points
    assert metrics.mann_whitney_points({"a": [1.0, np.nan, 1.0], "b": [1.0, 1.0]}) == {"a": 0, "b": 0}


def test_published_loader_refuses_anything_but_numpy(tmp_path):
    import io
    import zipfile

    from ptcore.bench.frames import _read_npz_safely

    class Evil:
        def __reduce__(self):
            return (print, ("pwned",))

    arr = np.empty(1, dtype=object)
    arr[0] = Evil()
    buf = io.BytesIO()
    np.lib.format.write_array(buf, arr, allow_pickle=True)
    with zipfile.ZipFile(tmp_path / "evil.npz", "w") as z:
        z.writestr("results_df.npy", buf.getvalue())
    with pytest.raises(pickle.UnpicklingError, match="refusing"):
        _read_npz_safely(tmp_path / "evil.npz")


@pytest.mark.reference
def test_published_results_give_the_papers_medians_and_ranking(reference_dir):
    from ptcore.bench._report import summarize
    from ptcore.bench.frames import load_published

    pub = load_published(reference_dir / "frames2d" / "published_results")
    assert {"gp", "le", "dmp", "tpgmm_5", "tpgmm_7", "hmm_6", "tpgmm_9", "hmm_9"} <= set(pub)
    assert len(pub["tpgmm_5"]["frechet"]) == 80 and len(pub["gp"]["ood_final_angle"]) == 180
    s = summarize(pub)
    gp = s["medians"]["gp"]
    # the quoted medians of the paper's GPT
    for key, value in {
        "frechet": 9.55,
        "area": 396,
        "dtw": 405,
        "final_position": 3.48,
        "final_angle": 0.125,
        "ood_final_position": 3.32,
        "ood_final_angle": 0.094,
    }.items():
        assert gp[key] == pytest.approx(value, rel=0.01), key
    # and the paper's claims: GPT first on Frechet, final position, final angle and both o.o.d. metrics
    for metric in ("frechet", "final_position", "final_angle", "ood_final_position", "ood_final_angle"):
        assert s["rank"][metric]["gp"] == 1, metric
