"""ORCA (optimal reciprocal collision avoidance, van den Berg et al. 2011) as a plan: the
reactive peer of the benchmark, through RVO2's C++ implementation (the ``pyrvo`` package).

Each of the H-1 steps every agent asks for its preferred velocity, straight at its goal at
vmax (or exactly onto the goal when it is closer than one step), and RVO2 picks the velocity
nearest to it that no neighbour's or obstacle's velocity obstacle forbids over the time
horizon; positions are integrated at the scenario's ``dt`` (by default one RVO2 step per
waypoint, so each segment of the plan is a constant velocity ORCA chose; ``substeps`` > 1
runs that many RVO2 steps inside each dt and keeps the position at its end, whose straight
segments then cut the curved motion: docs/benchmark.md compares both). Agents use their own
speed limits and their radii plus the tracker's margin (``pdmsim.margins``, as every planner
here). Cylinders become circumscribed regular
polygons (``SIDES`` sides, so the polygon contains the disc), the workspace border a polygon
with the agents inside. A seeded perturbation of the preferred velocities (RVO2's own
examples do it) breaks exact symmetries that would otherwise deadlock; it is left out within
one step of the goal, so an agent can land on it.

The result is the (N, H, 2) of positions RVO2 produced. Agents that end within ``GOAL_SNAP``
of their goal have those final waypoints set to the goal exactly; the others keep where they
stopped, so ``pdmsim.constraints.check`` reports the missed endpoint. Nothing is repaired.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from pdmsim.errors import InputError
from pdmsim.margins import resolve_margins
from pdmsim.scenario import Scenario

SIDES = 16                 # polygon sides per cylinder
HORIZON_RADII = 20.0       # time horizon: the time to cover this many radii at vmax (docs/benchmark.md)
HORIZON_OBST_RADII = 5.0   # obstacle time horizon, the same way
SPEED_SHARE = 1.0 - 1e-4   # RVO2's speed cap over vmax: float32 rounding stays within the limit
GOAL_SNAP = 2e-6           # m: an agent this close to its goal at the end is on it
SUBSTEPS = 1               # RVO2 steps per waypoint interval dt
PERTURB = 1e-3             # perturbation of the preferred velocity, as a share of vmax


@dataclass
class ORCAResult:
    """``trajectories`` (N, H, 2) [m]; ``reached`` (N,) whether each agent ends on its goal."""

    trajectories: np.ndarray
    reached: np.ndarray
    stats: dict = field(default_factory=dict)

    @property
    def solved(self) -> bool:
        return bool(self.reached.all())


def cylinder_polygon(center: np.ndarray, radius: float, sides: int = SIDES) -> np.ndarray:
    """(sides, 2) counter-clockwise vertices of a regular polygon containing the disc."""
    circum = radius / math.cos(math.pi / sides)
    a = 2 * math.pi * np.arange(sides) / sides
    return np.asarray(center, float) + circum * np.stack([np.cos(a), np.sin(a)], axis=1)


def plan_orca(scn: Scenario, *, seed: int = 0, margin=None, substeps: int = SUBSTEPS) -> ORCAResult:
    """Run ORCA for the scenario's H-1 steps; see the module docstring.

    ``margin`` [m]: added to each radius, a number or (N,) (None: the tracker's error bound),
    per waypoint as ``pdmsim.margins.resolve_margins`` resolves it; over the interval from
    waypoint h-1 to h each agent's radius is r_i plus the smaller of its two margins there.
    ``substeps``: RVO2 steps per waypoint interval (a positive integer).
    """
    if isinstance(substeps, bool) or not isinstance(substeps, int) or substeps < 1:
        raise InputError(f"substeps: expected a positive integer, got {substeps!r}")
    import pyrvo

    t0 = time.perf_counter()
    n, H, dt = scn.n_agents, scn.horizon, scn.dt
    R = scn.radii[:, None] + resolve_margins(scn, margin)  # (N, H)
    seg = np.minimum(R[:, :-1], R[:, 1:])  # (N, H-1) radius over each interval
    radii = R.max(axis=1)  # (N,) the full radius sets ORCA's horizons
    vmax = scn.vmax
    rmax = float(radii.max())
    tau = HORIZON_RADII * float(np.median(radii / vmax))
    tau_obst = HORIZON_OBST_RADII * float(np.median(radii / vmax))
    # Every agent that could meet this one within the time horizon is a neighbour.
    neighbor_dist = 2 * float(vmax.max()) * tau + 2 * rmax
    sim = pyrvo.RVOSimulator()
    sim.set_time_step(dt / substeps)
    sim.set_agent_defaults(neighbor_dist, max(n - 1, 1), tau, tau_obst, rmax, float(vmax.max()))
    for i in range(n):
        sim.add_agent(tuple(scn.starts[i]), neighbor_dist, max(n - 1, 1), tau, tau_obst,
                      float(seg[i, 0]), float(vmax[i] * SPEED_SHARE))
    for c, rho in zip(scn.obstacle_centers, scn.obstacle_radii):
        sim.add_obstacle([tuple(v) for v in cylinder_polygon(c, float(rho))])
    (x0, y0), (x1, y1) = scn.workspace
    sim.add_obstacle([(x0, y0), (x0, y1), (x1, y1), (x1, y0)])  # clockwise: agents inside
    sim.process_obstacles()

    rng = np.random.default_rng(seed)
    P = np.empty((n, H, 2))
    P[:, 0] = scn.starts
    pos = scn.starts.copy()
    h_sub = dt / substeps
    varies = np.flatnonzero((seg != seg[:, :1]).any(axis=1))
    for h in range(1, H):
        for i in varies:
            sim.set_agent_radius(int(i), float(seg[i, h - 1]))
        for _ in range(substeps):
            d = scn.goals - pos
            dist = np.linalg.norm(d, axis=1)
            far = dist > vmax * h_sub
            pref = np.where(far[:, None], d / np.where(dist > 0, dist, 1.0)[:, None] * vmax[:, None],
                            d / h_sub)
            ang = rng.uniform(0.0, 2 * math.pi, n)
            mag = PERTURB * vmax * rng.uniform(0.0, 1.0, n) * far  # none on the final approach
            pref = pref + mag[:, None] * np.stack([np.cos(ang), np.sin(ang)], axis=1)
            for i in range(n):
                sim.set_agent_pref_velocity(i, (float(pref[i, 0]), float(pref[i, 1])))
            sim.do_step()
            pos = np.array([sim.get_agent_position(i).to_tuple() for i in range(n)])
        P[:, h] = pos
    # Snap the settled tail onto the goal (float32 rounding), only where the agent is there.
    near = np.linalg.norm(P - scn.goals[:, None], axis=-1) <= GOAL_SNAP  # (N, H)
    tail = np.flip(np.logical_and.accumulate(np.flip(near, axis=1), axis=1), axis=1)
    P[tail] = np.broadcast_to(scn.goals[:, None], P.shape)[tail]
    reached = tail[:, -1]
    stats = {"reached": int(reached.sum()), "time_horizon_s": tau, "time_horizon_obst_s": tau_obst,
             "neighbor_dist": neighbor_dist, "time_s": round(time.perf_counter() - t0, 4)}
    if not reached.all():
        stats["reason"] = f"{int(n - reached.sum())} of {n} agents short of their goal after {H - 1} steps"
    return ORCAResult(P, reached, stats)
