"""Per-task replay metrics, accumulated while the simulation runs.

Each tracker is built on the compiled model (names of the task scenes' geoms and sites, see
``ptcore/sim/<task>.xml``), gets ``update(t)`` at the policy rate and returns a flat dict of
numbers with a boolean ``success`` from ``result()``. The contacts come through a
:class:`ptcore.sim.contacts.ContactSnapshot` (``contacts=``: the replay shares its own with the
recorder, so that an instant's contacts are read and their forces computed once).

- reshelving: box centre vs the slot where it is at the end (position error, yaw error modulo the box's 90-degree
  symmetry), grasp success (box lifted >= ``lift`` while both finger pads touch it);
- dressing: the ring tool passes the hand, wrist and elbow and reaches the shoulder (its centre's
  progress along the arm axis where the arm is at that tick, with the arm inside the ring), the minimum signed distance
  between ring and arm geometry (negative = penetration), the peak contact force between them;
- cleaning: fraction of the surface patch (less a 2 cm border band) swept by the pad while in
  contact, normal contact force mean/std while in contact (and the sponge spring's force), angle
  between the tool axis and the surface normal under the pad.
"""

from __future__ import annotations

import bisect
import math

import mujoco
import numpy as np

from ptcore.sim.contacts import ContactSnapshot, GeomPairs
from ptcore.sim.robot import Robot


def _geom_ids(model, names=None, prefix=None) -> list[int]:
    out = []
    for g in range(model.ngeom):
        name = model.geom(g).name
        if (names is not None and name in names) or (prefix is not None and name.startswith(prefix)):
            out.append(g)
    return out


def _geom_mask(model, geoms) -> np.ndarray:
    mask = np.zeros(model.ngeom, dtype=bool)
    mask[list(geoms)] = True
    return mask


def _contact_normal_forces(contacts: ContactSnapshot, pairs: GeomPairs, normals: bool = False):
    """Normal forces (C,) N of the contacts between two geom sets, in contact order
    (``mj_contactForce``, each contact's once per instant, shared with the recorder through the
    snapshot); with ``normals`` also (C, 3) the contact normals from the first set to the second."""
    if not contacts.ncon:
        return (_NO_FORCE, _NO_NORMAL) if normals else _NO_FORCE
    idx, forward = contacts.between(pairs)
    fn = contacts.forces(idx)[:, 0] if len(idx) else _NO_FORCE
    if not normals:
        return fn
    if not len(idx):
        return fn, _NO_NORMAL
    return fn, np.where(forward, 1.0, -1.0)[:, None] * contacts.frame[idx, :3]


_NO_FORCE, _NO_NORMAL = np.zeros(0), np.zeros((0, 3))


def _yaw(R: np.ndarray) -> float:
    return float(np.arctan2(R[1, 0], R[0, 0]))


class ReshelvingMetrics:
    def __init__(
        self,
        model,
        data,
        robot: Robot,
        pos_tol: float = 0.03,
        yaw_tol_deg: float = 15.0,
        lift: float = 0.03,
        contacts: ContactSnapshot | None = None,
    ):
        self.model, self.data, self.robot = model, data, robot
        self.contacts = ContactSnapshot(model, data) if contacts is None else contacts
        try:
            self.box = model.body("box").id
            self.slot = model.site("slot").id
            self.box_geom = model.geom("box_geom").id
        except KeyError as exc:
            raise ValueError(
                f"reshelving scene: missing {exc} (needs body 'box', geom 'box_geom', site 'slot')"
            ) from exc
        self.half_height = float(model.geom_size[self.box_geom][2])
        self.pads = set(_geom_ids(model, prefix=f"{robot.prefix}pad_"))
        self._pad_mask = _geom_mask(model, self.pads)
        self.z0 = float(data.xpos[self.box][2])
        self.pos_tol, self.yaw_tol, self.lift = pos_tol, np.radians(yaw_tol_deg), lift
        self.grasped = False
        self.max_lift = 0.0
        self.trace = []

    def update(self, t: float) -> None:
        p = self.data.xpos[self.box]
        lift = float(p[2] - self.z0)
        touching = _touching(self.contacts.refresh(), self._pad_mask, self.box_geom)
        if len(touching) == len(self.pads) and self.pads:
            self.max_lift = max(self.max_lift, lift)
            if lift >= self.lift:
                self.grasped = True
        self.trace.append(p.copy())

    def result(self) -> dict:
        p = self.data.xpos[self.box]
        R = self.data.xmat[self.box].reshape(3, 3)
        S = self.data.site_xmat[self.slot].reshape(3, 3)
        target = self.data.site_xpos[self.slot] + S[:, 2] * self.half_height
        err = p - target
        dyaw = (_yaw(R) - _yaw(S) + np.pi / 4) % (np.pi / 2) - np.pi / 4
        pos_err = float(np.linalg.norm(err))
        ok = bool(self.grasped and pos_err < self.pos_tol and abs(dyaw) < self.yaw_tol)
        return {
            "success": ok,
            "position_error": pos_err,
            "position_error_xy": float(np.linalg.norm(err[:2])),
            "height_error": float(err[2]),
            "yaw_error_deg": float(np.degrees(abs(dyaw))),
            "grasp_success": bool(self.grasped),
            "max_lift": float(self.max_lift),
        }


def _touching(contacts: ContactSnapshot, geoms: np.ndarray, other: int) -> set:
    """The geoms among ``geoms`` (a mask over geom ids) with a contact closer than 1 mm to ``other``."""
    out = set()
    if not contacts.ncon:
        return out
    # a plain loop: a grasp has ~10 contacts, fewer than a numpy pass pays for
    for (a, b), near in zip(contacts.geom.tolist(), (contacts.dist < 1e-3).tolist(), strict=False):
        if near:
            if b == other:
                if geoms[a]:
                    out.add(a)
            elif a == other and geoms[b]:
                out.add(b)
    return out


DRESSING_KEYPOINTS = ("hand_tip", "wrist", "elbow", "shoulder")
DRESSING_ARM_GEOMS = (
    "shoulder_ball",
    "upper_arm",
    "elbow_ball",
    "forearm",
    "hand",
    "torso",
    "plate_10",
    "plate_11",
    "plate_12",
    "plate_13",
)


class DressingMetrics:
    """Progress of the ring centre along the arm polyline hand tip -> wrist -> elbow -> shoulder.

    A keypoint counts as passed when the ring centre's projection on the polyline has reached it
    (within ``shoulder_tol`` for the shoulder, where the torso stops the sleeve) while the arm axis
    lies inside the ring (lateral distance < ``lateral_tol``)."""

    def __init__(
        self,
        model,
        data,
        robot: Robot,
        lateral_tol: float = 0.05,
        shoulder_tol: float = 0.08,
        max_force: float = 20.0,
        max_penetration: float = 0.005,
        contacts: ContactSnapshot | None = None,
    ):
        self.model, self.data, self.robot = model, data, robot
        self.contacts = ContactSnapshot(model, data) if contacts is None else contacts
        try:
            self.sites = [model.site(n).id for n in DRESSING_KEYPOINTS]
        except KeyError as exc:
            raise ValueError(f"dressing scene: missing site {exc} (needs {DRESSING_KEYPOINTS})") from exc
        self.arm = _geom_ids(model, names=DRESSING_ARM_GEOMS)
        if not self.arm:
            raise ValueError(f"dressing scene: none of the arm geoms {DRESSING_ARM_GEOMS}")
        self.ring = _geom_ids(model, prefix=f"{robot.prefix}ring")
        if not self.ring:
            raise ValueError("dressing: the robot has no ring tool (geoms 'panda/ring*')")
        self.lateral_tol, self.shoulder_tol = lateral_tol, shoulder_tol
        self.max_force, self.max_penetration = max_force, max_penetration
        self._pass_tol = np.array([0.01, 0.01, 0.01, self.shoulder_tol])
        self.points = None
        self._locate()
        self.passed = np.zeros(len(self.sites), dtype=bool)
        self.progress = 0.0
        self.min_lateral = np.inf
        self.min_distance = np.inf
        self.peak_force = 0.0
        self._arm_set, self._ring_set = _geom_mask(model, self.arm), _geom_mask(model, self.ring)
        self._ring_arm = GeomPairs(self._ring_set, self._arm_set)
        rb = model.geom_rbound
        # unbounded geoms (planes: rbound 0) always get the exact call
        self._rbound_sum = np.where(
            (rb[self.ring][:, None] > 0) & (rb[self.arm][None, :] > 0),
            rb[self.ring][:, None] + rb[self.arm][None, :],
            np.inf,
        )
        self._ring_idx, self._arm_idx = np.array(self.ring), np.array(self.arm)

    def _locate(self) -> None:
        # the arm polyline where the mannequin is now (a moving scene rotates it); recomputed only
        # when a keypoint site moved, so a still scene pays a comparison per tick
        points = self.data.site_xpos[self.sites]
        if self.points is not None and not (points != self.points).any():
            return
        self.points = points
        seg = np.linalg.norm(np.diff(self.points, axis=0), axis=1)
        self.arc = np.r_[0.0, np.cumsum(seg)]
        self._seg_a, self._seg_u = self.points[:-1], np.diff(self.points, axis=0)
        self._seg_uu = np.einsum("kd,kd->k", self._seg_u, self._seg_u)
        self._pass_at = self.arc - self._pass_tol
        # the same segments as Python floats for _project (3 segments: cheaper than numpy calls)
        self._segs = list(
            zip(
                self._seg_a.tolist(),
                self._seg_u.tolist(),
                self._seg_uu.tolist(),
                self.arc[:-1].tolist(),
                np.diff(self.arc).tolist(),
                strict=False,
            )
        )

    def _project(self, c):
        """(distance to the polyline, arc length of the nearest point) of the point c (3,)."""
        cx, cy, cz = c.tolist()
        best = None
        for (ax, ay, az), (ux, uy, uz), uu, arc0, length in self._segs:
            dx, dy, dz = cx - ax, cy - ay, cz - az
            s = min(max((dx * ux + dy * uy + dz * uz) / uu, 0.0), 1.0)
            ex, ey, ez = cx - (ax + s * ux), cy - (ay + s * uy), cz - (az + s * uz)
            d = math.sqrt(ex * ex + ey * ey + ez * ez)
            if best is None or d < best[0]:  # the first of equal distances
                best = (d, arc0 + s * length)
        return best

    def update(self, t: float) -> None:
        self._locate()
        lateral, arc = self._project(self.robot.tcp_position())
        if lateral < self.lateral_tol:
            self.progress = max(self.progress, arc)
            self.passed |= arc >= self._pass_at
        self.min_lateral = min(self.min_lateral, lateral)
        # Bounding spheres first (the same minimum, ~10x fewer calls): a pair whose spheres are
        # >= distmax apart returns distmax, one whose spheres are farther than the minimum so far
        # cannot lower it.
        xpos, dmax = self.data.geom_xpos, 0.1
        diff = xpos[self._ring_idx][:, None, :] - xpos[self._arm_idx][None, :, :]
        lower = np.sqrt(np.add.reduce(diff * diff, axis=2)) - self._rbound_sum  # np.linalg.norm's own sum
        if dmax < self.min_distance and (lower >= dmax).any():
            self.min_distance = dmax
        m, d, ring, arm = self.model, self.data, self.ring, self.arm
        for a, b in np.argwhere(lower < min(self.min_distance, dmax)).tolist():
            dist = mujoco.mj_geomDistance(m, d, ring[a], arm[b], dmax, None)  # no closest points: ~25% cheaper
            if dist < self.min_distance:
                self.min_distance = float(dist)
        fn = _contact_normal_forces(self.contacts.refresh(), self._ring_arm)
        self.peak_force = max(self.peak_force, float(sum(fn.tolist())))

    def result(self) -> dict:
        ok = bool(
            np.all(self.passed) and self.min_distance > -self.max_penetration and self.peak_force < self.max_force
        )
        out = {"success": ok}
        for name, p in zip(DRESSING_KEYPOINTS, self.passed, strict=False):
            out[f"passed_{name}"] = bool(p)
        out.update(
            progress=float(self.progress / self.arc[-1]),
            distance_to_shoulder=float(self.arc[-1] - self.progress),
            min_distance=float(self.min_distance),
            peak_contact_force=float(self.peak_force),
        )
        return out


class CleaningMetrics:
    def __init__(
        self,
        model,
        data,
        robot: Robot,
        cell: float = 0.01,
        margin: float = 0.02,
        min_coverage: float = 0.8,
        region: np.ndarray | None = None,
        contacts: ContactSnapshot | None = None,
    ):
        self.model, self.data, self.robot = model, data, robot
        self.contacts = ContactSnapshot(model, data) if contacts is None else contacts
        try:
            self.surface_geom = model.geom("surface").id
        except KeyError as exc:
            raise ValueError("cleaning scene: missing geom 'surface'") from exc
        self.pad = _geom_ids(model, names=(f"{robot.prefix}wiper_pad",))
        if not self.pad:
            raise ValueError("cleaning: the robot has no wiper tool (geom 'panda/wiper_pad')")
        self.pad_radius = float(model.geom_size[self.pad[0]][0])
        # the area to clean: the surface patch less a ``margin`` band along its border, where the
        # pad's rim would hang over the edge (the full patch is reported too)
        # both sorted by x, so that a tick tests only the strip of points the pad can reach
        full = _by_x(surface_points(model, data, self.surface_geom, cell, margin=0.0))
        self.points = _by_x(
            surface_points(model, data, self.surface_geom, cell, margin=margin)
            if region is None
            else np.asarray(region, dtype=np.float64)
        )
        self.full_points = full
        self._xs = (self.points[:, 0].tolist(), full[:, 0].tolist())
        self.swept = np.zeros(len(self.points), dtype=bool)
        self.swept_full = np.zeros(len(full), dtype=bool)
        spring = f"{robot.prefix}wiper_spring"
        self.spring = model.joint(spring).id if spring in [model.joint(j).name for j in range(model.njnt)] else None
        self.spring_forces = []
        self._height = _hfield_interpolator(model, self.surface_geom)
        self.forces, self.angles = [], []
        self.min_coverage = min_coverage
        self._pad_set, self._surf_set = _geom_mask(model, self.pad), _geom_mask(model, [self.surface_geom])
        self._pad_surface = GeomPairs(self._pad_set, self._surf_set)
        self.contact_steps = 0
        self.steps = 0
        self._reach2 = (self.pad_radius + 0.005) ** 2  # squared distances: no square root per grid point

    def update(self, t: float) -> None:
        self.steps += 1
        hfield = self._height is not None
        out = _contact_normal_forces(self.contacts.refresh(), self._pad_surface, normals=not hfield)
        fn = out if hfield else out[0]
        if not len(fn):
            return
        self.contact_steps += 1
        axis = self.robot.tcp_matrix()[:, 2]
        if hfield:
            # the surface's own normal under the pad (contact normals on height-field prisms jitter)
            n = self._surface_normal(self.data.geom_xpos[self.pad[0]])
        else:
            n = np.sum(fn[:, None] * out[1], axis=0)
            n = n / max(np.linalg.norm(n), 1e-12)
        self.forces.append(sum(fn.tolist()))
        self.angles.append(math.degrees(math.acos(min(max(abs(float(axis @ n)), 0.0), 1.0))))
        centre = self.data.geom_xpos[self.pad[0]]
        reach2 = self._reach2
        x, r = float(centre[0]), self.pad_radius + 0.006  # beyond r in x is beyond the reach
        for xs, points, swept in zip(
            self._xs, (self.points, self.full_points), (self.swept, self.swept_full), strict=False
        ):
            lo, hi = bisect.bisect_left(xs, x - r), bisect.bisect_left(xs, x + r)
            d = points[lo:hi] - centre
            swept[lo:hi] |= np.einsum("nd,nd->n", d, d) < reach2
        if self.spring is not None:
            # the sponge's spring force: what the tool presses with, without contact-solver jitter
            q = self.data.qpos[self.model.jnt_qposadr[self.spring]]
            self.spring_forces.append(float(-self.model.jnt_stiffness[self.spring] * q))

    def _surface_normal(self, p_world):
        pos = self.data.geom_xpos[self.surface_geom]
        R = self.data.geom_xmat[self.surface_geom].reshape(3, 3)
        u, v = (R.T @ (p_world - pos))[:2]
        f, rx, ry = self._height
        e = 2e-3
        u, v = _clip(u, -rx + e, rx - e), _clip(v, -ry + e, ry - e)
        at = f.at
        dzdu = (at(v, u + e) - at(v, u - e)) / (2 * e)
        dzdv = (at(v + e, u) - at(v - e, u)) / (2 * e)
        n = R @ np.array([-dzdu, -dzdv, 1.0])
        return n / math.sqrt(n.dot(n))  # np.linalg.norm of a vector, without its checks

    def result(self) -> dict:
        cov = float(self.swept.mean()) if len(self.swept) else 0.0
        f = np.asarray(self.forces)
        a = np.asarray(self.angles)
        sf = np.asarray(self.spring_forces)
        return {
            "success": bool(cov >= self.min_coverage),
            "coverage": cov,
            "coverage_full_patch": float(self.swept_full.mean()) if len(self.swept_full) else 0.0,
            "sponge_force_mean": float(sf.mean()) if len(sf) else 0.0,
            "sponge_force_std": float(sf.std()) if len(sf) else 0.0,
            "contact_fraction": self.contact_steps / max(self.steps, 1),
            "force_mean": float(f.mean()) if len(f) else 0.0,
            "force_std": float(f.std()) if len(f) else 0.0,
            "force_max": float(f.max()) if len(f) else 0.0,
            "alignment_deg_mean": float(a.mean()) if len(a) else float("nan"),
            "alignment_deg_max": float(a.max()) if len(a) else float("nan"),
        }


def _hfield_interpolator(model, geom: int):
    """(f(v, u) -> local height, rx, ry) of a height-field geom, or None for other geoms."""
    if model.geom_type[geom] != mujoco.mjtGeom.mjGEOM_HFIELD:
        return None
    h = model.geom_dataid[geom]
    rx, ry, top, _ = model.hfield_size[h]
    nr, nc = model.hfield_nrow[h], model.hfield_ncol[h]
    elev = model.hfield_data[model.hfield_adr[h] : model.hfield_adr[h] + nr * nc].reshape(nr, nc) * top
    return _Bilinear(np.linspace(-ry, ry, nr), np.linspace(-rx, rx, nc), elev), rx, ry


def _clip(a, lo: float, hi: float) -> float:
    return min(max(float(a), lo), hi)


def _by_x(points: np.ndarray) -> np.ndarray:
    return points[np.argsort(points[:, 0], kind="stable")]


class _Bilinear:
    """Bilinear interpolation on a regular grid, points (M, 2) inside it: scipy's
    RegularGridInterpolator (method linear) without its per-call checks (~5x cheaper on the 4
    points of a surface normal, asked at every tick in contact)."""

    def __init__(self, ys: np.ndarray, xs: np.ndarray, values: np.ndarray):
        self.ys, self.xs, self.values = ys.tolist(), xs.tolist(), values.tolist()

    def __call__(self, points) -> np.ndarray:
        return np.array([self.at(y, x) for y, x in np.asarray(points, dtype=np.float64).tolist()])

    def at(self, y: float, x: float) -> float:
        """The height at one point (y, x), Python floats."""
        ys, xs, v = self.ys, self.xs, self.values
        i = min(max(bisect.bisect_right(ys, y) - 1, 0), len(ys) - 2)
        j = min(max(bisect.bisect_right(xs, x) - 1, 0), len(xs) - 2)
        ty = (y - ys[i]) / (ys[i + 1] - ys[i])
        tx = (x - xs[j]) / (xs[j + 1] - xs[j])
        return (1 - ty) * ((1 - tx) * v[i][j] + tx * v[i][j + 1]) + ty * ((1 - tx) * v[i + 1][j] + tx * v[i + 1][j + 1])


def surface_points(model, data, geom: int, cell: float = 0.01, margin: float = 0.0) -> np.ndarray:
    """Points on the top of a height-field (or box/plane) geom on a grid of spacing ``cell``, at least
    ``margin`` inside its border, world frame."""
    pos = data.geom_xpos[geom]
    R = data.geom_xmat[geom].reshape(3, 3)
    if model.geom_type[geom] == mujoco.mjtGeom.mjGEOM_HFIELD:
        h = model.geom_dataid[geom]
        rx, ry, top, _ = model.hfield_size[h]
        nr, nc = model.hfield_nrow[h], model.hfield_ncol[h]
        elev = model.hfield_data[model.hfield_adr[h] : model.hfield_adr[h] + nr * nc].reshape(nr, nc)
        xs = np.arange(-rx + margin + cell / 2, rx - margin, cell)
        ys = np.arange(-ry + margin + cell / 2, ry - margin, cell)
        X, Y = np.meshgrid(xs, ys, indexing="xy")
        from scipy.interpolate import RegularGridInterpolator

        # rows run along y, columns along x (MuJoCo's hfield layout)
        f = RegularGridInterpolator((np.linspace(-ry, ry, nr), np.linspace(-rx, rx, nc)), elev)
        Z = f(np.column_stack([Y.ravel(), X.ravel()])) * top
        local = np.column_stack([X.ravel(), Y.ravel(), Z])
    else:
        sx, sy = model.geom_size[geom][:2]
        sz = model.geom_size[geom][2] if model.geom_type[geom] == mujoco.mjtGeom.mjGEOM_BOX else 0.0
        xs = np.arange(-sx + margin + cell / 2, sx - margin, cell)
        ys = np.arange(-sy + margin + cell / 2, sy - margin, cell)
        X, Y = np.meshgrid(xs, ys, indexing="xy")
        local = np.column_stack([X.ravel(), Y.ravel(), np.full(X.size, sz)])
    return pos + local @ R.T


TRACKERS = {"reshelving": ReshelvingMetrics, "dressing": DressingMetrics, "cleaning": CleaningMetrics}
TOOLS = {"reshelving": "gripper", "dressing": "ring", "cleaning": "wiper"}
