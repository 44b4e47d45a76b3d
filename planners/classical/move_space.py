"""The moves of one roadmap group and the agents that move on them, for the search on moves
(``move_search``).

A move is the group's wait at vertex v (slot v < V) or its candidate edge p (slot V + p, from
``rows[p]`` to ``indices[p]``): the slots of the reservation table (``reservations``). A
transition (p -> v) -> (v -> u) keeps an acceleration limit a when |x_u - 2 x_v + x_p| <= a;
``MoveSpace.successors`` lists those within the group's largest limit (among the wait at v and
v's candidate edges), each move's worked out when a search first reaches it and kept for every
later search.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from pdmsim.scenario import TOL

from .roadmap import EPS, RoadmapGroup


@dataclass(frozen=True)
class MoveAgent:
    """One agent on a group: ``start``, ``goal`` group vertices; ``step`` [m] its longest move
    (vmax dt), ``accel`` [m] amax dt^2 (inf: none); ``clear`` [m] radius + full margin,
    ``clear_start`` / ``clear_goal`` radius + the margin capped at its start / goal;
    ``wait_cost`` [m] per waiting step."""

    start: int
    goal: int
    step: float
    accel: float
    clear: float
    clear_start: float
    clear_goal: float
    wait_cost: float


class MoveSpace:
    """The moves of one group (``frm``, ``to`` (S,) vertices, ``length`` (S,) [m], ``clear``
    (S,) [m] exact clearance, S = V + E) and the transitions between them within ``cell`` [m]
    of the limit (``successors``)."""

    def __init__(self, group: RoadmapGroup, cell: float):
        g = self.group = group
        V = self.V = g.n_vertices
        self.frm = np.concatenate([np.arange(V), g.rows])
        self.to = np.concatenate([np.arange(V), g.indices])
        self.length = np.concatenate([np.zeros(V), g.lengths])
        self.clear = np.concatenate([g.vclear, g.clear])
        self.cell = max(float(cell), 1e-3)
        self._col = np.append(g.indices, 0)
        self._x, self._y = np.ascontiguousarray(g.xy[:, 0]), np.ascontiguousarray(g.xy[:, 1])
        S = len(self.frm)
        self._off, self._cnt = np.full(S, -1, np.int64), np.zeros(S, np.int64)
        self._succ, self.excess, self._used = np.zeros(0, np.int64), np.zeros(0, np.float32), 0
        # each candidate entry's reverse (the group is symmetric): the edges into a vertex
        self.rev = np.searchsorted(g.rows * V + g.indices, g.indices * V + g.rows)  # the CSR is sorted
        self._costs: dict[float, np.ndarray] = {}
        self._csr: csr_matrix | None = None
        self._from_start: dict[MoveAgent, np.ndarray] = {}
        self._scratch: tuple[np.ndarray, np.ndarray] | None = None

    def successors(self, moves: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(at (P,), b (P,) moves, n (K,)): the transitions a -> b out of ``moves`` (K,) within
        ``cell`` of the limit, grouped by a in the order given (n[k] of them out of moves[k]),
        and their entries in ``excess`` (float32, rounded up: |x_u - 2 x_v + x_p| [m] for
        a = p -> v, b = v -> u). Each move's are worked out when first asked for and kept for
        every later search."""
        off = self._off[moves]
        new = off < 0
        if new.any():
            self._add(np.unique(moves[new]))
            off = self._off[moves]
        n = self._cnt[moves]
        ends = np.cumsum(n)
        # entry j of move m's block is its offset + j: position - the block's start + the offset
        e = np.arange(int(ends[-1]) if len(ends) else 0) + np.repeat(off - (ends - n), n)
        return e, self._succ[e], n

    def _add(self, moves: np.ndarray) -> None:
        # the successors of p -> v are among v's moves: its wait, then its row of candidate edges
        g = self.group
        v, p = self.to[moves], self.frm[moves]
        x, y = self._x, self._y
        first = g.indptr[v]
        n = g.indptr[v + 1] - first + 1
        ends = np.cumsum(n)
        start = ends - n  # each move's wait
        ent = np.arange(ends[-1]) + np.repeat(first - 1 - start, n)  # the candidate entries
        u = self._col[ent]  # (a wait's entry is the one before its row, or -1: the appended 0)
        u[start] = v
        b = self.V + ent
        b[start] = v
        # |x_u - (2 x_v - x_p)|
        d = np.hypot(x[u] - np.repeat(2 * x[v] - x[p], n), y[u] - np.repeat(2 * y[v] - y[p], n))
        keep = d <= self.cell
        cnt = np.add.reduceat(keep, start, dtype=np.int64)
        keep = np.flatnonzero(keep)
        b, d = b[keep], d[keep]
        d32 = d.astype(np.float32)
        low = d32 < d
        d32[low] = np.nextafter(d32[low], np.float32(np.inf))
        n0, add = self._used, len(b)
        if n0 + add > len(self._succ):
            size = max(2 * len(self._succ), n0 + add)
            self._succ = np.concatenate([self._succ[:n0], np.empty(size - n0, np.int64)])
            self.excess = np.concatenate([self.excess[:n0], np.empty(size - n0, np.float32)])
        self._succ[n0:n0 + add] = b
        self.excess[n0:n0 + add] = d32
        self._cnt[moves] = cnt
        self._off[moves] = n0 + np.cumsum(cnt) - cnt
        self._used = n0 + add

    def scratch(self) -> tuple[np.ndarray, np.ndarray]:
        """Two (S,) arrays over the moves, float inf and int64 maximum, made once: scratch for a
        search, which leaves them as it found them."""
        if self._scratch is None:
            S = len(self.frm)
            self._scratch = (np.full(S, np.inf), np.full(S, np.iinfo(np.int64).max))
        return self._scratch

    def move_costs(self, wait_cost: float) -> np.ndarray:
        """(S,) [m] each move's cost: its length, ``wait_cost`` for a wait (kept per value)."""
        if wait_cost not in self._costs:
            c = self.length.copy()
            c[:self.V] = wait_cost
            self._costs[wait_cost] = c
        return self._costs[wait_cost]

    def edges_of(self, a: MoveAgent) -> np.ndarray:
        """(E,) bool: the candidate edges agent ``a`` may take (either direction)."""
        g = self.group
        ok = (g.lengths <= a.step * (1 - 1e-9)) & (g.clear >= a.clear + EPS - TOL)
        for v, c in ((a.start, a.clear_start), (a.goal, a.clear_goal)):
            own = np.arange(g.indptr[v], g.indptr[v + 1])  # its row, and the same edges into it
            use = own[(g.lengths[own] <= a.step * (1 - 1e-9)) & (g.clear[own] >= c - TOL)]
            ok[use] = True
            ok[self.rev[use]] = True
        return ok

    def fields(self, a: MoveAgent, free: np.ndarray | None = None, edges: np.ndarray | None = None,
               source: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(V,) the agent's roadmap distance [m] to its goal (or from ``source``: the roadmap is
        symmetric) over ``edges_of`` (or ``edges``) and (V,) a lower bound on its steps to it
        (distance / step, rounded up); inf where unreachable. ``free`` (S,) bool: only over the
        moves it holds (their waits for the vertices)."""
        g = self.group
        ok = self.edges_of(a) if edges is None else edges
        if free is not None:
            ok = ok & free[self.V:] & free[g.rows] & free[g.indices]
        graph = self._graph()
        graph.data = np.where(ok, g.lengths, np.inf)  # an edge of infinite length is never taken
        h = dijkstra(graph, directed=True, indices=a.goal if source is None else source)
        return h, np.ceil(h / a.step - 1e-9)

    def from_start(self, a: MoveAgent) -> np.ndarray:
        """(V,) [m] the agent's roadmap distance from its start over ``edges_of``, read-only;
        worked out once per agent (a restart searches the same agent again)."""
        if a not in self._from_start:
            h = self.fields(a, source=a.start)[0]
            h.flags.writeable = False
            self._from_start[a] = h
        return self._from_start[a]

    def _graph(self) -> csr_matrix:
        """The group's candidate edges as one (V, V) sparse matrix, built once; ``fields`` sets
        its lengths for each call."""
        if self._csr is None:
            g = self.group
            self._csr = csr_matrix((g.lengths.copy(), g.indices, g.indptr), shape=(self.V, self.V))
        return self._csr
