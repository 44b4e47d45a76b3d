"""What a plan looks like beyond the referee's verdict: the per-agent measures that the
diffusion planners' targets are set in, one implementation used by the benchmarks and their tests.

Every function takes a scenario and a plan P (N, H, 2) [m] and returns one value per agent,
so a caller sums or averages over whatever it reports (agents of one plan, of a family).

- :func:`cylinder_entry`: does the agent's centre, moving straight between waypoints, enter
  a static cylinder; does its disc touch one (DM's unprojected samples: has the network
  learned the obstacles).
- :func:`shortest_free_lengths` and :func:`loops`: is the agent's path longer than
  ``LOOP_FACTOR`` times its own shortest free path, the agent alone with the obstacles
  (``pdmsim.solvability``'s shortest path).
- :func:`turn_backs` and :func:`dithering`: how often the path turns back on itself near
  its start or goal, in moves shorter than ``DITHER_MOVE``; ``DITHER_TURNS`` or more is
  dithering.

Boxes and moving cylinders are outside :func:`cylinder_entry`, which looks at static
cylinders only; the shortest free path avoids cylinders and boxes (moving cylinders are left
out, as in ``pdmsim.solvability``).
"""
from __future__ import annotations

import numpy as np

from .constraints import TOL
from .geometry import closest_approach
from .scenario import Scenario
from .solvability import FreeSpace, polyline_length

LOOP_FACTOR = 1.3  # a path longer than this times the agent's own shortest free path loops
DITHER_RADIUS = 0.05  # m: turns whose middle waypoint lies this close to the start or goal count
DITHER_MOVE = 0.01  # m: ... when both moves are shorter than this
DITHER_TURNS = 3  # this many such turns or more is dithering


def agent_lengths(P: np.ndarray) -> np.ndarray:
    """(N,) each agent's polyline length [m]; P (N, H, 2) [m]."""
    return np.linalg.norm(np.diff(np.asarray(P, float), axis=1), axis=-1).sum(axis=1)


def cylinder_entry(scn: Scenario, P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(entered (N,), touched (N,)) bool: some segment of agent i's path (its centre moving
    straight from waypoint to waypoint) comes closer to a static cylinder's centre than the
    cylinder's radius (entered), or than the cylinder's radius plus the agent's (its disc
    touches, by more than the referee's tolerance). All False without cylinders."""
    n = scn.n_agents
    if not scn.n_obstacles:
        return np.zeros(n, bool), np.zeros(n, bool)
    P = np.asarray(P, float)
    rel = P[:, :, None] - scn.obstacle_centers[None, None]  # (N, H, M, 2)
    d, _ = closest_approach(rel[:, :-1], rel[:, 1:])  # (N, H-1, M)
    least = (d - scn.obstacle_radii).min(axis=(1, 2))  # (N,) centre's least distance to a rim [m]
    return least < 0.0, least < scn.radii - TOL


def shortest_free_lengths(scn: Scenario) -> np.ndarray:
    """(N,) [m] the length of each agent's shortest free path from start to goal, alone with
    the static obstacles (``FreeSpace.path``, one grid per distinct radius); inf where none
    is found."""
    out = np.full(scn.n_agents, np.inf)
    spaces: dict[float, FreeSpace] = {}
    for i in range(scn.n_agents):
        r = float(scn.radii[i])
        space = spaces.setdefault(r, FreeSpace(scn.workspace, scn.obstacle_centers, scn.obstacle_radii, r,
                                               boxes=scn.boxes))
        path = space.path(scn.starts[i], scn.goals[i])
        if path is not None:
            out[i] = polyline_length(path)
    return out


def loops(scn: Scenario, P: np.ndarray, shortest: np.ndarray | None = None,
          factor: float = LOOP_FACTOR) -> np.ndarray:
    """(N,) bool: agent i's path is longer than ``factor`` times its shortest free path
    (``shortest`` (N,) [m], default :func:`shortest_free_lengths`). An agent with no free
    path found (inf) does not count as looping."""
    if shortest is None:
        shortest = shortest_free_lengths(scn)
    return agent_lengths(P) > factor * np.asarray(shortest, float) + TOL


def turn_backs(P: np.ndarray, endpoints: np.ndarray, radius: float = DITHER_RADIUS,
               move: float = DITHER_MOVE) -> np.ndarray:
    """(N,) how often each agent's path turns back on itself near its endpoints: pairs of
    consecutive moves, both non-zero and shorter than ``move`` [m], more than 90 degrees
    apart, whose middle waypoint lies within ``radius`` [m] of one of the agent's
    ``endpoints`` ((N, 2) or (N, E, 2) [m]). P (N, H, 2) [m]."""
    P = np.asarray(P, float)
    ends = np.asarray(endpoints, float)
    ends = ends[:, None] if ends.ndim == 2 else ends  # (N, E, 2)
    d = np.diff(P, axis=1)  # (N, H-1, 2)
    length = np.linalg.norm(d, axis=-1)
    small = (length > 1e-9) & (length < move)
    near = (np.linalg.norm(P[:, 1:-1, None] - ends[:, None], axis=-1) <= radius).any(axis=-1)  # (N, H-2)
    back = (d[:, :-1] * d[:, 1:]).sum(-1) < 0
    return (small[:, :-1] & small[:, 1:] & back & near).sum(axis=1)


def dithering(scn: Scenario, P: np.ndarray, turns: int = DITHER_TURNS) -> np.ndarray:
    """(N,) bool: agent i's path turns back on itself ``turns`` times or more within
    ``DITHER_RADIUS`` of its start or goal (:func:`turn_backs`, both endpoints together)."""
    return turn_backs(P, np.stack([scn.starts, scn.goals], axis=1)) >= turns
