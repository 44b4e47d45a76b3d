"""The prioritized planner's agents on roadmap vertices (``spacetime.search``), and the fit of
their assembled plan by projection.

Agents fall into classes (one per distinct clearance and step); classes whose steps lie within
``STEP_SHARE`` of each other share one lattice (``roadmap.RoadmapGroup``, grouped by
``step_groups``), and each class's roadmap is a mask over its group's candidate edges. The
search keeps each agent at its clearance radius + its smallest margin (a start or goal the
margins cap must be a roadmap vertex) from the obstacles and from the agents fixed before it,
through the group's reservation table (``reservations.Reservations``).

Fitting by projection (``fit``). The roadmap's paths turn and stop at full speed in one step,
which no robot with an acceleration limit can follow, and the path of an agent with a capped
endpoint keeps only the cap. Where the assembled plan keeps every constraint at the search's
radii but breaks the acceleration family or the margins beyond those radii, it is handed to the
projection (``planners.projection``, the hybrid: the Newton ALM, then IPOPT where it fails,
with the same margins; a pure projection, no re-routing) as the target: the nearest plan that
keeps every constraint, acceleration included, in the same homotopy class as a rule. The
result counts only if the referee passes it (margins per waypoint, every family).
"""
from __future__ import annotations

import time

import numpy as np

from pdmsim.constraints import check
from pdmsim.margins import check_with_margins
from pdmsim.scenario import Scenario

from .move_plan import Unplannable
from .movers import Movers
from .reservations import Reservations
from .roadmap import Roadmap, RoadmapGroup, step_groups
from .spacetime import SEPARATION_SLACK, Obstacles, SearchResult, search, segment_clear

# Classes whose steps lie within this factor of the shortest step of their group share its
# lattice (spacing: that step / density): a lattice at most this much finer than a class's own.
STEP_SHARE = 1.15
# Candidate-edge entries of class roadmaps kept between searches; beyond it a class's roadmap is
# cut from its group again at each use (a few milliseconds) rather than kept.
VIEW_CACHE_ENTRIES = 4_000_000


class VertexPlanner:
    """Every agent of ``scn`` set up for the search on roadmap vertices, with margins ``m``
    (N, H) [m]: one roadmap per class (clearance: radius + the agent's smallest margin, step),
    cut from its group's lattice, its distance fields, the groups' reservation tables;
    ``rng`` shifts the lattices; ``deadline`` a ``time.perf_counter()`` value (``Unplannable``
    once passed, or where an agent cannot reach its goal on its roadmap within the horizon).
    The interface of ``move_plan.MovePlanner`` (``search``, ``commit``, ``reusable``, ``reset``,
    ``clear``, ``vertices``)."""

    def __init__(self, scn: Scenario, m: np.ndarray, rng: np.random.Generator, density: float, deadline: float):
        n, H = scn.n_agents, scn.horizon
        self.scn, self.H, self.deadline = scn, H, deadline
        clear = self.clear = scn.radii + m.min(axis=1)
        step = self.step = scn.step_limits
        # One roadmap per agent class, cut from its group's lattice (``step_groups``); every start
        # and goal is a vertex of its group.
        classes: dict[tuple[float, float], list[int]] = {}
        for i in range(n):
            classes.setdefault((float(clear[i]), float(step[i])), []).append(i)
        self.start_v, self.goal_v, self.group_of = np.zeros(n, int), np.zeros(n, int), {}
        self.groups: list = []
        self.vertices = 0
        for members in step_groups(classes, STEP_SHARE):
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
        """Forget every planned agent (a new priority order)."""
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
        """Fix agent i on ``path`` (H, 2) in every group's table."""
        for r in self.reserved:
            r.add(path, self.clear[i], int(i))

    def reusable(self, i: int, path: np.ndarray, traj: np.ndarray, done: list[int]) -> bool:
        """Whether agent i's earlier ``path`` (H, 2) still keeps clear of the agents ``done``
        (their waypoints in ``traj`` (N, H, 2))."""
        return _still_clear(path, traj[done], self.clear[i] + self.clear[done] - SEPARATION_SLACK)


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


def fit(scn: Scenario, traj: np.ndarray, margin, m: np.ndarray, deadline: float) -> tuple[np.ndarray | None, str, str]:
    """The assembled plan on vertices ``traj`` (N, H, 2) fitted to every constraint of ``scn``
    with the margins ``m`` (N, H) [m] (``margin``: what the caller asked for, None: the
    tracker's) by projection (module docstring), until ``deadline`` (``time.perf_counter()``).
    Returns (the fitted plan (N, H, 2) or None, the stats key ``"amax_fit"`` or
    ``"margin_fit"`` (which family the plan broke), what happened: on success the projection's
    report, else the planner's reason for the failure)."""
    rep = check(scn, traj, margins=m.min(axis=1))  # what the search guarantees: each agent's smallest margin
    accel = rep.violations.get("acceleration", 0) > 0
    key = "amax_fit" if accel else "margin_fit"
    if rep.continuous_collisions or any(v for k, v in rep.violations.items() if k != "acceleration"):
        return None, key, "internal: the assembled plan does not pass check"
    fitted, why = _project(scn, traj, margin, m, deadline)
    if fitted is None:
        return None, key, f"{'acceleration' if accel else 'margins'}: {why}"
    return fitted, key, why


def _project(scn: Scenario, traj: np.ndarray, margin, m: np.ndarray,
             deadline: float) -> tuple[np.ndarray | None, str]:
    """(the nearest plan to ``traj`` (N, H, 2) that keeps every constraint of ``scn`` with the
    margins ``m`` (N, H), acceleration included, or None; what happened)."""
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
