"""Safety margins: how much each agent's radius is inflated so that executed plans keep clear.

A planner that keeps margin m_i for agent i plans with radius r_i + m_i: agent-agent centres
stay r_i + m_i + r_j + m_j apart, agent-obstacle r_i + m_i + rho_k, and each disc m_i inside
the walls. The default is the tracker's error bound (``controllers.tracker``), so the robots
executing the plan in MuJoCo cannot touch even at their worst tracking error.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from .errors import InputError
from .scenario import Scenario


def tracking_margins(scn: Scenario) -> np.ndarray:
    """(N,) the tracker's error bound for each agent's speed and acceleration limits [m]."""
    from controllers.tracker import tracking_error_bound

    return np.broadcast_to(np.asarray(tracking_error_bound(scn.vmax, scn.dt, amax=scn.amax), float),
                           (scn.n_agents,)).copy()


def resolve_margins(scn: Scenario, margin=None) -> np.ndarray:
    """(N,) margins [m] from ``None`` (the tracker's bound), a number, or one per agent,
    capped where the fixed endpoints cannot keep them (:func:`endpoint_capped`)."""
    if margin is None:
        m = tracking_margins(scn)
    else:
        m = np.asarray(margin, dtype=float)
        if m.shape not in ((), (scn.n_agents,)) or not np.all(np.isfinite(m)) or np.any(m < 0):
            raise InputError(f"margin: must be a finite number >= 0 or one per agent, got {margin!r}")
        m = np.broadcast_to(m, (scn.n_agents,)).copy()
    return endpoint_capped(scn, m)


def endpoint_capped(scn: Scenario, margins: np.ndarray) -> np.ndarray:
    """(N,) ``margins`` reduced to the clearance each agent's start and goal have.

    Starts and goals are fixed; one closer than its margin to a wall, an obstacle or another
    agent's endpoint would make the inflated problem infeasible at a point no planner may move.
    The robot rests there, where the tracker's error is zero, so the cap costs no safety.
    """
    m = np.asarray(margins, dtype=float).copy()
    lo, hi = scn.workspace
    r = scn.radii
    for pts in (scn.starts, scn.goals):
        m = np.minimum(m, np.minimum(pts - lo, hi - pts).min(axis=1) - r)
        if scn.n_obstacles:
            gap = (np.linalg.norm(pts[:, None] - scn.obstacle_centers, axis=-1)
                   - scn.obstacle_radii - r[:, None])
            m = np.minimum(m, gap.min(axis=1))
        if scn.n_agents > 1:
            gap = np.linalg.norm(pts[:, None] - pts[None], axis=-1) - (r[:, None] + r[None])
            np.fill_diagonal(gap, np.inf)
            m = np.minimum(m, 0.5 * gap.min(axis=1))
    return np.maximum(m, 0.0)


def inflated(scn: Scenario, margins) -> Scenario:
    """The scenario with each agent radius grown by ``margins`` (scalar or (N,)); obstacles unchanged."""
    return dataclasses.replace(scn, radii=scn.radii + margins)
