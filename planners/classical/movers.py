"""Moving discs one space-time search must avoid: higher-priority agents and moving cylinders,
as pieces of linear motion per step.

Both searches of the prioritized planner use them for the moving cylinders: the search on
moves (``move_search.search_moves``, the agents in its reservation table) and the search on
roadmap vertices (``spacetime.search``, the agents in ``spacetime.Obstacles`` or the table).
A higher-priority agent moves straight between its waypoints; a moving cylinder is split at
its path's breakpoints inside a step, so one that turns between two waypoints is followed
exactly. A move a -> b over step t is refused when, the agent moving straight at constant
speed, it comes closer than the disc's distance to any piece at any instant of the step
(``closest_approach`` per piece).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from pdmsim.geometry import closest_approach, mover_positions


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
    _on: dict = field(default_factory=dict, repr=False, compare=False)  # id(roadmap) -> (it, Transitions)

    @classmethod
    def build(cls, H: int, dt: float, agents: np.ndarray, agent_sep: np.ndarray,
              mover_paths=(), mover_sep: np.ndarray | None = None) -> "Movers":
        """``agents`` (J, H, 2) the fixed agents' waypoints, ``agent_sep`` (J,); ``mover_paths``
        Mm arrays (K, 3) of [t, x, y] (``pdmsim.geometry.mover_positions``), ``mover_sep``
        (Mm,)."""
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

    def near_pieces(self, t: int, tree: cKDTree, step: float):
        """Per piece k of step t: (k, the vertices of ``tree`` from which a move of at most
        ``step`` [m] could come within its disc's distance), pieces with none left out: those
        within ``sep + step`` of the segment q0 -> q1 the disc's centre moves along (a move
        stays within ``step`` of its vertex)."""
        tau0, tau1, q0, q1, sep = self.pieces[t]
        if not len(sep):
            return []
        half = 0.5 * np.linalg.norm(q1 - q0, axis=1)
        reach = sep + step + 1e-9
        out = []
        for k, vs in enumerate(tree.query_ball_point(0.5 * (q0 + q1), reach + half)):
            if vs:
                vs = np.asarray(vs, np.int64)
                d, _ = closest_approach(tree.data[vs] - q0[k], tree.data[vs] - q1[k])
                vs = vs[d <= reach[k]]
                if len(vs):
                    out.append((k, vs))
        return out

    def moves_blocked(self, t: int, k: int, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """(K,) bool: moves a -> b (K, 2) over step t that come too close to piece k."""
        tau0, tau1, q0, q1, sep = self.pieces[t]
        d, _ = closest_approach(a + tau0[k] * (b - a) - q0[k], a + tau1[k] * (b - a) - q1[k])
        return d < sep[k]

    def hold_ok(self, goal: np.ndarray, H: int) -> np.ndarray:
        """(H,) bool: standing at ``goal`` (2,) from waypoint t to H-1 clears every disc."""
        step_ok = np.ones(H - 1, bool)
        if any(len(p[4]) for p in self.pieces):  # a point against every piece of every step at once
            steps = np.repeat(np.arange(len(self.pieces)), [len(p[4]) for p in self.pieces])
            q0, q1 = (np.concatenate([p[c] for p in self.pieces]).reshape(-1, 2) for c in (2, 3))
            d, _ = closest_approach(goal - q0, goal - q1)
            step_ok[steps[d < np.concatenate([p[4] for p in self.pieces])]] = False
        end_ok = bool(np.all(np.linalg.norm(self.final - goal, axis=1) >= self.final_sep))
        ok = np.empty(H, bool)
        ok[-1] = end_ok
        ok[:-1] = np.logical_and.accumulate(step_ok[::-1])[::-1] & end_ok
        return ok

    def on(self, rm) -> "Transitions":
        """The blocked transitions of roadmap ``rm`` (``roadmap.Roadmap``), one record per
        roadmap kept for every search on it (the record holds the roadmap, so its id stays its)."""
        if id(rm) not in self._on:
            self._on[id(rm)] = (rm, Transitions(self, rm))
        return self._on[id(rm)][1]


class Transitions:
    """Which transitions of one roadmap come too close to a disc of ``movers`` over step t,
    worked out per piece of motion when a search first meets it and kept for every later
    search (the other agents of the plan and its restarts): for a piece, every transition
    out of the vertices within its reach (``Movers.near_pieces``) at once, by
    ``Movers.moves_blocked``. ``out_of(t, v)``: the wait at v, then its edges in the roadmap's
    CSR order (``indptr``, ``indices``), blocked or not."""

    def __init__(self, movers: Movers, rm):
        self.movers, self.rm = movers, rm
        self.tree = cKDTree(rm.xy)
        self.deg = np.diff(rm.indptr)
        self._near: dict[int, tuple] = {}  # t -> (indptr (V+1,), piece ids, [(k, vertices)])
        self._blocked: dict[int, tuple] = {}  # t -> (wait (V,), edge (E,), pieces done (P,))

    def _step(self, t: int):
        if t not in self._near:
            near = self.movers.near_pieces(t, self.tree, self.rm.step)
            V = len(self.rm.xy)
            vs = np.concatenate([v for _, v in near]) if near else np.zeros(0, np.int64)
            ks = np.repeat(np.arange(len(near)), [len(v) for _, v in near])
            order = np.argsort(vs, kind="stable")
            ptr = np.concatenate(([0], np.cumsum(np.bincount(vs, minlength=V))))
            self._near[t] = (ptr, ks[order], near)
            self._blocked[t] = (np.zeros(V, bool), np.zeros(len(self.rm.indices), bool),
                                np.zeros(len(near), bool))
        return self._near[t], self._blocked[t]

    def out_of(self, t: int, v: int) -> np.ndarray | None:
        """(1 + deg v,) bool: the wait at v, then each edge out of v, blocked over step t;
        None where no piece of step t is within reach of v (nothing blocked)."""
        (ptr, ks, near), (wait, edge, done) = self._step(t)
        if ptr[v] == ptr[v + 1]:
            return None
        rm, mv = self.rm, self.movers
        for j in ks[ptr[v]:ptr[v + 1]]:
            if done[j]:
                continue
            done[j] = True
            k, vs = near[j]
            wait[vs] |= mv.moves_blocked(t, k, rm.xy[vs], rm.xy[vs])
            n_out = self.deg[vs]
            p = np.repeat(rm.indptr[vs] - np.cumsum(n_out) + n_out, n_out) + np.arange(int(n_out.sum()))
            edge[p] |= mv.moves_blocked(t, k, rm.xy[np.repeat(vs, n_out)], rm.xy[rm.indices[p]])
        return np.concatenate(([wait[v]], edge[rm.indptr[v]:rm.indptr[v + 1]]))
