"""Space-time reservations of the fixed agents on one roadmap group, for every clearance at once.

The prioritized planner searches each agent around the agents planned before it. Testing a
transition against each of them in every search costs (agents searched) x (agents fixed); here
each fixed agent is written once into a table over the group's transitions, and every later
search of any class of the group reads it.

Transitions (slots) of a ``roadmap.RoadmapGroup`` with V vertices and E candidate edges: slot
v < V is the wait at vertex v, slot V + p the move along candidate edge p (its CSR entry,
``Roadmap.entry`` for a class's roadmap). ``table[t, slot]`` is the least, over the fixed
agents j, of the closest approach [m] between a disc making that transition over step t (at
constant speed, t = 0 .. H-2) and agent j's centre moving straight between its waypoints t and
t + 1, minus j's clearance ``clear_j`` over that step (one number per agent, or one per
step). An agent of clearance c may take the transition iff the value is at least c: the test
of ``spacetime.segment_clear`` with the separation c + clear_j, against every fixed agent at
once. Values are float32 rounded down, and a search compares them
with its clearance rounded down too (``threshold``): a transition that keeps its separation is
never refused (a start or goal at exactly the separation from another agent's, as capped
margins make them, stays usable), and one that is let through misses it by less than float32's
precision (a few nanometres, far inside the referee's tolerance).

Work per fixed agent: only the (transition, step) pairs that could come within the group's
largest clearance + clear_j are evaluated (a bucket grid over the midpoints of the waits and of
the undirected edges, with their half lengths; both directions of an edge are evaluated
together), and a run of identical steps (an agent at rest) is evaluated once and written to
every step of the run (a run ends where the agent's clearance changes too). Agents are queued
by ``add`` and written when a search first reads the table (``table``), so a search that never
reads it costs nothing.

Dropping agents (``drop``). The least over the agents cannot be undone entry by entry, so a drop
sets every entry a dropped agent reaches to inf and writes again, at those steps only, each
remaining agent whose reach can share an entry with it there (the reach of a step: the
transitions whose midpoints lie within the two motions' half lengths, the longest transition's
half length and the group's largest clearance + the agent's of it). Writing an agent twice
leaves the table as it was (the least of equal values), so the table after a drop equals, bit
for bit, the table written from the remaining agents alone.
"""
from __future__ import annotations

import time

import numpy as np

from pdmsim.geometry import closest_distance_xy

from .roadmap import Roadmap, RoadmapGroup


class Reservations:
    """The table of one group (``group``) over a horizon of ``horizon`` waypoints; see the module
    docstring. ``pending``: the agents added and not yet written, ``written``: those written
    into the table (each key -> its waypoints (H, 2) [m] and clearances (H-1,) [m])."""

    def __init__(self, group: RoadmapGroup, horizon: int):
        self.group, self.H = group, int(horizon)
        self.c_hi = float(group.clearances[1])
        self.pending: dict = {}  # key -> (waypoints (H, 2), clearances (H-1,)): added, not written
        self.written: dict = {}  # the same for the agents written into the table
        self._table: np.ndarray | None = None
        self._buffer: np.ndarray | None = None  # the table's memory, kept across resets
        self._geometry = None

    @property
    def ready(self) -> bool:
        """Whether the table exists (a search has read it since the last ``reset``)."""
        return self._table is not None

    def reset(self) -> None:
        """Forget every agent (a new priority order)."""
        self.pending.clear()
        self.written.clear()
        self._table = None

    def add(self, traj: np.ndarray, clear, key) -> None:
        """Queue a fixed agent: waypoints ``traj`` (H, 2) [m], clearance ``clear`` [m], a
        number or (H-1,) one per step; ``key`` (hashable: the agent's index) names it for
        ``drop``."""
        if key in self.pending or key in self.written:
            raise ValueError(f"agent {key!r} is already in the reservation table")
        c = np.broadcast_to(np.asarray(clear, float), (self.H - 1,)).copy()
        self.pending[key] = (np.array(traj, float).reshape(self.H, 2), c)

    def drop(self, keys, deadline: float | None = None) -> None:
        """Take the agents ``keys`` out of the table (module docstring): afterwards it equals
        the table written from the others alone. ``deadline`` (``time.perf_counter()``
        seconds): ``TimeoutError`` once passed, checked between agents; the table is then
        forgotten and every remaining agent queued again (the next ``table`` writes it afresh)."""
        gone = []
        for k in keys:
            if k in self.pending:
                del self.pending[k]
            elif k in self.written:
                gone.append(self.written.pop(k))
            else:
                raise KeyError(f"agent {k!r} is not in the reservation table")
        if not gone or self._table is None:
            return
        try:
            self._rewrite(gone, deadline)
        except TimeoutError:
            self.pending = {**self.written, **self.pending}
            self.written.clear()
            self._table = None
            raise

    def _rewrite(self, gone: list[tuple[np.ndarray, np.ndarray]], deadline: float | None) -> None:
        """Erase the agents ``gone`` (waypoints (H, 2), clearances (H-1,)) from the table and write
        again the remaining ones where they may share an entry with them (``drop``)."""

        def check() -> None:
            if deadline is not None and time.perf_counter() > deadline:
                raise TimeoutError("time limit while dropping agents from the reservation table")

        items = self._slot_geometry()
        for traj, c in gone:
            check()
            self._write(traj, c, erase=True)
        rest = list(self.written.values())
        if not rest:
            return
        mid_d, half_d, c_d = _motions([g[0] for g in gone], [g[1] for g in gone])  # (K, H-1, ...)
        mid_r, half_r, c_r = _motions([r[0] for r in rest], [r[1] for r in rest])  # (J, H-1, ...)
        reach_d = half_d + c_d.max(axis=1, keepdims=True)
        reach_r = half_r + c_r.max(axis=1, keepdims=True) + 2 * (items.hmax + self.c_hi) + 1e-6
        steps = np.zeros(half_r.shape, bool)  # (J, H-1) the steps at which each one may share an entry
        for k in range(len(gone)):
            check()
            d = np.hypot(mid_r[..., 0] - mid_d[k, :, 0], mid_r[..., 1] - mid_d[k, :, 1])
            steps |= d <= reach_r + reach_d[k]
        for (traj, c), at in zip(rest, steps):
            if at.any():
                check()
                self._write(traj, c, steps=at)

    def table(self, deadline: float | None = None) -> np.ndarray:
        """(H-1, V + E) float32, every queued agent written. ``deadline``
        (``time.perf_counter()`` seconds): ``TimeoutError`` once passed, checked between agents
        (those written stay written)."""
        if self._table is None:
            if self._buffer is None:
                self._buffer = np.empty((self.H - 1, self.group.n_vertices + len(self.group.indices)), np.float32)
            self._buffer.fill(np.inf)
            self._table = self._buffer
        while self.pending:
            if deadline is not None and time.perf_counter() > deadline:
                raise TimeoutError("time limit while writing the reservation table")
            key = next(iter(self.pending))
            self._write(*self.pending[key])
            self.written[key] = self.pending.pop(key)
        return self._table

    @staticmethod
    def threshold(clearance: float) -> np.float32:
        """``clearance`` [m] rounded down to float32: a transition is free for it where the
        table holds at least this."""
        return _down32(np.array([clearance]))[0]

    def slots(self, rm: Roadmap) -> np.ndarray:
        """(E_rm,) the slot of each CSR entry of ``rm``, a roadmap cut from the group (its waits
        are slots 0 .. V-1)."""
        return self.group.n_vertices + rm.entry

    def _slot_geometry(self) -> "_Items":
        if self._geometry is None:
            self._geometry = _Items(self.group, self.c_hi)
        return self._geometry

    def _write(self, traj: np.ndarray, clear: np.ndarray, steps: np.ndarray | None = None,
               erase: bool = False) -> None:
        """Write one agent (waypoints ``traj`` (H, 2), clearances ``clear`` (H-1,)) into the
        table: at the steps ``steps`` (H-1,) bool only (None: every step); ``erase``: set
        each entry it reaches to inf instead."""
        items = self._slot_geometry()
        H = self.H
        q0, q1 = traj[:-1], traj[1:]  # (H-1, 2) each step's motion
        same = np.all(q0[1:] == q0[:-1], axis=1) & np.all(q1[1:] == q1[:-1], axis=1) & (clear[1:] == clear[:-1])
        if steps is not None:  # runs within the steps to write; every other step a run of its own
            same &= steps[1:] & steps[:-1]
        first = np.flatnonzero(np.concatenate(([True], ~same)))  # the first step of each run
        count = np.diff(np.concatenate([first, [H - 1]]))  # steps in each run
        if steps is not None:  # the runs to write
            use = steps[first]
            first, count = first[use], count[use]
            if not len(first):
                return
        a0, a1, c = q0[first], q1[first], clear[first]
        limit = self.c_hi + float(c.max())  # at or beyond this no clearance of the group is blocked
        r, k = items.near(0.5 * (a0 + a1), 0.5 * np.linalg.norm(a1 - a0, axis=1), limit)
        e = items.rev[k] >= 0  # an edge: its reverse too
        px, py, qx, qy = items.px[k], items.py[k], items.qx[k], items.qy[k]
        x0, y0, x1, y1 = a0[r, 0], a0[r, 1], a1[r, 0], a1[r, 1]
        # each transition's closest approach to the run's motion: forward (p -> q), reverse (q -> p),
        # the reverse worked out for every pair and kept for the edges (cheaper than gathering them)
        d_f = closest_distance_xy(px - x0, py - y0, qx - x1, qy - y1)
        d_r = closest_distance_xy(qx - x0, qy - y0, px - x1, py - y1)[e]
        flat, width = self._table.reshape(-1), self._table.shape[1]
        for run, slot, d in ((r, items.fwd[k], d_f), (r[e], items.rev[k[e]], d_r)):
            val = d - c[run]
            ok = val < self.c_hi
            run, slot, v32 = run[ok], slot[ok], _down32(val[ok])
            n = count[run]  # every step of its run: the (step, slot) entries are distinct
            at = (np.repeat(first[run], n) + ramps(n)) * width + np.repeat(slot, n)
            if erase:
                flat[at] = np.inf
            else:
                flat[at] = np.minimum(flat[at], np.repeat(v32, n))


def _motions(trajs: list[np.ndarray], clears: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(midpoints (K, H-1, 2), half lengths (K, H-1), clearances (K, H-1)) of the steps of the
    agents ``trajs`` (each (H, 2)) with clearances ``clears`` (each (H-1,))."""
    t = np.stack(trajs)
    return 0.5 * (t[:, :-1] + t[:, 1:]), 0.5 * np.linalg.norm(t[:, 1:] - t[:, :-1], axis=-1), np.stack(clears)


def _down32(x: np.ndarray) -> np.ndarray:
    """float64 values ``x`` rounded down to float32."""
    v = x.astype(np.float32)
    up = v > x
    v[up] = np.nextafter(v[up], np.float32(-np.inf))
    return v


def ramps(n: np.ndarray) -> np.ndarray:
    """(sum n,) 0 .. n[0]-1, 0 .. n[1]-1, ...: the offsets of each block of lengths n (K,)."""
    total = int(n.sum())
    return np.arange(total) - np.repeat(np.cumsum(n) - n, n)


class _Items:
    """The group's waits and undirected candidate edges as segments p -> q (coordinates ``px``,
    ``py``, ``qx``, ``qy`` (K,)) with midpoint ``mx``, ``my`` (K,), half length ``half``, slots
    ``fwd`` (p -> q) and ``rev`` (q -> p; -1 for a wait), bucketed on a square grid of cell
    ``cell`` [m]: the items are stored sorted by cell, ``starts`` where each cell's begin."""

    def __init__(self, g: RoadmapGroup, c_hi: float):
        V = g.n_vertices
        row, col = g.rows, g.indices
        up = np.flatnonzero(row < col)
        rev = np.searchsorted(row * V + col, col[up] * V + row[up])  # entries sorted by (row, col)
        p = np.concatenate([g.xy, g.xy[row[up]]])
        q = np.concatenate([g.xy, g.xy[col[up]]])
        fwd = np.concatenate([np.arange(V), V + up])
        rev = np.concatenate([np.full(V, -1), V + rev])
        mid = 0.5 * (p + q)
        half = 0.5 * np.concatenate([np.zeros(V), g.lengths[up]])
        self.hmax = float(half.max()) if len(half) else 0.0
        self.cell = max(self.hmax + c_hi, 1e-3)
        self.lo = mid.min(axis=0) if len(mid) else np.zeros(2)
        ij = np.floor((mid - self.lo) / self.cell).astype(np.int64)
        self.shape = tuple(int(v) + 1 for v in (ij.max(axis=0) if len(ij) else (0, 0)))
        key = ij[:, 0] * self.shape[1] + ij[:, 1]
        order = np.argsort(key, kind="stable")
        self.starts = np.searchsorted(key[order], np.arange(self.shape[0] * self.shape[1] + 1))
        # every array in cell order, each coordinate contiguous (for gathers)
        self.px, self.py, self.qx, self.qy = (np.ascontiguousarray(a[order, k]) for a in (p, q) for k in (0, 1))
        self.mx, self.my = np.ascontiguousarray(mid[order, 0]), np.ascontiguousarray(mid[order, 1])
        self.fwd, self.rev, self.half = fwd[order], rev[order], half[order]

    def near(self, mid: np.ndarray, half: np.ndarray, limit: float) -> tuple[np.ndarray, np.ndarray]:
        """(run (P,), item (P,)): the pairs of runs (segments of midpoint ``mid`` (R, 2) and half
        length ``half`` (R,)) and items whose segments' midpoints are within both half lengths
        + ``limit`` [m]: every pair whose closest approach can be below ``limit``."""
        reach = half + self.hmax + limit + 1e-9
        nx, ny = self.shape
        lo = np.clip(np.floor((mid - reach[:, None] - self.lo) / self.cell).astype(np.int64), 0, [nx - 1, ny - 1])
        hi = np.clip(np.floor((mid + reach[:, None] - self.lo) / self.cell).astype(np.int64), 0, [nx - 1, ny - 1])
        width = hi[:, 0] - lo[:, 0] + 1  # per run, one range of items for each grid column it covers
        run = np.repeat(np.arange(len(mid)), width)
        ix = lo[run, 0] + ramps(width)
        a = self.starts[ix * ny + lo[run, 1]]
        n = self.starts[ix * ny + hi[run, 1] + 1] - a
        ends = np.cumsum(n)
        item = np.arange(int(ends[-1]) if len(ends) else 0) + np.repeat(a - (ends - n), n)  # each range's items
        run = np.repeat(run, n)
        d = np.hypot(self.mx[item] - mid[run, 0], self.my[item] - mid[run, 1])
        ok = d <= half[run] + self.half[item] + limit + 1e-9
        return run[ok], item[ok]
