"""The public real-robot data: quaternion order, the authors' plans reproduced by the paper presets."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from ptcore import PolicyTransport
from ptcore.bench.robot import evaluate, load_case, quat_angle_deg
from ptcore.keypoints.apriltag import PAPER_TAG_OFFSETS, paper_tag_keypoints, tag_poses_from_arrays
from ptcore.transport import PRESETS, preset


def test_robot_quaternions_are_xyzw(reference_dir):
    """A cleaning tool points down at the table: read as x, y, z, w its z axis is -z of the base
    (read w-first it would point sideways)."""
    src = np.load(reference_dir / "robot/cleaning/source.npz")
    tool_z = Rotation.from_quat(src["demo_quaternion"]).as_matrix()[:, :, 2]
    assert np.all(tool_z[:, 2] < -0.95)
    pose = np.load(reference_dir / "robot/cleaning/executed_0.npz")["pose"]
    pose = pose[np.linalg.norm(pose[:, 3:], axis=1) > 0.5]  # the recorder's leading zero rows
    assert np.all(Rotation.from_quat(pose[:, 3:]).as_matrix()[:, 2, 2] < -0.9)
    for task in ("pnp", "dressing"):
        q = np.load(reference_dir / f"robot/{task}/source_demo.npz")["demo_quaternion"]
        np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-4)


def test_paper_tag_keypoints_geometry():
    R = Rotation.from_euler("xyz", [0.3, -0.5, 1.2]).as_matrix()
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, [0.4, -0.1, 0.3]
    kp = paper_tag_keypoints({7: (T, 0.033), 2: (np.eye(4), 0.05)})
    assert kp.ids[:2] == ["2", "2/s0"] and kp.ids[13] == "7" and len(kp) == 26
    local = (kp.points[14:] - T[:3, 3]) @ R  # the 12 points of tag 7 in its own frame
    np.testing.assert_allclose(local, PAPER_TAG_OFFSETS * 0.033, atol=1e-12)
    # a square of twice the side in the tag plane, and that square one side along the normal each way
    np.testing.assert_allclose(np.abs(local[:4, :2]), 0.033, atol=1e-12)
    np.testing.assert_allclose(local[:, 2], np.repeat([0.0, 0.033, -0.033], 4), atol=1e-12)
    with pytest.raises(ValueError, match="square_factor"):
        paper_tag_keypoints({1: (np.eye(4), 0.03)}, square_factor=0)
    with pytest.raises(ValueError, match="tag 1: size"):
        paper_tag_keypoints({1: (np.eye(4), -1.0)})
    with pytest.raises(ValueError, match="quaternion_xyzw"):
        tag_poses_from_arrays([1], [[0, 0, 0]], [[0, 0, 0, 2.0]], [0.03])


def test_presets_are_copies_and_unknown_names_fail():
    p = preset("paper-reshelving")
    p["transport"]["lengthscale"] = 9.0
    assert PRESETS["paper-reshelving"]["transport"]["lengthscale"] == 0.1
    assert PolicyTransport.from_preset("paper-dressing", seed=3).options["lengthscale_bounds"] == (0.05, 0.15)
    with pytest.raises(ValueError, match="preset: unknown preset 'nope'"):
        preset("nope")


@pytest.mark.parametrize("k", range(10))
def test_paper_reshelving_reproduces_the_authors_plan(reference_dir, k):
    """Every rollout_position within 1 mm and rollout_quaternion within 0.1 deg (measured: < 1e-6 m,
    < 1e-4 deg), no fold."""
    row = evaluate(reference_dir, "reshelving", k, "paper")
    assert row["n_keypoints"] == 26
    assert row["position_max"] < 1e-3
    assert row["angle_max"] < 0.1
    assert row["det_positive"] == 1.0 and row["min_det"] > 0.05


def test_paper_gp_hyperparameters_are_scikit_learns(reference_dir):
    """scikit-learn's GaussianProcessRegressor with the authors' kernel fits reshelving target 0 with
    0.0312**2 * RBF(length_scale=0.286) (run once, by hand); the preset lands on the same optimum."""
    S, T, *_ = load_case(reference_dir, "reshelving", 0, "paper")
    r = PolicyTransport.from_preset("paper-reshelving").fit(S, T).residual_
    assert r.lengthscale_ == pytest.approx([0.2858] * 3, abs=5e-4)
    assert r.signal_var_ == pytest.approx(0.0312**2, rel=0.01)


def test_paper_dressing_is_within_two_centimetres_of_the_authors_plans(reference_dir):
    """The authors' own code lands 0.3-3.2 cm (median per target) from these plans; so does ptcore."""
    dists, medians = [], []
    for k in range(8):
        S, T, X, Q, P_ref, _ = load_case(reference_dir, "dressing", k, "paper")
        assert len(S) == 4
        out = PolicyTransport.from_preset("paper-dressing").fit(S, T).transport(X, orientations=Q)
        d = np.linalg.norm(out.positions - P_ref, axis=1)
        dists.append(d)
        medians.append(np.median(d))
        assert out.det_positive_fraction == 1.0
    assert np.median(np.concatenate(dists)) < 0.02
    assert np.median(medians) < 0.02 and max(medians) < 0.035


def test_paper_gp_matches_the_authors_kernel_on_a_known_fit():
    """The paper preset's GP is scikit-learn's C * RBF + White(fixed): the fitted lengthscale and
    signal variance of a 1-D-residual toy fit agree with scikit-learn's (run once: 0.2858, 9.73e-4
    on reshelving target 0; here a synthetic fit checked against the closed-form optimum)."""
    rng = np.random.default_rng(0)
    S = rng.uniform(-0.2, 0.2, (30, 3))
    T = S + 0.01 * np.sin(S / 0.25)
    tp = PolicyTransport.from_preset("paper-reshelving").fit(S, T)
    r = tp.residual_
    assert np.allclose(r.lengthscale_, r.lengthscale_[0]) and 0.1 <= r.lengthscale_[0] <= 0.5
    assert r.noise_var_ == pytest.approx(1e-7)
    # the optimum: the likelihood is lower a step away in each free parameter
    base = r.log_marginal_likelihood_
    for dl, ds in ((1.05, 1), (1 / 1.05, 1), (1, 1.2), (1, 1 / 1.2)):
        ls = min(max(r.lengthscale_[0] * dl, 0.1), 0.5)
        other = PolicyTransport(
            **{
                **preset("paper-reshelving")["transport"],
                "optimize": False,
                "lengthscale": ls,
                "signal_std": np.sqrt(r.signal_var_ * ds),
            }
        ).fit(S, T)
        assert other.residual_.log_marginal_likelihood_ <= base + 1e-9


def test_orientation_follows_a_synthetic_rotation_without_rotation_in_gamma(rng):
    """gamma a translation only, the target rotated by 25 deg: psi's Jacobian carries the rotation,
    and the orientation near the keypoints is R q to a fraction of a degree."""
    R = Rotation.from_euler("z", 25, degrees=True)
    S = np.stack(np.meshgrid(*[np.linspace(-0.1, 0.1, 5)] * 3), -1).reshape(-1, 3)
    T = R.apply(S) + [0.3, 0.1, 0.0]
    tp = PolicyTransport(method="gp", rotation=False).fit(S, T)
    x = rng.uniform(-0.05, 0.05, (20, 3))
    q = Rotation.random(20, random_state=2).as_quat()
    out = tp.transport(x, orientations=q)
    assert np.all(quat_angle_deg(out.orientations, (R * Rotation.from_quat(q)).as_quat()) < 0.5)
    np.testing.assert_allclose(out.positions, R.apply(x) + [0.3, 0.1, 0.0], atol=2e-4)


def test_pt_bench_robot_map_options_go_over_the_tasks_own(reference_dir, tmp_path, capsys):
    """--map-option replaces the task's option in default / auto, not in paper: dressing's real
    targets interpolate with the noise fixed at 0.1 mm and the lengthscale per axis (measured
    <= 6.2e-6 m), where the task's own options leave up to 9.3 mm (target 3: 6.7 mm)."""
    import json

    from ptcore.cli import main

    def rows(*options):
        out = tmp_path / f"robot{len(options)}.json"
        args = ["bench", "robot", "--data", str(reference_dir), "--tasks", "dressing", "--configs", "default,paper"]
        assert main([*args, *(a for o in options for a in ("-M", o)), "--json", str(out)]) == 0
        return {(r["target"], r["config"]): r for r in json.loads(out.read_text())["rows"]}

    own = rows()
    fixed = rows("isotropic=false", "min_noise_std=null", "optimize_noise=false", "noise_std=1e-4")
    assert own[(3, "default")]["keypoint_rmse"] > 5e-3
    assert max(r["keypoint_rmse"] for (_, c), r in fixed.items() if c == "default") < 1e-4
    assert all(fixed[(k, "paper")]["keypoint_rmse"] == own[(k, "paper")]["keypoint_rmse"] for k in range(8))
    assert main(["bench", "robot", "--data", str(reference_dir), "--tasks", "dressing", "-M", "lengthscale"]) != 0
    assert "--map-option 'lengthscale': expected KEY=VALUE" in capsys.readouterr().err


def test_pt_bench_robot_and_density_run(reference_dir, tmp_path, capsys):
    import json

    from ptcore.cli import main

    out = tmp_path / "robot.json"
    assert (
        main(
            [
                "bench",
                "robot",
                "--data",
                str(reference_dir),
                "--tasks",
                "reshelving",
                "--configs",
                "paper,auto",
                "--markdown",
                "--json",
                str(out),
            ]
        )
        == 0
    )
    rows = json.loads(out.read_text())["rows"]
    assert len(rows) == 20 and all(r["det_positive"] == 1.0 for r in rows)
    assert max(r["position_max"] for r in rows if r["config"] == "paper") < 1e-3
    assert all(
        r["rotation_reason"].startswith("rotation off: group ")
        and "(2 groups do not move rigidly)" in r["rotation_reason"]
        for r in rows
        if r["config"] == "auto"
    )
    assert all(r["constraint"] == "off" for r in rows if r["config"] == "paper")
    assert "| reshelving | 9 | paper | 26 |" in capsys.readouterr().out
    out = tmp_path / "density.json"
    assert (
        main(
            [
                "bench",
                "density",
                "--data",
                str(reference_dir),
                "--targets",
                "1",
                "--sides",
                "12,30",
                "--methods",
                "gp,auto",
                "--json",
                str(out),
            ]
        )
        == 0
    )
    rows = json.loads(out.read_text())["rows"]
    assert [(r["n_keypoints"], r["method"]) for r in rows] == [(144, "gp"), (144, "auto"), (900, "gp"), (900, "auto")]
    assert rows[3]["method_used"] == "svgp" and all(
        r["det_positive"] == 1.0 and r["keypoint_rmse"] < 1e-4 for r in rows
    )
    assert main(["bench", "robot", "--data", str(reference_dir), "--configs", "nope"]) == 1
    assert "--configs: unknown configuration 'nope'" in capsys.readouterr().err
