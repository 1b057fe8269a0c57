"""The pipeline's Rerun recording shows the simulated robot doing the task: read back with Rerun's own
reader, every robot body has poses spanning each replay, and contact-force arrows appear where the
replay's metrics report contact."""

from pathlib import Path

import numpy as np
import pytest

from ptcore import pipeline
from ptcore.sim.replay import task_model
from ptcore.viz.rerun_log import RerunHooks, RerunSink, pair_prefix

rr = pytest.importorskip("rerun")
from rerun.chunk import RrdReader  # noqa: E402

DATA = Path(__file__).resolve().parents[1] / "data"


def _times(path) -> dict[str, list[np.ndarray]]:
    """{entity: [time stamps (s) of each temporal chunk]} of a recording."""
    out: dict[str, list[np.ndarray]] = {}
    for chunk in RrdReader(path).stream().to_chunks():
        b = chunk.to_record_batch()
        if chunk.is_static or "time" not in b.schema.names:
            out.setdefault(chunk.entity_path.lstrip("/"), [])
            continue
        t = np.asarray(b.column("time").cast("int64").to_numpy(), float) / 1e9
        out.setdefault(chunk.entity_path.lstrip("/"), []).append(t)
    return out


@pytest.mark.parametrize("task,scene", [("dressing", "scene_4"), ("reshelving", "scene_0")])
def test_recording_holds_the_robot_moving_and_its_contacts(tmp_path, task, scene):
    path = tmp_path / "run.rrd"
    hooks = RerunHooks(RerunSink.from_args(path=path))
    try:
        res = pipeline.generalize(
            DATA / task / "demonstration.mcap", DATA / task / f"{scene}.mcap", None, {"replay": True}, None, hooks=hooks
        )
    finally:
        hooks.close()
    traj = res.trajectory
    end = float(traj["record_t"][-1])
    got = _times(path)
    root = f"{pair_prefix(res.name)}/world/sim".lstrip("/")
    model, _, robot = task_model(task)
    robot_bodies = [
        model.body(b).name
        for b in range(1, model.nbody)
        if model.body(b).name.startswith(robot.prefix) and model.body_weldid[b] != 0 and model.body_geomnum[b] > 0
    ]
    assert len(robot_bodies) >= 7
    for name in robot_bodies:
        entity = f"{root}/bodies/{name}"
        assert entity in got, f"{entity} is not in the recording"
        t = np.concatenate(got[entity]) if got[entity] else np.zeros(0)
        assert t.size, f"{entity}: no poses on the time line"
        assert t.min() <= 0.02 and t.max() >= end - 0.02, (
            f"{entity}: poses span {t.min():.2f}-{t.max():.2f} s of 0-{end:.2f}"
        )
    touching = np.linalg.norm(traj["forces"], axis=1) > 1e-6
    arrows = np.concatenate(got.get(f"{root}/contacts", [])) if got.get(f"{root}/contacts") else np.zeros(0)
    if touching.any():
        contact_times = traj["force_t"][touching]
        # an arrow is logged at (within one record tick of) every time the replay touched something
        near = (
            np.min(np.abs(contact_times[:, None] - arrows[None, :]), axis=1)
            if arrows.size
            else np.full(len(contact_times), np.inf)
        )
        assert np.mean(near <= 0.011) > 0.95, "contact-force arrows missing where the replay reports contact"
    if task == "dressing":
        assert res.metrics["replay_peak_contact_force"] > 1.0 and touching.any()  # scene_4 touches the arm
    assert path.stat().st_size < 4e6
