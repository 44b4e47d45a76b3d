"""Is one agent, alone in the scenario, able to reach its goal within its speed budget?

The check ignores the other agents: it asks whether a free path exists from start to goal
for the agent's disc among the static obstacles (cylinders and boxes; moving cylinders are
left out) and inside the workspace, and whether that path is no longer than the speed budget
``(H-1) * vmax * dt`` [m]. Boxes are ``(B, 5)`` rows ``[cx, cy, w, h, angle]``
(``pdmsim.geometry``); every function that takes ``boxes`` treats None as no boxes.

Method: an occupancy grid of the configuration space (obstacles inflated by the agent
radius, the workspace shrunk by it), cell size at most ``r/3`` so that a corridor a few
radii wide still spans several cells; Dijkstra (scipy.sparse.csgraph) on the 8-connected
grid without corner cutting; then greedy string pulling with exact segment-versus-disc
tests, so the length reported is close to the true any-angle shortest length (an 8-connected
path alone overestimates it by up to 8 %).

Accuracy: occupancy is sampled at cell centres, so a gap that is within about one cell of
the agent's diameter may be judged wrongly (either way). Every segment of a returned path
except, rarely, a grid edge kept when string pulling cannot skip it is checked exactly.
If the straight line from start to goal is free it is returned at once (exact and fast).
"""
from __future__ import annotations

import math
import time

import numpy as np
from scipy.spatial import cKDTree
from scipy.ndimage import distance_transform_edt
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from .constraints import DENSE_PAIRS, closest_approach
from .geometry import box_frame, box_signed_distance, rect_signed_distance, segment_rect_min_sd, to_box
from .scenario import TOL, Scenario

SEGMENT_CHUNK = 50_000  # segments per KD-tree query in segments_free (bounds memory and time between deadline checks)
CELL_FRACTION = 1.0 / 3.0  # cell size as a fraction of the agent radius
_CONNECT = 2  # start/goal connect to free cells within this many cells (a 5x5 block)


def segments_free(p: np.ndarray, q: np.ndarray, radius: float, workspace: np.ndarray,
                  centers: np.ndarray, orad: np.ndarray, deadline: float | None = None,
                  boxes: np.ndarray | None = None) -> np.ndarray:
    """(K,) bool: the disc of ``radius`` sweeping straight from p[k] to q[k] stays free.

    p, q (K, 2) [m] (p = q tests points); workspace (2, 2); centers (M, 2), orad (M,)
    obstacle discs; boxes (B, 5) solid rotated rectangles, tested exactly (the least signed
    distance over the segment, ``pdmsim.geometry.segment_rect_min_sd``). The workspace shrunk
    by the radius is convex, so checking both ends covers the segment. Obstacles are tested
    only against segments near them (a KD-tree over the midpoints; for a box, segments within
    its circumradius), so many short segments cost little. ``deadline``
    (``time.perf_counter()`` seconds): raise ``TimeoutError`` once it has passed (checked
    between chunks of pairs).
    """
    p = np.atleast_2d(np.asarray(p, float))
    q = np.atleast_2d(np.asarray(q, float))
    lo, hi = workspace[0] + radius - TOL, workspace[1] - radius + TOL
    ok = np.all((p >= lo) & (p <= hi) & (q >= lo) & (q <= hi), axis=1)
    if len(orad) and len(p) * len(orad) <= DENSE_PAIRS:  # every pair at once: no tree, no loop
        d, _ = closest_approach(p[:, None] - centers[None], q[:, None] - centers[None])
        ok &= np.all(d >= radius + orad[None] - TOL, axis=1)
    elif len(orad) and len(p):
        mid = 0.5 * (p + q)
        reach = radius + 0.5 * float(np.linalg.norm(q - p, axis=1).max()) + TOL
        obstacles = cKDTree(centers)
        for first in range(0, len(p), SEGMENT_CHUNK):  # chunks of segments, the deadline between them
            if deadline is not None and time.perf_counter() > deadline:
                raise TimeoutError("time limit while testing segments against obstacles")
            chunk = slice(first, first + SEGMENT_CHUNK)
            near = cKDTree(mid[chunk]).sparse_distance_matrix(
                obstacles, reach + float(orad.max()), output_type="ndarray")
            near = near[near["v"] <= reach + orad[near["j"]]]
            i, k = first + near["i"].astype(np.int64), near["j"].astype(np.int64)
            d, _ = closest_approach(p[i] - centers[k], q[i] - centers[k])
            ok[i[d < radius + orad[k] - TOL]] = False
    if boxes is not None and len(boxes) and len(p):
        ok &= _clear_of_boxes(p, q, radius, boxes)
    return ok


def _clear_of_boxes(p: np.ndarray, q: np.ndarray, radius: float, boxes: np.ndarray) -> np.ndarray:
    """(K,) bool: segments p -> q (K, 2) keep ``radius`` [m] from every box (B, 5).

    The exact test (``segment_rect_min_sd``) runs only on the (segment, box) pairs that a
    cheap bound cannot clear: the signed distance is 1-Lipschitz, so over a segment it is at
    least its value at the midpoint minus half the length. Few pairs are tested at once,
    many box by box."""
    c, half, rot = box_frame(boxes)
    ok = np.ones(len(p), bool)
    mid = 0.5 * (p + q)
    half_len = 0.5 * np.linalg.norm(q - p, axis=1)
    if len(p) * len(c) <= DENSE_PAIRS:
        i, k = np.nonzero(box_signed_distance(mid, boxes) - half_len[:, None] <= radius)
        if len(i):
            sd = segment_rect_min_sd(to_box(p[i], c[k], rot[k]), to_box(q[i], c[k], rot[k]), half[k])
            ok[i[sd < radius - TOL]] = False
        return ok
    for k in range(len(c)):
        near = np.flatnonzero(rect_signed_distance(to_box(mid, c[k], rot[k]), half[k]) - half_len <= radius)
        if len(near):
            sd = segment_rect_min_sd(to_box(p[near], c[k], rot[k]), to_box(q[near], c[k], rot[k]), half[k])
            ok[near[sd < radius - TOL]] = False
    return ok


def polyline_length(path: np.ndarray) -> float:
    """Length [m] of a (K, 2) polyline."""
    return float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum())


def occupancy(workspace: np.ndarray, centers: np.ndarray, orad: np.ndarray, radius: float,
              cell: float, boxes: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Configuration-space grid for a disc of ``radius`` among cylinders and boxes (B, 5).

    Returns (xs (nx,), ys (ny,), free (nx, ny) bool): cell-centre coordinates [m] and
    whether the disc centred there is inside the workspace and clear of every obstacle.
    Cells are at most ``cell`` [m] wide.
    """
    lo, hi = workspace
    nx, ny = (int(math.ceil((hi[k] - lo[k]) / cell)) for k in (0, 1))
    xs = lo[0] + (np.arange(nx) + 0.5) * (hi[0] - lo[0]) / nx
    ys = lo[1] + (np.arange(ny) + 0.5) * (hi[1] - lo[1]) / ny
    free = (((xs >= lo[0] + radius) & (xs <= hi[0] - radius))[:, None]
            & ((ys >= lo[1] + radius) & (ys <= hi[1] - radius))[None, :])
    # One small block per obstacle (its bounding box), not an (nx, ny, M) array.
    for (cx, cy), rho in zip(centers, orad):
        R = radius + rho
        i0, i1 = np.searchsorted(xs, [cx - R, cx + R])
        j0, j1 = np.searchsorted(ys, [cy - R, cy + R])
        if i0 < i1 and j0 < j1:
            d2 = (xs[i0:i1, None] - cx) ** 2 + (ys[None, j0:j1] - cy) ** 2
            free[i0:i1, j0:j1] &= d2 >= R * R
    if boxes is not None and len(boxes):
        c, half, _ = box_frame(boxes)
        for k, R in enumerate(radius + np.linalg.norm(half, axis=1)):  # each box's bounding block
            i0, i1 = np.searchsorted(xs, [c[k, 0] - R, c[k, 0] + R])
            j0, j1 = np.searchsorted(ys, [c[k, 1] - R, c[k, 1] + R])
            if i0 < i1 and j0 < j1:
                pts = np.stack(np.broadcast_arrays(xs[i0:i1, None], ys[None, j0:j1]), axis=-1)
                free[i0:i1, j0:j1] &= box_signed_distance(pts, boxes[k:k + 1])[..., 0] >= radius
    return xs, ys, free


class FreeSpace:
    """The 8-connected grid graph of one disc's configuration space, built once and searched
    for many start/goal pairs (every agent of one radius, say).

    ``cell`` [m]: grid cell size, default ``radius / 3``; ``boxes`` (B, 5) or None. The grid,
    its edges and their CSR order are computed on the first search that needs them; each
    search then only fills in its own edge costs and its start and goal nodes.
    """

    def __init__(self, workspace: np.ndarray, centers: np.ndarray, orad: np.ndarray, radius: float,
                 cell: float | None = None, boxes: np.ndarray | None = None):
        self.workspace = np.asarray(workspace, float)
        self.centers = np.asarray(centers, float).reshape(-1, 2)
        self.orad = np.asarray(orad, float).reshape(-1)
        self.boxes = np.zeros((0, 5)) if boxes is None else np.asarray(boxes, float).reshape(-1, 5)
        self.radius = float(radius)
        self.cell = cell or self.radius * CELL_FRACTION
        self._graph = None

    def path(self, start: np.ndarray, goal: np.ndarray, limit: float | None = None,
             near: np.ndarray | None = None, near_weight: float = 0.5) -> np.ndarray | None:
        """Shortest free path (K, 2) [m] from ``start`` to ``goal``, or None.

        ``limit`` [m]: give up on grid paths longer than this (faster; None = no limit).
        The path starts at ``start`` and ends at ``goal`` exactly. ``near`` (P, 2) [m]: a
        polyline to keep close to; each grid step then costs ``length * (1 + near_weight *
        d / radius)`` with d its distance from the polyline, so the path passes obstacles
        on the polyline's side.
        """
        ws, oc, orad, radius, bx = self.workspace, self.centers, self.orad, self.radius, self.boxes
        start, goal = np.asarray(start, float), np.asarray(goal, float)
        ends_ok = segments_free(np.stack([start, goal]), np.stack([start, goal]), radius, ws, oc, orad, boxes=bx)
        if not ends_ok.all():
            return None
        if segments_free(start, goal, radius, ws, oc, orad, boxes=bx)[0]:
            return np.stack([start, goal])
        g = self._grid()
        cost = None
        if near is not None:
            d = _distance_to(_densify(np.asarray(near, float).reshape(-1, 2), 0.5 * self.cell), g.xs, g.ys)
            cost = 1.0 + near_weight * d[g.free] / radius
        nodes = g.search(start, goal, limit, cost, self)
        if nodes is None:
            return None
        return _string_pull(nodes, radius, ws, oc, orad, bx)

    def grid_lengths(self, start: np.ndarray, goals: np.ndarray) -> np.ndarray:
        """(G,) grid path lengths [m] from the cell holding ``start`` (2,) to the cells holding
        ``goals`` (G, 2): one Dijkstra over the free cells, 8-connected, no corner cutting;
        inf where a cell is blocked or cut off. No string pulling: an upper bound on the
        shortest path between the cell centres."""
        g = self._grid()
        if g.csr is None:
            g.csr = csr_matrix((g.len, g.dst, np.concatenate([[0], g.row_end])), shape=(g.n, g.n))
        s, ends = g.node(start), np.array([g.node(q) for q in np.asarray(goals, float).reshape(-1, 2)])
        out = np.full(len(ends), np.inf)
        if s < 0:
            return out
        dist = dijkstra(g.csr, directed=True, indices=s)
        out[ends >= 0] = dist[ends[ends >= 0]]
        return out

    def _grid(self) -> "_Grid":
        if self._graph is None:
            self._graph = _Grid(*occupancy(self.workspace, self.centers, self.orad, self.radius, self.cell,
                                           self.boxes))
        return self._graph


def free_path(workspace: np.ndarray, centers: np.ndarray, orad: np.ndarray, radius: float,
              start: np.ndarray, goal: np.ndarray, limit: float | None = None,
              cell: float | None = None, near: np.ndarray | None = None,
              near_weight: float = 0.5, boxes: np.ndarray | None = None) -> np.ndarray | None:
    """Shortest free path (K, 2) [m] from ``start`` to ``goal`` for one disc, or None
    (``FreeSpace.path`` on a grid used once)."""
    return FreeSpace(workspace, centers, orad, radius, cell, boxes).path(start, goal, limit, near, near_weight)


def single_agent_path(scn: Scenario, i: int, limit: float | None = None) -> np.ndarray | None:
    """Shortest free path (K, 2) [m] of agent ``i`` alone among the obstacles, or None.

    The path ignores the speed budget unless ``limit`` [m] is given (then grid paths longer
    than ``limit`` are not searched and None is returned).
    """
    return free_path(scn.workspace, scn.obstacle_centers, scn.obstacle_radii, float(scn.radii[i]),
                     scn.starts[i], scn.goals[i], limit=limit, boxes=scn.boxes)


def single_agent_solvable(scn: Scenario, i: int) -> bool:
    """Agent ``i`` alone has a free path no longer than ``(H-1) * vmax_i * dt``."""
    budget = float((scn.horizon - 1) * scn.vmax[i] * scn.dt)
    # The grid path may be ~8 % longer than the pulled one; search a little past the budget.
    path = single_agent_path(scn, i, limit=1.15 * budget + 4 * scn.radii[i])
    return path is not None and polyline_length(path) <= budget + TOL


# ------------------------------------------------------------------ internals


def _distance_to(pts: np.ndarray, xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
    """(nx, ny) distance [m] from each cell centre to the nearest cell holding one of ``pts``
    (K, 2) [m]: a Euclidean distance transform, exact to within a cell."""
    hx = xs[1] - xs[0] if len(xs) > 1 else 1.0
    hy = ys[1] - ys[0] if len(ys) > 1 else 1.0
    ix = np.clip(np.rint((pts[:, 0] - xs[0]) / hx).astype(int), 0, len(xs) - 1)
    iy = np.clip(np.rint((pts[:, 1] - ys[0]) / hy).astype(int), 0, len(ys) - 1)
    empty = np.ones((len(xs), len(ys)), bool)
    empty[ix, iy] = False
    return distance_transform_edt(empty, sampling=(hx, hy))


def _densify(path: np.ndarray, step: float) -> np.ndarray:
    """The polyline's vertices plus points every ``step`` [m] along its segments."""
    seg = np.diff(path, axis=0)
    k = np.maximum(np.ceil(np.linalg.norm(seg, axis=1) / step).astype(int), 1)
    which = np.repeat(np.arange(len(seg)), k)
    frac = (np.arange(len(which)) - np.repeat(np.cumsum(k) - k, k) + 1) / k[which]
    return np.concatenate([path[:1], path[which] + seg[which] * frac[:, None]])


class _Grid:
    """Free cells of an occupancy grid and their edges, in the CSR order of a graph whose last
    two nodes are a search's start and goal (``search``)."""

    def __init__(self, xs: np.ndarray, ys: np.ndarray, free: np.ndarray):
        self.xs, self.ys, self.free = xs, ys, free
        nx, ny = free.shape
        self.ids = np.full((nx, ny), -1, dtype=np.int64)
        self.n = int(free.sum())
        self.ids[free] = np.arange(self.n)
        hx, hy = xs[1] - xs[0] if nx > 1 else 1.0, ys[1] - ys[0] if ny > 1 else 1.0
        rows, cols, lens = [], [], []
        for dx, dy in ((1, 0), (0, 1), (1, 1), (1, -1)):
            a = _shift(free, 0, 0, dx, dy) & _shift(free, dx, dy, dx, dy)
            if dx and dy:  # no corner cutting: both orthogonal neighbours must be free too
                a &= _shift(free, dx, 0, dx, dy) & _shift(free, 0, dy, dx, dy)
            src = _shift(self.ids, 0, 0, dx, dy)[a]
            dst = _shift(self.ids, dx, dy, dx, dy)[a]
            rows += [src, dst]
            cols += [dst, src]
            lens += [np.full(2 * len(src), math.hypot(dx * hx, dy * hy))]
        rows, cols, lens = np.concatenate(rows), np.concatenate(cols), np.concatenate(lens)
        order = np.lexsort((cols, rows))  # CSR order: by row, then column
        self.src, self.dst, self.len = rows[order], cols[order], lens[order]
        self.row_end = np.searchsorted(self.src, np.arange(self.n), side="right")
        self.fi, self.fj = np.nonzero(free)  # same order as ids
        self.csr = None  # the free cells' graph alone, built by FreeSpace.grid_lengths

    def node(self, p: np.ndarray) -> int:
        """The id of the free cell holding point ``p`` [m], or -1 (a blocked cell)."""
        i, j = (int(np.abs(c - v).argmin()) for c, v in ((self.xs, p[0]), (self.ys, p[1])))
        return int(self.ids[i, j])

    def search(self, start, goal, limit, cost, space: FreeSpace) -> np.ndarray | None:
        """Dijkstra from ``start`` to ``goal`` [m] over the free cells; (K, 2) or None.

        cost: (n,) per-cell factor on the length of the steps touching a cell (None: 1).
        """
        n = self.n
        S, G = n, n + 1
        w = self.len if cost is None else self.len * 0.5 * (cost[self.src] + cost[self.dst])
        ends = []  # (cells, lengths) of the start's and the goal's connections, by cell
        for p in (start, goal):
            cand, dist = _connections(self.xs, self.ys, self.free, self.ids, p, space.radius,
                                      space.workspace, space.centers, space.orad, space.boxes)
            if len(cand) == 0:
                return None
            k = np.argsort(cand, kind="stable")
            ends.append((cand[k], dist[k]))
        # The cells' edges to S and G go at the end of their rows (S and G are the largest
        # columns); the rows of S and G come last. Same graph, same order, as built from COO.
        cell = np.concatenate([ends[0][0], ends[1][0]])
        col = np.concatenate([np.full(len(ends[0][0]), S), np.full(len(ends[1][0]), G)])
        wt = np.concatenate([ends[0][1], ends[1][1]])
        o = np.lexsort((col, cell))
        cell, col, wt = cell[o], col[o], wt[o]
        at = self.row_end[cell]
        indices = np.concatenate([np.insert(self.dst, at, col), ends[0][0], ends[1][0]])
        data = np.concatenate([np.insert(w, at, wt), ends[0][1], ends[1][1]])
        counts = np.bincount(self.src, minlength=n) + np.bincount(cell, minlength=n)
        indptr = np.concatenate([[0], np.cumsum(np.concatenate([counts, [len(ends[0][0]), len(ends[1][0])]]))])
        graph = csr_matrix((data, indices, indptr), shape=(n + 2, n + 2))
        dist, pred = dijkstra(graph, directed=True, indices=S, return_predecessors=True,
                              limit=np.inf if limit is None else float(limit))
        if not np.isfinite(dist[G]):
            return None
        chain = []
        node = pred[G]
        while node != S:
            chain.append(node)
            node = pred[node]
        chain = np.array(chain[::-1], dtype=np.int64)
        pts = np.stack([self.xs[self.fi[chain]], self.ys[self.fj[chain]]], axis=1)
        return np.concatenate([start[None], pts, goal[None]])


def _shift(arr, ox, oy, dx, dy):
    """View of ``arr`` at offset (ox, oy) over the cells whose (dx, dy) neighbour exists."""
    nx, ny = arr.shape
    y0 = max(0, -dy)
    return arr[ox:nx - dx + ox, y0 + oy:ny - max(0, dy) + oy]


def _connections(xs, ys, free, ids, p, radius, workspace, centers, orad, boxes=None):
    """Free cells near point p reachable from it in a straight free line: (ids (K,), lengths (K,))."""
    nx, ny = free.shape
    ci = int(np.clip(np.searchsorted(xs, p[0]), 0, nx - 1))
    cj = int(np.clip(np.searchsorted(ys, p[1]), 0, ny - 1))
    i0, i1 = max(ci - _CONNECT - 1, 0), min(ci + _CONNECT + 1, nx)
    j0, j1 = max(cj - _CONNECT - 1, 0), min(cj + _CONNECT + 1, ny)
    bi, bj = np.nonzero(free[i0:i1, j0:j1])
    bi, bj = bi + i0, bj + j0
    q = np.stack([xs[bi], ys[bj]], axis=1)
    if len(q) == 0:
        return np.zeros(0, np.int64), np.zeros(0)
    ok = segments_free(np.broadcast_to(p, q.shape), q, radius, workspace, centers, orad, boxes=boxes)
    d = np.maximum(np.linalg.norm(q - p, axis=1), 1e-12)  # csgraph drops explicit zeros
    return ids[bi[ok], bj[ok]], d[ok]


def _string_pull(nodes, radius, workspace, centers, orad, boxes=None):
    """Greedy any-angle shortcut: from each kept vertex jump to the farthest visible one."""
    out = [nodes[0]]
    a, K = 0, len(nodes)
    while a < K - 1:
        later = nodes[a + 1:]
        vis = np.flatnonzero(segments_free(np.broadcast_to(nodes[a], later.shape), later,
                                           radius, workspace, centers, orad, boxes=boxes))
        a = a + 1 + (int(vis[-1]) if vis.size else 0)
        out.append(nodes[a])
    return np.array(out)
