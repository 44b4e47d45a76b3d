"""Geometry of the obstacles beyond static cylinders: solid rotated boxes and moving cylinders.

Boxes are rows ``(cx, cy, w, h, angle)`` (B, 5): a solid w x h rectangle about its centre,
rotated by ``angle`` radians counter-clockwise. Moving cylinders follow a path ``(K, 3)`` of
``[t, x, y]`` points (times in seconds from the plan's start, increasing): the centre moves
linearly between consecutive points, rests at the first point before its time and at the
last after its time.

Every function is exact (no sampling) and vectorised over leading axes.
"""
from __future__ import annotations

import numpy as np


def _closest(ax, ay, bx, by) -> tuple[np.ndarray, np.ndarray]:
    """(distance, t) of the minimum of ``|a + t (b - a)|`` over t in [0, 1], a = (ax, ay),
    b = (bx, by) coordinate arrays (...,) [m]: the one arithmetic of both functions below."""
    dx, dy = bx - ax, by - ay
    dd = dx * dx + dy * dy
    pos = dd > 0
    t = np.clip(-(ax * dx + ay * dy) / np.where(pos, dd, 1.0), 0.0, 1.0)
    t = np.where(pos, t, 0.0)
    ex, ey = ax + t * dx, ay + t * dy
    return np.sqrt(ex * ex + ey * ey), t


def closest_approach(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Minimum of ``|a + t (b - a)|`` over t in [0, 1].

    ``a``, ``b``: (..., 2) relative positions at the two ends of a segment.
    Returns (distance (...,), t (...,)).
    """
    a, b = np.asarray(a, float), np.asarray(b, float)
    return _closest(a[..., 0], a[..., 1], b[..., 0], b[..., 1])


def closest_distance_xy(ax: np.ndarray, ay: np.ndarray, bx: np.ndarray, by: np.ndarray) -> np.ndarray:
    """The distance of ``closest_approach`` from coordinate arrays ax, ay, bx, by (...,) [m],
    for large batches kept as contiguous coordinate arrays."""
    return _closest(ax, ay, bx, by)[0]


def box_frame(boxes: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(centres (B, 2), half sizes (B, 2), rotations (B, 2, 2)) of boxes (B, 5); a point p
    has box coordinates ``(p - c) @ rot`` (rot's columns are the box's axes)."""
    b = np.asarray(boxes, dtype=float).reshape(-1, 5)
    c, s = np.cos(b[:, 4]), np.sin(b[:, 4])
    rot = np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)  # (B, 2, 2) [[c, -s], [s, c]]
    return b[:, :2], 0.5 * b[:, 2:4], rot


def to_box(p: np.ndarray, centre: np.ndarray, rot: np.ndarray) -> np.ndarray:
    """(..., 2) points p (..., 2) in the frame of a box (centre (..., 2), rot (..., 2, 2))."""
    return np.einsum("...k,...kl->...l", p - centre, rot)


def rect_signed_distance(q: np.ndarray, half: np.ndarray) -> np.ndarray:
    """(...,) signed distance [m] from points q (..., 2), in a box's frame, to the solid
    axis-aligned rectangle [-a, a] x [-b, b] (half (..., 2)): positive outside, negative inside
    (minus the distance to the nearest side)."""
    d = np.abs(q) - half
    outside = np.linalg.norm(np.maximum(d, 0.0), axis=-1)
    return outside + np.minimum(d.max(axis=-1), 0.0)


def box_signed_distance(p: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """(..., B) signed distance [m] from points p (..., 2) to each box of boxes (B, 5)."""
    c, half, rot = box_frame(boxes)
    q = np.einsum("...bk,bkl->...bl", np.asarray(p, float)[..., None, :] - c, rot)
    return rect_signed_distance(q, half)


def box_corners(boxes: np.ndarray) -> np.ndarray:
    """(B, 4, 2) corners of each box (counter-clockwise from (-w/2, -h/2) in its frame)."""
    c, half, rot = box_frame(boxes)
    unit = np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]])
    local = unit[None] * half[:, None]
    return c[:, None] + np.einsum("bkl,bml->bkm", local, rot)


def segment_rect_min_sd(q0: np.ndarray, q1: np.ndarray, half: np.ndarray) -> np.ndarray:
    """(...,) the least signed distance to the rectangle [-a, a] x [-b, b] (half (..., 2))
    over the segment q0 -> q1 (each (..., 2), in the rectangle's frame).

    The signed distance of a convex set is convex, so along the segment it is a convex
    function of the parameter u in [0, 1] that is, piece by piece, linear (to a side, or
    inside), or the distance to a corner. Its minimum lies at an end, at a piece boundary
    (where a coordinate crosses 0 or +-a / +-b, or where |x| - a = |y| - b inside) or at the
    closest approach to a corner: all are evaluated, so the result is exact.
    """
    q0 = np.asarray(q0, float)
    d = np.asarray(q1, float) - q0
    half = np.broadcast_to(np.asarray(half, float), q0.shape)
    a, b = half[..., 0], half[..., 1]
    x0, y0, dx, dy = q0[..., 0], q0[..., 1], d[..., 0], d[..., 1]
    cands = [np.zeros_like(x0), np.ones_like(x0)]
    # a segment nearly parallel to a line gives huge or infinite candidates: clipped below
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        for v0, dv, lim in ((x0, dx, a), (y0, dy, b)):
            for target in (-lim, 0.0 * lim, lim):  # crossing a side's line or the axis
                cands.append((target - v0) / dv)
        for sx in (-1.0, 1.0):  # |x| - |y| = a - b with the signs of the quadrant
            for sy in (-1.0, 1.0):
                cands.append(((a - b) - (sx * x0 - sy * y0)) / (sx * dx - sy * dy))
        dd = dx * dx + dy * dy
        for sx in (-1.0, 1.0):  # the closest approach to each corner
            for sy in (-1.0, 1.0):
                cands.append(-((x0 - sx * a) * dx + (y0 - sy * b) * dy) / dd)
    u = np.stack(cands, axis=-1)
    u = np.clip(np.nan_to_num(u, nan=0.0, posinf=0.0, neginf=0.0), 0.0, 1.0)  # (..., 18)
    q = q0[..., None, :] + u[..., None] * d[..., None, :]
    return rect_signed_distance(q, half[..., None, :]).min(axis=-1)


def segment_box_min_sd(p0: np.ndarray, p1: np.ndarray, boxes: np.ndarray, k: np.ndarray) -> np.ndarray:
    """(K,) the least signed distance [m] from segments p0 -> p1 (K, 2) to boxes[k] (k (K,))."""
    c, half, rot = box_frame(boxes)
    return segment_rect_min_sd(to_box(p0, c[k], rot[k]), to_box(p1, c[k], rot[k]), half[k])


def mover_positions(paths, t: np.ndarray) -> np.ndarray:
    """(T, M, 2) centres [m] of the moving cylinders with ``paths`` (M arrays (K_m, 3)) at
    times t (T,) [s], resting before the first and after the last point."""
    t = np.asarray(t, dtype=float).reshape(-1)
    out = np.empty((len(t), len(paths), 2))
    for m, p in enumerate(paths):
        out[:, m, 0] = np.interp(t, p[:, 0], p[:, 1])
        out[:, m, 1] = np.interp(t, p[:, 0], p[:, 2])
    return out
