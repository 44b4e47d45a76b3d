"""Is one agent, alone in the scenario, able to reach its goal within its speed budget?

The check ignores the other agents: it asks whether a free path exists from start to goal
for the agent's disc among the static obstacles (cylinders and boxes; moving cylinders are
left out) and inside the workspace, and whether that path is no longer than the speed budget
``(H-1) * vmax * dt`` [m]. Boxes are ``(B, 5)`` rows ``[cx, cy, w, h, angle]``
(``pdmsim.geometry``); every function that takes ``boxes`` treats None as no boxes.

Method: an occupancy grid of the configuration space (obstacles inflated by the agent
radius, the workspace shrunk by it), cell size at most ``r/3`` so that a corridor a few
radii wide still spans several cells; the grid is one clearance field
(``pdmsim.clearance.ClearanceGrid``) that discs of every radius share, each radius's free cells
and edges being those whose clearance is at least the radius; Dijkstra (scipy.sparse.csgraph) on the 8-connected
grid without corner cutting; then greedy string pulling with exact segment-versus-disc
tests, so the length reported is close to the true any-angle shortest length (an 8-connected
path alone overestimates it by up to 8 %).

With a margin (``single_agent_path(..., margin=m)``, the generators' budget check) the disc is
inflated by m, as the planners inflate it (``pdmsim.margins``), except at a start or goal
closer than that to an obstacle or a wall: there the planners keep only the endpoint's own
clearance on the first (last) step and the full margin from the next waypoint on, so the
search leaves such an endpoint by one straight step, no longer than the first step from
rest, that keeps the endpoint's clearance, to a point free for the inflated disc
(``FreeSpace.path(..., capped=...)``).

Accuracy: occupancy is sampled at cell centres, so a gap that is within about one cell of
the agent's diameter may be judged wrongly (either way). Every segment of a returned path
except, rarely, a grid edge kept when string pulling cannot skip it is checked exactly.
If the straight line from start to goal is free it is returned at once (exact and fast).
"""
from __future__ import annotations

import math

import numpy as np
from scipy.ndimage import distance_transform_edt
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from .clearance import ClearanceGrid, segment_clearance
from .margins import rest_reach
from .scenario import TOL, Scenario

CELL_FRACTION = 1.0 / 3.0  # cell size as a fraction of the agent radius
_CONNECT = 2  # start/goal connect to free cells within this many cells (a 5x5 block)
_EXIT_HEADINGS = 32  # directions tried for the step out of a capped endpoint
_EXIT_RINGS = 10  # distances tried for it, doubling from 1.25 x the clearance to gain


def segments_free(p: np.ndarray, q: np.ndarray, radius: float, workspace: np.ndarray,
                  centers: np.ndarray, orad: np.ndarray, deadline: float | None = None,
                  boxes: np.ndarray | None = None) -> np.ndarray:
    """(K,) bool: the disc of ``radius`` sweeping straight from p[k] to q[k] stays free.

    p, q (K, 2) [m] (p = q tests points); workspace (2, 2); centers (M, 2), orad (M,)
    obstacle discs; boxes (B, 5) solid rotated rectangles. Free means the segment's exact
    clearance (``pdmsim.clearance.segment_clearance``: walls, cylinders, boxes) is at least
    ``radius`` within the referee's tolerance. ``deadline`` (``time.perf_counter()``
    seconds): raise ``TimeoutError`` once it has passed (checked between chunks of segments).
    """
    clear = segment_clearance(p, q, radius, workspace, centers, orad, deadline, boxes)
    return clear >= radius - TOL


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
    g = ClearanceGrid(workspace, centers, orad, cell, boxes)
    return g.xs, g.ys, g.free(radius)


class FreeSpace:
    """The 8-connected grid graph of one disc's configuration space, searched for many
    start/goal pairs.

    ``cell`` [m]: grid cell size, default ``radius / 3``; ``boxes`` (B, 5) or None. ``grid``: a
    ``ClearanceGrid`` of the same workspace and obstacles to search instead of building one (so
    discs of many radii share one grid; ``cell`` is then the grid's). Each search fills in only
    its own edge costs and its start and goal nodes.
    """

    def __init__(self, workspace: np.ndarray, centers: np.ndarray, orad: np.ndarray, radius: float,
                 cell: float | None = None, boxes: np.ndarray | None = None,
                 grid: ClearanceGrid | None = None):
        self.workspace = np.asarray(workspace, float)
        self.centers = np.asarray(centers, float).reshape(-1, 2)
        self.orad = np.asarray(orad, float).reshape(-1)
        self.boxes = np.zeros((0, 5)) if boxes is None else np.asarray(boxes, float).reshape(-1, 5)
        self.radius = float(radius)
        self._grid = grid
        self.cell = grid.cell if grid is not None else (cell or self.radius * CELL_FRACTION)

    @classmethod
    def on(cls, grid: ClearanceGrid, radius: float) -> "FreeSpace":
        """The free space of a disc of ``radius`` [m] on ``grid`` (its workspace and obstacles)."""
        return cls(grid.workspace, grid.centers, grid.orad, radius, boxes=grid.boxes, grid=grid)

    @property
    def grid(self) -> ClearanceGrid:
        """The clearance grid searched (built on first use)."""
        if self._grid is None:
            self._grid = ClearanceGrid(self.workspace, self.centers, self.orad, self.cell, self.boxes)
        return self._grid

    def path(self, start: np.ndarray, goal: np.ndarray, limit: float | None = None,
             near: np.ndarray | None = None, near_weight: float = 0.5,
             capped: tuple[float, float] | None = None) -> np.ndarray | None:
        """Shortest free path (K, 2) [m] from ``start`` to ``goal``, or None.

        ``limit`` [m]: give up on grid paths longer than this (faster; None = no limit).
        The path starts at ``start`` and ends at ``goal`` exactly. ``near`` (P, 2) [m]: a
        polyline to keep close to; each grid step then costs ``length * (1 + near_weight *
        d / radius)`` with d its distance from the polyline, so the path passes obstacles
        on the polyline's side. ``capped`` (r_min, step) [m]: a start or goal whose clearance
        is below ``radius`` but at least ``r_min`` is left (reached) by one straight step no
        longer than ``step`` whose clearance is the endpoint's own, to (from) a point free for
        ``radius`` (module docstring); None: both endpoints must be free for ``radius``.
        """
        start, goal = np.asarray(start, float), np.asarray(goal, float)
        if capped is not None:
            a, b = self._exit(start, goal, *capped), self._exit(goal, start, *capped)
            if a is None or b is None:
                return None
            if a is not start or b is not goal:
                mid = self.path(a, b, limit, near, near_weight)
                if mid is None:
                    return None
                return np.concatenate([start[None]] * (a is not start) + [mid] + [goal[None]] * (b is not goal))
        ws, oc, orad, radius, bx = self.workspace, self.centers, self.orad, self.radius, self.boxes
        ends_ok = segments_free(np.stack([start, goal]), np.stack([start, goal]), radius, ws, oc, orad, boxes=bx)
        if not ends_ok.all():
            return None
        if segments_free(start, goal, radius, ws, oc, orad, boxes=bx)[0]:
            return np.stack([start, goal])
        g = self.grid
        cost = None
        if near is not None:
            d = _distance_to(_densify(np.asarray(near, float).reshape(-1, 2), 0.5 * self.cell), g.xs, g.ys)
            cost = 1.0 + near_weight * d.ravel() / radius
        nodes = _search(g, start, goal, limit, cost, self)
        if nodes is None:
            return None
        return _string_pull(nodes, radius, ws, oc, orad, bx)

    def _exit(self, p: np.ndarray, toward: np.ndarray, r_min: float, step: float) -> np.ndarray | None:
        """The point a disc of ``radius`` leaves endpoint ``p`` (2,) [m] for: ``p`` itself when it
        is free for ``radius``; else, when p's clearance c is at least ``r_min``, the nearest point
        within ``step`` [m] of p that is free for ``radius`` and reached in a straight line of
        clearance c (of those nearest, the one closest to ``toward``); else None."""
        ws, oc, orad, bx = self.workspace, self.centers, self.orad, self.boxes
        c = float(segment_clearance(p[None], p[None], self.radius, ws, oc, orad, boxes=bx)[0])
        if c >= self.radius - TOL:
            return p
        if c < r_min - TOL:
            return None
        gain = self.radius - c  # a point free for radius lies at least this far (clearance is 1-Lipschitz)
        rings = 1.25 * gain * 2.0 ** np.arange(_EXIT_RINGS)
        rings = np.append(rings[rings < step], step)
        rings = rings[rings >= gain]
        ang = np.arctan2(*(toward - p)[::-1]) + 2 * math.pi * np.arange(_EXIT_HEADINGS) / _EXIT_HEADINGS
        heading = np.stack([np.cos(ang), np.sin(ang)], axis=1)
        for d in rings:
            q = p + d * heading
            ok = segments_free(q, q, self.radius, ws, oc, orad, boxes=bx)
            ok &= segment_clearance(np.broadcast_to(p, q.shape), q, c, ws, oc, orad, boxes=bx) >= c - TOL
            if ok.any():
                k = np.flatnonzero(ok)
                return q[k[np.argmin(np.linalg.norm(q[k] - toward, axis=1))]]
        return None

    def grid_lengths(self, start: np.ndarray, goals: np.ndarray) -> np.ndarray:
        """(G,) grid path lengths [m] from the cell holding ``start`` (2,) to the cells holding
        ``goals`` (G, 2): one Dijkstra over the free cells, 8-connected, no corner cutting;
        inf where a cell is blocked or cut off. No string pulling: an upper bound on the
        shortest path between the cell centres."""
        g, r = self.grid, self.radius
        nx, ny = g.shape
        dst, length, ok = g.steps(r, (0, nx, 0, ny))
        csr = csr_matrix((length[ok], dst[ok], np.concatenate([[0], np.cumsum(ok.sum(axis=1))])), shape=(g.n, g.n))
        s, ends = g.node(start, r), np.array([g.node(q, r) for q in np.asarray(goals, float).reshape(-1, 2)])
        out = np.full(len(ends), np.inf)
        if s < 0:
            return out
        dist = dijkstra(csr, directed=True, indices=s)
        out[ends >= 0] = dist[ends[ends >= 0]]
        return out


def free_path(workspace: np.ndarray, centers: np.ndarray, orad: np.ndarray, radius: float,
              start: np.ndarray, goal: np.ndarray, limit: float | None = None,
              cell: float | None = None, near: np.ndarray | None = None,
              near_weight: float = 0.5, boxes: np.ndarray | None = None,
              capped: tuple[float, float] | None = None) -> np.ndarray | None:
    """Shortest free path (K, 2) [m] from ``start`` to ``goal`` for one disc, or None
    (``FreeSpace.path`` on a grid used once)."""
    return FreeSpace(workspace, centers, orad, radius, cell, boxes).path(start, goal, limit, near, near_weight,
                                                                         capped)


def single_agent_path(scn: Scenario, i: int, limit: float | None = None,
                      margin: float = 0.0) -> np.ndarray | None:
    """Shortest free path (K, 2) [m] of agent ``i`` alone among the obstacles, or None.

    The path ignores the speed budget unless ``limit`` [m] is given (then grid paths longer
    than ``limit`` are not searched and None is returned). ``margin`` [m]: the disc is
    inflated by it except on the first (last) step out of a start (into a goal) closer than
    that, which keeps the endpoint's own clearance and is no longer than the agent's first
    step from rest (module docstring; ``pdmsim.margins``).
    """
    r = float(scn.radii[i])
    capped = None
    if margin > 0:
        capped = (r, float(rest_reach(scn, np.array([1]))[i, 0]))
    return free_path(scn.workspace, scn.obstacle_centers, scn.obstacle_radii, r + float(margin),
                     scn.starts[i], scn.goals[i], limit=limit, boxes=scn.boxes, capped=capped)


def single_agent_solvable(scn: Scenario, i: int, margin: float = 0.0) -> bool:
    """Agent ``i`` alone has a free path no longer than ``(H-1) * vmax_i * dt``, for its disc
    inflated by ``margin`` [m] (``single_agent_path``)."""
    budget = float((scn.horizon - 1) * scn.vmax[i] * scn.dt)
    # The grid path may be ~8 % longer than the pulled one; search a little past the budget.
    path = single_agent_path(scn, i, limit=1.15 * budget + 4 * (scn.radii[i] + margin), margin=margin)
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


def _search(g: ClearanceGrid, start, goal, limit, cost, space: FreeSpace) -> np.ndarray | None:
    """The shortest grid path from ``start`` to ``goal`` [m] over the cells of ``g`` free for
    ``space.radius``, through cell centres (K, 2) [m], or None (none, or none within ``limit``).

    cost: (nx * ny,) per-cell factor >= 1 on the length of the steps touching a cell (None: 1).
    A* as Dijkstra on reduced costs: a step u -> v costs ``w - h(u) + h(v)`` >= 0 with h the
    straight distance to the goal (every step costs at least its length), so the search
    reaches only cells with ``d(start, v) + h(v)`` below its bound, an ellipse about start and
    goal whose bounding window is all the graph it builds. The bound grows (by a factor of 4
    over the straight distance, from 1.1 times it plus 8 cells) until a path is found or ``limit`` (None:
    the whole grid) is reached; within a bound the path found is a shortest one.
    """
    r = space.radius
    ends = []  # (cells, lengths) of the start's and the goal's connections
    for p in (start, goal):
        cand, dist = _connections(g, p, r, space.workspace, space.centers, space.orad, space.boxes)
        if len(cand) == 0:
            return None
        k = np.argsort(cand, kind="stable")
        ends.append((cand[k], dist[k]))
    final = np.inf if limit is None else float(limit)
    straight = float(np.linalg.norm(goal - start))
    excess = 0.2 * straight + 8 * g.cell
    while True:
        bound = min(straight + excess, final)
        window = _ellipse_window(g, start, goal, bound)
        if window is None:  # the window is the whole grid: search up to the limit at once
            bound, window = final, (0, g.shape[0], 0, g.shape[1])
        path = _window_search(g, window, start, goal, bound, cost, r, ends)
        if path is not None or bound >= final:
            return path
        excess *= 4.0


def _ellipse_window(g: ClearanceGrid, a: np.ndarray, b: np.ndarray, bound: float):
    """(i0, i1, j0, j1): the cells of ``g`` within the bounding box of the ellipse of points p with
    |p - a| + |p - b| <= bound [m], grown by the start/goal connections' reach; None when that
    is the whole grid."""
    d = float(np.linalg.norm(b - a))
    if not np.isfinite(bound):
        return None
    ha = 0.5 * bound
    hb = math.sqrt(max(ha * ha - 0.25 * d * d, 0.0))
    u = (b - a) / d if d > 0 else np.array([1.0, 0.0])
    ext = np.sqrt((ha * u) ** 2 + (hb * u[::-1]) ** 2) + (_CONNECT + 2) * g.cell
    mid = 0.5 * (a + b)
    i0, i1 = np.searchsorted(g.xs, [mid[0] - ext[0], mid[0] + ext[0]])
    j0, j1 = np.searchsorted(g.ys, [mid[1] - ext[1], mid[1] + ext[1]])
    i0, j0 = max(int(i0) - 1, 0), max(int(j0) - 1, 0)
    i1, j1 = min(int(i1) + 1, g.shape[0]), min(int(j1) + 1, g.shape[1])
    if (i0, i1, j0, j1) == (0, g.shape[0], 0, g.shape[1]):
        return None
    return i0, i1, j0, j1


def _window_search(g, window, start, goal, bound, cost, radius, ends):
    """A* (``_search``) over the cells of ``window`` (i0, i1, j0, j1), paths of cost <= bound [m]."""
    i0, i1, j0, j1 = window
    wy = j1 - j0
    h2 = np.hypot(g.xs[i0:i1, None] - goal[0], g.ys[None, j0:j1] - goal[1])  # (wx, wy) [m] to the goal
    c2 = None if cost is None else cost.reshape(g.shape)[i0:i1, j0:j1]
    dst, w, ok = g.steps(radius, window, h=h2, cost=c2)
    h = h2.ravel()
    nw = len(dst)
    S, G = nw, nw + 1
    local = []
    for cells, _ in ends:  # global cell ids -> window ids (connections lie inside the window)
        ci, cj = np.divmod(cells, g.shape[1])
        local.append((ci - i0) * wy + (cj - j0))
    # the goal's connections: one more slot per cell, after its 8 neighbours (G is the largest id)
    to_goal = np.full(nw, -1.0)
    to_goal[local[1]] = ends[1][1] - h[local[1]]
    dst = np.concatenate([dst, np.full((nw, 1), G, np.int32)], axis=1)
    ok = np.concatenate([ok, np.zeros((nw, 1), bool)], axis=1)
    ok[local[1], 8] = True
    w = np.concatenate([w, to_goal[:, None]], axis=1)
    data = np.maximum(w[ok], 1e-12)  # reduced costs are >= 0; round-off and zeros kept positive
    h_s = float(np.linalg.norm(goal - start))
    s_cost = np.maximum(ends[0][1] - h_s + h[local[0]], 1e-12)
    indices = np.concatenate([dst[ok], local[0]])
    indptr = np.concatenate([[0], np.cumsum(ok.sum(axis=1)), [ok.sum() + len(local[0])] * 2])
    graph = csr_matrix((np.concatenate([data, s_cost]), indices, indptr), shape=(nw + 2, nw + 2))
    dist, pred = dijkstra(graph, directed=True, indices=S, return_predecessors=True,
                          limit=max(bound - h_s, 0.0) + 1e-9 if np.isfinite(bound) else np.inf)
    if not np.isfinite(dist[G]):
        return None
    chain = []
    node = pred[G]
    while node != S:
        chain.append(node)
        node = pred[node]
    li, lj = np.divmod(np.array(chain[::-1], dtype=np.int64), wy)
    pts = np.stack([g.xs[li + i0], g.ys[lj + j0]], axis=1)
    return np.concatenate([start[None], pts, goal[None]])


def _connections(g: ClearanceGrid, p, radius, workspace, centers, orad, boxes=None):
    """Free cells near point p reachable from it in a straight free line: (ids (K,), lengths (K,))."""
    nx, ny = g.shape
    ci = int(np.clip(np.searchsorted(g.xs, p[0]), 0, nx - 1))
    cj = int(np.clip(np.searchsorted(g.ys, p[1]), 0, ny - 1))
    i0, i1 = max(ci - _CONNECT - 1, 0), min(ci + _CONNECT + 1, nx)
    j0, j1 = max(cj - _CONNECT - 1, 0), min(cj + _CONNECT + 1, ny)
    bi, bj = np.nonzero(g.clear[i0:i1, j0:j1] >= radius)
    bi, bj = bi + i0, bj + j0
    q = np.stack([g.xs[bi], g.ys[bj]], axis=1)
    if len(q) == 0:
        return np.zeros(0, np.int64), np.zeros(0)
    ok = segments_free(np.broadcast_to(p, q.shape), q, radius, workspace, centers, orad, boxes=boxes)
    d = np.maximum(np.linalg.norm(q - p, axis=1), 1e-12)  # csgraph drops explicit zeros
    return (bi[ok] * ny + bj[ok]).astype(np.int64), d[ok]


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
