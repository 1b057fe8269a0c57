"""The MuJoCo scene of a replay in a Rerun recording (ptcore.viz.mujoco_scene), read back with
Rerun's own reader (rerun.chunk.RrdReader)."""

import mujoco
import numpy as np
import pytest

from ptcore.policy import GPPolicy
from ptcore.sim.replay import replay, task_model
from ptcore.sim.scripted import cleaning_demo
from ptcore.viz import mujoco_scene as ms

rr = pytest.importorskip("rerun")
from rerun.chunk import RrdReader  # noqa: E402

ROOT = "pairs/demo/scene_0/world/sim"


def _write(path, log):
    rec = rr.RecordingStream("test-viz-mujoco", recording_id="test")
    rec.save(str(path))
    out = log(rec)
    rec.flush()
    rec.disconnect()
    return out


def _read(path) -> dict:
    """{entity path: [(static, {column name: python list}, time seconds or None)]}."""
    out = {}
    for chunk in RrdReader(path).stream().to_chunks():
        b = chunk.to_record_batch()
        cols = {n: b.column(n).to_pylist() for n in b.schema.names if ":" in n}
        t = None
        if "time" in b.schema.names:  # duration[ns]
            t = np.asarray(b.column("time").cast("int64").to_numpy(), float) / 1e9
        out.setdefault(chunk.entity_path.lstrip("/"), []).append((chunk.is_static, cols, t))
    return out


def _temporal(got, path):
    (row,) = [r for r in got[path] if not r[0]]
    return row


def _shown_geoms(model):
    return [g for g in range(model.ngeom) if model.geom_group[g] in (0, 1, 2) and model.geom_rgba[g][3] > 0]


@pytest.mark.parametrize("task", ["reshelving", "dressing", "cleaning"])
def test_every_geom_is_logged_once_under_its_body(tmp_path, task):
    model, data, _ = task_model(task)
    mujoco.mj_kinematics(model, data)
    used = _write(tmp_path / "g.rrd", lambda rec: ms.log_scene_geometry(rec, model, ROOT))
    got = _read(tmp_path / "g.rrd")
    counted = 0
    for path in used.values():
        for kind, arch in (
            ("boxes", "Boxes3D"),
            ("capsules", "Capsules3D"),
            ("cylinders", "Cylinders3D"),
            ("spheres", "Ellipsoids3D"),
        ):
            for static, cols, _ in got.get(f"{path}/geoms/{kind}", []):
                assert static
                counted += len(cols[f"{arch}:labels"][0])
    meshes = [e for e, rows in got.items() if any("Mesh3D:vertex_positions" in c for _, c, _ in rows)]
    counted += len(meshes)
    assert counted == len(_shown_geoms(model))
    # every body with geoms has its entity; bodies fixed to the world have their static pose
    assert set(used) == {int(model.geom_bodyid[g]) for g in _shown_geoms(model)}
    for b, path in used.items():
        if model.body_weldid[b] == 0:
            ((static, cols, _),) = got[path]
            assert static
            np.testing.assert_allclose(cols["Transform3D:translation"][0][0], data.xpos[b], atol=1e-6)


def test_capsules_and_boxes_sit_where_mujoco_puts_them(tmp_path):
    model, data, _ = task_model("reshelving")
    mujoco.mj_kinematics(model, data)
    _write(tmp_path / "g.rrd", lambda rec: ms.log_scene_geometry(rec, model, ROOT))
    got = _read(tmp_path / "g.rrd")
    link = model.body("panda/link3").id
    ((_, cols, _),) = got[f"{ROOT}/bodies/panda/link3/geoms/capsules"]
    starts = np.array(cols["Capsules3D:translations"][0])
    quats = np.array(cols["Capsules3D:quaternions"][0])  # xyzw
    lengths = np.array(cols["Capsules3D:lengths"][0])
    geoms = [g for g in range(model.ngeom) if model.geom_bodyid[g] == link]
    assert len(starts) == len(geoms) == 2
    for k, g in enumerate(geoms):
        R = np.empty(9)
        mujoco.mju_quat2Mat(R, np.r_[quats[k, 3], quats[k, :3]])
        end = starts[k] + R.reshape(3, 3) @ np.array([0, 0, lengths[k]])
        # the capsule's segment in the body frame, from MuJoCo's world geom pose
        axis = data.geom_xmat[g].reshape(3, 3)[:, 2] * model.geom_size[g][1]
        Rb = data.xmat[link].reshape(3, 3)
        ends = [Rb.T @ (data.geom_xpos[g] + s * axis - data.xpos[link]) for s in (-1, 1)]
        np.testing.assert_allclose(starts[k], ends[0], atol=1e-6)
        np.testing.assert_allclose(end, ends[1], atol=1e-6)
    ((_, cols, _),) = got[f"{ROOT}/bodies/box/geoms/boxes"]
    np.testing.assert_allclose(cols["Boxes3D:half_sizes"][0][0], model.geom("box_geom").size, atol=1e-7)


@pytest.fixture(scope="module")
def cleaning_replay():
    # the replay's own records (at the policy rate: one sample per tick)
    policy = GPPolicy().fit(**cleaning_demo())
    model, data, robot = task_model("cleaning")
    result = replay(policy, "cleaning", duration=2.0, settle=0.1, model_data=(model, data, robot))
    R = {
        k: getattr(result, k)
        for k in ("record_t", "qpos", "qvel", "force_t", "forces", "contact_t", "contact_pos", "contact_force")
    }
    R["attractor"], R["stiffness"] = result.attractors, result.stiffness
    return result, model, R


def _log_replay(rec, model, R, **kw):
    ms.log_scene_geometry(rec, model, ROOT)
    return ms.log_replay_states(
        rec,
        model,
        R["record_t"],
        R["qpos"],
        ROOT,
        contacts=(R["contact_t"], R["contact_pos"], R["contact_force"]),
        attractor=R["attractor"],
        stiffness=R["stiffness"],
        **kw,
    )


def test_replay_bodies_move_over_the_whole_replay_with_contact_arrows(tmp_path, cleaning_replay):
    result, model, R = cleaning_replay
    info = _write(tmp_path / "r.rrd", lambda rec: _log_replay(rec, model, R))
    got = _read(tmp_path / "r.rrd")
    t = R["record_t"]
    assert info["rate"] == 100.0 and info["ticks"] == len(t) == 200
    data = mujoco.MjData(model)
    robot_bodies = [
        b for b in range(model.nbody) if model.body(b).name.startswith("panda/") and model.body_geomnum[b] > 0
    ]
    assert len(robot_bodies) == 10
    for b in robot_bodies:
        path = ms.body_entity(ROOT, model.body(b).name)
        rows = [r for r in got[path] if "Transform3D:translation" in r[1]]
        assert len(rows) == 1, path
        static, cols, tt = rows[0]
        if model.body_weldid[b] == 0:  # the base: one static pose spans every time
            assert static
            continue
        assert not static
        np.testing.assert_allclose(tt, t, atol=1e-9)  # every tick from the first to the last
        k = 137
        data.qpos[:] = R["qpos"][k]
        mujoco.mj_kinematics(model, data)
        np.testing.assert_allclose(cols["Transform3D:translation"][k][0], data.xpos[b], atol=1e-6)
        q = np.array(cols["Transform3D:quaternion"][k][0])
        assert abs(abs(q @ np.r_[data.xquat[b][1:], data.xquat[b][:1]]) - 1) < 1e-6

    # contact arrows: on exactly the ticks where the pad touched the surface (the metrics' contact steps)
    (_, cols, tt) = _temporal(got, f"{ROOT}/contacts")
    counts = np.array([len(v) for v in cols["Arrows3D:vectors"]])
    np.testing.assert_allclose(tt, t, atol=1e-9)
    assert result.metrics["contact_fraction"] > 0.3
    assert np.mean(counts > 0) == pytest.approx(result.metrics["contact_fraction"], abs=0.011)
    touching = np.linalg.norm(R["forces"], axis=1) > 0
    np.testing.assert_array_equal(counts > 0, touching)
    # each tick's arrows sum to the recorded total force on the robot (arrow = force * FORCE_SCALE)
    for k in np.flatnonzero(touching)[::20]:
        total = np.sum(cols["Arrows3D:vectors"][k], axis=0) / ms.FORCE_SCALE
        np.testing.assert_allclose(total, R["forces"][k], rtol=1e-4, atol=1e-3)
    origins = np.concatenate([np.reshape(v, (-1, 3)) for v in cols["Arrows3D:origins"]])
    np.testing.assert_allclose(origins, R["contact_pos"], atol=1e-6)
    ((static, cols, _),) = [r for r in got[f"{ROOT}/contacts"] if r[0]]
    assert cols["Arrows3D:radii"] == [[pytest.approx(0.003)]]
    assert info["contacts"] == len(R["contact_t"])
    # the attractor and the stiffness ellipsoid move with the replay
    ((_, cols, tt),) = got[f"{ROOT}/attractor"]
    np.testing.assert_allclose(np.concatenate(cols["Points3D:positions"]), R["attractor"], atol=1e-6)
    ((_, cols, tt),) = got[f"{ROOT}/stiffness"]
    assert len(tt) == len(t)
    half = np.concatenate(cols["Ellipsoids3D:half_sizes"])
    assert half.max() == pytest.approx(ms.STIFFNESS_SIZE, rel=1e-5)


def test_rate_subsamples_the_ticks_and_keeps_the_last(tmp_path, cleaning_replay):
    _, model, R = cleaning_replay
    info = _write(tmp_path / "r.rrd", lambda rec: _log_replay(rec, model, R, rate=25.0))
    got = _read(tmp_path / "r.rrd")
    ((_, _, tt),) = [r for r in got[ms.body_entity(ROOT, "panda/link7")] if not r[0]]
    assert info["ticks"] == len(tt) == 51  # 0, 0.04, ..., 1.96 and the last sample 1.99
    np.testing.assert_allclose(np.diff(tt[:-1]), 0.04, atol=1e-9)
    assert tt[-1] == pytest.approx(R["record_t"][-1])
    (_, cols, tc) = _temporal(got, f"{ROOT}/contacts")
    np.testing.assert_allclose(tc, tt)
    # each kept tick shows the contacts of its own sample only
    k = int(np.flatnonzero([len(v) for v in cols["Arrows3D:vectors"]])[0])
    assert len(cols["Arrows3D:vectors"][k]) == np.sum(np.isclose(R["contact_t"], tt[k]))


def test_bad_replay_arrays_name_the_argument(tmp_path, cleaning_replay):
    _, model, R = cleaning_replay
    rec = rr.RecordingStream("test-viz-mujoco", recording_id="bad")
    rec.save(str(tmp_path / "bad.rrd"))
    with pytest.raises(ValueError, match="qpos"):
        ms.log_replay_states(rec, model, R["record_t"], R["qpos"][:, :3], ROOT)
    t = R["record_t"].copy()
    t[5] = np.nan
    with pytest.raises(ValueError, match="record_t"):
        ms.log_replay_states(rec, model, t, R["qpos"], ROOT)
    with pytest.raises(ValueError, match="record_t"):
        ms.log_replay_states(rec, model, R["record_t"][::-1], R["qpos"], ROOT)
    with pytest.raises(ValueError, match="contact_force"):
        ms.log_replay_states(
            rec,
            model,
            R["record_t"],
            R["qpos"],
            ROOT,
            contacts=(R["contact_t"], R["contact_pos"], R["contact_force"][:-1]),
        )
    with pytest.raises(ValueError, match="rate"):
        ms.log_replay_states(rec, model, R["record_t"], R["qpos"], ROOT, rate=0)
    rec.disconnect()


def test_replay_blueprint_shows_the_scene_and_the_plots(tmp_path):
    import rerun.blueprint as rrb

    tab = ms.replay_blueprint("demo/scene_0", has={"sim_camera": True})
    views = {}

    def walk(c):
        for x in getattr(c, "contents", []):
            if isinstance(x, rrb.View):
                views[x.name] = x
            else:
                walk(x)

    walk(tab)
    assert set(views) == {"replay", "contact force (N)", "policy uncertainty", "simulated camera"}
    v3 = views["replay"]
    assert str(v3.origin) == "pairs/demo/scene_0/world"
    assert f"+ {ROOT}/**" in v3.contents and "+ pairs/demo/scene_0/world/transported/uncertainty" in v3.contents
    assert str(views["contact force (N)"].origin) == "pairs/demo/scene_0/replay/force"
    # it is a valid blueprint the viewer can be given
    rec = rr.RecordingStream("test-viz-mujoco", recording_id="bp")
    rec.save(str(tmp_path / "bp.rrd"), default_blueprint=rrb.Blueprint(rrb.Tabs(tab)))
    rec.disconnect()
    assert RrdReader(tmp_path / "bp.rrd").blueprints()


def test_height_field_mesh_lies_on_the_surface_mujoco_collides_with(tmp_path):
    surface = {"slope_deg": [6.0, -4.0], "curvature": 0.02, "yaw_deg": 20.0, "height": 0.08}
    model, data, _ = task_model("cleaning", {"surface": surface})
    mujoco.mj_kinematics(model, data)
    used = _write(tmp_path / "h.rrd", lambda rec: ms.log_scene_geometry(rec, model, ROOT))
    got = _read(tmp_path / "h.rrd")
    g = model.geom("surface").id
    ((static, cols, _),) = got[f"{used[int(model.geom_bodyid[g])]}/geoms/surface"]
    verts = np.array(cols["Mesh3D:vertex_positions"][0])
    local_t = np.array(cols["Transform3D:translation"][0][0])
    qx = np.array(cols["Transform3D:quaternion"][0][0])
    R = np.empty(9)
    mujoco.mju_quat2Mat(R, np.r_[qx[3], qx[:3]])
    b = int(model.geom_bodyid[g])
    Rb = data.xmat[b].reshape(3, 3)
    world = (verts @ R.reshape(3, 3).T + local_t) @ Rb.T + data.xpos[b]
    assert np.ptp(world[:, 2]) > 0.01  # a tilted, curved surface
    geomid = np.zeros(1, np.int32)
    rng = np.random.default_rng(0)
    inner = [
        k
        for k in rng.choice(len(world), 200, replace=False)
        if np.all(np.abs(verts[k, :2]) < 0.95 * model.hfield_size[model.geom_dataid[g]][:2])
    ]
    for k in inner[:40]:
        start = world[k] + np.array([0.0, 0.0, 0.2])
        d = mujoco.mj_ray(model, data, start, np.array([0.0, 0.0, -1.0]), None, 1, -1, geomid)
        assert geomid[0] == g
        assert start[2] - d == pytest.approx(world[k, 2], abs=2e-4)


def test_log_replay_scene_takes_the_recorded_fields_by_name(tmp_path, cleaning_replay):
    _, model, R = cleaning_replay
    traj = {
        k: R[k] for k in ("record_t", "qpos", "contact_t", "contact_pos", "contact_force", "attractor", "stiffness")
    }
    info = _write(tmp_path / "s.rrd", lambda rec: ms.log_replay_scene(rec, model, traj, ROOT, rate=50.0))
    got = _read(tmp_path / "s.rrd")
    assert info["ticks"] == 101 and info["contacts"] > 0
    (_, _, tt) = _temporal(got, ms.body_entity(ROOT, "panda/wiper"))
    assert len(tt) == 101
    for path in ("contacts", "attractor", "stiffness", "spring"):
        assert len(_temporal(got, f"{ROOT}/{path}")[2]) == 101
    assert f"{ms.body_entity(ROOT, 'surface')}/geoms/surface" in got
    with pytest.raises(ValueError, match="record_t"):
        ms.log_replay_scene(None, model, {"t": R["record_t"]}, ROOT)


def test_compact_scene_puts_every_primitive_where_mujoco_does(tmp_path, cleaning_replay):
    """A batch pair's layout (compact): each drawn box, capsule, cylinder and sphere once, in
    ``root/fixed`` (static, world pose) or ``root/moving`` (static sizes; world poses on the ticks),
    each pose MuJoCo's own; only bodies with meshes keep an entity with a pose."""
    from ptcore.viz.mujoco_compact import primitive_geoms

    _, model, R = cleaning_replay
    info = _write(
        tmp_path / "c.rrd",
        lambda rec: ms.log_replay_scene(rec, model, R, ROOT, rate=25.0, min_motion=1e-3, compact=True),
    )
    got = _read(tmp_path / "c.rrd")
    kinds = primitive_geoms(model)
    drawn = sum(len(g) for g in kinds.values())
    meshes = [g for g in _shown_geoms(model) if int(model.geom_type[g]) in ms._MESHES]
    assert drawn + len(meshes) == len(_shown_geoms(model))
    assert not any("/geoms/capsules" in p or "/geoms/boxes" in p for p in got)  # no per-body primitives
    data = mujoco.MjData(model)
    capsules = kinds[("capsules", True)]
    (static,) = [c for s, c, _ in got[f"{ROOT}/moving"] if s]
    assert static["Capsules3D:labels"][0] == [model.geom(g).name or f"geom_{g}" for g in capsules]
    np.testing.assert_allclose(static["Capsules3D:lengths"][0], 2 * model.geom_size[capsules, 1], rtol=1e-6)
    ((_, cols, tt),) = [(s, c, t) for s, c, t in got[f"{ROOT}/moving"] if not s and "Capsules3D:translations" in c]
    assert tt[0] == pytest.approx(R["record_t"][0]) and tt[-1] == pytest.approx(R["record_t"][-1])
    k = len(tt) // 2
    i = int(np.argmin(np.abs(R["record_t"] - tt[k])))
    data.qpos[:] = R["qpos"][i]
    mujoco.mj_kinematics(model, data)
    axis = data.geom_xmat[capsules].reshape(-1, 3, 3)[:, :, 2]
    start = data.geom_xpos[capsules] - axis * model.geom_size[capsules, 1:2]  # Rerun's capsule starts at one end
    np.testing.assert_allclose(np.array(cols["Capsules3D:translations"][k]), start, atol=1e-5)
    (fixed,) = [c for s, c, _ in got[f"{ROOT}/fixed"] if s]
    checked = 0
    for kind, key in (("boxes", "Boxes3D:centers"), ("cylinders", "Cylinders3D:centers")):
        if (kind, False) in kinds:
            g = kinds[(kind, False)]
            np.testing.assert_allclose(np.array(fixed[key][0]), _world(model, g), atol=1e-6)
            checked += 1
    assert checked  # the robot's base (welded to the world) at least
    posed = [p for p in info["bodies"] if "/bodies/" in p]
    assert all(any(int(model.geom_bodyid[g]) == b for g in meshes) for b in _bodies_of(model, posed))


def _world(model, geoms):
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    return data.geom_xpos[geoms]


def _bodies_of(model, paths):
    return [b for b in range(model.nbody) if ms.body_entity(ROOT, model.body(b).name) in paths]
