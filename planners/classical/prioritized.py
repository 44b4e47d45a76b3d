"""Prioritized planning on timed roadmaps (after CTRM's data routine, Okumura et al. 2022).

Agents are planned one at a time in a priority order; each one by a space-time search on a
roadmap of its own class (radius + margin, step ``vmax * dt``) that avoids every
higher-priority agent in continuous time (``spacetime.search``: A*, or a search over the time
layers where A* would take long). When an agent finds no path the attempt restarts in a new
random order, with the agent that failed moved to the front, until the time limit. The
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
(``accel_search.search_accel``), which keep the acceleration limit by construction, so the
assembled plan passes the referee as it is; ``stats["fit_fallback"]`` says why.
"""
from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field

import numpy as np

from pdmsim.constraints import check
from pdmsim.margins import check_with_margins, resolve_margins
from pdmsim.scenario import Scenario

from .accel_search import MoveGraph, search_accel
from .movers import Movers
from .reservations import Reservations
from .roadmap import Roadmap, RoadmapGroup
from .spacetime import SEPARATION_SLACK, Obstacles, search, segment_clear

# Classes whose steps lie within this factor of the shortest step of their group share its
# lattice (spacing: that step / density): a lattice at most this much finer than a class's own.
STEP_SHARE = 1.15
# Candidate-edge entries of class roadmaps kept between searches; beyond it a class's roadmap is
# cut from its group again at each use (a few milliseconds) rather than kept.
VIEW_CACHE_ENTRIES = 4_000_000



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
    None on vertices with the fit and, on a scenario with boxes or moving cylinders where the
    fit fails, on moves after it (module docstring).
    ``stats``: restarts, expanded (search states expanded, all attempts), time_s, roadmap_vertices,
    margin, ``reason`` when unsolved, ``fit_fallback`` where the search on moves followed.
    """
    t0 = time.perf_counter()
    deadline = t0 + float(time_limit)
    args = (scn, seed, t0, deadline, margin, density, max_restarts)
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
             max_restarts: int | None, *, moves: bool) -> PPResult:
    """One plan of ``plan_prioritized``: every agent searched on moves (``moves``) or on
    vertices with the fit afterwards, until ``deadline`` (a ``time.perf_counter()`` value)."""
    m = resolve_margins(scn, margin)
    rng = np.random.default_rng(seed)
    n, H = scn.n_agents, scn.horizon
    stats = {"restarts": 0, "expanded": 0, "margin": float(m.max()), "roadmap_vertices": 0}

    def fail(reason: str) -> PPResult:
        stats.update(reason=reason, time_s=round(time.perf_counter() - t0, 4))
        return PPResult(None, False, stats)

    m_search = m.min(axis=1)  # (N,) the search's margin: each agent's smallest
    clear = scn.radii + m_search
    acc_step = scn.amax * scn.dt ** 2 if moves else np.full(n, np.inf)  # (N,) [m] per step^2

    # One roadmap per agent class, cut from its group's lattice (``_groups``); every start and
    # goal is a vertex of its group.
    step = scn.step_limits
    classes: dict[tuple[float, float, float], list[int]] = {}
    for i in range(n):
        classes.setdefault((float(clear[i]), float(step[i]), float(acc_step[i])), []).append(i)
    start_v, goal_v, group_of = np.zeros(n, int), np.zeros(n, int), {}
    groups: list = []
    for members in _groups(classes):
        if time.perf_counter() > deadline:
            return fail("time limit (building roadmaps)")
        agents = sorted(i for key in members for i in classes[key])
        special = np.concatenate([scn.starts[agents], scn.goals[agents]])
        cs = [key[0] for key in members]
        ss = [key[1] for key in members]
        try:
            g = RoadmapGroup.build(scn.workspace, scn.obstacle_centers, scn.obstacle_radii, (min(cs), max(cs)),
                                   (min(ss), max(ss)), special, density=density, rng=rng, deadline=deadline,
                                   boxes=scn.boxes)
        except TimeoutError:
            return fail("time limit (building roadmaps)")
        stats["roadmap_vertices"] += g.n_vertices * len(members)
        for k, i in enumerate(agents):
            group_of[i] = len(groups)
            start_v[i], goal_v[i] = g.special[k], g.special[len(agents) + k]
        groups.append(g)
    views = _Views(groups, group_of, clear, step, keep_all=bool(scn.n_movers))
    graph_of = {}
    fields = {}
    for i in range(n):
        if time.perf_counter() > deadline:
            return fail("time limit (distance fields)")
        rm = views.of(i)
        if moves:
            key = (float(clear[i]), float(step[i]), float(acc_step[i]))
            if key not in graph_of:
                graph_of[key] = MoveGraph(rm, acc_step[i], 0.1 * rm.spacing)
        fields[i] = rm.distance_fields(goal_v[i])
        if not np.isfinite(fields[i][0][start_v[i]]) or fields[i][1][start_v[i]] > H - 1:
            return fail(f"agent {i}: goal not reachable on the roadmap within the horizon")
    if time.perf_counter() > deadline:
        return fail("time limit")
    reserved = [Reservations(g, H) for g in groups]

    movers_of: dict[float, Movers] = {}  # the moving cylinders for the vertex search, per clearance

    def _search_one(i: int):
        """Search agent i around the agents of ``done`` (their waypoints in ``traj``)."""
        rm = views.of(i)
        if moves:
            avoid = Movers.build(H, scn.dt, traj[done], clear[i] + clear[done] - SEPARATION_SLACK, scn.mover_paths,
                                 clear[i] + scn.mover_radii)
            return search_accel(rm, graph_of[(float(clear[i]), float(step[i]), float(acc_step[i]))],
                                int(start_v[i]), int(goal_v[i]), H, avoid, *fields[i], deadline=deadline)
        fixed = Obstacles.build(traj[done], clear[i] + clear[done] - SEPARATION_SLACK, float(step[i]))
        mv = None
        if scn.n_movers:
            key = float(clear[i])
            if key not in movers_of:
                movers_of[key] = Movers.build(H, scn.dt, np.zeros((0, H, 2)), np.zeros(0), scn.mover_paths,
                                              clear[i] + scn.mover_radii)
            mv = movers_of[key]
        return search(rm, int(start_v[i]), int(goal_v[i]), H, fixed, *fields[i], wait_cost=0.1 * rm.spacing,
                      deadline=deadline, movers=mv, reserved=reserved[group_of[i]])

    order = rng.permutation(n)
    tried: set[tuple] = set()
    kept: dict[int, np.ndarray] = {}  # each agent's last path (H, 2), from an earlier attempt
    stats["reused"] = 0
    while True:
        traj = np.zeros((n, H, 2))
        done: list[int] = []
        failed = None
        for r in reserved:
            r.reset()
        for i in order:
            if i in kept and _still_clear(kept[i], traj[done], clear[i] + clear[done] - SEPARATION_SLACK):
                traj[i] = kept[i]  # its path from the last attempt clears every agent before it
                stats["reused"] += 1
            else:
                res = _search_one(i)
                stats["expanded"] += res.expanded
                if res.vertices is None:
                    failed = (int(i), res.reason)
                    break
                traj[i] = groups[group_of[i]].xy[res.vertices]
            done.append(int(i))
            if not moves:
                for r in reserved:
                    r.add(traj[i], clear[i])
        kept.update((int(j), traj[j].copy()) for j in done)
        if failed is None:
            if check_with_margins(scn, traj, m).feasible:  # rest-aware verdict
                stats["time_s"] = round(time.perf_counter() - t0, 4)
                return PPResult(traj, True, stats)
            rep = check(scn, traj, margins=m_search)  # what the search guarantees
            accel = rep.violations.get("acceleration", 0) > 0
            if rep.continuous_collisions or any(v for k, v in rep.violations.items() if k != "acceleration"):
                return fail("internal: the assembled plan does not pass check")
            if moves:  # the search on moves keeps the limit by itself: nothing to fit
                return fail("internal: the search on moves broke the acceleration limit" if accel else
                            "margins: the plan keeps only each agent's smallest margin")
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
        tried.add(tuple(order.tolist()))
        if len(tried) >= math.factorial(n):
            return fail(f"agent {i}: {reason} (every one of the {len(tried)} priority orders failed)")
        stats["restarts"] += 1
        order = _next_order(rng, n, i, tried, order)


def _groups(classes: dict) -> list[list[tuple]]:
    """The classes (keys (clearance, step, accel)) grouped by step: sorted by step, a group
    starts at its shortest and takes every class up to ``STEP_SHARE`` times it. Groups come in
    the order of their first agent, classes within a group in ``classes``' order."""
    steps = sorted({key[1] for key in classes})
    group_of_step, lo = {}, None
    for s in steps:
        if lo is None or s > lo * STEP_SHARE:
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
