"""Obstacle-free starting paths for agents stuck in a cylinder cluster or against a box.

A projection that starts from a path through a cluster of cylinders can stall there: the
half-planes of neighbouring cylinders point different ways and the speed bound keeps the path
from stretching around (a local minimum; IPOPT stalls too). Such agents are re-routed along
a free path (``pdmsim.solvability.FreeSpace``, discs inflated a little beyond the projection's
radius) that keeps to the side of the cylinders their input path is on, at constant speed,
and the projection restarts from there, still minimising the distance to the *input*.
"""
from __future__ import annotations

import time

import numpy as np

from pdmsim.solvability import CELL_FRACTION
from planners.projection.problem import Problem

CLEARANCE = 0.25  # extra radius share kept from the cylinders by the re-routed path


def stuck_agents(prob: Problem, Y: np.ndarray, depth: float = 0.0) -> np.ndarray:
    """Agents whose path (scaled Y) still penetrates an obstacle by more than ``depth`` (scaled)."""
    _, (_, io, _, po) = prob.penetrations(Y)
    return np.unique(io[po > depth])


def clustered_agents(prob: Problem, Y: np.ndarray, depth: float = 0.0) -> np.ndarray:
    """Agents (of scaled Y) that penetrate, by more than ``depth``, a cylinder with a neighbour
    closer than the agent's diameter (a gap the agent cannot pass, where the projection's
    pushes from the two cylinders cancel), or a box (a wall or shelf: the way round it is
    as long as the box, farther than a local step reaches). An isolated cylinder is left to
    the projection, which passes it on the near side; moving cylinders too (a free path
    among the static obstacles does not know them)."""
    _, (_, io, ko, po) = prob.penetrations(Y)
    hit = po > depth
    io, ko = io[hit], ko[hit]
    if not len(io):
        return io
    M = len(prob.orad)
    boxed = (ko >= M) & (ko < M + prob.obs.B)
    cyl = ko < M
    tight = np.zeros(len(io), bool)
    if np.any(cyl):
        gap = np.linalg.norm(prob.centers[:, None] - prob.centers[None], axis=-1) - prob.orad[:, None] - prob.orad[None]
        np.fill_diagonal(gap, np.inf)
        tight[cyl] = gap[ko[cyl]].min(axis=1, initial=np.inf) < 2 * prob.r[io[cyl]]
    return np.unique(io[tight | boxed])


def boxed_agents(prob: Problem, Y: np.ndarray, depth: float = 0.0) -> np.ndarray:
    """Agents (of scaled Y) that penetrate a box by more than ``depth`` (scaled)."""
    _, (_, io, ko, po) = prob.penetrations(Y)
    M = len(prob.orad)
    return np.unique(io[(po > depth) & (ko >= M) & (ko < M + prob.obs.B)])


def reroute(prob: Problem, Y: np.ndarray, agents: np.ndarray, target: np.ndarray | None = None,
            keep_side: bool = True, deadline: float | None = None) -> np.ndarray:
    """Copy of Y (scaled) with ``agents`` moved onto free paths where one exists.

    Each path keeps close to the agent's path in ``target`` (scaled; default Y): it passes the
    cylinders on that path's side (``FreeSpace.path(near=...)``), at constant speed. With
    ``keep_side=False`` it is the shortest free path instead, whichever side that takes (a
    last resort once the target's side has stalled). The projection then starts from there.
    ``deadline`` (a ``time.perf_counter()`` value, or None): the hard stop; agents not yet
    searched when it passes keep their paths in Y (each search is a grid search over the
    arena, so a fleet's re-route is long enough to overrun a caller's time limit).
    """
    Y = Y.copy()
    T = Y if target is None else target
    scn = prob.scn
    cell = _cell(prob)
    for i in agents:
        if deadline is not None and time.perf_counter() >= deadline:
            break
        r = scn.radii[i] + prob.margins[i].min()  # the free space of its capped endpoints
        budget = (prob.H - 1) * scn.step_limits[i]
        near = prob.to_metres(T[i]) if keep_side else None
        path = None
        for grow in (CLEARANCE, 0.1, 0.0):
            path = prob.free_space(r * (1 + grow), cell).path(scn.starts[i], scn.goals[i], near=near)
            if path is not None and np.linalg.norm(np.diff(path, axis=0), axis=1).sum() <= budget:
                break
            path = None
        if path is not None:
            Y[i] = prob.to_scaled(resample(path, prob.H))
    return prob.pin(Y)


def search_work(prob: Problem, agents: np.ndarray) -> int:
    """The estimated work of ``reroute(prob, _, agents)``: the agents searched x the cells of
    the grid their searches share (each search builds and searches a window of that grid
    around its start and goal, up to the whole of it). Builds the grid where it is not built
    yet (the search needs it anyway)."""
    return len(agents) * prob.free_space(0.0, _cell(prob)).grid.n


def _cell(prob: Problem) -> float:
    """[m] The cell of the grid every radius searched shares: a third of the smallest disc
    searched (with its clearance), for the grid built on the first search."""
    scn = prob.scn
    return CELL_FRACTION * (1 + CLEARANCE) * float(np.min(scn.radii + prob.margins.min(axis=1)))


def resample(path: np.ndarray, H: int) -> np.ndarray:
    """(H, 2) points at equal arc length along the polyline ``path`` (K, 2), ends included."""
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if s[-1] <= 0:
        return np.repeat(path[:1], H, axis=0)
    q = np.linspace(0.0, s[-1], H)
    return np.stack([np.interp(q, s, path[:, c]) for c in range(2)], axis=1)
