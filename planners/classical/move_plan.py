"""The prioritized planner's agents on moves (``move_search``): their roadmap groups, move
spaces, distance fields, reservation tables and per-waypoint clearances.

Agents are grouped by step as on vertices (``roadmap.step_groups``, within ``MOVE_STEP_SHARE``);
a group's lattice is free for the smallest capped clearance of its agents and its table holds
clearances up to the largest full one. Each agent's clearances (``move_search.MoveAgent``):
radius + the largest margin it must keep anywhere (``clear``), radius + the margin at its start
and at its goal (never more than ``clear``; the resolved margins, ``pdmsim.margins``, are never
larger at any waypoint of a path that rests there, and the referee's rest-aware ones never
larger than those).
"""
from __future__ import annotations

import numpy as np

from pdmsim.geometry import closest_approach
from pdmsim.margins import endpoint_clearances, rest_reach
from pdmsim.scenario import Scenario

from .move_search import FixedAgents, Waiting, crossing, paths_clear, search_moves, waypoint_clearances
from .move_space import MoveAgent, MoveSpace
from .movers import Movers
from .reservations import Reservations
from .roadmap import RoadmapGroup, step_groups
from .spacetime import SEPARATION_SLACK, SearchResult

# Agents whose steps lie within this factor of the shortest step of their group share its
# lattice. Every agent is written into each group's reservation table (about 150 MB a group at
# 256 robots), so fewer groups than on vertices (``vertex_plan.STEP_SHARE``), each up to this
# much finer than an agent needs (one group for the generators' vmax spread of 0.45-0.55 x side).
MOVE_STEP_SHARE = 1.3


class Unplannable(Exception):
    """Setting up failed: the message is the planner's reason ("time limit (...)" or
    "agent i: ...")."""


class MovePlanner:
    """Every agent of ``scn`` set up for the search on moves, with margins ``m`` (N, H) [m]
    (``pdmsim.margins.resolve_margins``), grouped by step (``MOVE_STEP_SHARE``); ``rng`` shifts
    the lattices; ``deadline`` a ``time.perf_counter()`` value (``Unplannable`` once passed, or
    where an agent cannot reach its goal at all)."""

    def __init__(self, scn: Scenario, m: np.ndarray, rng: np.random.Generator, density: float, deadline: float,
                 wait_share: float = 0.1):
        import time

        self.scn, self.H, self.deadline = scn, scn.horizon, deadline
        n = scn.n_agents
        r = scn.radii
        full = m.max(axis=1)
        ends = endpoint_clearances(scn)
        self.clear = r + full
        self.clear_start = r + np.minimum(full, ends[:, 0])
        self.clear_goal = r + np.minimum(full, ends[:, 1])
        step, accel = scn.step_limits, scn.accel_limits
        groups = [[key[0] for key in members]
                  for members in step_groups({(i, float(step[i])): 0 for i in range(n)}, MOVE_STEP_SHARE)]
        self.spaces: list[MoveSpace] = []
        self.group_of = np.zeros(n, int)
        self.agents: list[MoveAgent | None] = [None] * n
        self.vertices = 0
        for members in groups:
            if time.perf_counter() > deadline:
                raise Unplannable("time limit (building roadmaps)")
            lo = float(np.minimum(self.clear_start, self.clear_goal)[members].min())
            hi = float(self.clear[members].max())
            special = np.concatenate([scn.starts[members], scn.goals[members]])
            try:
                g = RoadmapGroup.build(scn.workspace, scn.obstacle_centers, scn.obstacle_radii, (lo, hi),
                                       (float(step[members].min()), float(step[members].max())), special,
                                       density=density, rng=rng, deadline=deadline, boxes=scn.boxes)
            except TimeoutError:
                raise Unplannable("time limit (building roadmaps)") from None
            self.vertices += g.n_vertices
            space = MoveSpace(g, float(np.minimum(accel[members], 2 * step[members]).max()))
            for k, i in enumerate(members):
                self.group_of[i] = len(self.spaces)
                self.agents[i] = MoveAgent(int(g.special[k]), int(g.special[len(members) + k]), float(step[i]),
                                           float(accel[i]), float(self.clear[i]), float(self.clear_start[i]),
                                           float(self.clear_goal[i]), wait_share * g.spacing)
            self.spaces.append(space)
        self.fields = []
        for i in range(n):
            if time.perf_counter() > deadline:
                raise Unplannable("time limit (distance fields)")
            a = self.agents[i]
            h, hops = self.spaces[self.group_of[i]].fields(a)
            if not np.isfinite(h[a.start]) or hops[a.start] > self.H - 1:
                raise Unplannable(f"agent {i}: goal not reachable on the roadmap within the horizon")
            self.fields.append((h, hops))
        self.tables = [Reservations(s.group, self.H) for s in self.spaces]
        self.clear_w = np.zeros((n, self.H))  # each planned agent's clearance at every waypoint
        self._movers: dict[float, Movers] = {}
        self.reach = rest_reach(scn, np.arange(self.H))  # (N, H) [m] how far each agent can be from rest

    def reset(self) -> None:
        """Forget every planned agent (a new priority order)."""
        for t in self.tables:
            t.reset()

    def fixed(self, traj: np.ndarray, done: list[int]) -> FixedAgents:
        return FixedAgents(traj[done], self.clear_w[done])

    def search(self, i: int, traj: np.ndarray, done: list[int]) -> tuple[SearchResult, np.ndarray | None]:
        """(agent i's search around the agents ``done`` (their waypoints in ``traj`` (N, H, 2)),
        its path (H, 2) or None)."""
        a, gi = self.agents[i], self.group_of[i]
        space = self.spaces[gi]
        try:
            table = self.tables[gi].table(self.deadline) if done else None
        except TimeoutError:
            return SearchResult(None, 0, "time limit"), None
        movers = self._movers_of(a)
        late = None
        if table is not None:
            def late():
                edges = space.edges_of(a)
                return edges, space.fields(a, table[-1] >= Reservations.threshold(a.clear - SEPARATION_SLACK),
                                           edges)[0]
        res = search_moves(space, a, *self.fields[i], self.H, table=table, late=late, fixed=self.fixed(traj, done),
                           movers=movers, deadline=self.deadline, waiting=self._waiting(i, done)[1])
        return res, (None if res.vertices is None else space.group.xy[res.vertices])

    def _waiting(self, i: int, done: list[int]) -> tuple[np.ndarray, Waiting]:
        """(their indices (U,), the agents still to plan near agent i's start, each resting at its
        start until it could have covered twice its separation from i (``move_search.Waiting``))."""
        rest = np.ones(self.scn.n_agents, bool)
        rest[done] = False
        rest[i] = False
        j = np.flatnonzero(rest)
        sep = self.clear[i] + self.clear_start[j]
        until = np.minimum((self.reach[j] < 2 * sep[:, None]).sum(axis=1), self.H - 1)  # first k: s_j(k) >= 2 sep
        near = np.linalg.norm(self.scn.starts[j] - self.scn.starts[i], axis=1) <= self.reach[i][until] + sep
        j, until = j[near], until[near]
        return j, Waiting(self.scn.starts[j], self.clear_start[j], until)

    def commit(self, i: int, path: np.ndarray) -> None:
        """Fix agent i on ``path`` (H, 2): its clearances, and every group's table."""
        cw = self._clearances(i, path)
        self.clear_w[i] = cw
        seg = np.minimum(cw[:-1], cw[1:])
        for t in self.tables:
            t.add(path, seg, int(i))

    def drop(self, agents: list[int]) -> None:
        """Forget the planned ``agents`` (every group's table as if they had never been fixed,
        ``Reservations.drop``). ``TimeoutError`` once the deadline has passed, checked between
        agents (a table it stops in is written afresh when next read)."""
        for t in self.tables:
            t.drop([int(j) for j in agents], self.deadline)

    def blockers(self, i: int, traj: np.ndarray, done: list[int]) -> tuple[SearchResult, np.ndarray | None, list[int]]:
        """(agent i's search around no planned agent, its path (H, 2) or None, the agents of
        ``done`` whose paths in ``traj`` (N, H, 2) that path crosses, in ``done``'s order). The
        search keeps clear of every other agent's start early on (``_waiting`` as if no agent
        were planned), so the path is one that ``search`` could return around the agents it does not cross,
        whichever of the crossed ones are planned again after it."""
        res, path = self.alone(i, waiting=True)
        if path is None:
            return res, None, []
        hit = crossing(path, self._clearances(i, path), self.fixed(traj, done))
        return res, path, [j for j, h in zip(done, hit) if h]

    def alone(self, i: int, waiting: bool) -> tuple[SearchResult, np.ndarray | None]:
        """(agent i's search around no planned agent, its path (H, 2) or None): clear of the map
        and the moving cylinders, and (``waiting``) of every other agent's start early on
        (``_waiting`` as if no agent were planned); without ``waiting`` no other agent matters,
        so where it finds no path no priority order gives agent i one."""
        a, space = self.agents[i], self.spaces[self.group_of[i]]
        nobody = FixedAgents(np.zeros((0, self.H, 2)), np.zeros((0, self.H)))
        res = search_moves(space, a, *self.fields[i], self.H, table=None, late=None, fixed=nobody,
                           movers=self._movers_of(a), deadline=self.deadline,
                           waiting=self._waiting(i, [])[1] if waiting else None)
        return res, (None if res.vertices is None else space.group.xy[res.vertices])

    def waiting_in_way(self, i: int, path: np.ndarray, done: list[int]) -> list[int]:
        """The agents not in ``done`` whose rest at their start early on (``_waiting``) agent i's
        ``path`` (H, 2) crosses, in index order: planned before agent i, they could leave first."""
        j, waiting = self._waiting(i, done)
        return j[waiting.crossed(path, self._clearances(i, path))].tolist()

    def reusable(self, i: int, path: np.ndarray, traj: np.ndarray, done: list[int]) -> bool:
        """Whether agent i's earlier ``path`` (H, 2) still keeps clear of the agents ``done``
        (their waypoints in ``traj`` (N, H, 2))."""
        return paths_clear(path, self._clearances(i, path), self.fixed(traj, done))

    def _clearances(self, i: int, path: np.ndarray) -> np.ndarray:
        """(H,) [m] agent i's clearance at each waypoint of ``path`` (H, 2)
        (``move_search.waypoint_clearances``)."""
        return waypoint_clearances(path, self.scn.starts[i], self.scn.goals[i], self.clear[i],
                                   self.clear_start[i], self.clear_goal[i])

    def _movers_of(self, a: MoveAgent) -> tuple[Movers, Movers, Movers] | None:
        """The moving cylinders kept at agent ``a``'s three clearances (full, start, goal), or
        None where the scenario has none."""
        if not self.scn.n_movers:
            return None
        return tuple(self._movers_at(c) for c in (a.clear, a.clear_start, a.clear_goal))

    def _movers_at(self, c: float) -> Movers:
        if c not in self._movers:
            self._movers[c] = Movers.build(self.H, self.scn.dt, np.zeros((0, self.H, 2)), np.zeros(0),
                                           self.scn.mover_paths, c + self.scn.mover_radii)
        return self._movers[c]


def fleet_order(starts: np.ndarray, goals: np.ndarray, sep: np.ndarray, perm: np.ndarray) -> np.ndarray:
    """A priority order (N,) of agents with ``starts``, ``goals`` (N, 2) [m] and pairwise
    separations ``sep`` (N, N) [m], from where each one's start and goal lie on the others'
    straight lines (start -> goal): an agent whose start lies within its separation of another's
    line goes earlier (it leaves before the other passes, rather than be run over while it
    waits there), one whose goal does goes later (it arrives once the other has passed, rather
    than stand in its way to the end). Sorted by goals crossed less starts crossed, ties in the
    order of ``perm`` (N,), a permutation."""
    n = len(starts)
    a = starts[None] - starts[:, None], goals[None] - starts[:, None]  # (i, j): line j seen from start i
    on_start, _ = closest_approach(*a)
    on_goal, _ = closest_approach(starts[None] - goals[:, None], goals[None] - goals[:, None])
    other = ~np.eye(n, dtype=bool)
    score = ((on_goal < sep) & other).sum(axis=1) - ((on_start < sep) & other).sum(axis=1)
    return perm[np.argsort(score[perm], kind="stable")]
