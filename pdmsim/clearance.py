"""One grid for discs of every radius: the clearance field of a workspace and its 8-connected graph.

A disc of radius r centred at a point is free when the point's *clearance* -- its distance to
the nearest wall, cylinder or box surface (negative inside an obstacle) -- is at least r. So
one field of clearances at the cell centres gives the occupancy grid of every radius
(``clear >= r``), and the 8-connected graph of a radius over any window of cells is built from
it when a search needs it (``steps``): a step is free when the cells it needs (its two ends; a
diagonal also its two orthogonal neighbours, so that no path cuts a corner) are. The
free-space searches (``pdmsim.solvability.FreeSpace``) of every agent of a scenario share one
``ClearanceGrid``, and no radius keeps a graph.

Shapes: the grid has (nx, ny) cells, cell (i, j) centred at (xs[i], ys[j]) [m]; its id is
``i * ny + j`` (row-major).

Segments get their clearance exactly (``segment_clearance``): the least clearance of the
points of a straight segment, so a disc sweeping along it is free when that is at least its
radius (``pdmsim.solvability.segments_free``); roadmaps whose agents differ in radius test
each segment once and keep it for every radius it clears.
"""
from __future__ import annotations

import math
import time

import numpy as np
from scipy.spatial import cKDTree

from .active_sets import DENSE_PAIRS
from .geometry import (box_frame, box_signed_distance, closest_approach, rect_signed_distance,
                       segment_rect_min_sd, to_box)

SEGMENT_CHUNK = 50_000  # segments per KD-tree query in segment_clearance (bounds memory and time between deadline checks)

_NEIGHBOURS = ((-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1))  # increasing id order


class ClearanceGrid:
    """The clearance field (nx, ny) [m] of the workspace (2, 2) among cylinders (centers (M, 2),
    orad (M,)) and boxes ((B, 5) rows ``[cx, cy, w, h, angle]`` or None), on cells at most
    ``cell`` [m] wide."""

    def __init__(self, workspace: np.ndarray, centers: np.ndarray, orad: np.ndarray, cell: float,
                 boxes: np.ndarray | None = None):
        self.workspace = np.asarray(workspace, float)
        self.centers = np.asarray(centers, float).reshape(-1, 2)
        self.orad = np.asarray(orad, float).reshape(-1)
        self.boxes = np.zeros((0, 5)) if boxes is None else np.asarray(boxes, float).reshape(-1, 5)
        self.cell = float(cell)
        lo, hi = self.workspace
        nx, ny = (int(math.ceil((hi[k] - lo[k]) / self.cell)) for k in (0, 1))
        self.xs = lo[0] + (np.arange(nx) + 0.5) * (hi[0] - lo[0]) / nx
        self.ys = lo[1] + (np.arange(ny) + 0.5) * (hi[1] - lo[1]) / ny
        self.shape = (nx, ny)
        self.n = nx * ny
        self.clear = clearance_field(self.xs, self.ys, self.workspace, self.centers, self.orad, self.boxes)

    def free(self, radius: float) -> np.ndarray:
        """(nx, ny) bool: a disc of ``radius`` [m] centred at the cell centre is free."""
        return self.clear >= radius

    def node(self, p: np.ndarray, radius: float) -> int:
        """The id of the cell holding point ``p`` [m] when that cell is free for ``radius``, else -1."""
        i, j = (int(np.abs(c - v).argmin()) for c, v in ((self.xs, p[0]), (self.ys, p[1])))
        return i * self.shape[1] + j if self.clear[i, j] >= radius else -1

    def points(self, ids: np.ndarray) -> np.ndarray:
        """(K, 2) cell centres [m] of node ``ids`` (K,)."""
        i, j = np.divmod(np.asarray(ids, np.int64), self.shape[1])
        return np.stack([self.xs[i], self.ys[j]], axis=1)

    def steps(self, radius: float, window: tuple[int, int, int, int], h: np.ndarray | None = None,
              cost: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The grid graph of the cells of ``window`` (i0, i1, j0, j1), [i0:i1, j0:j1], free for
        ``radius`` [m], its K cells numbered ``(i - i0) * (j1 - j0) + (j - j0)`` (row-major):
        (dst (K, 8) target ids, weight (K, 8) [m], ok (K, 8) bool), the 8 neighbours of each
        cell in increasing id order, so that ``dst[ok]`` lists the edges in CSR order. A step
        is ok when both cells and, for a diagonal, both orthogonal neighbours too (no corner
        cutting) are free and inside the window. Its weight is its length, times the mean of
        its cells' ``cost`` (wx, wy) when given, minus h(u) plus h(v) when ``h`` (wx, wy) [m]
        is given (A*'s reduced cost)."""
        i0, i1, j0, j1 = window
        c = self.clear[i0:i1, j0:j1]
        wx, wy = c.shape
        pad = _padded(c, -np.inf)
        hp = None if h is None else _padded(h, 0.0)
        cp = None if cost is None else _padded(cost, 1.0)
        ids = np.arange(wx * wy, dtype=np.int32).reshape(wx, wy)
        hx = self.xs[1] - self.xs[0] if self.shape[0] > 1 else 1.0
        hy = self.ys[1] - self.ys[0] if self.shape[1] > 1 else 1.0
        free = c >= radius
        dst = np.empty((wx, wy, 8), np.int32)
        ok = np.empty((wx, wy, 8), bool)
        weight = np.empty((wx, wy, 8))
        for k, (dx, dy) in enumerate(_NEIGHBOURS):
            at = (slice(1 + dx, 1 + dx + wx), slice(1 + dy, 1 + dy + wy))  # the neighbour, in a padded array
            e = pad[at]
            if dx and dy:
                e = np.minimum(e, np.minimum(pad[1 + dx:1 + dx + wx, 1:1 + wy], pad[1:1 + wx, 1 + dy:1 + dy + wy]))
            ok[:, :, k] = free & (e >= radius)
            dst[:, :, k] = ids + (dx * wy + dy)  # meaningless where not ok (outside the window)
            w = math.hypot(dx * hx, dy * hy)
            w = w if cp is None else w * 0.5 * (cost + cp[at])
            weight[:, :, k] = w if hp is None else w - h + hp[at]
        return dst.reshape(-1, 8), weight.reshape(-1, 8), ok.reshape(-1, 8)


def _padded(a: np.ndarray, value: float) -> np.ndarray:
    """``a`` (wx, wy) inside a border of one cell of ``value``: (wx + 2, wy + 2)."""
    out = np.full((a.shape[0] + 2, a.shape[1] + 2), value)
    out[1:-1, 1:-1] = a
    return out


def clearance_field(xs: np.ndarray, ys: np.ndarray, workspace: np.ndarray, centers: np.ndarray,
                    orad: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """(nx, ny) [m]: the distance from each point (xs[i], ys[j]) to the nearest wall of the
    workspace (2, 2) or surface of a cylinder (centers (M, 2), orad (M,)) or box (B, 5); negative
    inside an obstacle or outside the walls."""
    lo, hi = workspace
    wx = np.minimum(xs - lo[0], hi[0] - xs)
    wy = np.minimum(ys - lo[1], hi[1] - ys)
    clear = np.minimum(wx[:, None], wy[None, :])
    for (cx, cy), rho in zip(centers, orad):
        np.minimum(clear, np.hypot(xs[:, None] - cx, ys[None, :] - cy) - rho, out=clear)
    if len(boxes):
        pts = np.stack(np.broadcast_arrays(xs[:, None], ys[None, :]), axis=-1)
        for k in range(len(boxes)):
            np.minimum(clear, box_signed_distance(pts, boxes[k:k + 1])[..., 0], out=clear)
    return clear


def segment_clearance(p: np.ndarray, q: np.ndarray, cap: float, workspace: np.ndarray,
                      centers: np.ndarray, orad: np.ndarray, deadline: float | None = None,
                      boxes: np.ndarray | None = None) -> np.ndarray:
    """(K,) [m]: min(cap, the least clearance over the segment p[k] -> q[k]) (p = q: a point).

    p, q (K, 2) [m]; workspace (2, 2); centers (M, 2), orad (M,) cylinders; boxes (B, 5) or
    None. The clearance of a point is its distance to the nearest wall, cylinder surface or
    box (signed: negative inside); over a segment its least value is exact: the walls at an
    end (the workspace is convex), each cylinder at the segment's closest approach to its
    centre, each box by ``pdmsim.geometry.segment_rect_min_sd``. Only obstacles that could
    come within ``cap`` are evaluated (a KD-tree over the midpoints, or every pair at once
    when few; for boxes a bound from the midpoint), so values at or above ``cap`` read
    ``cap``. ``deadline`` (``time.perf_counter()`` seconds): ``TimeoutError`` once it has
    passed, checked between chunks of segments.
    """
    p = np.atleast_2d(np.asarray(p, float))
    q = np.atleast_2d(np.asarray(q, float))
    centers = np.asarray(centers, float).reshape(-1, 2)
    orad = np.asarray(orad, float).reshape(-1)
    lo, hi = np.asarray(workspace, float)
    out = np.minimum(np.minimum(p - lo, hi - p), np.minimum(q - lo, hi - q)).min(axis=1) if len(p) else np.zeros(0)
    np.minimum(out, cap, out=out)
    if len(orad) and len(p) * len(orad) <= DENSE_PAIRS:  # every pair at once: no tree, no loop
        d, _ = closest_approach(p[:, None] - centers[None], q[:, None] - centers[None])
        np.minimum(out, (d - orad[None]).min(axis=1), out=out)
    elif len(orad) and len(p):
        mid = 0.5 * (p + q)
        reach = cap + 0.5 * float(np.linalg.norm(q - p, axis=1).max()) + 1e-9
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
            np.minimum.at(out, i, d - orad[k])
    if boxes is not None and len(boxes) and len(p):
        np.minimum(out, _box_clearance(p, q, cap, np.asarray(boxes, float).reshape(-1, 5)), out=out)
    return out


def _box_clearance(p: np.ndarray, q: np.ndarray, cap: float, boxes: np.ndarray) -> np.ndarray:
    """(K,) [m]: min(cap, the least signed distance of the segments p -> q (K, 2) to every box
    (B, 5)). The exact value (``segment_rect_min_sd``) is computed only for the (segment, box)
    pairs that a cheap bound cannot put at ``cap`` or more: the signed distance is 1-Lipschitz,
    so over a segment it is at least its value at the midpoint minus half the length. Few pairs
    are evaluated at once, many box by box."""
    c, half, rot = box_frame(boxes)
    out = np.full(len(p), float(cap))
    mid = 0.5 * (p + q)
    half_len = 0.5 * np.linalg.norm(q - p, axis=1)
    if len(p) * len(c) <= DENSE_PAIRS:
        i, k = np.nonzero(box_signed_distance(mid, boxes) - half_len[:, None] < cap)
        if len(i):
            sd = segment_rect_min_sd(to_box(p[i], c[k], rot[k]), to_box(q[i], c[k], rot[k]), half[k])
            np.minimum.at(out, i, sd)
        return out
    for k in range(len(c)):
        near = np.flatnonzero(rect_signed_distance(to_box(mid, c[k], rot[k]), half[k]) - half_len < cap)
        if len(near):
            sd = segment_rect_min_sd(to_box(p[near], c[k], rot[k]), to_box(q[near], c[k], rot[k]), half[k])
            out[near] = np.minimum(out[near], sd)
    return out
