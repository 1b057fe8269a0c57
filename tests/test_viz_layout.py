"""What a person sees first in a recording: views that frame the robot and the lattice, one unit per
plot axis, batch recordings that stay small (one recording per pair, one blueprint per group)."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from ptcore.sim.replay import task_model
from ptcore.viz import mujoco_scene as ms
from ptcore.viz import rerun_log as rl

rr = pytest.importorskip("rerun")
import rerun.blueprint as rrb  # noqa: E402


def _views(container) -> dict:
    out = {}

    def walk(c):
        for x in getattr(c, "contents", None) or []:
            if isinstance(x, rrb.View):
                out[x.name] = x
            else:
                walk(x)

    walk(container)
    return out


def test_scene_bounds_hold_every_geom_of_the_robot_over_the_replay():
    model, data, _ = task_model("reshelving")
    q0 = np.array(data.qpos)
    Q = np.repeat(q0[None], 5, axis=0)
    Q[:, 0] += np.linspace(0.0, 1.2, 5)  # the first joint turns: the arm sweeps
    lo, hi = ms.scene_bounds(model, Q)
    d = mujoco.MjData(model)
    planes = model.geom_type == int(mujoco.mjtGeom.mjGEOM_PLANE)
    for q in Q:
        d.qpos[:] = q
        mujoco.mj_kinematics(model, d)
        centres = d.geom_xpos[~planes & (model.geom_rgba[:, 3] > 0)]
        assert np.all(centres >= lo - 1e-9) and np.all(centres <= hi + 1e-9)
    assert hi[2] - lo[2] > 0.5  # the arm stands up from its base: the box is not the keypoints' few cm


def test_framing_eye_sees_the_whole_box():
    lo, hi = np.array([-0.2, -0.4, 0.0]), np.array([0.8, 0.4, 1.0])
    eye = ms.framing_eye(lo, hi, margin=1.0)
    pos = np.asarray(eye.position.as_arrow_array().to_pylist()[0])
    target = np.asarray(eye.look_target.as_arrow_array().to_pylist()[0])
    np.testing.assert_allclose(target, 0.5 * (lo + hi), atol=1e-6)
    radius = 0.5 * np.linalg.norm(hi - lo)
    # the bounding sphere fills the vertical field of view (55 degrees), not more
    assert np.linalg.norm(pos - target) == pytest.approx(radius / np.sin(np.deg2rad(27.5)), rel=1e-5)


def test_transport_plots_have_one_unit_per_axis():
    has = {
        "source_camera": True,
        "target_camera": True,
        "far_labels": True,
        "replay": True,
        "transport_box": [0, 0, 0, 1, 1, 1],
    }
    views = _views(rl.pair_blueprint("reshelving/scene_0", has))
    P = "pairs/reshelving/scene_0/plots/std"
    assert views["position std (m)"].contents == [f"+ {P}/position"]
    assert views["velocity std (m/s)"].contents == [f"+ {P}/velocity"]
    assert views["far from keypoints"].contents == [f"+ {P}/far_from_keypoints"]  # the 0/1 flag alone
    assert all(len(n) <= 20 for n in views)  # titles that fit a narrow panel
    # without far labels there is no flag panel
    assert "far from keypoints" not in _views(rl.pair_blueprint("a/b", {"transport_box": [0, 0, 0, 1, 1, 1]}))


def test_peaks_keep_a_spike_that_thinning_would_drop():
    t = np.arange(1000) / 1000.0
    f = np.zeros(1000)
    f[503] = 40.0  # a 1 ms contact spike
    keep = rl._peaks(t, f, 20.0)
    assert len(keep) == 21 and keep[-1] == 999  # one sample per 50 ms bin, plus the last
    assert 503 in keep
    np.testing.assert_array_equal(rl._peaks(t, f, None), np.arange(1000))


def test_moved_rows_skip_a_resting_body_and_keep_the_motion():
    n = 100
    P = np.zeros((n, 3))
    P[50:, 0] = np.linspace(0.0, 0.1, 50)  # rests, then moves 10 cm
    Q = np.tile([0.0, 0.0, 0.0, 1.0], (n, 1))
    rows = ms._moved_rows(P, Q, 1e-3)
    assert rows[0] == 0 and rows[-1] == n - 1
    assert np.sum(rows < 50) == 1  # the rest costs one row
    kept = P[rows]
    assert np.max(np.abs(np.diff(kept[:, 0]))) < 3e-3  # while moving, no gap beyond ~1 mm steps


def test_compact_texture_is_lossless():
    cells = (np.random.default_rng(0).random((10, 10)) > 0.5).astype(np.uint8) * 255
    big = np.repeat(np.repeat(np.dstack([cells] * 3), 16, axis=0), 16, axis=1)  # a 160 px tag
    small = ms._compact_texture(big)
    assert small.shape == (40, 40, 3)  # 4 px per cell: at least 32 px a side
    np.testing.assert_array_equal(np.repeat(np.repeat(small, 4, axis=0), 4, axis=1), big)
    noise = np.random.default_rng(1).integers(0, 255, (64, 64, 3), dtype=np.uint8)
    assert ms._compact_texture(noise) is noise


def test_batch_groups_share_one_blueprint_and_frame_every_pair():
    rows = [
        {"pair": "reshelving/scene_0", "status": "ok", "rerun_has": {"replay": True, "scene_box": [0, 0, 0, 1, 1, 1]}},
        {
            "pair": "reshelving/scene_1",
            "status": "ok",
            "rerun_has": {"far_labels": True, "scene_box": [-1, 0, 0, 1, 2, 1]},
        },
        {"pair": "cleaning/scene_0", "status": "failed"},
    ]
    groups = rl.group_has(rows)
    assert set(groups) == {"reshelving"}
    g = groups["reshelving"]
    assert g["replay"] and g["far_labels"] and g["scene_box"] == [-1, 0, 0, 1, 2, 1]
    assert (
        rl.pair_application_id("reshelving/scene_0")
        == rl.pair_application_id("reshelving/scene_1")
        == "policy-transport-reshelving"
    )


def test_batch_recording_has_each_pair_alone_beside_the_merged_file(tmp_path):
    """A file sink's batch: ``run.rrd`` holds the index and every pair; ``run/index.rrd`` the index
    alone, naming each pair's own file; ``run/<demo label>/<scene>.rrd`` one pair with its group's
    blueprint. Each file passes ``rerun rrd verify`` and is read back with RrdReader."""
    import subprocess

    from rerun.chunk import RrdReader

    from ptcore.viz.batch_index import finish_batch, pair_file, split_dir

    sink = rl.RerunSink.from_args(path=tmp_path / "out" / "run.rrd", recording_id="run-1")
    parts = tmp_path / "out" / ".rerun-parts"
    names = ["reshelving/scene_0", "reshelving/scene_1"]
    for k, name in enumerate(names):
        rec = rr.RecordingStream(rl.pair_application_id(name), recording_id=rl.pair_recording_id("run-1", name))
        parts.mkdir(parents=True, exist_ok=True)
        rec.save(str(parts / f"{k:04d}.rrd"))
        rec.log(f"{rl.pair_prefix('reshelving')}/metrics", rr.TextDocument(f"## {name}"), static=True)
        rec.flush()
        rec.disconnect()
    rows = [{"pair": n, "status": "ok", "rerun_has": {"replay": True}} for n in names]
    merged = finish_batch(sink, rows, ["pair", "status"], parts)
    assert merged == tmp_path / "out" / "run.rrd"
    index = split_dir(merged) / "index.rrd"
    for path in (merged, index, *(pair_file(merged, n) for n in names)):
        assert path.is_file(), path
        assert subprocess.run([*rl.rerun_executable(), "rrd", "verify", str(path)], capture_output=True).returncode == 0

    def recording_ids(path):
        return sorted(s.recording_id for s in RrdReader(path).recordings())

    pair_ids = sorted(rl.pair_recording_id("run-1", n) for n in names)
    assert set(pair_ids) < set(recording_ids(merged))
    assert recording_ids(pair_file(merged, names[1])) == [rl.pair_recording_id("run-1", names[1])]
    assert pair_file(merged, names[1]) == tmp_path / "out" / "run" / "reshelving" / "scene_1.rrd"
    text = "".join(
        str(v)
        for chunk in RrdReader(index).stream().to_chunks()
        if chunk.entity_path.endswith("run/summary")
        for v in chunk.to_record_batch().column("TextDocument:text").to_pylist()
    )
    assert all(str(pair_file(merged, n)) in text for n in names)
    # the pair's own file carries its group's blueprint (a blueprint store of the pair's application)
    stats = subprocess.run(
        [*rl.rerun_executable(), "rrd", "stats", str(pair_file(merged, names[0]))], capture_output=True, text=True
    ).stdout
    assert "/viewport" in stats and "/pairs/reshelving/metrics" in stats
