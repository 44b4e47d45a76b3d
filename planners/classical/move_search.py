"""Space-time search on moves that keeps the acceleration limit, for one agent of a roadmap group.

A state is a move over the last step: slot v < V of a ``roadmap.RoadmapGroup`` is the wait at
vertex v, slot V + p its candidate edge p (``rows[p] -> indices[p]``), the slots of the
reservation table (``reservations``). So the agent's velocity is known, and a transition
(p -> v) -> (v -> u) is allowed only when the second difference keeps the limit,
``|x_u - 2 x_v + x_p| <= amax dt^2`` (the referee's acceleration row); the search starts in
the wait at the start (at rest before t = 0) and ends in the wait at the goal, held until
t = H-1 (at rest after the end). A plan assembled from such paths keeps speed and
acceleration as it is, with no fit.

Margins (``pdmsim.margins``). An agent keeps its full clearance ``clear`` (radius + the largest
margin) on every move but those that rest at or leave its start (``clear_start``, the margin
capped there) and those that arrive at or rest at its goal (``clear_goal``): the referee's
margins, measured from the plan's own rests, are never larger than these, segment by segment
(the smaller of the two waypoints') and waypoint by waypoint. Paths never re-enter their
start, never leave their goal and take at least three steps from start to goal, so the
margins of a path are known from its moves. Where a segment test does not cover a waypoint
(the first waypoint after leaving, the last before arriving), it is tested directly against
the fixed agents (``FixedAgents``).

Obstacles: a move is an edge of the group no longer than the agent's step whose exact clearance
(``RoadmapGroup.clear``) is at least its clearance. Fixed agents: the group's reservation
table (per-step clearances); moving cylinders: ``movers.Movers`` of them alone, one per
clearance.

The search is a dynamic programme over the time layers over the moves with
f = g + h <= B (cost g: path length [m] plus ``wait_cost`` per waiting step; h a guide to the
goal), so each pass visits a tube about the best path; where no path is found within B the
bound grows (``SLACK_GROWTH`` times the slack, at least to the least f cut) and the pass is run
again, each layer cut to the ``BEAM`` moves of least f (four times more after a pass that needed
more), up to a budget of candidate transitions. Guides, in turn: the roadmap distance to the
goal on the agent's own edges (consistent: a path found within B is then the cheapest), where
larger the distance around the fixed agents where they end (``late``: it steers away from
where they will stand, so a path that must slip past them before they arrive comes later),
and, once a search has examined ``GUIDE_WORK`` transitions, the cost to go in time on the
roadmap around the fixed agents, with no acceleration limit (``cost_to_go``, a lower bound).
Moves from which the goal cannot be reached in the steps left are cut (fewest steps >=
distance / step). Ties go to the lowest move.
"""
from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from pdmsim.geometry import closest_approach
from pdmsim.scenario import TOL

from .cost_to_go import cost_to_go
from .move_space import MoveAgent, MoveSpace
from .movers import Movers
from .reservations import Reservations, ramps
from .roadmap import EPS
from .spacetime import SEPARATION_SLACK, SearchResult, hold_from

# The first pass's slack over the start's distance to the goal: this share of it plus this
# many waits; each further pass multiplies it by SLACK_GROWTH (at least to the least f cut).
SLACK_SHARE = 0.002
SLACK_WAITS = 1
SLACK_GROWTH = 2.0
# The first pass keeps at most this many moves a layer (those of least f); a pass that fails
# where it cut some multiplies it by 4, and past BEAM_MAX keeps every move.
BEAM = 2000
BEAM_MAX = 200_000
# A search that has examined this many candidate transitions without a path is guided from then
# on by the cost to go in time (``cost_to_go``).
GUIDE_WORK = 400_000
# [m] The cost to go in time is worked out on the vertices through which a path can be at most
# this much longer than the roadmap distance; the roadmap distance stands for it elsewhere.
CORRIDOR = 1.0
# Candidate transitions one search may examine over all its passes.
MAX_WORK = 30_000_000


@dataclass
class FixedAgents:
    """The agents planned before: ``traj`` (J, H, 2) [m] and ``clear_w`` (J, H) [m] each one's
    radius + margin at every waypoint (``waypoint_clearances``)."""

    traj: np.ndarray
    clear_w: np.ndarray

    def point_ok(self, p: np.ndarray, t: int, clear: float) -> np.ndarray:
        """(K,) bool: points p (K, 2) at waypoint t keep ``clear`` + each agent's clearance."""
        if not len(self.traj):
            return np.ones(len(p), bool)
        q = self.traj[:, t]
        dx, dy = p[:, 0, None] - q[:, 0], p[:, 1, None] - q[:, 1]  # (K, J)
        return np.all(np.sqrt(dx * dx + dy * dy) >= clear + self.clear_w[:, t] - SEPARATION_SLACK, axis=1)

    def hold_ok(self, goal: np.ndarray, clear: float) -> np.ndarray:
        """(H,) bool: standing at ``goal`` (2,) with ``clear`` from waypoint t to H-1 keeps every
        agent's clearance (segments: the smaller of their two waypoints')."""
        H = self.traj.shape[1] if len(self.traj) else self.clear_w.shape[1]
        if not len(self.traj):
            return np.ones(H, bool)
        rel = goal - self.traj
        d, _ = closest_approach(rel[:, :-1], rel[:, 1:])  # (J, H-1)
        seg = np.minimum(self.clear_w[:, :-1], self.clear_w[:, 1:])
        seg_ok = np.all(d >= clear + seg - SEPARATION_SLACK, axis=0)
        end_ok = bool(np.all(np.linalg.norm(rel[:, -1], axis=-1) >= clear + self.clear_w[:, -1] - SEPARATION_SLACK))
        return hold_from(seg_ok, end_ok)


@dataclass
class Waiting:
    """Agents not planned yet, at rest at their starts ``xy`` (U, 2) with clearance ``clear``
    (U,) [m] until waypoint ``until`` (U,): a search keeps clear of them over those first steps,
    which they could not leave any sooner than it takes them to cover their separation twice,
    so that an agent planned later is not run over at its start."""

    xy: np.ndarray
    clear: np.ndarray
    until: np.ndarray

    def blocked(self, t: int, p: np.ndarray, q: np.ndarray, clear: np.ndarray) -> np.ndarray:
        """(K,) bool: moves p -> q (K, 2) over step t with clearances ``clear`` (K,) [m] that come
        within it + an agent's clearance of one still resting at its start then."""
        on = np.flatnonzero(self.until >= t + 1)
        out = np.zeros(len(p), bool)
        for j in on.tolist():  # few agents near one start
            d, _ = closest_approach(p - self.xy[j], q - self.xy[j])
            out |= d < clear + self.clear[j] - SEPARATION_SLACK
        return out

    def crossed(self, path: np.ndarray, clear_w: np.ndarray) -> np.ndarray:
        """(U,) bool: whether ``path`` (H, 2) with clearances ``clear_w`` (H,) [m] (a step keeps
        the smaller of its two waypoints') comes within the separation of each agent over the
        steps it rests at its start, the test of ``blocked``."""
        p, q = path[:-1], path[1:]
        seg = np.minimum(clear_w[:-1], clear_w[1:])
        out = np.zeros(len(self.until), bool)
        for j in range(len(self.until)):
            k = int(self.until[j])  # steps 0 .. k-1
            d, _ = closest_approach(p[:k] - self.xy[j], q[:k] - self.xy[j])
            out[j] = bool(np.any(d < seg[:k] + self.clear[j] - SEPARATION_SLACK))
        return out


def waypoint_clearances(path: np.ndarray, start: np.ndarray, goal: np.ndarray, clear: float,
                        clear_start: float, clear_goal: float) -> np.ndarray:
    """(H,) [m] the clearance a path (H, 2) keeps at each waypoint under the rules above:
    ``clear_start`` over its leading rest at ``start``, ``clear_goal`` over its trailing rest at
    ``goal``, ``clear`` elsewhere."""
    at_s = np.linalg.norm(path - start, axis=1) <= TOL
    at_g = np.linalg.norm(path - goal, axis=1) <= TOL
    out = np.full(len(path), float(clear))
    out[np.cumprod(at_g[::-1])[::-1].astype(bool)] = clear_goal
    out[np.cumprod(at_s).astype(bool)] = clear_start
    return out


def crossing(path: np.ndarray, clear_w: np.ndarray, others: FixedAgents) -> np.ndarray:
    """(J,) bool: whether ``path`` (H, 2) with clearances ``clear_w`` (H,) [m] comes within the
    separation of each agent of ``others`` at a waypoint or between waypoints (a segment keeps
    the smaller clearance of its two ends)."""
    if not len(others.traj):
        return np.zeros(0, bool)
    rel = path - others.traj  # (J, H, 2)
    near = np.any(np.linalg.norm(rel, axis=-1) < clear_w + others.clear_w - SEPARATION_SLACK, axis=1)
    d, _ = closest_approach(rel[:, :-1], rel[:, 1:])
    seg = lambda c: np.minimum(c[..., :-1], c[..., 1:])  # noqa: E731
    return near | np.any(d < seg(clear_w) + seg(others.clear_w) - SEPARATION_SLACK, axis=1)


def paths_clear(path: np.ndarray, clear_w: np.ndarray, others: FixedAgents) -> bool:
    """Whether ``path`` (H, 2) with clearances ``clear_w`` (H,) keeps every agent of ``others``
    at every waypoint and between waypoints (``crossing`` none of them)."""
    return not crossing(path, clear_w, others).any()


def search_moves(space: MoveSpace, a: MoveAgent, h_len: np.ndarray, h_hops: np.ndarray, horizon: int, *,
                 table: np.ndarray | None, late: Callable[[], np.ndarray] | None, fixed: FixedAgents,
                 movers: tuple[Movers, Movers, Movers] | None, deadline: float, waiting: Waiting | None = None,
                 max_work: int = MAX_WORK) -> SearchResult:
    """The cheapest path (H,) of group vertices for agent ``a`` (module docstring). ``h_len``,
    ``h_hops`` (V,) from ``MoveSpace.fields``; ``table`` the group's reservation table holding
    exactly ``fixed`` (None: no agent fixed); ``movers`` the moving cylinders kept at
    ``a.clear``, ``a.clear_start``, ``a.clear_goal`` (three ``Movers``) or None; ``waiting``
    the agents still to plan whose starts to keep clear early on (None: none); ``late`` gives
    the agent's edges (E,) bool (``MoveSpace.edges_of``) and (V,) its distance to the goal
    over those that keep clear of the fixed agents where they end (None: no agent fixed),
    which guides the search where larger than ``h_len`` (a path that slips past before they
    arrive is still found, in a later pass); ``deadline`` a ``time.perf_counter()`` value."""
    H, s, q = horizon, a.start, a.goal
    xy = space.group.xy
    if not np.isfinite(h_len[s]) or h_hops[s] > H - 1:
        return SearchResult(None, 0, "goal not reachable on the roadmap within the horizon")
    if not fixed.point_ok(xy[s][None], 0, a.clear_start)[0]:
        return SearchResult(None, 0, "start overlaps a higher-priority agent")
    hold = fixed.hold_ok(xy[q], a.clear_goal)
    if movers is not None:
        hold &= movers[2].hold_ok(xy[q], H)
    thr = np.array([Reservations.threshold(c - SEPARATION_SLACK) for c in (a.clear, a.clear_start, a.clear_goal)],
                   np.float32)
    edges, h_road = None, h_len
    if late is not None:
        edges, far = late()
        h_len = np.where(np.isfinite(far), np.maximum(h_len, far), h_len)
    hs = np.broadcast_to(h_len, (H, space.V))  # the guide at each waypoint
    ahead = _ahead(hs, h_hops, H)
    work, beam, exact = 0, BEAM, table is None
    rules = _SlotRules(space, a)
    slack = SLACK_SHARE * float(hs[0, s]) + SLACK_WAITS * a.wait_cost
    while True:
        h0 = float(hs[0, s])
        if not np.isfinite(h0):
            return SearchResult(None, work, "no conflict-free path within the horizon")
        path, cut, beamed, n = _pass(space, a, hs, ahead, H, h0 + slack, beam, table, thr, fixed, movers,
                                     waiting, hold, deadline, rules)
        work += n
        if path is not None:
            return SearchResult(path, work, "")
        if cut == -1.0:
            return SearchResult(None, work, "time limit")
        if not np.isfinite(cut) and not beamed and exact:
            return SearchResult(None, work, "no conflict-free path within the horizon")
        if work >= max_work:
            return SearchResult(None, work, "search budget")
        if not exact and (work >= GUIDE_WORK or not np.isfinite(cut)):
            # a hard search: guide it by the cost to go in time on the roadmap (no acceleration)
            # worked out where a path no more than CORRIDOR longer than the roadmap's can pass
            d_s = space.from_start(a)  # over ``edges``, the agent's own (``edges_of``)
            region = d_s + h_road <= h_road[s] + CORRIDOR
            hs = cost_to_go(space, a, edges, table, thr, hold, H, region, h_road)
            ahead = _ahead(hs, h_hops, H)
            exact, beam = True, BEAM
            slack = SLACK_SHARE * float(hs[0, s]) + SLACK_WAITS * a.wait_cost
            continue
        if np.isfinite(cut):
            slack = max(SLACK_GROWTH * slack, cut - h0)
        if beamed:
            beam = beam * 4 if beam * 4 <= BEAM_MAX else None


class _SlotRules:
    """What one agent may do on each move (slot) of its group, whatever the time: ``cost`` (S,)
    [m] the move's cost (its length, or the wait cost) where it may take it (no longer than the
    step, clear of the obstacles at its clearance, never back into the start nor out of the
    goal), inf elsewhere, ``kind`` (S,) which clearance it keeps (0 full, 1 start, 2 goal),
    ``arrive`` (S,) bool it arrives at the goal (from another vertex), ``leave`` (S,) bool it
    leaves the start, and ``early`` (S,) bool it is the wait at the start or leaves it (no
    arrival may follow: paths take at least three steps). Only the moves that touch its start
    or goal are worked out one by one; every other move keeps the full clearance."""

    def __init__(self, space: MoveSpace, a: MoveAgent):
        s, q, V, g = a.start, a.goal, space.V, space.group
        frm, to, S = space.frm, space.to, len(space.frm)
        need = np.array([a.clear + EPS - TOL, a.clear_start - TOL, a.clear_goal - TOL])
        # every move away from the start and the goal: the full clearance
        ok = (space.length <= a.step * (1 - 1e-9)) & (space.clear >= need[0])
        kind = np.zeros(S, np.int8)
        # the moves that touch the start or the goal: waits, edges out and (the group is symmetric) in
        own = [np.arange(g.indptr[v], g.indptr[v + 1]) for v in (s, q)]
        T = np.unique(np.concatenate([[s, q]] + [V + o for o in own] + [V + space.rev[o] for o in own]))
        fT, tT = frm[T], to[T]
        leave, arrive = (fT == s) & (tT != s), (tT == q) & (fT != q)
        wait_s, wait_q = T == s, (T == q) & ~leave
        kT = np.where(leave | wait_s, 1, np.where(arrive | wait_q, 2, 0)).astype(np.int8)
        okT = space.length[T] <= a.step * (1 - 1e-9)
        okT &= ~((tT == s) & (fT != s)) & ~((fT == q) & (tT != q))  # no return to the start, none from the goal
        okT &= wait_s | wait_q | (space.clear[T] >= need[kT])
        ok[T], kind[T] = okT, kT
        self.kind = kind
        self.leave, self.arrive, self.early = (np.zeros(S, bool) for _ in range(3))
        self.leave[T[leave]] = True
        self.arrive[T[arrive]] = True
        self.early[T[wait_s | leave]] = True
        self.cost = np.where(ok, space.move_costs(a.wait_cost), np.inf)


def _ahead(hs: np.ndarray, h_hops: np.ndarray, H: int) -> np.ndarray:
    """(H-1, V) [m] row t: the guide ``hs`` (H, V) at waypoint t + 1, inf where the goal cannot
    be reached in the steps left then (``h_hops`` (V,) > H - 2 - t)."""
    left = np.arange(H - 2, -1, -1)[:, None]
    return np.where(h_hops[None] <= left, hs[1:], np.inf)


def _pass(space: MoveSpace, a: MoveAgent, hs: np.ndarray, ahead: np.ndarray, H: int, bound: float,
          beam: int | None, table, thr, fixed: FixedAgents, movers, waiting: Waiting | None, hold: np.ndarray,
          deadline: float, rules: _SlotRules):
    """One pass within ``bound``, at most ``beam`` moves a layer (None: all), guided by ``hs``
    (H, V) (``ahead``: ``_ahead`` of it): (path or None, the least f cut by the bound (inf:
    none; -1: the deadline passed), whether the beam cut moves, candidate transitions examined).
    ``rules``: the agent's ``_SlotRules``."""
    s, q, V = a.start, a.goal, space.V
    to = space.to
    xy = space.group.xy
    R = rules
    own = np.array([a.clear, a.clear_start, a.clear_goal])
    scratch = space.scratch()
    cur, g = np.array([s]), np.zeros(1)
    layers = [(cur, cur)]  # per waypoint t: the moves reached (sorted) and the move before each
    best_t, best_g, cut, work, beamed = -1, np.inf, np.inf, 0, False
    for t in range(H):
        i = np.searchsorted(cur, q)
        if i < len(cur) and cur[i] == q and hold[t] and g[i] < best_g:
            best_t, best_g = t, float(g[i])
            keep = g + hs[t][to[cur]] < best_g
            cur, g = cur[keep], g[keep]
        if t == H - 1 or not len(cur):
            break
        if time.perf_counter() > deadline:
            return None, -1.0, beamed, work
        e, b, n = space.successors(cur)
        work += len(b)
        if not len(b):
            break
        cost = np.repeat(g, n) + R.cost[b]  # inf where the agent may not take the move
        f = cost + ahead[t][to[b]]  # the guide one step on: inf where the goal is out of reach
        ok = space.excess[e] <= a.accel
        early = np.flatnonzero(R.early[cur])  # moves at or leaving the start: no arrival next
        if len(early):
            at = np.repeat(np.cumsum(n)[early] - n[early], n[early]) + ramps(n[early])
            ok[at] &= ~R.arrive[b[at]]
        cut = min(cut, float(np.where(ok & (f > bound), f, np.inf).min()))
        ok &= f <= min(bound, np.nextafter(best_g, -np.inf))  # f <= bound and f < best_g
        sel = np.flatnonzero(ok)
        b, cost, src = b[sel], cost[sel], np.repeat(cur, n)[sel]
        kind = R.kind[b]
        ends = np.flatnonzero(kind)  # moves at the start or the goal
        ok = np.ones(len(b), bool)
        if table is not None:
            held = table[t][b]
            ok = held >= thr[0]
            ok[ends] = held[ends] >= thr[kind[ends]]
        if len(ends):
            for m, pts, w in ((R.leave, to, t + 1), (R.arrive, space.frm, t)):  # the waypoint a segment does not cover
                sel = ends[ok[ends] & m[b[ends]]]
                if len(sel):
                    ok[sel] = fixed.point_ok(xy[pts[b[sel]]], w, a.clear)
        if waiting is not None and len(waiting.until) and t < waiting.until.max():
            sel = np.flatnonzero(ok)
            ok[sel] = ~waiting.blocked(t, xy[space.frm[b[sel]]], xy[to[b[sel]]], own[kind[sel]])
        if movers is not None:
            for j, mv in enumerate(movers):
                sel = np.flatnonzero(ok & (kind == j))
                if len(sel):
                    ok[sel] = ~mv.blocked(t, xy[space.frm[b[sel]]], xy[to[b[sel]]])
        sel = np.flatnonzero(ok)
        cur, g, src = _cheapest(b[sel], cost[sel], src[sel], *scratch)
        if beam is not None and len(cur) > beam:  # the moves of least f, still sorted
            keep = np.sort(np.argpartition(g + hs[t + 1][to[cur]], beam)[:beam])
            cur, g, src, beamed = cur[keep], g[keep], src[keep], True
        layers.append((cur, src))
    if best_t < 0:
        return None, cut, beamed, work
    path = np.empty(H, np.int64)
    path[best_t:] = q
    move = q
    for t in range(best_t, 0, -1):
        moves, parents = layers[t]
        path[t] = to[move]
        move = parents[np.searchsorted(moves, move)]
    path[0] = s
    return path, cut, beamed, work


def _cheapest(b: np.ndarray, cost: np.ndarray, src: np.ndarray, best_at: np.ndarray,
              pos_at: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(moves (K,) sorted and distinct, their least cost (K,), the least move before each at that
    cost (K,)) over the transitions into moves ``b`` (P,) at ``cost`` (P,) from ``src`` (P,),
    nondecreasing (a layer's moves in order: the first transition at the least cost is from the
    least move). ``best_at`` (S,) inf and ``pos_at`` (S,) the int64 maximum are scratch over
    the slots (``MoveSpace.scratch``), left as they came."""
    P = len(b)
    np.minimum.at(best_at, b, cost)
    win = np.flatnonzero(cost == best_at[b])  # the transitions at their move's least cost
    bw = b[win]
    np.minimum.at(pos_at, bw, win)
    first = np.flatnonzero(pos_at[bw] == win)  # the first of them into each move
    key = np.sort(bw[first] * P + win[first])  # by move (each once), with its position
    moves = key // P
    at = key - moves * P
    best_at[b] = np.inf
    pos_at[moves] = np.iinfo(np.int64).max
    return moves, cost[at], src[at]
