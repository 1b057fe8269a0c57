"""rotation="auto": gamma's rotation only where the keypoints determine it; far-label flags."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from ptcore import PolicyTransport
from ptcore.affine import choose_rotation


def test_few_groups_or_collinear_keypoints_leave_the_rotation_out(rng):
    R = Rotation.from_euler("z", 30, degrees=True)
    S = rng.uniform(-0.1, 0.1, (36, 3))
    groups = np.repeat(["10", "11", "12", "13"], 9)
    # four groups of a single point each: none determines its own rotation
    used, reason = choose_rotation(S[::9], R.apply(S[::9]), groups[::9])
    assert not used and reason.startswith("rotation off: 4 keypoint group(s) < 5")
    line = np.c_[np.linspace(0, 1, 12), 0.01 * rng.standard_normal((12, 2))]
    used, reason = choose_rotation(line, R.apply(line))
    assert not used and "nearly collinear" in reason


def test_groups_that_observe_their_own_rotation_keep_it_when_they_move_rigidly(rng):
    """Two tags (centre + cube corners each) 0.5 m apart: one rigid motion of both -> on, whatever
    the number of groups; the box turned by 30 deg on a shelf that stays -> off (the global
    rotation is neither's)."""
    cube = np.array([[0, 0, 0]] + [[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]) * 0.025
    box, shelf = cube + [0.0, 0.0, 0.0], cube + [0.5, 0.0, 0.1]
    S = np.vstack([box, shelf])
    groups = ["0"] * 9 + ["3"] * 9
    R = Rotation.from_euler("xyz", [5, -10, 30], degrees=True)
    used, reason = choose_rotation(S, R.apply(S) + [0.2, 0.1, 0.0], groups)
    assert used and reason.startswith("rotation on: every group's own rotation within 0.0 deg of the global 32.4 deg")
    turned = Rotation.from_euler("z", 30, degrees=True)
    T = np.vstack([turned.apply(box - box[0]) + box[0] + [0.1, 0.2, 0.0], shelf])
    used, reason = choose_rotation(S, T, groups)
    assert not used and reason.startswith("rotation off: group ") and "(2 groups do not move rigidly)" in reason
    angle = float(reason.split("rotation is ")[1].split(" deg")[0])
    assert angle > 10  # the box turned 30 deg about its own centre and moved; the global rotation is neither
    # the same keypoints without groups: each point its own group, the earlier rules
    assert choose_rotation(S, T)[1].startswith("rotation off: keypoints nearly collinear")


def test_groups_that_turned_separately_but_the_same_way_keep_the_rotation():
    """Each tag's 9 keypoints (centre + cube corners) observe its orientation: the box turned 90 deg
    and the shelf 35 deg about z (the sample reshelving scene_4) -> the global rotation brings both
    nearer their own orientation than none -> on; the box turned 30 deg on a shelf turned 3 deg the
    other way -> the global rotation takes the shelf away from its own -> off."""
    cube = np.array([[0, 0, 0]] + [[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]) * 0.025
    box, shelf = cube + [0.0, 0.0, 0.0], cube + [0.5, 0.0, 0.1]
    S = np.vstack([box, shelf])
    groups = ["0"] * 9 + ["3"] * 9

    def turned(deg_box, deg_shelf):
        rb, rs = (Rotation.from_euler("z", a, degrees=True) for a in (deg_box, deg_shelf))
        return np.vstack(
            [rb.apply(box - box[0]) + box[0] + [0.1, 0.0, 0.0], rs.apply(shelf - shelf[0]) + shelf[0] + [0.0, 0.1, 0.0]]
        )

    used, reason = choose_rotation(S, turned(90, 35), groups)
    assert used and reason.startswith("rotation on: the global ") and "(group 3; 2 groups turned separately" in reason
    nearer = float(reason.split("at least ")[1].split(" deg")[0])
    assert nearer >= 5.0
    used, reason = choose_rotation(S, turned(30, -3), groups)
    assert not used and "(2 groups do not move rigidly); it would bring group 3 -" in reason


def test_a_rotation_the_keypoints_determine_is_kept(rng):
    R = Rotation.from_euler("xyz", [10, -20, 35], degrees=True)
    S = rng.uniform(-0.2, 0.2, (30, 3))
    tp = PolicyTransport(method="affine", rotation="auto").fit(S, R.apply(S) + [0.5, 0, 0])
    assert tp.rotation_used_ and tp.rotation_reason_.startswith("rotation on: leave-one-group-out RMSE")
    np.testing.assert_allclose(tp.affine_.rotation_, R.as_matrix(), atol=1e-9)
    # a target that is only translated and deformed: the rotation does not pay
    T = S + [0.5, 0, 0] + 0.01 * np.sin(9 * S)
    tp = PolicyTransport(method="affine", rotation="auto").fit(S, T)
    assert not tp.rotation_used_ and tp.rotation_reason_.startswith("rotation off: leave-one-group-out")


def test_rotation_choice_is_saved(tmp_path, rng):
    S = rng.uniform(-0.2, 0.2, (12, 3))
    tp = PolicyTransport(method="affine", rotation="auto").fit(S, S + 0.1, groups=np.repeat([1, 2, 3], 4))
    back = PolicyTransport.load(tp.save(tmp_path / "m"))
    assert tp.rotation_reason_.startswith("rotation on: every group's own rotation within 0.0 deg")
    assert back.rotation == "auto" and back.rotation_used_ is True and back.rotation_reason_ == tp.rotation_reason_
    with pytest.raises(ValueError, match="rotation: expected True, False or 'auto'"):
        PolicyTransport(rotation="yes")
    with pytest.raises(ValueError, match="groups: 3 labels for 12 keypoints"):
        PolicyTransport(rotation="auto").fit(S, S, groups=[1, 2, 3])


def test_far_labels_are_flagged_with_the_shift_of_the_rotation(rng):
    R = Rotation.from_euler("z", 10, degrees=True)
    S = rng.uniform(-0.1, 0.1, (20, 3))
    tp = PolicyTransport(method="affine").fit(S, R.apply(S))
    x = np.array([[0.0, 0.0, 0.0], [0.7, 0.0, 0.0]]) + S.mean(axis=0)
    out = tp.transport(x)
    assert out.far_from_keypoints.tolist() == [False, True] and out.n_far == 1
    # a 10-degree rotation moves a label 0.7 m from the keypoints' centre by 2 * 0.7 * sin(5 deg)
    assert out.affine_shift[1] == pytest.approx(2 * 0.7 * np.sin(np.radians(5)), rel=1e-9)
    assert out.affine_shift[0] == pytest.approx(0.0, abs=1e-12)
    assert out.keypoint_distance[1] == pytest.approx(np.min(np.linalg.norm(S - x[1], axis=1)))


def test_dressing_default_keypoints_grouped_by_tag_keep_the_approach_on_the_plan(reference_dir):
    """With the rotation the start of the approach (0.7 m from the arm) lands 22-50 cm from the
    authors' plan on targets 4-7; with rotation="auto" and the tags as groups it is off, within 17 cm."""
    from ptcore.bench.robot import evaluate

    for k in (4, 5, 6, 7):
        row = evaluate(reference_dir, "dressing", k, "auto")
        assert not row["rotation_used"] and row["det_positive"] == 1.0
        assert row["position_max"] < 0.17
        assert row["n_far"] > 0 and row["max_far_shift"] == 0.0


def test_keypoint_groups_put_segment_points_with_their_tag():
    from ptcore.keypoints.apriltag import keypoint_groups

    assert keypoint_groups(["0", "0/c3", "1/s11", "0-1/p2", "12-13/p1"]) == ["0", "0", "1", "0", "12"]


def test_bench_robot_default_follows_the_tasks_rotation_rule_unless_forced():
    from ptcore import tasks
    from ptcore.bench.robot import rotation_for

    for task in ("cleaning", "dressing", "reshelving"):
        assert rotation_for(task, "default") == tasks.get_task(task).map.rotation  # the pipeline's rule
        assert rotation_for(task, "default", "true") is True and rotation_for(task, "default", "false") is False
        assert rotation_for(task, "auto", "true") == "auto"  # the "auto" configuration stays what it names
    assert rotation_for("reshelving", "default") == "auto" and rotation_for("cleaning", "default") is True
