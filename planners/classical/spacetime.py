"""Space-time A* for one agent on a roadmap, around agents whose trajectories are fixed.

States are (vertex, waypoint index t), t = 0 .. H-1 on the scenario's own time grid: a
transition moves along one roadmap edge (at most ``vmax * dt`` long) or waits, and takes one
``dt``. A transition is refused when, moving in a straight line at constant speed, the agent
comes closer to a fixed agent j than ``sep[j]`` at any instant of that step (the relative
motion over one step is a segment; ``pdmsim.constraints.closest_approach`` gives its closest
point). The search ends at the goal vertex at a time from which staying there until t = H-1
is conflict-free, so the goal is held to the end of the horizon.

Cost: path length [m] plus ``wait_cost`` per waiting step. Heuristic: the roadmap distance to
the goal (a Dijkstra field; admissible and consistent). States that cannot reach the goal in
the steps left (a fewest-edges field) are pruned.
"""
from __future__ import annotations

import heapq
import time
from dataclasses import dataclass

import numpy as np

from pdmsim.constraints import closest_approach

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
        vert_ok = np.all(np.linalg.norm(rel[:, -1], axis=-1) >= self.sep)
        ok = np.empty(H, bool)
        ok[-1] = vert_ok
        # Suffix "all": the hold from t is clear when every step from t on is clear.
        ok[:-1] = np.logical_and.accumulate(seg_ok[::-1])[::-1] & vert_ok
        return ok


@dataclass
class SearchResult:
    vertices: np.ndarray | None  # (H,) roadmap vertex at each waypoint, or None
    expanded: int
    reason: str  # "" on success, else why it failed


def search(rm: Roadmap, start: int, goal: int, horizon: int, fixed: Obstacles,
           h_len: np.ndarray, h_hops: np.ndarray, *, wait_cost: float, deadline: float) -> SearchResult:
    """A* in (vertex, t) from ``start`` at t=0 to ``goal`` held until t = H-1.

    ``h_len``, ``h_hops`` (V,) the roadmap distance fields to ``goal``; ``deadline`` a
    ``time.perf_counter()`` value after which the search gives up.
    """
    H = horizon
    xy = rm.xy
    J = len(fixed.sep)
    hold_ok = fixed.goal_hold_ok(xy[goal], H)
    if not np.isfinite(h_len[start]) or h_hops[start] > H - 1:
        return SearchResult(None, 0, "goal not reachable on the roadmap within the horizon")
    if J and np.any(np.linalg.norm(fixed.traj[:, 0] - xy[start], axis=-1) < fixed.sep):
        return SearchResult(None, 0, "start overlaps a higher-priority agent")
    g_best = {}
    parent = {}
    counter = 0
    heap = [(float(h_len[start]), 0, counter, start, 0, 0.0)]
    g_best[(start, 0)] = 0.0
    closed = set()
    expanded = 0
    while heap:
        f, negt, _, v, t, g = heapq.heappop(heap)
        if (v, t) in closed:
            continue
        closed.add((v, t))
        if v == goal and hold_ok[t]:
            path = np.empty(H, np.int64)
            path[t:] = goal
            node = (v, t)
            while node[1] > 0:
                path[node[1]] = node[0]
                node = parent[node]
            path[0] = start
            return SearchResult(path, expanded, "")
        if t >= H - 1:
            continue
        expanded += 1
        if expanded % 256 == 0 and time.perf_counter() > deadline:
            return SearchResult(None, expanded, "time limit")
        nb, ln = rm.neighbours(v)
        cand = np.concatenate(([v], nb))
        cost = np.concatenate(([wait_cost], ln))
        keep = h_hops[cand] <= H - 2 - t
        if J:
            near = np.linalg.norm(fixed.traj[:, t] - xy[v], axis=-1) < fixed.reach[:, t]
            if near.any():
                q0 = fixed.traj[near, t]
                q1 = fixed.traj[near, t + 1]
                clear = segment_clear(xy[v][None, None], xy[cand][:, None], q0[None], q1[None],
                                      fixed.sep[near][None])
                keep &= clear.all(axis=1)
        t1 = t + 1
        gs = g + cost
        fs = gs + h_len[cand]
        for u, gu, fu in zip(cand[keep].tolist(), gs[keep].tolist(), fs[keep].tolist()):
            key = (u, t1)
            if key in closed or g_best.get(key, np.inf) <= gu:
                continue
            g_best[key] = gu
            parent[key] = (v, t)
            counter += 1
            heapq.heappush(heap, (fu, -t1, counter, u, t1, gu))
    return SearchResult(None, expanded, "no conflict-free path within the horizon")
