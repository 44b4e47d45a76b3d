"""Space-time search that keeps the acceleration limit, around fixed agents and moving cylinders.

Used by the prioritized planner where its plans cannot be fitted afterwards (scenarios with
boxes or moving cylinders, which the projection has no rows for). A state is a move: the
roadmap edge (or wait) p -> v taken over the last step, so the agent's velocity is known, and
a transition (p -> v) -> (v -> u) is allowed only when the second difference keeps the limit,
``|x_u - 2 x_v + x_p| <= amax dt^2`` (the referee's acceleration row). The search starts in
the wait at the start (at rest before t = 0) and ends in the wait at the goal, held until
t = H-1 (at rest after the end): every plan it returns keeps speed, acceleration, the
roadmap's clearance of cylinders, boxes and walls, and the separations below.

Things to avoid (``Movers``): discs whose centres move piecewise linearly in time, each with
the centre distance it must be kept from: the higher-priority agents (straight between their
waypoints) and the scenario's moving cylinders (split at their path's breakpoints inside a
step, so a mover that turns between two waypoints is followed exactly). A move over step t is
refused when, the agent moving straight at constant speed, it comes closer than that
distance to any of them at any instant of the step (``closest_approach`` per piece).

The search is a dynamic programme over the time layers, over the moves reached so far (cost:
path length [m] plus ``wait_cost`` per waiting step; ties go to the first found). Moves from
which the goal cannot be reached in the steps left (a fewest-edges field) are pruned, and once
the goal is reached, every move whose cost plus its roadmap distance to the goal is not below
that arrival's; the search ends when no move is left.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from pdmsim.geometry import closest_approach

from .roadmap import Roadmap
from .spacetime import SearchResult


@dataclass
class Movers:
    """Moving discs to avoid, as pieces of linear motion per step.

    For step t (0 .. H-2), ``pieces[t]`` is a tuple (tau0 (P,), tau1 (P,), q0 (P, 2), q1 (P, 2),
    sep (P,)): over the fraction [tau0, tau1] of the step the disc's centre moves q0 -> q1, and
    the agent's centre must stay ``sep`` [m] from it. ``final`` (F, 2), ``final_sep`` (F,):
    the centres at t = H-1 and their distances (for the goal hold).
    """

    pieces: list
    final: np.ndarray
    final_sep: np.ndarray

    @classmethod
    def build(cls, H: int, dt: float, agents: np.ndarray, agent_sep: np.ndarray,
              mover_paths=(), mover_sep: np.ndarray | None = None) -> "Movers":
        """``agents`` (J, H, 2) the fixed agents' waypoints, ``agent_sep`` (J,); ``mover_paths``
        Mm arrays (K, 3) of [t, x, y] (``pdmsim.geometry.mover_positions``), ``mover_sep``
        (Mm,)."""
        from pdmsim.geometry import mover_positions

        agents = np.asarray(agents, float).reshape(-1, H, 2)
        agent_sep = np.asarray(agent_sep, float).reshape(-1)
        mover_sep = np.zeros(0) if mover_sep is None else np.asarray(mover_sep, float).reshape(-1)
        pieces = []
        for t in range(H - 1):
            t0, t1 = t * dt, (t + 1) * dt
            a0, a1, s, q0, q1 = [np.zeros(len(agent_sep))], [np.ones(len(agent_sep))], [agent_sep], \
                [agents[:, t]], [agents[:, t + 1]]
            for m, path in enumerate(mover_paths):
                inner = path[:, 0][(path[:, 0] > t0) & (path[:, 0] < t1)]
                ts = np.concatenate(([t0], inner, [t1]))
                pos = mover_positions([path], ts)[:, 0]
                k = len(ts) - 1
                a0.append((ts[:-1] - t0) / dt)
                a1.append((ts[1:] - t0) / dt)
                q0.append(pos[:-1])
                q1.append(pos[1:])
                s.append(np.full(k, mover_sep[m]))
            pieces.append((np.concatenate(a0), np.concatenate(a1), np.concatenate(q0).reshape(-1, 2),
                           np.concatenate(q1).reshape(-1, 2), np.concatenate(s)))
        final = [agents[:, -1]]
        if len(mover_paths):
            final.append(mover_positions(mover_paths, [(H - 1) * dt])[0])
        return cls(pieces, np.concatenate(final).reshape(-1, 2), np.concatenate([agent_sep, mover_sep]))

    def blocked(self, t: int, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """(K,) bool: the agent moving a -> b (K, 2) over step t comes too close to a disc."""
        tau0, tau1, q0, q1, sep = self.pieces[t]
        out = np.zeros(len(a), bool)
        if not len(sep) or not len(a):
            return out
        for k in range(len(sep)):  # few discs; all moves at once per disc piece
            p0 = a + tau0[k] * (b - a)
            p1 = a + tau1[k] * (b - a)
            d, _ = closest_approach(p0 - q0[k], p1 - q1[k])
            out |= d < sep[k]
        return out

    def block(self, t: int, tree: cKDTree, step: float, xy: np.ndarray, graph: "MoveGraph",
              rm: Roadmap, cost: np.ndarray) -> None:
        """Set to inf (in place) the cost (S,) of every finite move over step t that comes
        too close to a disc: per disc piece, only the moves out of the vertices of ``tree``
        (the roadmap's) from which a move of at most ``step`` [m] could reach it."""
        tau0, tau1, q0, q1, sep = self.pieces[t]
        if not len(sep):
            return
        reach = sep + np.linalg.norm(q1 - q0, axis=1) + step + 1e-9
        for k, vs in enumerate(tree.query_ball_point(q0, reach)):
            if not vs:
                continue
            mv = graph.moves_out(rm, np.asarray(vs, np.int64))
            mv = mv[np.isfinite(cost[mv])]
            if not len(mv):
                continue
            a, b = xy[graph.frm[mv]], xy[graph.to[mv]]
            d, _ = closest_approach(a + tau0[k] * (b - a) - q0[k], a + tau1[k] * (b - a) - q1[k])
            cost[mv[d < sep[k]]] = np.inf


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
    hold = _hold_ok(rm.xy[goal], avoid, H)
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
        avoid.block(t, tree, rm.step, rm.xy, graph, rm, new)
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


def _hold_ok(goal: np.ndarray, avoid: Movers, H: int) -> np.ndarray:
    """(H,) bool: standing at ``goal`` (2,) from waypoint t to H-1 clears every disc."""
    step_ok = np.ones(H - 1, bool)
    for t, (_, _, q0, q1, sep) in enumerate(avoid.pieces):  # a point against each piece
        if len(sep):
            d, _ = closest_approach(goal - q0, goal - q1)
            step_ok[t] = bool(np.all(d >= sep))
    end_ok = bool(np.all(np.linalg.norm(avoid.final - goal, axis=1) >= avoid.final_sep))
    ok = np.empty(H, bool)
    ok[-1] = end_ok
    ok[:-1] = np.logical_and.accumulate(step_ok[::-1])[::-1] & end_ok
    return ok
