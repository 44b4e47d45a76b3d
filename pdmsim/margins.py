"""Safety margins: how much each agent's radius is inflated, waypoint by waypoint, so that
executed plans keep clear.

A planner that keeps margins M (N, H) plans agent i at waypoint t with radius r_i + M[i, t]:
agent-agent centres stay r_i + M[i, t] + r_j + M[j, t] apart, agent-obstacle
r_i + M[i, t] + rho_k, and each disc M[i, t] inside the walls; between waypoints t and t+1
the smaller of M[:, t] and M[:, t+1] applies (``pdmsim.constraints.check(..., margins=M)``).

The full margin m_i is the tracker's error bound (``controllers.tracker``) by default, so the
robots executing the plan in MuJoCo cannot touch even at their worst tracking error. It holds
at every waypoint except near a start or goal whose clearance c (:func:`endpoint_clearances`)
is below m_i: starts and goals are fixed, and one closer than its margin to a wall, an
obstacle or another agent's endpoint would make the inflated problem infeasible at a point no
planner may move. There the margin ramps:

    M[i, t] = min(m_i, c_start_i + s_i(t) / 2, c_goal_i + s_i(H-1-t) / 2)

with s_i(k) the distance agent i can have covered k steps after rest under its limits
(:func:`rest_reach`). The cap holds at the endpoint waypoint, where the robot rests and the
tracker's error is zero, so it costs no safety there; away from it the robot moves, and the
tracker's error needs the full margin. An agent leaving at half its limits regains it as
soon as the ramp allows, so under these margins a capped agent cannot wait at such an
endpoint but must leave it, and the rest of its path keeps the full margin.

Rest-aware margins (:func:`plan_margins`) judge a given plan: a robot at rest at its endpoint
has no tracking error wherever in time it rests, so the ramp is measured from the plan's own
rest (:func:`rest_spans`): from the last waypoint of its leading run at the start and to the
first waypoint of its trailing run at the goal,

    M[i, t] = min(m_i, c_start_i + s_i(max(t - b_i, 0)) / 2, c_goal_i + s_i(max(a_i - t, 0)) / 2)

so a capped agent may wait at its endpoint, and the ramp (the full margin once it moves)
starts when it leaves or ends when it arrives. With b_i = 0 and a_i = H-1 (a plan that rests
only at its endpoint waypoints) this is :func:`resolve_margins`; it is never larger, so a plan
that keeps :func:`resolve_margins` keeps the rest-aware margins too. Planners keep the
plan-independent margins; the verdict on a finished plan uses :func:`plan_margins`.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from .constraints import ConstraintReport, check
from .errors import InputError
from .scenario import TOL, Scenario


def tracking_margins(scn: Scenario) -> np.ndarray:
    """(N,) the tracker's error bound for each agent's speed and acceleration limits [m]."""
    from controllers.tracker import tracking_error_bound

    return np.broadcast_to(np.asarray(tracking_error_bound(scn.vmax, scn.dt, amax=scn.amax), float),
                           (scn.n_agents,)).copy()


def resolve_margins(scn: Scenario, margin=None, rest: np.ndarray | None = None) -> np.ndarray:
    """(N, H) margins per waypoint [m] (module docstring) from ``None`` (the tracker's bound),
    a number, one per agent (N,), or one per waypoint (N, H), ramped down near the endpoints
    that cannot keep them (:func:`endpoint_ramp`; ``rest`` (N, 2): a plan's rest spans, see
    :func:`plan_margins`). Idempotent: resolved margins resolve to themselves."""
    n, H = scn.n_agents, scn.horizon
    if margin is None:
        m = tracking_margins(scn)[:, None]
    else:
        m = np.asarray(margin, dtype=float)
        if m.shape not in ((), (n,), (n, H)) or not np.all(np.isfinite(m)) or np.any(m < 0):
            raise InputError(f"margin: must be a finite number >= 0, one per agent or one per waypoint, "
                             f"got {margin!r}")
        m = m[:, None] if m.shape == (n,) else m
    return np.minimum(np.broadcast_to(m, (n, H)), endpoint_ramp(scn, rest))


def rest_spans(scn: Scenario, P: np.ndarray) -> np.ndarray:
    """(N, 2) int: for each agent of the plan P (N, H, 2) [m], b_i, the last waypoint of its
    leading run at its start, and a_i, the first waypoint of its trailing run at its goal
    (within the referee's tolerance; b_i = 0 and a_i = H-1 where the plan does not rest)."""
    P = np.asarray(P, float)
    H = P.shape[1]
    at_start = np.linalg.norm(P - scn.starts[:, None], axis=-1) <= TOL  # (N, H)
    at_goal = np.linalg.norm(P - scn.goals[:, None], axis=-1) <= TOL
    lead = np.cumprod(at_start, axis=1).sum(axis=1)  # waypoints of the leading run
    tail = np.cumprod(at_goal[:, ::-1], axis=1).sum(axis=1)
    return np.stack([np.maximum(lead - 1, 0), np.minimum(H - tail, H - 1)], axis=1).astype(int)


def plan_margins(scn: Scenario, P: np.ndarray, margin=None) -> np.ndarray:
    """(N, H) the rest-aware margins [m] of the plan P (N, H, 2) (module docstring): the
    margins the referee holds a finished plan to, ``check(scn, P, margins=plan_margins(scn,
    P))``. ``margin`` as for :func:`resolve_margins`. Equal to ``resolve_margins(scn, margin)``
    for an agent whose endpoints hold the full margin or that rests only at its endpoint
    waypoints."""
    return resolve_margins(scn, margin, rest_spans(scn, P))


def check_with_margins(scn: Scenario, P: np.ndarray, margin=None) -> ConstraintReport:
    """The verdict on a finished plan P (N, H, 2) [m] that must also run without contact:
    ``check`` with every radius grown by the plan's rest-aware margins (:func:`plan_margins`;
    ``margin`` as for :func:`resolve_margins`)."""
    return check(scn, P, margins=plan_margins(scn, P, margin))


def endpoint_clearances(scn: Scenario) -> np.ndarray:
    """(N, 2) [m] the clearance of each agent's start (column 0) and goal (column 1): the
    distance of its disc to the walls, to the obstacles, and half the gap to the other agents'
    discs at their starts (resp. goals); 0 where the endpoint already touches."""
    lo, hi = scn.workspace
    r = scn.radii
    out = []
    for pts in (scn.starts, scn.goals):
        c = np.minimum(pts - lo, hi - pts).min(axis=1) - r
        if scn.n_obstacles:
            gap = (np.linalg.norm(pts[:, None] - scn.obstacle_centers, axis=-1)
                   - scn.obstacle_radii - r[:, None])
            c = np.minimum(c, gap.min(axis=1))
        if scn.n_agents > 1:
            gap = np.linalg.norm(pts[:, None] - pts[None], axis=-1) - (r[:, None] + r[None])
            np.fill_diagonal(gap, np.inf)
            c = np.minimum(c, 0.5 * gap.min(axis=1))
        out.append(np.maximum(c, 0.0))
    return np.stack(out, axis=1)


def rest_reach(scn: Scenario, k: np.ndarray) -> np.ndarray:
    """(N, len(k)) [m]: s_i(k) = sum_{j=1..k} min(j amax_i dt^2, vmax_i dt), the distance agent
    i can have covered k steps after rest under its limits (k vmax_i dt without amax)."""
    k = np.asarray(k, int)
    j = np.arange(1, max(int(k.max(initial=0)), 0) + 1)
    step = np.minimum(j[None] * scn.accel_limits[:, None], scn.step_limits[:, None])  # (N, kmax)
    cum = np.concatenate([np.zeros((scn.n_agents, 1)), np.cumsum(step, axis=1)], axis=1)
    return cum[:, k]


def endpoint_ramp(scn: Scenario, rest: np.ndarray | None = None) -> np.ndarray:
    """(N, H) [m] the largest margin each waypoint's endpoints allow:
    min(c_start + s(t) / 2, c_goal + s(H-1-t) / 2) (module docstring); with ``rest`` (N, 2)
    (:func:`rest_spans`: b, a per agent) min(c_start + s(max(t - b, 0)) / 2,
    c_goal + s(max(a - t, 0)) / 2)."""
    c = endpoint_clearances(scn)
    t = np.arange(scn.horizon)
    s = rest_reach(scn, t)  # (N, H): s_i(k) for k = 0 .. H-1
    if rest is None:  # at rest at the endpoint waypoints only
        rest = np.tile([0, scn.horizon - 1], (scn.n_agents, 1))
    rest = np.asarray(rest, int)
    k_start = np.maximum(t[None] - rest[:, :1], 0)  # (N, H) steps since leaving the start
    k_goal = np.maximum(rest[:, 1:] - t[None], 0)  # steps until arriving at the goal
    return np.minimum(c[:, :1] + 0.5 * np.take_along_axis(s, k_start, axis=1),
                      c[:, 1:] + 0.5 * np.take_along_axis(s, k_goal, axis=1))


def endpoint_capped(scn: Scenario, margins: np.ndarray) -> np.ndarray:
    """(N,) ``margins`` reduced to the clearance of each agent's start and goal: the smallest
    margin of each agent in :func:`resolve_margins` (the cap at its tighter endpoint)."""
    return resolve_margins(scn, margins).min(axis=1)


def inflated(scn: Scenario, margins) -> Scenario:
    """The scenario with each agent radius grown by ``margins`` (scalar or (N,)); obstacles
    unchanged. A plain per-agent radius: per-waypoint margins go to
    ``pdmsim.constraints.check(..., margins=M)`` instead."""
    return dataclasses.replace(scn, radii=scn.radii + margins)
