"""Space-time search that keeps the acceleration limit, around fixed agents and moving cylinders.

Used by the prioritized planner where its plans cannot be fitted afterwards (scenarios with
boxes or moving cylinders, which the projection has no rows for). A state is a move: the
roadmap edge (or wait) p -> v taken over the last step, so the agent's velocity is known, and
a transition (p -> v) -> (v -> u) is allowed only when the second difference keeps the limit,
``|x_u - 2 x_v + x_p| <= amax dt^2`` (the referee's acceleration row). The search starts in
the wait at the start (at rest before t = 0) and ends in the wait at the goal, held until
t = H-1 (at rest after the end): every plan it returns keeps speed, acceleration, the
roadmap's clearance of cylinders, boxes and walls, and the separations below.

Things to avoid (``movers.Movers``): discs whose centres move piecewise linearly in time, each
with the centre distance it must be kept from: the higher-priority agents and the scenario's
moving cylinders.

The search is a dynamic programme over the time layers, over the moves reached so far (cost:
path length [m] plus ``wait_cost`` per waiting step; ties go to the first found). Moves from
which the goal cannot be reached in the steps left (a fewest-edges field) are pruned, and once
the goal is reached, every move whose cost plus its roadmap distance to the goal is not below
that arrival's; the search ends when no move is left.
"""
from __future__ import annotations

import time

import numpy as np
from scipy.spatial import cKDTree

from .movers import Movers
from .roadmap import Roadmap
from .spacetime import SearchResult

__all__ = ["MoveGraph", "Movers", "search_accel"]


class MoveGraph:
    """The moves of one roadmap and the transitions between them that keep ``accel`` [m]
    (amax dt^2; inf for no limit).

    Moves 0 .. E-1 are the roadmap's CSR entries (v -> indices[p] for p in v's row), E + v the
    wait at v. ``frm``, ``to`` (S,) each move's vertices, ``cost`` (S,) its length (the wait:
    ``wait_cost``); transitions ``src``, ``dst`` (T,) sorted by ``dst``, ``seg`` (D,) where each
    entered move's group starts, ``entered`` (D,) those moves.
    """

    def __init__(self, rm: Roadmap, accel: float, wait_cost: float):
        V, E = rm.n_vertices, len(rm.indices)
        row = np.repeat(np.arange(V), np.diff(rm.indptr))
        self.E, self.V = E, V
        self.frm = np.concatenate([row, np.arange(V)])
        self.to = np.concatenate([rm.indices, np.arange(V)])
        self.cost = np.concatenate([rm.lengths, np.full(V, float(wait_cost))])
        S = E + V
        xy = rm.xy
        if np.isfinite(accel):
            # successors u of move (p -> v): near 2 v - p; then keep those that are moves out of v
            aim = 2 * xy[self.to] - xy[self.frm]
            pairs = cKDTree(aim).sparse_distance_matrix(cKDTree(xy), accel, output_type="ndarray")
            s, u = pairs["i"].astype(np.int64), pairs["j"].astype(np.int64)
        else:
            deg = np.diff(rm.indptr)[self.to] + 1
            s = np.repeat(np.arange(S), deg)
            first = np.cumsum(deg) - deg
            k = np.arange(len(s)) - np.repeat(first, deg)  # 0 .. deg: the wait, then the row
            v = self.to[s]
            u = np.where(k == 0, v, rm.indices[np.minimum(rm.indptr[v] + k - 1, max(E - 1, 0))])
        v = self.to[s]
        nxt = self._move(rm, v, u)
        ok = nxt >= 0
        s, nxt = s[ok], nxt[ok]
        order = np.argsort(nxt, kind="stable")
        self.src, self.dst = s[order], nxt[order]
        starts = np.flatnonzero(np.r_[True, self.dst[1:] != self.dst[:-1]]) if len(self.dst) else np.zeros(0, int)
        self.seg, self.entered = starts, self.dst[starts]

    def _move(self, rm: Roadmap, v: np.ndarray, u: np.ndarray) -> np.ndarray:
        """(K,) the move v -> u (the wait where u == v), -1 where no roadmap edge joins them."""
        V, E = self.V, self.E
        if E:
            keys = np.repeat(np.arange(V), np.diff(rm.indptr)) * V + rm.indices  # sorted (CSR)
            want = v * V + u
            p = np.minimum(np.searchsorted(keys, want), E - 1)
            edge = np.where(keys[p] == want, p, -1)
        else:
            edge = np.full(len(v), -1)
        return np.where(u == v, E + v, edge)

    def moves_out(self, rm: Roadmap, vs: np.ndarray) -> np.ndarray:
        """Every move out of the vertices ``vs``: their CSR entries and their waits."""
        n = np.diff(rm.indptr)[vs]
        p = np.repeat(rm.indptr[vs] - np.cumsum(n) + n, n) + np.arange(int(n.sum()))
        return np.concatenate([p, self.E + vs])


def search_accel(rm: Roadmap, graph: MoveGraph, start: int, goal: int, horizon: int, avoid: Movers,
                 h_len: np.ndarray, h_hops: np.ndarray, *, deadline: float) -> SearchResult:
    """The cheapest path (H,) of roadmap vertices from ``start`` at rest at t = 0 to ``goal``
    held at rest until t = H-1 that keeps the acceleration limit of ``graph`` and clears every
    disc of ``avoid``; ``h_len``, ``h_hops`` (V,) the roadmap distance [m] and fewest edges to
    ``goal`` (``Roadmap.distance_fields``). ``deadline``: a
    ``time.perf_counter()`` value after which it gives up ("time limit")."""
    H = horizon
    E, V = graph.E, graph.V
    S = E + V
    if h_hops[start] > H - 1 or not np.isfinite(h_hops[start]):
        return SearchResult(None, 0, "goal not reachable on the roadmap within the horizon")
    tree = cKDTree(rm.xy)
    goal_move = E + goal
    hold = avoid.hold_ok(rm.xy[goal], H)
    cost = np.full(S, np.inf)
    cost[E + start] = 0.0
    parent = np.full((H, S), -1, np.int32)
    hops_left, len_left = h_hops[graph.to], h_len[graph.to]  # (S,) after each move
    best_t, best_g, expanded = -1, np.inf, 0
    for t in range(H):
        live = np.isfinite(cost)
        expanded += int(live.sum())
        if hold[t] and cost[goal_move] < best_g:
            best_t, best_g = t, float(cost[goal_move])
            # no path through a move whose cost plus the roadmap distance left reaches the
            # best can beat it (the distance is a lower bound on what is left to pay)
            cost[cost + len_left >= best_g] = np.inf
            live = np.isfinite(cost)
        if t == H - 1 or not live.any():
            break
        if time.perf_counter() > deadline:
            return SearchResult(None, expanded, "time limit")
        # only the transitions out of reached moves, still grouped by the move they enter
        tr = np.flatnonzero(live[graph.src])
        src, dst = graph.src[tr], graph.dst[tr]
        cs = cost[src] + graph.cost[dst]
        new = np.full(S, np.inf)
        if len(tr):
            starts = np.flatnonzero(np.r_[True, dst[1:] != dst[:-1]])
            new[dst[starts]] = np.minimum.reduceat(cs, starts)
        new[hops_left > H - 2 - t] = np.inf  # cannot reach the goal in the steps left
        if np.isfinite(best_g):
            new[new + len_left >= best_g] = np.inf
        _block(avoid, t, tree, rm, graph, new)
        nd = new[dst]
        hit = np.flatnonzero((cs == nd) & np.isfinite(nd))
        d = dst[hit]
        first = np.ones(len(d), bool)
        first[1:] = d[1:] != d[:-1]
        parent[t + 1, d[first]] = src[hit[first]]
        cost = new
    if best_t < 0:
        return SearchResult(None, expanded, "no conflict-free path within the horizon")
    path = np.empty(H, np.int64)
    path[best_t:] = goal
    move = goal_move
    for t in range(best_t, 0, -1):
        path[t] = graph.to[move]
        move = parent[t, move]
    path[0] = start
    return SearchResult(path, expanded, "")


def _block(avoid: Movers, t: int, tree: cKDTree, rm: Roadmap, graph: MoveGraph, cost: np.ndarray) -> None:
    """Set to inf (in place) the cost (S,) of every finite move over step t that comes too
    close to a disc of ``avoid``: per disc piece, only the moves out of the roadmap's vertices
    (``tree``) from which a move of at most ``rm.step`` could reach it."""
    for k, vs in avoid.near_pieces(t, tree, rm.step):
        mv = graph.moves_out(rm, vs)
        mv = mv[np.isfinite(cost[mv])]
        if len(mv):
            cost[mv[avoid.moves_blocked(t, k, rm.xy[graph.frm[mv]], rm.xy[graph.to[mv]])]] = np.inf
