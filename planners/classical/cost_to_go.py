"""The cost to go in time on a roadmap group around the fixed agents, with no acceleration
limit: the guide of a hard search on moves (``move_search.search_moves``), a lower bound on what
that search pays from any of its states."""
from __future__ import annotations

import numpy as np

from .move_space import MoveAgent, MoveSpace


def cost_to_go(space: MoveSpace, a: MoveAgent, edges: np.ndarray, table: np.ndarray, thr: np.ndarray,
               hold: np.ndarray, H: int, region: np.ndarray | None = None,
               outside: np.ndarray | None = None) -> np.ndarray:
    """(H, V) [m] the least cost from each vertex at each waypoint to the goal held to the end,
    over the agent's ``edges`` (E,) and waits that the reservation ``table`` lets through at
    each step (at the smallest of the thresholds ``thr`` (3,) where the agent's own start or goal
    allows it), with no acceleration limit: a lower bound on what the search on moves pays from
    any of its states there (inf: none).
    ``region`` (V,) bool: worked out on these vertices only, ``outside`` (V,) [m] (a lower bound
    on the cost to go, e.g. the roadmap distance) standing for it elsewhere (None: everywhere)."""
    g, V = space.group, space.V
    s, q = a.start, a.goal
    lo = thr.min()
    thr_w = np.full(V, thr[0], np.float32)
    thr_w[[s, q]] = lo
    thr_e = np.full(len(g.indices), thr[0], np.float32)
    for v in (s, q):  # the edges out of and into its endpoints
        own = np.arange(g.indptr[v], g.indptr[v + 1])
        thr_e[own] = lo
        thr_e[space.rev[own]] = lo
    use = edges
    C = np.full((H, V), np.inf)
    if region is None:
        inside = np.arange(V)
    else:
        inside = np.flatnonzero(region)
        use = use & region[g.rows]
        C[:, ~region] = outside[~region]
    idx = np.flatnonzero(use)  # the entries worked on, by row
    rows, first = np.unique(g.rows[idx], return_index=True)
    slot, length, to, thr_c = V + idx, g.lengths[idx], g.indices[idx], thr_e[idx]
    thr_in = thr_w[inside]
    if hold[H - 1]:
        C[H - 1, q] = 0.0
    best = np.full(V, np.inf)
    for t in range(H - 2, -1, -1):
        row = table[t]
        nxt = C[t + 1]
        cand = nxt[to]
        cand += length
        cand[np.flatnonzero(row[slot] < thr_c)] = np.inf  # the moves the table blocks (few)
        if len(rows):
            best[rows] = np.minimum.reduceat(cand, first)
        C[t, inside] = np.minimum(best[inside], np.where(row[inside] >= thr_in, a.wait_cost + nxt[inside], np.inf))
        if hold[t]:
            C[t, q] = 0.0
    return C
