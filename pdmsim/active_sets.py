"""Active sets: the segments where two agents, or an agent and a circle, come near.

Plans P are (N, H, 2) [m]; between waypoints each agent moves in a straight line, so the
closest approach over a segment is a point-to-segment distance (``geometry.closest_approach``).
Small problems are tested all pairs at once, large ones through a KD-tree (the same sets).
"""
from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from .geometry import closest_approach

DENSE_PAIRS = 20_000  # segment pairs tested all at once (active sets, free-path tests); a KD-tree above


def pair_indices(n: int) -> tuple[np.ndarray, np.ndarray]:
    """(P,), (P,) agent indices i < j of all N(N-1)/2 pairs, in ``np.triu_indices`` order."""
    return np.triu_indices(n, 1)


def near_agent_pairs(P: np.ndarray, radii: np.ndarray, margin: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Segments where two agents come within ``margin`` of touching.

    P (N, H, 2); radii (N,) or (N, H) per waypoint. Returns (h, i, j), each (K,), i < j: over
    segment h -> h+1 the closest approach of agents i and j is below r_i + r_j + margin, each
    radius the larger of its values at waypoints h and h+1 (``reach_radii``). Cost follows
    the number of near pairs (one KD-tree over segment midpoints), not N^2.
    """
    P = np.asarray(P, dtype=float)
    n, H, _ = P.shape
    if n < 2 or H < 2:
        return (np.zeros(0, int),) * 3
    rs = reach_radii(radii, H)  # (N, H-1)
    if n * (n - 1) // 2 * (H - 1) <= DENSE_PAIRS:  # few pairs: all at once beats a tree
        ii, jj = pair_indices(n)
        # every (segment, pair), by h, then (i, j) in triu order: as the tree branch sorts
        h = np.repeat(np.arange(H - 1), len(ii))
        i, j = np.tile(ii, H - 1), np.tile(jj, H - 1)
        keep = pairs_within(P, rs, h, i, j, margin)
        return h[keep], i[keep], j[keep]
    mid = 0.5 * (P[:, 1:] + P[:, :-1])  # (N, H-1, 2)
    half = 0.5 * np.linalg.norm(P[:, 1:] - P[:, :-1], axis=-1)
    reach = 2 * rs.max() + margin + 2 * half.max()
    # Segments of different h are kept apart by a third coordinate larger than the reach.
    pts = np.concatenate([mid.transpose(1, 0, 2).reshape(-1, 2),
                          np.repeat(np.arange(H - 1) * 4.0 * (reach + 1.0), n)[:, None]], axis=1)
    cand = cKDTree(pts).query_pairs(reach, output_type="ndarray")
    if len(cand) == 0:
        return (np.zeros(0, int),) * 3
    h, a = np.divmod(cand[:, 0], n)
    b = cand[:, 1] % n
    i, j = np.minimum(a, b), np.maximum(a, b)
    keep = pairs_within(P, rs, h, i, j, margin)
    order = np.lexsort((j[keep], i[keep], h[keep]))
    return h[keep][order], i[keep][order], j[keep][order]


def near_obstacle_pairs(P: np.ndarray, radii: np.ndarray, centers: np.ndarray, orad: np.ndarray,
                        margin: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Segments where an agent comes within ``margin`` of an obstacle.

    Returns (h, i, k), each (K,): over segment h -> h+1 agent i's closest approach to
    obstacle k is below r_i + rho_k + margin; radii (N,) or (N, H) as ``near_agent_pairs``.
    """
    P = np.asarray(P, dtype=float)
    n, H, _ = P.shape
    if len(orad) == 0 or H < 2:
        return (np.zeros(0, int),) * 3
    rs = reach_radii(radii, H)  # (N, H-1)
    if n * (H - 1) * len(orad) <= DENSE_PAIRS:
        dist, _ = closest_approach(P[:, :-1, None] - centers, P[:, 1:, None] - centers)  # (N, H-1, M)
        i, h, k = np.nonzero(dist < rs[:, :, None] + orad + margin)
        return h, i, k
    mid = 0.5 * (P[:, 1:] + P[:, :-1]).reshape(-1, 2)
    half = 0.5 * np.linalg.norm(P[:, 1:] - P[:, :-1], axis=-1).reshape(-1)
    rad = rs.reshape(-1) + orad.max() + margin + half
    # every (segment, obstacle) pair within the largest reach, as arrays (no Python loop
    # over segments), then each segment's own reach
    near = cKDTree(mid).sparse_distance_matrix(cKDTree(centers), float(rad.max()), output_type="ndarray")
    seg, k = near["i"].astype(int), near["j"].astype(int)
    inside = near["v"] <= rad[seg]
    seg, k = seg[inside], k[inside]
    if len(seg) == 0:
        return (np.zeros(0, int),) * 3
    order = np.lexsort((k, seg))  # by segment, then obstacle
    seg, k = seg[order], k[order]
    i, h = np.divmod(seg, H - 1)
    dist, _ = closest_approach(P[i, h] - centers[k], P[i, h + 1] - centers[k])
    keep = dist < rs[i, h] + orad[k] + margin
    return h[keep], i[keep], k[keep]


def pairs_within(P: np.ndarray, rs: np.ndarray, h: np.ndarray, i: np.ndarray, j: np.ndarray,
                 margin: float) -> np.ndarray:
    """(K,) bool: which candidate segments h -> h+1 of agent pairs (i, j), each (K,), of plans
    P (N, H, 2) bring the two agents within ``margin`` of touching: closest approach below
    rs[i, h] + rs[j, h] + margin, rs (N, H-1) the segments' ``reach_radii``. The one exact
    test behind ``near_agent_pairs`` (and every kept set that must equal it)."""
    dist, _ = closest_approach(P[i, h] - P[j, h], P[i, h + 1] - P[j, h + 1])
    return dist < rs[i, h] + rs[j, h] + margin


def reach_radii(radii: np.ndarray, H: int) -> np.ndarray:
    """(N, H-1): each segment's radius for the active-set queries, from radii (N,) or (N, H):
    the larger of its two waypoints' (a superset of both the waypoint and the between-waypoint
    tests, which use each waypoint's own and the smaller radius)."""
    radii = np.asarray(radii, dtype=float)
    if radii.ndim == 1:
        return np.broadcast_to(radii[:, None], (len(radii), H - 1))
    return np.maximum(radii[:, :-1], radii[:, 1:])
