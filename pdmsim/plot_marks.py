"""Where a plan breaks its constraints, for drawing: one mark per offending pair or agent.

The referee (:func:`pdmsim.constraints.check`) counts violations; a picture needs to show
*where* they are. :func:`violation_marks` finds, from the referee's own functions (the same
active sets, closest approaches, radii and tolerance), the deepest point of every
colliding pair and the worst waypoint of every other kind of violation:

- ``kind = "agent_agent"``: agents ``i`` and ``j`` overlap at some instant (at a waypoint or
  between two); the mark is at the contact point on the line between their centres at the
  deepest moment. One mark per pair: their number equals ``check``'s count of agent-agent
  continuous collisions.
- ``kind = "agent_obstacle"``: agent ``i`` penetrates obstacle ``j`` (the file's obstacle
  index, as in ``check``'s messages: a static cylinder, a box or a moving cylinder), marked
  at the agent's centre at the deepest moment (one per pair, as above; a box's deepest
  point along a segment is located on 33 samples of it, its depth is the referee's exact
  one).
- ``kind = "workspace"``, ``"velocity"``, ``"acceleration"``, ``"endpoints"``: agent ``i``
  leaves the walls, speeds, accelerates or misses its start or goal; marked at its worst
  waypoint (``j = -1``).

Positions in metres, ``depth`` in metres (how far the constraint fails there), ``time`` in
seconds of the plan's clock.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .constraints import (TOL, closest_approach, near_agent_pairs, near_obstacle_pairs,
                          segment_radii, violation_amounts, waypoint_radii)
from .geometry import box_frame, box_signed_distance, mover_positions, segment_box_min_sd
from .obstacle_rows import mover_pieces
from .scenario import Scenario

BOX_SAMPLES = 33  # points along a segment where a box mark is located


@dataclass(frozen=True)
class Mark:
    """One place where a plan fails (see the module docstring)."""

    kind: str
    i: int            # the agent
    j: int            # the other agent or the obstacle index; -1 for single-agent kinds
    xy: tuple         # (x, y) [m] where to draw the mark
    radius: float     # [m] the size of the thing marked (the agent's radius)
    depth: float      # [m] how far the constraint fails there
    time: float       # [s] plan clock


def violation_marks(s: Scenario, P: np.ndarray) -> list[Mark]:
    """Every :class:`Mark` of plan ``P`` (N, H, 2) [m] in ``s``, deepest first per kind."""
    P = np.asarray(P, dtype=float)
    R = np.asarray(waypoint_radii(s))
    Rs = segment_radii(R)
    marks: list[Mark] = []
    if s.n_agents >= 2 and s.horizon >= 2:
        h, i, j = near_agent_pairs(P, R, 0.0)
        a0, a1 = P[i, h] - P[j, h], P[i, h + 1] - P[j, h + 1]
        dist, t = closest_approach(a0, a1)
        pen = (Rs[i, h] + Rs[j, h]) - dist
        for k in _deepest_per_pair(i, j, pen, s.n_agents):
            pi = P[i[k], h[k]] + t[k] * (P[i[k], h[k] + 1] - P[i[k], h[k]])
            pj = P[j[k], h[k]] + t[k] * (P[j[k], h[k] + 1] - P[j[k], h[k]])
            ri, rj = Rs[i[k], h[k]], Rs[j[k], h[k]]
            at = pi + (pj - pi) * (ri / (ri + rj))
            marks.append(Mark("agent_agent", int(i[k]), int(j[k]), (float(at[0]), float(at[1])),
                              float(min(ri, rj)), float(pen[k]), float((h[k] + t[k]) * s.dt)))
    if s.horizon >= 2:
        marks += _cylinder_marks(s, P, R, Rs) + _box_marks(s, P, R, Rs) + _mover_marks(s, P, Rs)
    marks += _single_agent_marks(s, P)
    return marks


def _cylinder_marks(s: Scenario, P, R, Rs) -> list[Mark]:
    if not s.n_obstacles:
        return []
    c, rho = s.obstacle_centers, s.obstacle_radii
    h, i, k = near_obstacle_pairs(P, R, c, rho, 0.0)
    dist, t = closest_approach(P[i, h] - c[k], P[i, h + 1] - c[k])
    pen = (Rs[i, h] + rho[k]) - dist
    ids = s.cylinder_ids
    return [_agent_mark(s, P, Rs, int(i[q]), int(ids[k[q]]), int(h[q]), float(t[q]), float(pen[q]))
            for q in _deepest_per_pair(i, k, pen, s.n_obstacles)]


def _box_marks(s: Scenario, P, R, Rs) -> list[Mark]:
    if not s.n_boxes:
        return []
    c, half, _ = box_frame(s.boxes)
    h, i, b = near_obstacle_pairs(P, R, c, np.linalg.norm(half, axis=1), 0.0)
    pen = Rs[i, h] - segment_box_min_sd(P[i, h], P[i, h + 1], s.boxes, b)
    out = []
    u = np.linspace(0.0, 1.0, BOX_SAMPLES)
    for q in _deepest_per_pair(i, b, pen, s.n_boxes):
        pts = P[i[q], h[q]] + u[:, None] * (P[i[q], h[q] + 1] - P[i[q], h[q]])
        t = float(u[np.argmin(box_signed_distance(pts, s.boxes[b[q]: b[q] + 1])[:, 0])])
        out.append(_agent_mark(s, P, Rs, int(i[q]), int(s.box_ids[b[q]]), int(h[q]), t, float(pen[q])))
    return out


def _mover_marks(s: Scenario, P, Rs) -> list[Mark]:
    """Each segment is split at the mover's path times (``obstacle_rows.mover_pieces``), where
    the relative motion is linear, and each piece's closest approach is exact."""
    out = []
    n, H = s.n_agents, s.horizon
    for m, (rho, path) in enumerate(zip(s.mover_radii, s.mover_paths)):
        seg, frac, times = mover_pieces(H, s.dt, path)
        f = frac[:, None]
        pos = (1.0 - f) * P[:, seg] + f * P[:, seg + 1]               # (N, T, 2)
        rel = pos - mover_positions([path], times)[:, 0]
        dist, t = closest_approach(rel[:, :-1], rel[:, 1:])           # (N, T-1)
        pen = Rs[:, seg[:-1]] + rho - dist
        for i in range(n):
            q = int(np.argmax(np.nan_to_num(pen[i], nan=np.finfo(float).max)))
            if not pen[i, q] > TOL:
                continue
            at = pos[i, q] + t[i, q] * (pos[i, q + 1] - pos[i, q])
            when = times[q] + t[i, q] * (times[q + 1] - times[q])
            out.append(Mark("agent_obstacle", i, int(s.mover_ids[m]), (float(at[0]), float(at[1])),
                            float(Rs[i, seg[q]]), float(pen[i, q]), float(when)))
    return sorted(out, key=lambda mk: -mk.depth)


def _agent_mark(s: Scenario, P, Rs, i: int, j: int, h: int, t: float, pen: float) -> Mark:
    """The mark of agent i against obstacle j at fraction t of its segment h."""
    at = P[i, h] + t * (P[i, h + 1] - P[i, h])
    return Mark("agent_obstacle", i, j, (float(at[0]), float(at[1])), float(Rs[i, h]), pen,
                float((h + t) * s.dt))


def _deepest_per_pair(a: np.ndarray, b: np.ndarray, pen: np.ndarray, nb: int) -> list[int]:
    """Indices into ``pen`` of each pair (a, b)'s deepest penetration beyond TOL, deepest first."""
    pen = np.nan_to_num(np.asarray(pen, dtype=float), nan=np.finfo(float).max)
    hit = np.flatnonzero(pen > TOL)
    best: dict[int, int] = {}
    for k in hit:
        key = int(a[k]) * nb + int(b[k])
        if key not in best or pen[k] > pen[best[key]]:
            best[key] = int(k)
    return sorted(best.values(), key=lambda k: -pen[k])


def _single_agent_marks(s: Scenario, P: np.ndarray) -> list[Mark]:
    """The worst waypoint of each agent for the workspace, speed, acceleration and endpoint
    constraints (from :func:`pdmsim.constraints.violation_amounts`)."""
    dense = violation_amounts(s, P, pairs=False)
    out = []
    accel_agents = np.flatnonzero(s.has_amax)
    for kind in ("workspace", "velocity", "acceleration", "endpoints"):
        amounts = dense.get(kind)
        if amounts is None:
            continue
        amounts = np.nan_to_num(np.asarray(amounts, dtype=float), nan=np.finfo(float).max)
        for row in np.flatnonzero((amounts > TOL).any(axis=1)):
            col = int(np.argmax(amounts[row]))
            agent = int(accel_agents[row]) if kind == "acceleration" else int(row)
            if kind == "endpoints":
                h = 0 if col == 0 else s.horizon - 1
            elif kind == "velocity":
                h = col + 1  # the step col -> col + 1 ends here
            else:
                h = col
            xy = P[agent, h]
            out.append(Mark(kind, agent, -1, (float(xy[0]), float(xy[1])), float(s.radii[agent]),
                            float(amounts[row, col]), float(h * s.dt)))
    return out
