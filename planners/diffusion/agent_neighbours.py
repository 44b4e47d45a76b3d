"""Near agents from a KD-tree: the network's nearest-agent input features, and the pairs that
guidance's penalty needs at fleet size (``near_pairs``, ``near_obstacles``).

``score_net.geometry_features`` reports, for every agent i at every waypoint, the K other
agents of smallest *clearance* ``|x_i - x_j| - r_i - r_j``. All pairs at every waypoint cost
B x H x N x N; for a large fleet ``candidates`` finds each agent's ``k`` nearest agents by
centre distance instead (one KD-tree over every waypoint of the batch, the waypoints kept
apart by a third coordinate) and proves that they hold the K of smallest clearance: an agent
outside them is at least as far as the k-th candidate, D, so its clearance is at least
``D - r_i - r_max``; when the K-th smallest clearance among the candidates lies below that
bound for every agent, the features from the candidates are those from all pairs. Where the
proof fails (fewer candidates than needed, equal distances) the caller computes all pairs.

Shapes: positions x (B, H, N, 2) time-major, radii (B, N), mask (B, N) bool (padded agents
False: they are nobody's neighbour).
"""
from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

EXTRA = 8  # candidates beyond the K asked for (and the agent itself): room for the proof
SLACK = 1e-5  # unit lengths: the proof's margin for the network's float32 rounding


def candidates(x: np.ndarray, radii: np.ndarray, mask: np.ndarray, k: int) -> np.ndarray | None:
    """(B, H, N, k + 1 + EXTRA) int: agent indices of each agent's nearest valid agents at
    each waypoint, the agent itself and missing ones as -1; None where the candidates cannot
    be shown to hold the k of smallest clearance (then all pairs are needed)."""
    b, h, n, _ = x.shape
    kq = k + 1 + EXTRA
    valid = np.broadcast_to(mask[:, None, :], (b, h, n))
    if int(mask.sum(axis=1).min()) <= kq:  # every valid agent is a candidate anyway
        return None
    x = np.nan_to_num(x)  # a padded agent's position may be anything; its features are not read
    span = float(np.ptp(x.reshape(-1, 2), axis=0).max()) + 1.0
    slab = np.arange(b * h, dtype=float).reshape(b, h, 1) * 4.0 * span  # (B, H, 1)
    pts = np.concatenate([x, np.broadcast_to(slab[..., None], (b, h, n, 1))], axis=-1)  # (B, H, N, 3)
    sel = np.flatnonzero(valid.reshape(-1))
    dist, pos = cKDTree(pts.reshape(-1, 3)[sel]).query(pts.reshape(-1, 3), k=kq)
    dist, flat = dist.reshape(b, h, n, kq), sel[pos].reshape(b, h, n, kq)
    agent = flat % n  # the same (b, h) slab: at most kq < the slab's valid agents, all within span
    own = agent == np.arange(n)[None, None, :, None]
    rj = radii[np.arange(b)[:, None, None, None], agent]
    clear = np.where(own, np.inf, dist - radii[:, None, :, None] - rj)
    kth = np.sort(clear, axis=-1)[..., k - 1]
    r_max = np.where(mask, radii, -np.inf).max(axis=1)  # (B,)
    bound = dist[..., -1] - radii[:, None, :] - r_max[:, None, None]
    if not np.all(kth < bound - SLACK):
        return None
    return np.where(own, -1, agent)


def near_pairs(x: np.ndarray, within: float) -> np.ndarray:
    """(P, 2) int: the agent pairs (i < j, sorted, unique) of plans x (B, N, H, 2) whose centres
    come closer than ``within`` at some waypoint of some sample (one KD-tree over every
    waypoint, the waypoints kept apart by a third coordinate, as ``candidates``)."""
    b, n, h, _ = x.shape
    xt = np.nan_to_num(np.ascontiguousarray(np.swapaxes(x, 1, 2)))  # (B, H, N, 2)
    gap = 4.0 * (float(np.ptp(xt.reshape(-1, 2), axis=0).max()) + within + 1.0)
    slab = np.broadcast_to((np.arange(b * h, dtype=float) * gap).reshape(b, h, 1, 1), (b, h, n, 1))
    pts = np.concatenate([xt, slab], axis=-1).reshape(-1, 3)
    ij = cKDTree(pts).query_pairs(within, output_type="ndarray") % n  # same slab: two agents
    ij = np.sort(ij, axis=1)
    return np.unique(ij, axis=0) if len(ij) else np.zeros((0, 2), int)


def near_obstacles(x: np.ndarray, centers: np.ndarray, within: float) -> np.ndarray:
    """(P, 2) int: the (agent, obstacle) pairs (sorted, unique) of plans x (B, N, H, 2) where
    the agent's centre comes closer than ``within`` to the obstacle's centre (M, 2) at some
    waypoint of some sample."""
    b, n, h, _ = x.shape
    if not len(centers):
        return np.zeros((0, 2), int)
    near = cKDTree(np.nan_to_num(x).reshape(-1, 2)).sparse_distance_matrix(
        cKDTree(np.asarray(centers, float)), within, output_type="ndarray")
    ak = np.stack([(near["i"] // h) % n, near["j"]], axis=1).astype(int)
    return np.unique(ak, axis=0) if len(ak) else np.zeros((0, 2), int)
