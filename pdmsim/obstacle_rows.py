"""Agent-obstacle separation for the referee: static cylinders, solid boxes, moving cylinders.

Plans P are (N, H, 2) [m], radii R (N, H) per waypoint (``constraints.waypoint_radii``); a
segment h -> h+1 keeps the smaller of its two waypoints' radii (``constraints.segment_radii``).
An *amount* is how far a constraint fails [m] (<= 0 when it holds). Obstacles are numbered
as in the scenario file (``Scenario.obstacle_ids``), the numbering of every message.

- Cylinders and boxes are tested on the segments the active-set query returns (a box through
  the circle around it, which contains every point within a radius of the box).
- Boxes: the signed distance to the solid rectangle at each waypoint, and its exact minimum
  over each segment (``geometry.segment_rect_min_sd``).
- Moving cylinders: the relative motion of an agent and a mover is linear between the union
  of the waypoint times and the mover's path times, so each segment is split at the mover's
  breakpoints and each piece is a closest approach; every agent, every piece (no active set).
"""
from __future__ import annotations

import numpy as np

from .active_sets import near_obstacle_pairs
from .geometry import (box_frame, box_signed_distance, closest_approach, mover_positions,
                       rect_signed_distance, segment_box_min_sd, segment_rect_min_sd)

_EMPTY_WAY = tuple(np.zeros(0, int) for _ in range(3)) + (np.zeros(0),)


def worst_per_pair(a: np.ndarray, b: np.ndarray, pen: np.ndarray, nb: int, tol: float):
    """(a, b, worst penetration) of each pair (a, b) with a segment penetrating beyond tol."""
    hit = ~(pen <= tol)
    a, b, pen = a[hit], b[hit], np.nan_to_num(pen[hit], nan=np.finfo(float).max)
    key = a * nb + b
    uniq, inv = np.unique(key, return_inverse=True)
    worst = np.full(len(uniq), -np.inf)
    np.maximum.at(worst, inv, pen)
    ua, ub = np.divmod(uniq, nb)
    return ua, ub, worst


def obstacle_pairs(s, P: np.ndarray, R: np.ndarray, tol: float):
    """Agent-obstacle separation of P (N, H, 2) for radii R (N, H), every obstacle kind.

    Returns (waypoint amounts (h, i, k, amount) over the candidate waypoints, continuous
    collisions (i, k, penetration) of the pairs with a segment more than ``tol`` inside,
    the largest between-waypoint amount over the tested segments or -inf); k is the file's
    obstacle index.
    """
    parts = [(_cylinders(s, P, R), s.cylinder_ids), (_boxes(s, P, R), s.box_ids),
             (_movers(s, P, R), s.mover_ids)]
    parts = [(p, ids) for p, ids in parts if len(ids)]
    if not parts:
        z = np.zeros(0, int)
        return _EMPTY_WAY, (z, z, np.zeros(0)), -np.inf
    way = [np.concatenate(x) for x in zip(*((wh, wi, ids[wk], amt) for ((wh, wi, wk, amt), _), ids in parts))]
    ci = np.concatenate([seg[0] for (_, seg), _ in parts])
    ck = np.concatenate([ids[seg[1]] for (_, seg), ids in parts])
    pen = np.concatenate([seg[2] for (_, seg), _ in parts])
    worst = float(np.nan_to_num(pen, nan=np.finfo(float).max).max()) if pen.size else -np.inf
    return tuple(way), worst_per_pair(ci, ck, pen, s.n_all_obstacles, tol), worst


def _waypoints_of(h, i, k, n: int, m: int):
    """(wh, wi, wk): waypoints h and h+1 of every near segment (h, i, k), each triple once."""
    key = np.unique((np.concatenate([h, h + 1]) * n + np.concatenate([i, i])) * m + np.concatenate([k, k]))
    wh, rest = np.divmod(key, n * m)
    wi, wk = np.divmod(rest, m)
    return wh, wi, wk


def _cylinders(s, P, R):
    """((h, i, k, amount) at waypoints, (i, k, pen) per near segment) for the static cylinders."""
    c, rho = s.obstacle_centers, s.obstacle_radii
    h, i, k = near_obstacle_pairs(P, R, c, rho, 0.0)
    wh, wi, wk = _waypoints_of(h, i, k, s.n_agents, s.n_obstacles)
    with np.errstate(over="ignore", invalid="ignore"):
        way = (R[wi, wh] + rho[wk]) - np.linalg.norm(P[wi, wh] - c[wk], axis=-1)
        dist, _ = closest_approach(P[i, h] - c[k], P[i, h + 1] - c[k])
    pen = (np.minimum(R[:, :-1], R[:, 1:])[i, h] + rho[k]) - dist
    return (wh, wi, wk, way), (i, k, pen)


def _boxes(s, P, R):
    """As ``_cylinders`` for the boxes (signed distance to the solid rectangle)."""
    c, half, rot = box_frame(s.boxes)
    h, i, b = near_obstacle_pairs(P, R, c, np.linalg.norm(half, axis=1), 0.0)
    wh, wi, wb = _waypoints_of(h, i, b, s.n_agents, s.n_boxes)
    with np.errstate(over="ignore", invalid="ignore"):
        q = np.einsum("kc,kcd->kd", P[wi, wh] - c[wb], rot[wb])
        way = R[wi, wh] - rect_signed_distance(q, half[wb])
        sd = segment_box_min_sd(P[i, h], P[i, h + 1], s.boxes, b)
    pen = np.minimum(R[:, :-1], R[:, 1:])[i, h] - sd
    return (wh, wi, wb, way), (i, b, pen)


def mover_pieces(H: int, dt: float, path: np.ndarray):
    """The pieces of motion against one mover: (seg (T,), frac (T,), times (T,)) of the
    waypoint times and the path times strictly between them, in time order; a position at
    entry q is (1 - frac) P[seg] + frac P[seg + 1] (the last waypoint: seg H-2, frac 1), and
    the piece from entry q to q+1 lies in segment seg[q]."""
    wt = np.arange(H) * dt
    bt = path[:, 0]
    seg_b = np.searchsorted(wt, bt, side="right") - 1
    inner = (seg_b >= 0) & (seg_b <= H - 2)
    bt, seg_b = bt[inner], seg_b[inner]
    keep = bt > wt[seg_b]  # a path time at a waypoint splits nothing
    bt, seg_b = bt[keep], seg_b[keep]
    frac_b = np.clip((bt - wt[seg_b]) / dt, 0.0, 1.0)
    seg_w = np.minimum(np.arange(H), H - 2)
    frac_w = np.where(np.arange(H) == H - 1, 1.0, 0.0)
    t = np.concatenate([wt, bt])
    order = np.argsort(t, kind="stable")
    return np.concatenate([seg_w, seg_b])[order], np.concatenate([frac_w, frac_b])[order], t[order]


def _mover_motion(P, dt, path):
    """Relative positions (..., N, T, 2) of agents P (..., N, H, 2) to one mover at its
    pieces' ends, and (seg (T,), is_waypoint (T,)) of ``mover_pieces``."""
    H = P.shape[-2]
    seg, frac, t = mover_pieces(H, dt, path)
    f = frac[:, None]
    pos = (1.0 - f) * P[..., seg, :] + f * P[..., seg + 1, :]
    rel = pos - mover_positions([path], t)[:, 0]
    is_way = (frac == 0.0) | ((frac == 1.0) & (seg == H - 2))
    return rel, seg, is_way


def _movers(s, P, R):
    """As ``_cylinders`` for the moving cylinders, every agent and piece (amounts <= 0 at
    waypoints are left out: they never count)."""
    n, H = s.n_agents, s.horizon
    Rs = np.minimum(R[:, :-1], R[:, 1:])
    ways, conts = [], []
    for m, (rho, path) in enumerate(zip(s.mover_radii, s.mover_paths)):
        rel, seg, is_way = _mover_motion(P, s.dt, path)
        with np.errstate(over="ignore", invalid="ignore"):
            amt = (R + rho) - np.linalg.norm(rel[:, is_way], axis=-1)  # (N, H)
            dist, _ = closest_approach(rel[:, :-1], rel[:, 1:])       # (N, T-1)
        wi, wh = np.nonzero(~(amt <= 0.0))
        ways.append((wh, wi, np.full(len(wi), m), amt[wi, wh]))
        pen = Rs[:, seg[:-1]] + rho - dist
        ii = np.repeat(np.arange(n), pen.shape[1])
        conts.append((ii, np.full(len(ii), m), pen.reshape(-1)))
    way = tuple(np.concatenate(x) for x in zip(*ways))
    return way, tuple(np.concatenate(x) for x in zip(*conts))


# ------------------------------------------------- the dense definition (every pair, batched)


def _by_file_index(s, cols: list) -> np.ndarray:
    """Concatenate per-kind columns (cylinders, boxes, movers) and order them by file index."""
    out = np.concatenate(cols, axis=-1)
    return out[..., np.argsort(s.obstacle_ids)] if out.shape[-1] else out


def dense_obstacle_amounts(s, P: np.ndarray, R: np.ndarray) -> np.ndarray:
    """(..., N, H, M_all) agent-obstacle amounts at every waypoint of plans P (..., N, H, 2),
    radii R (N, H); the last axis is the file's obstacle index."""
    rr = R[:, :, None]
    cols = [(rr + s.obstacle_radii) - np.linalg.norm(P[..., :, :, None, :] - s.obstacle_centers, axis=-1)]
    if s.n_boxes:
        cols.append(rr - box_signed_distance(P, s.boxes))
    for rho, path in zip(s.mover_radii, s.mover_paths):
        c = mover_positions([path], np.arange(s.horizon) * s.dt)[:, 0]  # (H, 2)
        cols.append(((R + rho) - np.linalg.norm(P - c, axis=-1))[..., None])
    return _by_file_index(s, cols)


def dense_obstacle_penetrations(s, P: np.ndarray, Rs: np.ndarray) -> np.ndarray:
    """(..., N, M_all) the worst agent-obstacle amount over every segment of plans P
    (..., N, H, 2) with segment radii Rs (N, H-1), waypoints included; file-index order."""
    cols = []
    relo = P[..., :, :, None, :] - s.obstacle_centers
    do, _ = closest_approach(relo[..., :-1, :, :], relo[..., 1:, :, :])
    cols.append(((Rs[:, :, None] + s.obstacle_radii) - do).max(axis=-2, initial=-np.inf))
    if s.n_boxes:
        c, half, rot = box_frame(s.boxes)
        q = np.einsum("...bk,bkl->...bl", P[..., :, :, None, :] - c, rot)  # (..., N, H, B, 2)
        sd = segment_rect_min_sd(q[..., :-1, :, :], q[..., 1:, :, :], half)
        cols.append((Rs[:, :, None] - sd).max(axis=-2, initial=-np.inf))
    for rho, path in zip(s.mover_radii, s.mover_paths):
        rel, seg, _ = _mover_motion(P, s.dt, path)
        dist, _ = closest_approach(rel[..., :-1, :], rel[..., 1:, :])
        cols.append((Rs[:, seg[:-1]] + rho - dist).max(axis=-1, initial=-np.inf)[..., None])
    return _by_file_index(s, cols)
