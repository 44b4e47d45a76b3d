"""Prioritized planning on timed roadmaps (after CTRM's data routine, Okumura et al. 2022).

Agents are planned one at a time in a priority order; each one by a space-time search on a
roadmap of its own class (radius + margin, step ``vmax * dt``) that avoids every
higher-priority agent in continuous time (``spacetime.search``: A*, or a search over the time
layers where A* would take long). When an agent finds no path the attempt restarts in a new
random order, with the agent that failed moved to the front, until the time limit. On moves
a repair comes first (``move_repair``): the agent's path searched around no agent, the planned
agents it crosses dropped from the reservation tables (``Reservations.drop``) and planned
again after it, within a budget counted in agents; past that budget, the restart. The
result lives on the scenario's own grid (H waypoints, ``dt``) and is returned as solved only
after ``pdmsim.constraints.check`` finds it feasible with every radius inflated by its margin
at every waypoint (discrete and continuous); anything else is reported as a failure.

Margins (M[i, t] per waypoint, ``pdmsim.margins``: the tracker's error bound by default,
lower near a start or goal that cannot keep it): agent-agent centres keep
r_i + M[i, t] + r_j + M[j, t] apart, agent-obstacle r_i + M[i, t] + rho_k, and each disc stays
M[i, t] inside the workspace walls. The searches keep agents apart by their separation less
``spacetime.SEPARATION_SLACK`` (a nanometre): capped margins put two goals (or starts) at exactly
their separation, which rounding can place a hair inside it, and the referee's tolerance is
1000 times larger. The roadmaps and the search use one radius per agent,
r_i + min_t M[i, t] (a start or goal the margins cap must be a roadmap vertex).

Fitting by projection. The roadmap's paths turn and stop at full speed in one step, which no
robot with an acceleration limit can follow, and the path of an agent with a capped endpoint
keeps only the cap. Where the assembled plan keeps every constraint at the search's radii but
breaks the acceleration family or the margins beyond those radii, it is handed to the
projection (``planners.projection``, the hybrid: the Newton ALM, then IPOPT where it fails,
with the same margins; a pure projection, no re-routing) as the target: the nearest plan that keeps every constraint, acceleration included, in the same homotopy
class as a rule. The result is returned as solved only if the referee passes it (margins per
waypoint, every family); else the call reports failure ("acceleration: ..." or "margins: ...").

Boxes and moving cylinders. The roadmaps keep every box clear (``roadmap.build_roadmap``),
and moving cylinders are reserved in space-time like higher-priority agents, at the agent's
radius + margin + the cylinder's radius, between waypoints too (``movers.Movers``, in both
searches). Such a plan is fitted as on cylinder maps (the projection has rows for both kinds).
Where that fit fails, the whole plan is searched again with every agent on its moves
(``move_search.search_moves``, set up by ``move_plan.MovePlanner``), which keep the
acceleration limit and each agent's margins by construction, so the assembled plan passes the
referee as it is; ``stats["fit_fallback"]`` says why.

Crowds. From ``MOVES_MIN_AGENTS`` agents, all with amax, every agent is searched on moves from
the start, with no fit: the fit of a plan on vertices costs more with every agent than the
searches do (a projection of all N x H waypoints with a row per near pair), and where its Newton
stage does not certify, its IPOPT stage may stall until the time limit. Below it the two cost
about the same and the vertices with the fit are kept (the shorter plans on a few agents among
many cylinders). The first priority order on moves from the start is ``move_plan.fleet_order``
of the seeded permutation: agents whose start lies on another's straight line first, those
whose goal does last.
"""
from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from pdmsim.constraints import check
from pdmsim.margins import check_with_margins, resolve_margins
from pdmsim.scenario import Scenario

from .move_plan import MovePlanner, Unplannable, fleet_order
from .move_repair import RepairBudget, repair
from .movers import Movers
from .reservations import Reservations
from .roadmap import Roadmap, RoadmapGroup
from .spacetime import SEPARATION_SLACK, Obstacles, SearchResult, search, segment_clear

# Classes whose steps lie within this factor of the shortest step of their group share its
# lattice (spacing: that step / density): a lattice at most this much finer than a class's own.
STEP_SHARE = 1.15
# The same for the search on moves: every agent is written into each group's reservation table
# (about 150 MB a group at 256 robots), so fewer groups, each up to this much finer than a class
# needs (one group for the generators' vmax spread of 0.45-0.55 x side).
MOVE_STEP_SHARE = 1.3
# Candidate-edge entries of class roadmaps kept between searches; beyond it a class's roadmap is
# cut from its group again at each use (a few milliseconds) rather than kept.
VIEW_CACHE_ENTRIES = 4_000_000
# From this many agents (every one with amax) pp searches on moves from the start: a search on
# moves keeps the acceleration limit itself, where a plan on vertices needs a fit by projection
# of the whole plan, whose cost grows faster with the agents than the search's and which may
# stall (docs/prioritized.md, "Vertices or moves: the crossover").
MOVES_MIN_AGENTS = 24


@dataclass
class PPResult:
    """``trajectories`` (N, H, 2) when solved, else None; ``stats`` JSON-ready numbers and strings."""

    trajectories: np.ndarray | None
    solved: bool
    stats: dict = field(default_factory=dict)

    @property
    def info(self) -> dict:
        return self.stats


def plan_prioritized(scn: Scenario, *, seed: int = 0, time_limit: float = 30.0,
                     margin: float | None = None, density: float = 3.0,
                     max_restarts: int | None = None, on_moves: bool | None = None) -> PPResult:
    """Plan every agent of ``scn``; see the module docstring.

    ``seed`` fixes the lattice offset and the priority orders; ``time_limit`` [s] bounds the
    whole call; ``margin`` [m], a number, (N,) per agent or (N, H) per waypoint, resolved by
    ``pdmsim.margins.resolve_margins`` (None: the tracker's error bound); ``density`` lattice points
    per step length; ``max_restarts`` caps the restarts (None: until the time limit);
    ``on_moves`` True searches on moves without a fit, False on vertices with the fit only,
    None on moves from the start where at least ``MOVES_MIN_AGENTS`` agents all carry amax
    (a crowd, whose fit would cost more than its searches: module docstring),
    else on vertices with the fit and, on a scenario with boxes or moving cylinders where the
    fit fails, on moves after it (module docstring).
    ``stats``: search ("vertices" or "moves"), restarts, expanded (search states expanded or
    candidate transitions examined, all attempts), time_s, roadmap_vertices, margin, reused
    (agents that kept their path from an earlier attempt), ``reason`` when unsolved,
    ``fit_fallback`` where the search on moves followed, ``amax_fit`` or ``margin_fit`` where
    the plan was fitted; on moves also repairs, replanned, unrepaired and ``unrepaired_why``
    (``_attempt``).
    """
    t0 = time.perf_counter()
    deadline = t0 + float(time_limit)
    args = (scn, seed, t0, deadline, margin, density, max_restarts)
    if on_moves is None and scn.n_agents >= MOVES_MIN_AGENTS and scn.has_amax.all():
        return _attempt(*args, moves=True, fleet=True)
    if on_moves is not None:
        return _attempt(*args, moves=bool(on_moves))
    res = _attempt(*args, moves=False)
    reason = res.stats.get("reason", "")
    if res.solved or not (scn.n_boxes or scn.n_movers) or not reason.startswith(("acceleration:", "margins:")):
        return res
    again = _attempt(*args, moves=True)
    again.stats.update(fit_fallback=reason, restarts=again.stats["restarts"] + res.stats["restarts"],
                       expanded=again.stats["expanded"] + res.stats["expanded"])
    return again


def _attempt(scn: Scenario, seed: int, t0: float, deadline: float, margin, density: float,
             max_restarts: int | None, *, moves: bool, fleet: bool = False) -> PPResult:
    """One plan of ``plan_prioritized``: every agent searched on moves (``moves``) or on
    vertices with the fit afterwards, until ``deadline`` (a ``time.perf_counter()`` value);
    ``fleet``: the first order by ``move_plan.fleet_order``, else the seeded permutation.
    On moves ``stats`` also counts the local repairs (``move_repair``): ``repairs``, ``replanned``
    (agents dropped and planned again), ``unrepaired`` (failures that restarted instead) and
    ``unrepaired_why`` (the last one's reason)."""
    m = resolve_margins(scn, margin)
    rng = np.random.default_rng(seed)
    n, H = scn.n_agents, scn.horizon
    stats = {"search": "moves" if moves else "vertices", "restarts": 0, "expanded": 0, "margin": float(m.max()),
             "roadmap_vertices": 0}

    def fail(reason: str) -> PPResult:
        stats.update(reason=reason, time_s=round(time.perf_counter() - t0, 4))
        return PPResult(None, False, stats)

    try:
        if moves:
            steps = scn.step_limits
            keys = {(i, float(steps[i])): 0 for i in range(n)}
            groups = [[k[0] for k in members] for members in _groups(keys, MOVE_STEP_SHARE)]
            planner = MovePlanner(scn, m, groups, rng, density, deadline)
        else:
            planner = _VertexPlanner(scn, m, rng, density, deadline)
    except Unplannable as e:
        return fail(str(e))
    stats["roadmap_vertices"] = planner.vertices
    if time.perf_counter() > deadline:
        return fail("time limit")
    m_search = m.min(axis=1)  # (N,) the vertex search's margin: each agent's smallest

    order = rng.permutation(n)
    if fleet:
        order = fleet_order(scn.starts, scn.goals, planner.clear[:, None] + planner.clear[None, :], order)
    tried: set[tuple] = set()
    kept: dict[int, np.ndarray] = {}  # each agent's last path (H, 2), from an earlier attempt
    stats["reused"] = 0
    if moves:
        stats.update(repairs=0, replanned=0, unrepaired=0)
    while True:
        traj = np.zeros((n, H, 2))
        done: list[int] = []
        failed = None
        planner.reset()
        queue = deque(int(j) for j in order)  # the agents still to plan, in priority order
        budget = RepairBudget(n) if moves else None
        # the agents given a path in traj this attempt (a blocker a repair dropped keeps its
        # path there, its latest, until it is planned again)
        planned: set[int] = set()
        while queue:
            i = queue.popleft()
            if i in kept and planner.reusable(i, kept[i], traj, done):
                traj[i] = kept[i]  # its path from the last attempt clears every agent before it
                stats["reused"] += 1
            else:
                res, path = planner.search(i, traj, done)
                stats["expanded"] += res.expanded
                if path is None and budget is not None and res.reason != "time limit":
                    path, again, alone = repair(planner, i, traj, done, budget, stats)
                    if alone is not None and i not in kept:
                        # A restart would put agent i first and run this same search: the same
                        # roadmap, moving cylinders and waiting agents (every other one, at its
                        # start). Only a path kept from an earlier attempt (reused in front, as
                        # no agent is planned before it) could change that.
                        return fail(f"agent {i}: no path even with no other agent planned ({alone})")
                    queue.extendleft(reversed(again))
                if path is None:
                    failed = (i, res.reason)
                    break
                traj[i] = path
            done.append(i)
            planned.add(i)
            planner.commit(i, traj[i])
        kept.update((j, traj[j].copy()) for j in planned)
        if failed is None:
            if check_with_margins(scn, traj, m).feasible:  # rest-aware verdict
                stats["time_s"] = round(time.perf_counter() - t0, 4)
                return PPResult(traj, True, stats)
            if moves:  # the search on moves keeps every limit and margin by itself: nothing to fit
                return fail("internal: the plan searched on moves does not pass check with the margins")
            rep = check(scn, traj, margins=m_search)  # what the search guarantees
            accel = rep.violations.get("acceleration", 0) > 0
            if rep.continuous_collisions or any(v for k, v in rep.violations.items() if k != "acceleration"):
                return fail("internal: the assembled plan does not pass check")
            fitted, why = _fit(scn, traj, margin, m, deadline)
            if fitted is None:
                return fail(f"{'acceleration' if accel else 'margins'}: {why}")
            stats["amax_fit" if accel else "margin_fit"] = why
            stats["time_s"] = round(time.perf_counter() - t0, 4)
            return PPResult(fitted, True, stats)
        i, reason = failed
        if not done:  # nobody in the way: another order cannot help
            return fail(f"agent {i}: {reason}")
        if reason == "time limit" or time.perf_counter() > deadline:
            return fail(f"time limit (agent {i} unplanned after {stats['restarts']} restarts)")
        if max_restarts is not None and stats["restarts"] >= max_restarts:
            return fail(f"agent {i}: {reason} (after {stats['restarts']} restarts)")
        tried.add(tuple(order.tolist()))  # the order the attempt began with
        if len(tried) >= math.factorial(n):
            return fail(f"agent {i}: {reason} (every one of the {len(tried)} priority orders failed)")
        stats["restarts"] += 1
        order = _next_order(rng, n, i, tried, np.array(done + [i] + list(queue), int))


class _VertexPlanner:
    """Every agent set up for the search on roadmap vertices (``spacetime.search``): one
    roadmap per class (clearance: radius + the agent's smallest margin, step), cut from its
    group's lattice, its distance fields, the groups' reservation tables; the interface of
    ``move_plan.MovePlanner`` (``search``, ``commit``, ``reusable``, ``reset``)."""

    def __init__(self, scn: Scenario, m: np.ndarray, rng: np.random.Generator, density: float, deadline: float):
        n, H = scn.n_agents, scn.horizon
        self.scn, self.H, self.deadline = scn, H, deadline
        clear = self.clear = scn.radii + m.min(axis=1)
        step = self.step = scn.step_limits
        # One roadmap per agent class, cut from its group's lattice (``_groups``); every start and
        # goal is a vertex of its group.
        classes: dict[tuple[float, float], list[int]] = {}
        for i in range(n):
            classes.setdefault((float(clear[i]), float(step[i])), []).append(i)
        self.start_v, self.goal_v, self.group_of = np.zeros(n, int), np.zeros(n, int), {}
        self.groups: list = []
        self.vertices = 0
        for members in _groups(classes):
            if time.perf_counter() > deadline:
                raise Unplannable("time limit (building roadmaps)")
            agents = sorted(i for key in members for i in classes[key])
            special = np.concatenate([scn.starts[agents], scn.goals[agents]])
            cs = [key[0] for key in members]
            ss = [key[1] for key in members]
            try:
                g = RoadmapGroup.build(scn.workspace, scn.obstacle_centers, scn.obstacle_radii, (min(cs), max(cs)),
                                       (min(ss), max(ss)), special, density=density, rng=rng, deadline=deadline,
                                       boxes=scn.boxes)
            except TimeoutError:
                raise Unplannable("time limit (building roadmaps)") from None
            self.vertices += g.n_vertices * len(members)
            for k, i in enumerate(agents):
                self.group_of[i] = len(self.groups)
                self.start_v[i], self.goal_v[i] = g.special[k], g.special[len(agents) + k]
            self.groups.append(g)
        self.views = _Views(self.groups, self.group_of, clear, step, keep_all=bool(scn.n_movers))
        self.fields = {}
        for i in range(n):
            if time.perf_counter() > deadline:
                raise Unplannable("time limit (distance fields)")
            rm = self.views.of(i)
            self.fields[i] = rm.distance_fields(self.goal_v[i])
            if not np.isfinite(self.fields[i][0][self.start_v[i]]) or self.fields[i][1][self.start_v[i]] > H - 1:
                raise Unplannable(f"agent {i}: goal not reachable on the roadmap within the horizon")
        if time.perf_counter() > deadline:
            raise Unplannable("time limit")
        self.reserved = [Reservations(g, H) for g in self.groups]
        self.movers_of: dict[float, Movers] = {}  # the moving cylinders, per clearance

    def reset(self) -> None:
        for r in self.reserved:
            r.reset()

    def search(self, i: int, traj: np.ndarray, done: list[int]) -> tuple[SearchResult, np.ndarray | None]:
        """(agent i's search around the agents ``done`` (their waypoints in ``traj``), its path
        (H, 2) or None)."""
        scn, clear = self.scn, self.clear
        rm = self.views.of(i)
        fixed = Obstacles.build(traj[done], clear[i] + clear[done] - SEPARATION_SLACK, float(self.step[i]))
        mv = None
        if scn.n_movers:
            key = float(clear[i])
            if key not in self.movers_of:
                self.movers_of[key] = Movers.build(self.H, scn.dt, np.zeros((0, self.H, 2)), np.zeros(0),
                                                   scn.mover_paths, clear[i] + scn.mover_radii)
            mv = self.movers_of[key]
        res = search(rm, int(self.start_v[i]), int(self.goal_v[i]), self.H, fixed, *self.fields[i],
                     wait_cost=0.1 * rm.spacing, deadline=self.deadline, movers=mv,
                     reserved=self.reserved[self.group_of[i]])
        return res, (None if res.vertices is None else self.groups[self.group_of[i]].xy[res.vertices])

    def commit(self, i: int, path: np.ndarray) -> None:
        for r in self.reserved:
            r.add(path, self.clear[i], int(i))

    def reusable(self, i: int, path: np.ndarray, traj: np.ndarray, done: list[int]) -> bool:
        return _still_clear(path, traj[done], self.clear[i] + self.clear[done] - SEPARATION_SLACK)


def _groups(classes: dict, share: float = STEP_SHARE) -> list[list[tuple]]:
    """The classes (keys (clearance, step, ...)) grouped by step: sorted by step, a group
    starts at its shortest and takes every class up to ``share`` times it. Groups come in
    the order of their first agent, classes within a group in ``classes``' order."""
    steps = sorted({key[1] for key in classes})
    group_of_step, lo = {}, None
    for s in steps:
        if lo is None or s > lo * share:
            lo = s
        group_of_step[s] = lo
    out: dict[float, list] = {}
    for key in classes:  # insertion order: the order of each class's first agent
        out.setdefault(group_of_step[key[1]], []).append(key)
    return list(out.values())


class _Views:
    """Each agent's roadmap, cut from its group (``RoadmapGroup.view``) and kept while the kept
    ones hold at most ``VIEW_CACHE_ENTRIES`` entries (``keep_all``: always, as the moving
    cylinders' blocked transitions are kept per roadmap, ``movers.Movers.on``)."""

    def __init__(self, groups: list, group_of: dict, clear: np.ndarray, step: np.ndarray,
                 keep_all: bool = False):
        self.groups, self.group_of, self.clear, self.step = groups, group_of, clear, step
        self.keep_all = keep_all
        self.kept: dict[tuple, Roadmap] = {}
        self.entries = 0

    def of(self, i: int) -> Roadmap:
        key = (self.group_of[i], float(self.clear[i]), float(self.step[i]))
        rm = self.kept.get(key)
        if rm is None:
            rm = self.groups[key[0]].view(key[1], key[2])
            if self.keep_all or self.entries + len(rm.indices) <= VIEW_CACHE_ENTRIES:
                self.kept[key] = rm
                self.entries += len(rm.indices)
        return rm


def _fit(scn: Scenario, traj: np.ndarray, margin, m: np.ndarray,
         deadline: float) -> tuple[np.ndarray | None, str]:
    """(the nearest plan to ``traj`` (N, H, 2) that keeps every constraint of ``scn`` with the
    margins ``m`` (N, H), acceleration included, or None; what happened). See the module docstring."""
    from planners.projection import project

    left = deadline - time.perf_counter()
    if left <= 0:
        return None, "time limit before the plan was fitted to amax"
    res = project(scn, traj, method="hybrid", margin=None if margin is None else float(np.max(m)),
                  time_limit=left)
    if not res.feasible or not check_with_margins(scn, res.positions, m).feasible:
        return None, f"the projection of the plan onto the limits failed ({res.certificate.reason})"
    return res.positions, f"projected onto the constraints ({res.certificate.time_s:.2f} s, {res.certificate.reason})"


def _still_clear(path: np.ndarray, others: np.ndarray, sep: np.ndarray) -> bool:
    """Whether ``path`` (H, 2) keeps ``sep`` (J,) [m] from each of ``others`` (J, H, 2) at every
    instant, both moving straight between waypoints: the searches' test, every step at once."""
    if not len(sep):
        return True
    return bool(segment_clear(path[None, :-1], path[None, 1:], others[:, :-1], others[:, 1:],
                              sep[:, None]).all())


def _next_order(rng: np.random.Generator, n: int, first: int, tried: set, last: np.ndarray) -> np.ndarray:
    """The next priority order: the agent that failed (``first``) moved to the front of the
    ``last`` order, so the agents that keep their paths keep them (``_attempt``); where that
    order was tried, a random one not tried yet, preferably with ``first`` in front."""
    order = np.concatenate(([first], [j for j in last.tolist() if j != first])).astype(int)
    if tuple(order.tolist()) not in tried:
        return order
    for attempt in range(64):
        if attempt < 32:
            order = np.concatenate(([first], rng.permutation([j for j in range(n) if j != first])))
        else:
            order = rng.permutation(n)
        if tuple(order.astype(int).tolist()) not in tried:
            break
    return order.astype(int)
