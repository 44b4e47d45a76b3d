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

Fitting by projection (``vertex_plan.fit``). The roadmap's paths turn and stop at full speed in
one step, which no robot with an acceleration limit can follow: where the assembled plan keeps
every constraint at the search's radii but breaks the acceleration family or the margins beyond
those radii, the projection fits it, and the result is returned as solved only if the referee
passes it; else the call reports failure ("acceleration: ..." or "margins: ...").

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

This module is the order of the agents: the attempts, the restarts and the priority orders
(``_attempt``, ``_next_order``); the agents' set-up and searches are ``vertex_plan.VertexPlanner``
(on vertices) and ``move_plan.MovePlanner`` (on moves).
"""
from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from pdmsim.margins import check_with_margins, resolve_margins
from pdmsim.scenario import Scenario

from .move_plan import MovePlanner, Unplannable, fleet_order
from .move_repair import RepairBudget, repair
from .vertex_plan import VertexPlanner, fit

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
    the plan was fitted; on moves also repairs, replanned, deferred, unrepaired and
    ``unrepaired_why`` (``move_repair.repair``).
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
    (agents dropped and planned again), ``deferred`` (agents put back behind the agents waiting at
    their starts in their way), ``unrepaired`` (failures that restarted or stopped instead) and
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
        planner = (MovePlanner if moves else VertexPlanner)(scn, m, rng, density, deadline)
    except Unplannable as e:
        return fail(str(e))
    stats["roadmap_vertices"] = planner.vertices
    if time.perf_counter() > deadline:
        return fail("time limit")

    order = rng.permutation(n)
    if fleet:
        order = fleet_order(scn.starts, scn.goals, planner.clear[:, None] + planner.clear[None, :], order)
    tried: set[tuple] = set()
    kept: dict[int, np.ndarray] = {}  # each agent's last path (H, 2), from an earlier attempt
    stats["reused"] = 0
    if moves:
        stats.update(repairs=0, replanned=0, deferred=0, unrepaired=0)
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
                    fix = repair(planner, i, traj, done, budget, stats)
                    if fix.stop is not None and i not in kept:
                        # Agent i has no path with no other agent planned or waiting: no order
                        # can give it one. Only a path kept from an earlier attempt (reused in
                        # front, as no agent is planned before it) could change that.
                        return fail(f"agent {i}: no path even with no other agent planned or waiting ({fix.stop})")
                    if fix.ahead:  # the agents waiting at their starts in its way go first, then agent i
                        first = set(fix.ahead)
                        queue = deque([j for j in queue if j in first] + [i] + [j for j in queue if j not in first])
                        continue
                    path = fix.path
                    queue.extendleft(reversed(fix.again))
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
            fitted, key, why = fit(scn, traj, margin, m, deadline)
            if fitted is None:
                return fail(why)
            stats[key] = why
            stats["time_s"] = round(time.perf_counter() - t0, 4)
            return PPResult(fitted, True, stats)
        i, reason = failed
        if reason == "time limit" or time.perf_counter() > deadline:
            return fail(f"time limit (agent {i} unplanned after {stats['restarts']} restarts)")
        if not done and not moves:
            # On vertices an agent searched before all others has nobody in its way (the agents
            # still to plan are not in its search): another order cannot help. On moves they
            # rest at their starts early on, so another order can; the repair stops the plan
            # where even without them there is no path.
            return fail(f"agent {i}: {reason}")
        if max_restarts is not None and stats["restarts"] >= max_restarts:
            return fail(f"agent {i}: {reason} (after {stats['restarts']} restarts)")
        tried.add(tuple(order.tolist()))  # the order the attempt began with
        if len(tried) >= math.factorial(n):
            return fail(f"agent {i}: {reason} (every one of the {len(tried)} priority orders failed)")
        stats["restarts"] += 1
        order = _next_order(rng, n, i, tried, np.array(done + [i] + list(queue), int))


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
