"""Space-time search for one agent on a roadmap, around agents whose trajectories are fixed.

States are (vertex, waypoint index t), t = 0 .. H-1 on the scenario's own time grid: a
transition moves along one roadmap edge (at most ``vmax * dt`` long) or waits, and takes one
``dt``. A transition is refused when, moving in a straight line at constant speed, the agent
comes closer to a fixed agent j than ``sep[j]`` at any instant of that step (the relative
motion over one step is a segment; ``pdmsim.constraints.closest_approach`` gives its closest
point). The search ends at the goal vertex at a time from which staying there until t = H-1
is conflict-free, so the goal is held to the end of the horizon. Moving cylinders (``movers``,
a ``movers.Movers`` of them alone) are refused the same way, each step split at their path's
breakpoints.

With many fixed agents a search reads their conflicts from the roadmap group's reservation
table instead (``reservations.Reservations``: the same test, each fixed agent written once for
every search after it); the layered search always does when given one, A* once the table
exists or at least ``RESERVE_MIN_AGENTS`` agents are fixed, and few agents wait to be written
into it. The goal hold and the start are
tested against the fixed agents directly.

Cost: path length [m] plus ``wait_cost`` per waiting step. States that cannot reach the goal
in the steps left (a fewest-edges field) are pruned. Two exact searches: A* (``astar``;
heuristic: the roadmap distance to the goal, a Dijkstra field, admissible and consistent), fast
where few states tie below the optimum, and a dynamic programme over the time layers
(``search_layers``), whose cost is fixed; ``search`` runs the first within a budget, then
the second.
"""
from __future__ import annotations

import heapq
import time
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from pdmsim.constraints import closest_approach

from .movers import Movers
from .reservations import Reservations
from .roadmap import Roadmap


def segment_clear(p0: np.ndarray, p1: np.ndarray, q0: np.ndarray, q1: np.ndarray,
                  sep: np.ndarray) -> np.ndarray:
    """Whether two discs moving p0->p1 and q0->q1 over the same step stay ``sep`` apart.

    Shapes broadcast: p0, p1, q0, q1 (..., 2), sep (...). Returns bool (...).
    """
    d, _ = closest_approach(p0 - q0, p1 - q1)
    return d >= sep


@dataclass
class Obstacles:
    """The fixed agents one search must avoid.

    ``traj`` (J, H, 2) their waypoints, ``sep`` (J,) the required centre distance [m] to each
    (r_i + r_j + 2 margin), ``reach`` (J, H-1) an upper bound on how far apart the two centres
    can be at the start of a step and still meet during it (sep + both step lengths).
    """

    traj: np.ndarray
    sep: np.ndarray
    reach: np.ndarray

    @classmethod
    def build(cls, traj: np.ndarray, sep: np.ndarray, own_step: float) -> "Obstacles":
        traj = np.asarray(traj, float)
        sep = np.asarray(sep, float)
        steps = np.linalg.norm(np.diff(traj, axis=1), axis=-1) if len(traj) else np.zeros((0, 0))
        return cls(traj, sep, sep[:, None] + steps + own_step + 1e-9)

    def goal_hold_ok(self, goal: np.ndarray, H: int) -> np.ndarray:
        """(H,) bool: standing at ``goal`` (2,) from waypoint t to H-1 meets no fixed agent."""
        if not len(self.sep):
            return np.ones(H, bool)
        rel = goal - self.traj  # (J, H, 2)
        d, _ = closest_approach(rel[:, :-1], rel[:, 1:])  # (J, H-1)
        seg_ok = np.all(d >= self.sep[:, None], axis=0)  # (H-1,)
        vert_ok = bool(np.all(np.linalg.norm(rel[:, -1], axis=-1) >= self.sep))
        return hold_from(seg_ok, vert_ok)


def hold_from(seg_ok: np.ndarray, end_ok: bool) -> np.ndarray:
    """(H,) bool: a hold from waypoint t to the last is clear, from ``seg_ok`` (H-1,) (step
    t -> t+1 clear) and ``end_ok`` (the last waypoint clear): every step from t on is clear."""
    ok = np.empty(len(seg_ok) + 1, bool)
    ok[-1] = end_ok
    ok[:-1] = np.logical_and.accumulate(seg_ok[::-1])[::-1] & end_ok
    return ok


@dataclass
class SearchResult:
    vertices: np.ndarray | None  # (H,) roadmap vertex at each waypoint, or None
    expanded: int
    reason: str  # "" on success, else why it failed


# A* expansions allowed per (vertex x layer) of the roadmap before the layered search takes
# over: an expansion cost about 65 us here and a layer about 0.6 us per vertex, so at this
# share A*'s budget costs about what the whole layered search would.
ASTAR_SHARE = 0.01
ASTAR_MIN = 256  # expansions A* may always use
# [m] what the prioritized planner takes off each agent-agent separation (``prioritized``): two
# goals at exactly their separation (capped margins) can compute a hair inside it; the referee
# allows 1e-6 m.
SEPARATION_SLACK = 1e-9
# A* reads the reservation table when at least this many agents are fixed (or the table exists)
# and at most this many wait to be written: writing an agent costs about what testing it
# directly costs over a few thousand expansions.
RESERVE_MIN_AGENTS = 32


def search(rm: Roadmap, start: int, goal: int, horizon: int, fixed: Obstacles,
           h_len: np.ndarray, h_hops: np.ndarray, *, wait_cost: float, deadline: float,
           movers: Movers | None = None, reserved: Reservations | None = None) -> SearchResult:
    """The cheapest conflict-free path from ``start`` at t=0 to ``goal`` held until t = H-1.

    ``h_len``, ``h_hops`` (V,) the roadmap distance fields to ``goal``; ``deadline`` a
    ``time.perf_counter()`` value after which the search gives up. A* first (a few
    expansions where the way is clear), then, past ``ASTAR_SHARE`` expansions per state of the
    (vertex, t) grid, the layered search, whose cost does not depend on how many states tie
    (one 45-cylinder instance at H = 128: 16 s of A* for the prioritized planner).
    ``movers``: moving cylinders to clear as well (None: none). ``reserved``: the fixed agents'
    reservation table of ``rm``'s group, holding exactly the agents of ``fixed`` (None: test
    them directly); ``rm.clearance`` is the agent's clearance in it.
    """
    budget = max(ASTAR_MIN, int(ASTAR_SHARE * rm.n_vertices * horizon))
    use = reserved if (reserved is not None and len(reserved.pending) <= RESERVE_MIN_AGENTS
                       and (reserved.ready or len(fixed.sep) >= RESERVE_MIN_AGENTS)) else None
    res = astar(rm, start, goal, horizon, fixed, h_len, h_hops, wait_cost=wait_cost, deadline=deadline,
                max_expanded=budget, movers=movers, reserved=use)
    if res.reason != "expansion budget":
        return res
    layered = search_layers(rm, start, goal, horizon, fixed, h_len, h_hops, wait_cost=wait_cost, deadline=deadline,
                            movers=movers, reserved=reserved)
    layered.expanded += res.expanded
    return layered


def _refused(rm: Roadmap, start: int, H: int, fixed: Obstacles, h_len: np.ndarray,
             h_hops: np.ndarray) -> SearchResult | None:
    """The failure both searches report before searching, or None."""
    if not np.isfinite(h_len[start]) or h_hops[start] > H - 1:
        return SearchResult(None, 0, "goal not reachable on the roadmap within the horizon")
    if len(fixed.sep) and np.any(np.linalg.norm(fixed.traj[:, 0] - rm.xy[start], axis=-1) < fixed.sep):
        return SearchResult(None, 0, "start overlaps a higher-priority agent")
    return None


def astar(rm: Roadmap, start: int, goal: int, horizon: int, fixed: Obstacles,
          h_len: np.ndarray, h_hops: np.ndarray, *, wait_cost: float, deadline: float,
          max_expanded: int | None = None, movers: Movers | None = None,
          reserved: Reservations | None = None) -> SearchResult:
    """A* in (vertex, t) (arguments as ``search``, ``reserved`` read whenever given); gives up
    with the reason "expansion budget" after ``max_expanded`` expansions (None: no limit)."""
    H = horizon
    xy = rm.xy
    J = len(fixed.sep)
    refused = _refused(rm, start, H, fixed, h_len, h_hops)
    if refused is not None:
        return refused
    try:
        table = reserved.table(deadline) if reserved is not None and J else None
    except TimeoutError:
        return SearchResult(None, 0, "time limit")
    if table is not None:
        slot_of = reserved.slots(rm)
        own = reserved.threshold(rm.clearance - SEPARATION_SLACK)
    hold_ok = _hold_ok(fixed, movers, xy[goal], H)
    moving = movers.on(rm) if movers is not None else None
    # per state v * H + t: the best cost pushed, closed or not, and the state it came from
    g_best = np.full(rm.n_vertices * H, np.inf)
    closed = np.zeros(rm.n_vertices * H, bool)
    parent = np.zeros(rm.n_vertices * H, np.int64)
    counter = 0
    heap = [(float(h_len[start]), 0, counter, start, 0, 0.0)]
    g_best[start * H] = 0.0
    expanded = 0
    while heap:
        f, negt, _, v, t, g = heapq.heappop(heap)
        if closed[v * H + t]:
            continue
        closed[v * H + t] = True
        if v == goal and hold_ok[t]:
            path = np.empty(H, np.int64)
            path[t:] = goal
            node = v * H + t
            while t > 0:
                path[t] = node // H
                node = int(parent[node])
                t = node % H
            path[0] = start
            return SearchResult(path, expanded, "")
        if t >= H - 1:
            continue
        expanded += 1
        if max_expanded is not None and expanded > max_expanded:
            return SearchResult(None, expanded - 1, "expansion budget")
        if expanded % 256 == 0 and time.perf_counter() > deadline:
            return SearchResult(None, expanded, "time limit")
        nb, ln = rm.neighbours(v)
        cand = np.concatenate(([v], nb))
        cost = np.concatenate(([wait_cost], ln))
        keep = h_hops[cand] <= H - 2 - t
        if table is not None:
            row = table[t]
            keep &= np.concatenate(([row[v]], row[slot_of[rm.indptr[v]:rm.indptr[v + 1]]])) >= own
        elif J:
            near = np.linalg.norm(fixed.traj[:, t] - xy[v], axis=-1) < fixed.reach[:, t]
            if near.any():
                q0 = fixed.traj[near, t]
                q1 = fixed.traj[near, t + 1]
                clear = segment_clear(xy[v][None, None], xy[cand][:, None], q0[None], q1[None],
                                      fixed.sep[near][None])
                keep &= clear.all(axis=1)
        blocked = None if moving is None else moving.out_of(t, v)
        if blocked is not None:
            keep &= ~blocked
        t1 = t + 1
        gs = g + cost
        keys = cand * H + t1
        # push a successor when it is not closed and this reaches it cheaper than any push before
        sel = np.flatnonzero(keep & ~closed[keys] & (g_best[keys] > gs))
        if not len(sel):
            continue
        g_best[keys[sel]] = gs[sel]
        parent[keys[sel]] = v * H + t
        fs = gs[sel] + h_len[cand[sel]]
        for u, gu, fu in zip(cand[sel].tolist(), gs[sel].tolist(), fs.tolist()):
            counter += 1
            heapq.heappush(heap, (fu, -t1, counter, u, t1, gu))
    return SearchResult(None, expanded, "no conflict-free path within the horizon")


class _InEdges:
    """A roadmap's transitions grouped by the vertex they enter: for each vertex u, first its
    wait (u -> u), then its neighbours (the roadmap is symmetric: the edges into u are those out
    of it). ``src``, ``dst``, ``cost`` (E + V,); ``seg`` (V,) where u's group starts; ``out``
    (E,) the position here of each CSR edge v -> indices[p], ``wait`` (V,) of each vertex's
    wait; ``deg`` (V,) the roadmap's degrees."""

    def __init__(self, rm: Roadmap, wait_cost: float):
        V = rm.n_vertices
        self.deg = deg = np.diff(rm.indptr)
        self.seg = np.concatenate(([0], np.cumsum(deg + 1)[:-1]))
        self.dst = np.repeat(np.arange(V), deg + 1)
        self.wait = self.seg.copy()
        n = int(deg.sum()) + V
        self.src = np.empty(n, np.int64)
        self.cost = np.empty(n)
        self.src[self.wait], self.cost[self.wait] = np.arange(V), wait_cost
        row = np.repeat(np.arange(V), deg)  # the CSR row of each roadmap entry
        slot = self.wait[row] + 1 + (np.arange(len(row)) - rm.indptr[row])  # after the row's wait
        self.src[slot], self.cost[slot] = rm.indices, rm.lengths
        # Entry p, read as the edge row[p] -> indices[p], enters indices[p]'s group at the slot
        # whose source is row[p]: find it by (group, source) keys, sorted by construction.
        keys = row * V + rm.indices  # (group, source) of each slot, in slot order
        self.out = slot[np.searchsorted(keys, rm.indices * V + row)]


def search_layers(rm: Roadmap, start: int, goal: int, horizon: int, fixed: Obstacles,
                  h_len: np.ndarray, h_hops: np.ndarray, *, wait_cost: float, deadline: float,
                  movers: Movers | None = None, reserved: Reservations | None = None) -> SearchResult:
    """The same search as ``astar`` (same transitions, cost and goal rule), by dynamic
    programming over the time layers instead of a heap.

    Every transition takes one step, so the cheapest cost of every (vertex, t) follows from
    layer t's in one vectorised pass over the roadmap's edges; its work is fixed (V H edges),
    where A*'s grows with how many states tie below the optimum (on a fine time grid among
    many cylinders, hundreds of thousands of Python heap pops). Ties between paths of equal
    cost go to the one that waits first. ``expanded`` counts the layers' vertices with a
    finite cost. ``reserved``: as in ``search`` (read whenever given).
    """
    H, xy, J = horizon, rm.xy, len(fixed.sep)
    V = rm.n_vertices
    refused = _refused(rm, start, H, fixed, h_len, h_hops)
    if refused is not None:
        return refused
    hold_ok = _hold_ok(fixed, movers, xy[goal], H)
    E = _InEdges(rm, wait_cost)
    try:
        table = reserved.table(deadline) if reserved is not None and J else None
    except TimeoutError:
        return SearchResult(None, 0, "time limit")
    if table is not None:
        slot = np.empty(len(E.src), np.int64)  # each transition's slot in the table
        slot[E.wait], slot[E.out] = np.arange(V), reserved.slots(rm)
        own = reserved.threshold(rm.clearance - SEPARATION_SLACK)
    tree = cKDTree(xy) if (J and table is None) or movers is not None else None
    cost = np.full(V, np.inf)
    cost[start] = 0.0
    parent = np.full((H, V), -1, np.int32)  # the vertex each state was reached from
    best_t, best_g, expanded = -1, np.inf, 0
    for t in range(H):
        expanded += int(np.isfinite(cost).sum())
        if hold_ok[t] and cost[goal] < best_g:
            best_t, best_g = t, float(cost[goal])
        # costs only grow along a path: no later arrival can be cheaper than this layer's least
        if t == H - 1 or best_g <= cost.min():
            break
        if time.perf_counter() > deadline:
            return SearchResult(None, expanded, "time limit")
        cand = cost[E.src] + E.cost
        if table is not None:
            cand[table[t][slot] < own] = np.inf
        elif J:
            _block(cand, E, rm, tree, fixed, t, cost)
        if movers is not None:
            _block_movers(cand, E, rm, tree, movers, t, cost)
        new = np.minimum.reduceat(cand, E.seg)
        new[h_hops > H - 2 - t] = np.inf  # cannot reach the goal in the steps left
        hit = np.flatnonzero((cand == new[E.dst]) & np.isfinite(cand))
        u = E.dst[hit]  # the vertex each transition enters
        first = np.ones(len(u), bool)
        first[1:] = u[1:] != u[:-1]  # its cheapest, the wait when that ties
        parent[t + 1, u[first]] = E.src[hit[first]]
        cost = new
    if best_t < 0:
        return SearchResult(None, expanded, "no conflict-free path within the horizon")
    path = np.empty(H, np.int64)
    path[best_t:] = goal
    for t in range(best_t, 0, -1):
        path[t - 1] = parent[t, path[t]]
    return SearchResult(path, expanded, "")


def _block(cand: np.ndarray, E: _InEdges, rm: Roadmap, tree, fixed: Obstacles, t: int,
           cost: np.ndarray) -> None:
    """Set to inf the transitions t -> t+1 that come too close to a fixed agent (in place):
    only those out of reached vertices within a fixed agent's ``reach`` are tested."""
    near = tree.query_ball_point(fixed.traj[:, t], fixed.reach[:, t])
    for j, vs in enumerate(near):
        vs = np.asarray(vs, np.int64)
        vs = vs[np.isfinite(cost[vs])]
        if not len(vs):
            continue
        # each vertex's wait, then its out-edges (CSR positions p)
        n_out = E.deg[vs]
        p = np.repeat(rm.indptr[vs] - np.cumsum(n_out) + n_out, n_out) + np.arange(int(n_out.sum()))
        v_of = np.concatenate([vs, np.repeat(vs, n_out)])
        u_of = np.concatenate([vs, rm.indices[p]])
        slots = np.concatenate([E.wait[vs], E.out[p]])
        ok = segment_clear(rm.xy[v_of], rm.xy[u_of], fixed.traj[j, t], fixed.traj[j, t + 1], fixed.sep[j])
        cand[slots[~ok]] = np.inf


def _out_transitions(E: _InEdges, rm: Roadmap, vs: np.ndarray):
    """(from (K,), to (K,), slot (K,)): the transitions out of vertices vs, each one's wait,
    then its out-edges (CSR positions), with their slots in ``E``."""
    n_out = E.deg[vs]
    p = np.repeat(rm.indptr[vs] - np.cumsum(n_out) + n_out, n_out) + np.arange(int(n_out.sum()))
    return (np.concatenate([vs, np.repeat(vs, n_out)]), np.concatenate([vs, rm.indices[p]]),
            np.concatenate([E.wait[vs], E.out[p]]))


def _block_movers(cand: np.ndarray, E: _InEdges, rm: Roadmap, tree, movers: Movers, t: int,
                  cost: np.ndarray) -> None:
    """As ``_block`` for the moving cylinders: per piece of step t, the transitions out of
    reached vertices within its reach (``Movers.near_pieces``)."""
    for k, vs in movers.near_pieces(t, tree, rm.step):
        vs = vs[np.isfinite(cost[vs])]
        if len(vs):
            v_of, u_of, slots = _out_transitions(E, rm, vs)
            cand[slots[movers.moves_blocked(t, k, rm.xy[v_of], rm.xy[u_of])]] = np.inf


def _hold_ok(fixed: Obstacles, movers: Movers | None, goal: np.ndarray, H: int) -> np.ndarray:
    """(H,) bool: standing at ``goal`` from waypoint t to H-1 meets no fixed agent nor mover."""
    ok = fixed.goal_hold_ok(goal, H)
    return ok if movers is None else ok & movers.hold_ok(goal, H)
