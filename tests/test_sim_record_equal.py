"""The replay's recorder and task trackers read each instant's contacts once (ptcore.sim.contacts)
and do less Python per tick; what they produce is what the straightforward per-tick code produced.

The oracle below is that code: a recorder that copies and appends per instant and calls
``mj_contactForce`` on its own, and the trackers' updates reading ``data.contact`` themselves. Both
run side by side in the same replay (they only read the state), on the sample pairs of all three
tasks, the 1 kHz reference controller, and the moving scenes (mocap records, a moving arm)."""

import math
from pathlib import Path

import mujoco
import numpy as np
import pytest

import ptcore.sim.replay as rp
from ptcore.bench.sim import pair_policy
from ptcore.sim import metrics as M
from ptcore.sim.contacts import ContactSnapshot
from ptcore.sim.moving import VARIANTS
from ptcore.sim.robot import quat_wxyz_to_xyzw
from ptcore.tasks.cleaning import metrics as cleaning_metrics
from ptcore.tasks.cleaning.metrics import CleaningMetrics
from ptcore.tasks.dressing.metrics import DressingMetrics
from ptcore.tasks.reshelving.metrics import ReshelvingMetrics

DATA = Path(__file__).resolve().parents[1] / "data"


# ---- the oracle: the per-tick code as it was -------------------------------------------------


def _old_contact_normal_forces(model, data, in_a, in_b):
    if not data.ncon:
        return []
    con = data.contact
    geom = con.geom
    g1, g2 = geom[:, 0], geom[:, 1]
    forward = in_a[g1] & in_b[g2]
    pick = np.flatnonzero((forward | (in_a[g2] & in_b[g1])) & (con.efc_address >= 0))
    out = []
    frame, pos = con.frame, con.pos
    f6 = np.zeros(6)
    for i in pick.tolist():
        mujoco.mj_contactForce(model, data, i, f6)
        out.append((f6[0], (1.0 if forward[i] else -1.0) * frame[i, :3], pos[i].copy()))
    return out


def _old_touching(data, geoms, other):
    if not data.ncon:
        return set()
    con = data.contact
    geom = con.geom
    close = con.dist < 1e-3
    a = geom[close & (geom[:, 1] == other), 0]
    b = geom[close & (geom[:, 0] == other), 1]
    return {int(g) for g in np.concatenate([a, b]) if geoms[g]}


class OldReshelving(ReshelvingMetrics):
    def update(self, t):
        p = self.data.xpos[self.box]
        lift = float(p[2] - self.z0)
        touching = _old_touching(self.data, self._pad_mask, self.box_geom)
        if len(touching) == len(self.pads) and self.pads:
            self.max_lift = max(self.max_lift, lift)
            if lift >= self.lift:
                self.grasped = True
        self.trace.append(p.copy())


class OldDressing(DressingMetrics):
    def __init__(self, model, data, robot, **options):
        super().__init__(model, data, robot, **options)
        rb = model.geom_rbound  # the bounding spheres' lower bound of every ring-arm pair
        self._rbound_sum = np.where(
            (rb[self.ring][:, None] > 0) & (rb[self.arm][None, :] > 0),
            rb[self.ring][:, None] + rb[self.arm][None, :],
            np.inf,
        )

    def _locate(self):
        self.points = np.array([self.data.site_xpos[s].copy() for s in self.sites])
        seg = np.linalg.norm(np.diff(self.points, axis=0), axis=1)
        self.arc = np.r_[0.0, np.cumsum(seg)]
        self._seg_a, self._seg_u = self.points[:-1], np.diff(self.points, axis=0)
        self._seg_uu = np.einsum("kd,kd->k", self._seg_u, self._seg_u)

    def _project(self, c):
        s = np.clip(np.einsum("kd,kd->k", c - self._seg_a, self._seg_u) / self._seg_uu, 0.0, 1.0)
        d = np.linalg.norm(c - (self._seg_a + s[:, None] * self._seg_u), axis=1)
        k = int(np.argmin(d))
        return float(d[k]), float(self.arc[k] + s[k] * (self.arc[k + 1] - self.arc[k]))

    def update(self, t):
        self._locate()
        lateral, arc = self._project(self.robot.tcp_position())
        if lateral < self.lateral_tol:
            self.progress = max(self.progress, arc)
            tol = np.array([0.01, 0.01, 0.01, self.shoulder_tol])
            self.passed |= arc >= self.arc - tol
        self.min_lateral = min(self.min_lateral, lateral)
        xpos, dmax = self.data.geom_xpos, 0.1
        lower = np.linalg.norm(xpos[self.ring][:, None, :] - xpos[self.arm][None, :, :], axis=2) - self._rbound_sum
        if (lower >= dmax).any() and dmax < self.min_distance:
            self.min_distance = dmax
        for a, b in zip(*np.nonzero(lower < min(self.min_distance, dmax)), strict=False):
            d = mujoco.mj_geomDistance(self.model, self.data, self.ring[a], self.arm[b], dmax, np.zeros(6))
            if d < self.min_distance:
                self.min_distance = float(d)
        f = sum(fn for fn, _, _ in _old_contact_normal_forces(self.model, self.data, self._ring_set, self._arm_set))
        self.peak_force = max(self.peak_force, float(f))


class OldCleaning(CleaningMetrics):
    def update(self, t):
        self.steps += 1
        contacts = _old_contact_normal_forces(self.model, self.data, self._pad_set, self._surf_set)
        if not contacts:
            return
        self.contact_steps += 1
        fn = sum(c[0] for c in contacts)
        axis = self.robot.tcp_matrix()[:, 2]
        if self._height is not None:
            n = self._surface_normal(self.data.geom_xpos[self.pad[0]])
        else:
            n = np.sum([c[0] * c[1] for c in contacts], axis=0)
            n = n / max(np.linalg.norm(n), 1e-12)
        self.forces.append(fn)
        self.angles.append(math.degrees(math.acos(min(max(abs(float(axis @ n)), 0.0), 1.0))))
        centre = self.data.geom_xpos[self.pad[0]]
        reach2 = (self.pad_radius + 0.005) ** 2
        for points, swept in ((self.points, self.swept), (self.full_points, self.swept_full)):
            d = points - centre
            swept |= np.einsum("nd,nd->n", d, d) < reach2
        if self.spring is not None:
            q = self.data.qpos[self.model.jnt_qposadr[self.spring]]
            self.spring_forces.append(float(-self.model.jnt_stiffness[self.spring] * q))

    def _surface_normal(self, p_world):
        pos = self.data.geom_xpos[self.surface_geom]
        R = self.data.geom_xmat[self.surface_geom].reshape(3, 3)
        u, v = (R.T @ (p_world - pos))[:2]
        f, rx, ry = self._height
        e = 2e-3
        clip = lambda a, r: min(max(float(a), -r + e), r - e)
        u, v = clip(u, rx), clip(v, ry)
        z = f([[v, u + e], [v, u - e], [v + e, u], [v - e, u]])
        n = R @ np.array([-(z[0] - z[1]) / (2 * e), -(z[2] - z[3]) / (2 * e), 1.0])
        return n / np.linalg.norm(n)


OLD_TRACKERS = {"reshelving": OldReshelving, "dressing": OldDressing, "cleaning": OldCleaning}


class OldRecorder:
    def __init__(self, model, data, prefix, mocap=False):
        self.model, self.data = model, data
        self.mocap = mocap and model.nmocap > 0
        self.mocap_pos, self.mocap_quat = [], []
        self.mine = np.array([model.body(int(b)).name.startswith(prefix) for b in model.geom_bodyid], dtype=bool)
        self.t, self.qpos, self.qvel, self.forces, self.xpos, self.xquat = [], [], [], [], [], []
        self.c_tick, self.c_pos, self.c_force, self.c_geom = [], [], [], []

    def record(self, t):
        m, d = self.model, self.data
        k = len(self.t)
        self.t.append(t)
        self.qpos.append(d.qpos.copy())
        self.qvel.append(d.qvel.copy())
        self.xpos.append(d.xpos.copy())
        self.xquat.append(d.xquat.copy())
        if self.mocap:
            self.mocap_pos.append(d.mocap_pos.copy())
            self.mocap_quat.append(d.mocap_quat.copy())
        if not d.ncon:
            self.forces.append(np.zeros(3))
            return
        con = d.contact
        geom = con.geom
        g1, g2 = self.mine[geom[:, 0]], self.mine[geom[:, 1]]
        idx = np.flatnonzero((g1 != g2) & (con.efc_address >= 0))
        if not len(idx):
            self.forces.append(np.zeros(3))
            return
        f = np.empty((len(idx), 6))
        for n, i in enumerate(idx):
            mujoco.mj_contactForce(m, d, int(i), f[n])
        fw = np.matmul(f[:, None, :3], con.frame[idx].reshape(-1, 3, 3))[:, 0]
        fw[~g2[idx]] *= -1.0
        self.forces.append(fw.sum(0))
        self.c_tick.append(np.full(len(idx), k))
        self.c_pos.append(con.pos[idx].copy())
        self.c_force.append(fw)
        pair = geom[idx].copy()
        self.c_geom.append(np.where(g1[idx][:, None], pair, pair[:, ::-1]))

    def arrays(self):
        t = np.asarray(self.t, dtype=np.float64)
        cat = lambda parts, shape, dtype=np.float64: (
            np.concatenate(parts).astype(dtype) if parts else np.zeros(shape, dtype)
        )
        tick = cat(self.c_tick, (0,), np.int64)
        R, m = len(t), self.model
        out = dict(
            record_t=t,
            qpos=np.asarray(self.qpos).reshape(R, m.nq),
            qvel=np.asarray(self.qvel).reshape(R, m.nv),
            force_t=t.copy(),
            forces=np.asarray(self.forces).reshape(R, 3),
            contact_tick=tick,
            contact_t=t[tick],
            contact_pos=cat(self.c_pos, (0, 3)),
            contact_force=cat(self.c_force, (0, 3)),
            contact_geom=cat(self.c_geom, (0, 2), np.int64),
            body_pos=np.asarray(self.xpos).reshape(R, m.nbody, 3),
            body_quat=quat_wxyz_to_xyzw(np.asarray(self.xquat).reshape(R, m.nbody, 4)),
        )
        if self.mocap:
            out.update(
                mocap_pos=np.asarray(self.mocap_pos).reshape(R, m.nmocap, 3),
                mocap_quat=quat_wxyz_to_xyzw(np.asarray(self.mocap_quat).reshape(R, m.nmocap, 4)),
            )
        return out


# ---- both side by side in one replay ---------------------------------------------------------


def _twin_replay(monkeypatch, policy, task, params, **kw):
    """(new result, old metrics, old record arrays) of one replay running both implementations."""
    seen = {}
    new_tracker = M.TRACKERS[task]  # rp.TRACKERS is the same dict, patched below

    class TwinTracker:
        def __init__(self, model, data, robot, contacts=None, **options):
            self.new = new_tracker(model, data, robot, contacts=contacts, **options)
            self.old = seen["tracker"] = OLD_TRACKERS[task](model, data, robot, **options)

        def update(self, t):
            self.old.update(t)
            self.new.update(t)

        def result(self):
            return self.new.result()

    class TwinRecorder(rp._Recorder):
        def __init__(self, model, data, prefix, mocap=False, **options):
            super().__init__(model, data, prefix, mocap=mocap, **options)
            self.old = seen["recorder"] = OldRecorder(model, data, prefix, mocap=mocap)

        def record(self, t):
            self.old.record(t)
            super().record(t)

    monkeypatch.setitem(rp.TRACKERS, task, TwinTracker)
    monkeypatch.setattr(rp, "_Recorder", TwinRecorder)
    r = rp.replay(policy, task, params, **kw)
    return r, seen["tracker"].result(), seen["recorder"].arrays()


def _assert_same(r, old_metrics, old_arrays, tol=0.0):
    assert set(r.metrics) - {"start_error"} >= set(old_metrics)
    for k, v in old_metrics.items():
        if isinstance(v, bool):
            assert r.metrics[k] is v, k
        else:
            assert r.metrics[k] == pytest.approx(v, abs=tol, rel=0, nan_ok=True), k
    for k, v in old_arrays.items():
        got = getattr(r, k)
        assert got.shape == v.shape and got.dtype == v.dtype, k
        np.testing.assert_array_equal(got, v, err_msg=k)  # records: bit for bit


@pytest.fixture(scope="module")
def sample_pairs():
    if not (DATA / "reshelving" / "demonstration.mcap").is_file():
        pytest.skip("sample data/ not found")
    return {task: pair_policy(DATA, task, "scene_1")[:2] for task in ("reshelving", "dressing", "cleaning")}


# dressing's polyline projection runs on Python floats: its progress may differ in the last bits
TOL = {"reshelving": 0.0, "cleaning": 0.0, "dressing": 1e-12}


@pytest.mark.parametrize("task", ["reshelving", "dressing", "cleaning"])
def test_native_replay_records_and_metrics_are_the_per_tick_code_s(monkeypatch, sample_pairs, task):
    policy, params = sample_pairs[task]
    r, old_metrics, old_arrays = _twin_replay(monkeypatch, policy, task, params)
    _assert_same(r, old_metrics, old_arrays, TOL[task])
    assert len(r.record_t) == len(r.t) > 1000
    if task != "dressing":  # the sample dressing pair never touches the arm
        assert len(r.contact_tick) > 1000 and np.abs(r.forces).max() > 1.0
    assert r.success


def test_dressing_against_the_arm_records_the_same(monkeypatch, sample_pairs):
    # scene_1's policy in the default scene, whose arm lies elsewhere: the ring pushes on it
    policy, _ = sample_pairs["dressing"]
    r, old_metrics, old_arrays = _twin_replay(monkeypatch, policy, "dressing", None, duration=6.0)
    _assert_same(r, old_metrics, old_arrays, TOL["dressing"])
    assert r.metrics["peak_contact_force"] > 5.0 and r.metrics["min_distance"] < 0 and len(r.contact_tick) > 500


def test_cleaning_normal_from_the_contacts_is_the_same(monkeypatch, sample_pairs):
    # a surface that is not a height field: the alignment is measured against the contact normals
    monkeypatch.setattr(cleaning_metrics, "hfield_interpolator", lambda model, geom: None)
    policy, params = sample_pairs["cleaning"]
    r, old_metrics, old_arrays = _twin_replay(monkeypatch, policy, "cleaning", params, duration=4.0)
    _assert_same(r, old_metrics, old_arrays)
    assert r.metrics["contact_fraction"] > 0.2 and np.isfinite(r.metrics["alignment_deg_mean"])


@pytest.mark.parametrize("controller", ["reference", "native"])
def test_record_rate_off_the_policy_rate_records_the_same(monkeypatch, sample_pairs, controller):
    # records every 4 ms, ticks every 10 ms: the instants coincide every 20 ms only
    policy, params = sample_pairs["cleaning"]
    r, old_metrics, old_arrays = _twin_replay(
        monkeypatch, policy, "cleaning", params, controller=controller, duration=3.0, record_rate=250.0
    )
    _assert_same(r, old_metrics, old_arrays)
    assert len(r.record_t) == 750 and len(r.contact_tick) > 100  # the pad on the surface from 2.1 s


@pytest.mark.parametrize("variant", ["conveyor-2", "arm-rotate"])
def test_moving_scene_records_the_same(monkeypatch, sample_pairs, variant):
    v = VARIANTS[variant]
    policy, params = sample_pairs[v.task]
    r, old_metrics, old_arrays = _twin_replay(monkeypatch, policy, v.task, params, scene_motion=v.motion, duration=4.0)
    _assert_same(r, old_metrics, old_arrays, TOL[v.task])
    R = len(r.record_t)
    assert R == 400 and r.mocap_pos.shape[0] == r.mocap_quat.shape[0] == R
    assert np.ptp(np.hstack([r.mocap_pos.reshape(R, -1), r.mocap_quat.reshape(R, -1)]), axis=0).max() > 0.01  # it moved


def test_snapshot_follows_the_state():
    model, data, robot = rp.task_model("reshelving")
    mujoco.mj_forward(model, data)
    snap = ContactSnapshot(model, data)
    assert snap.refresh() is snap and snap.ncon == data.ncon > 0  # the box on its table
    mujoco.mj_step(model, data, 5)
    snap.refresh()
    np.testing.assert_array_equal(snap.geom, data.contact.geom)
    idx = np.flatnonzero(snap.active)
    assert len(idx) > 0
    f = np.zeros(6)
    for _twice in range(2):  # computed once, then served
        for row, i in zip(snap.forces(idx), idx.tolist(), strict=False):
            mujoco.mj_contactForce(model, data, i, f)
            np.testing.assert_array_equal(row, f)
    # the same time and contact count, but the box 1 mm lower and a collision pass since: read again
    dist = snap.dist.copy()
    data.qpos[model.jnt_qposadr[model.body("box").jntadr[0]] + 2] -= 1e-3
    mujoco.mj_forward(model, data)
    assert data.ncon == snap.ncon and snap.refresh().dist == pytest.approx(dist - 1e-3, abs=1e-5)
    np.testing.assert_array_equal(snap.dist, data.contact.dist)


def test_pair_lookup_and_masks_pick_the_same_contacts(monkeypatch):
    from ptcore.sim.contacts import GeomPairs

    model, data, robot = rp.task_model("reshelving")
    mujoco.mj_step(model, data, 5)
    snap = ContactSnapshot(model, data).refresh()
    box = np.zeros(model.ngeom, dtype=bool)
    box[model.geom("box_geom").id] = True
    for in_a, in_b in ((~box, box), (box, ~box), (box, box)):
        table = GeomPairs(in_a, in_b)
        monkeypatch.setattr(GeomPairs, "MAX_TABLE", 0)
        masks = GeomPairs(in_a, in_b)
        monkeypatch.undo()
        assert table.table is not None and masks.table is None
        (i1, f1), (i2, f2) = snap.between(table), snap.between(masks)
        np.testing.assert_array_equal(i1, i2)
        np.testing.assert_array_equal(f1, f2)
    i1, f1 = snap.between(GeomPairs(~box, box))
    assert len(i1) == snap.active.sum() > 0  # the box on its table, geom1 the table's
    assert f1.all()
    fresh = ContactSnapshot(model, data).refresh()
    with pytest.raises(ValueError, match=r"^GeomPairs: masks over 3 geoms, the model has"):
        fresh.between(GeomPairs(box[:3], box[:3]))


def test_recorder_grows_past_its_capacity():
    model, data, robot = rp.task_model("reshelving")
    rec = rp._Recorder(model, data, robot.prefix, capacity=2)
    for k in range(5):
        mujoco.mj_step(model, data)
        rec.record(k * 1e-3)
    out = rec.arrays()
    assert out["qpos"].shape == (5, model.nq) and out["body_pos"].shape == (5, model.nbody, 3)
    np.testing.assert_array_equal(out["record_t"], np.arange(5) * 1e-3)
    np.testing.assert_array_equal(out["qpos"][-1], data.qpos)
    assert len(out["contact_tick"]) == 0 and not out["forces"].any()  # nothing of the robot touches yet


def test_a_tracker_without_the_snapshot_keyword_still_runs(monkeypatch, sample_pairs):
    class Counting:  # a registered tracker written before the snapshot existed
        def __init__(self, model, data, robot):
            self.n = 0

        def update(self, t):
            self.n += 1

        def result(self):
            return {"success": True, "updates": self.n}

    monkeypatch.setitem(rp.TRACKERS, "reshelving", Counting)
    policy, params = sample_pairs["reshelving"]
    r = rp.replay(policy, "reshelving", params, duration=0.5, settle=0.05)
    assert r.metrics["updates"] == 50 and len(r.record_t) == 50


@pytest.mark.parametrize("task", ["reshelving", "cleaning"])
def test_few_contacts_lookup_on_python_ints_picks_what_numpy_picks(monkeypatch, task):
    """Up to FEW_CONTACTS contacts the pair lookup runs on Python ints: the same indices, the same
    directions and dtypes as the array lookup, for every pair of geom sets tried (the arm drops
    onto the scene, so the contacts and their activity change along the steps)."""
    from ptcore.sim import contacts as C

    model, data, robot = rp.task_model(task)
    names = [model.body(int(b)).name for b in model.geom_bodyid]
    mine = np.array([n.startswith(robot.prefix) for n in names])
    rng = np.random.default_rng(0)
    sets = [(mine, ~mine), (~mine, mine), (mine, mine)] + [
        (rng.random(model.ngeom) < 0.5, rng.random(model.ngeom) < 0.5) for _ in range(4)
    ]
    seen = 0
    for _ in range(60):
        mujoco.mj_step(model, data, 25)
        for in_a, in_b in sets:
            pairs = C.GeomPairs(in_a, in_b)
            got = {}
            for few in (0, 10**6):
                monkeypatch.setattr(C, "FEW_CONTACTS", few)
                got[few] = ContactSnapshot(model, data).refresh().between(pairs)
            (i0, f0), (i1, f1) = got[0], got[10**6]
            assert i0.dtype == i1.dtype and f0.dtype == f1.dtype
            np.testing.assert_array_equal(i0, i1)
            np.testing.assert_array_equal(f0, f1)
            seen += len(i1)
    assert seen > 0 and data.ncon > 0


def test_few_contacts_lookup_skips_inactive_contacts_as_numpy_does(monkeypatch):
    """The same on made-up contact lists (random geom pairs, a third inactive: efc_address -1),
    where every branch of both lookups is reached."""
    from ptcore.sim import contacts as C

    model, data, _ = rp.task_model("reshelving")
    rng = np.random.default_rng(1)
    for trial in range(200):
        n = int(rng.integers(1, 12))
        snap = ContactSnapshot(model, data)
        snap.ncon = n
        snap.geom = rng.integers(0, model.ngeom, (n, 2)).astype(np.int32)
        snap.efc_address = np.where(rng.random(n) < 0.3, -1, rng.integers(0, 50, n)).astype(np.int32)
        snap.active = snap.efc_address >= 0
        pairs = C.GeomPairs(rng.random(model.ngeom) < 0.4, rng.random(model.ngeom) < 0.6)
        got = {}
        for few in (0, 10**6):
            monkeypatch.setattr(C, "FEW_CONTACTS", few)
            snap._pair_id = snap._rows = None
            got[few] = snap.between(pairs)
        (i0, f0), (i1, f1) = got[0], got[10**6]
        np.testing.assert_array_equal(i0, i1, err_msg=str(trial))
        np.testing.assert_array_equal(f0, f1, err_msg=str(trial))
        assert i0.dtype == i1.dtype and f0.dtype == f1.dtype
