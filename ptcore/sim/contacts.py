"""The contact list of the simulation state at one instant, read once for all who need it.

The replay's recorder and its task tracker run at the same instants and walk the same contacts.
The bindings build a new array for every field read of ``data.contact`` and every
``mj_contactForce`` is a Python call, so a :class:`ContactSnapshot` reads the fields once per
instant and computes each contact's force at most once, for whoever asks first.

An instant is identified by ``data.time``, ``data.ncon`` and MuJoCo's counts of collision and
constraint passes (``data.timer[...].number``, counted whether or not timing is on): a step, a
``mj_forward`` or a collision pass alone all move the key, so that a snapshot never serves the
contacts of an earlier state.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

FEW_CONTACTS = 12  # up to this many contacts an instant, the geom-pair lookup runs on Python ints
_NO_INDEX, _NO_FORWARD = np.zeros(0, dtype=np.intp), np.zeros(0, dtype=bool)


class ContactSnapshot:
    """The contacts of ``data`` now: call :meth:`refresh` at each instant, then read.

    Attributes after ``refresh()`` (valid until the state changes; copy what you keep):
    ncon; geom (ncon, 2) geom ids; efc_address (ncon,); active (ncon,) bool, efc_address >= 0
    (the contacts that carry a force); dist (ncon,); frame (ncon, 9) rows: normal, tangents;
    pos (ncon, 3). With ncon 0 the arrays are empty."""

    def __init__(self, model, data):
        self.model, self.data = model, data
        # live views of MuJoCo's counters (mjTimerStat of data)
        self._collisions = data.timer[mujoco.mjtTimer.mjTIMER_POS_COLLISION]
        self._solves = data.timer[mujoco.mjtTimer.mjTIMER_CONSTRAINT]
        self._key = None
        self.ncon = 0
        self.geom = np.zeros((0, 2), dtype=np.int32)
        self.efc_address = np.zeros(0, dtype=np.int32)
        self.active = np.zeros(0, dtype=bool)
        self.dist = np.zeros(0)
        self.frame = np.zeros((0, 9))
        self.pos = np.zeros((0, 3))
        self._force = None
        self._known = None
        self._pair_id = None
        self._rows = None  # the contacts' table rows as Python ints (few contacts)
        self._pairs = None  # geom as Python ints
        self._table_size = model.ngeom**2 + 1  # of the model's GeomPairs tables

    def refresh(self) -> ContactSnapshot:
        """Read the contacts when the state is not the one last read; returns self."""
        d = self.data
        key = (d.time, d.ncon, self._collisions.number, self._solves.number)
        if key == self._key:
            return self
        self._key = key
        self.ncon = n = key[1]
        self._force = self._known = self._pair_id = self._rows = self._pairs = None
        if n:
            con = d.contact
            self.geom = con.geom
            self.efc_address = con.efc_address
            self.active = self.efc_address >= 0
            self.dist = con.dist
            self.frame = con.frame
            self.pos = con.pos
        else:
            self.geom, self.efc_address, self.active = self.geom[:0], self.efc_address[:0], self.active[:0]
            self.dist, self.frame, self.pos = self.dist[:0], self.frame[:0], self.pos[:0]
        return self

    def geom_pairs(self) -> list:
        """``geom`` as a list of [geom1, geom2] Python ints (made once per instant)."""
        if self._pairs is None:
            self._pairs = self.geom.tolist()
        return self._pairs

    def _between_few(self, codes: list, ngeom: int):
        """:meth:`between` on Python ints for a few contacts (numpy's calls cost more there)."""
        rows = self._rows
        if rows is None:
            # each contact's row in the tables, inactive ones on the trailing 0
            last = ngeom * ngeom
            rows = self._rows = [
                g1 * ngeom + g2 if adr >= 0 else last
                for (g1, g2), adr in zip(self.geom_pairs(), self.efc_address.tolist(), strict=True)
            ]
        idx, forward = [], []
        for i, row in enumerate(rows):
            c = codes[row]
            if c:
                idx.append(i)
                forward.append(c > 0)
        if not idx:
            return _NO_INDEX, _NO_FORWARD
        return np.array(idx, dtype=np.intp), np.array(forward, dtype=bool)

    def forces(self, idx: np.ndarray) -> np.ndarray:
        """(len(idx), 6) ``mj_contactForce`` of the contacts ``idx`` (indices of active contacts):
        normal force, tangential forces, torques, in the contact frame, force of geom1 on geom2."""
        if self._force is None:
            self._force = np.empty((self.ncon, 6))
            self._known = np.zeros(self.ncon, dtype=bool)
            todo = idx
        else:
            todo = idx[~self._known[idx]]
        m, d, f = self.model, self.data, self._force
        for i in todo.tolist():
            mujoco.mj_contactForce(m, d, i, f[i])
        self._known[todo] = True
        return f[idx]

    def between(self, pairs: GeomPairs):
        """(idx, forward): the active contacts between two geom sets (:class:`GeomPairs`), in
        contact order, and for each whether geom1 is in the first set (and geom2 in the second)."""
        table = pairs.table
        if table is not None:
            ngeom = self.model.ngeom
            if len(table) != self._table_size:
                raise ValueError(f"GeomPairs: masks over {math.isqrt(len(table) - 1)} geoms, the model has {ngeom}")
            if self.ncon <= FEW_CONTACTS:
                return self._between_few(pairs.codes(), ngeom)
            pair_id = self._pair_id
            if pair_id is None:
                # the contacts' rows in every GeomPairs table of the model, inactive ones on its trailing 0
                pair_id = self._pair_id = self.geom[:, 0] * ngeom + self.geom[:, 1]
                if not self.active.all():
                    pair_id[~self.active] = ngeom**2
            code = table.take(pair_id)
            idx = code.nonzero()[0]
            return idx, code[idx] > 0
        g1, g2 = self.geom[:, 0], self.geom[:, 1]
        in_a, in_b = pairs.in_a, pairs.in_b
        forward = in_a[g1] & in_b[g2]
        idx = ((forward | (in_a[g2] & in_b[g1])) & self.active).nonzero()[0]
        return idx, forward[idx]


class GeomPairs:
    """Two geom sets, masks (ngeom,) over the geom ids, as a lookup of geom pairs: ``table``
    (ngeom * ngeom + 1,) flat, +1 where geom1 is in ``in_a`` and geom2 in ``in_b``, -1 the other way
    round, 0 otherwise and at the end (one ``take`` per instant instead of four masks; masks only
    for models of more than ``MAX_TABLE`` geoms)."""

    MAX_TABLE = 2048

    def __init__(self, in_a: np.ndarray, in_b: np.ndarray):
        self.in_a, self.in_b = np.asarray(in_a, dtype=bool), np.asarray(in_b, dtype=bool)
        n = len(self.in_a)
        self.table = None
        self._codes = None
        if n <= self.MAX_TABLE:
            forward = self.in_a[:, None] & self.in_b[None, :]
            self.table = np.append(np.where(forward, 1, np.where(forward.T, -1, 0)).ravel(), 0).astype(np.int8)

    def codes(self) -> list:
        """``table`` as a list of Python ints (made once)."""
        if self._codes is None:
            self._codes = self.table.tolist()
        return self._codes
