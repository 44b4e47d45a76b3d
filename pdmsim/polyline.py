"""Polylines with fewer knots: the plans and trails a video draws, within a tolerance.

A trail is drawn again on every frame, growing by one point a frame, so its simplification
has to be the same from one frame to the next (a knot chosen at frame f stays a knot) and
cheap per frame. :func:`stream_knots` does it in one pass over the frames for all agents
at once: each agent's line runs from its last knot to the newest point for as long as every
point in between stays within ``tol`` of that segment; the point before the first one that
does not becomes the next knot. So at every frame f the line through the knots before f and
the point f passes within ``tol`` of every point 0..f. A run is cut after ``max_run`` points
even when it is straight, which bounds the work per frame (agents x ``max_run``).
"""
from __future__ import annotations

import numpy as np

from .geometry import closest_approach

MAX_RUN = 64  # points: the longest stretch between two knots


def stream_knots(paths: np.ndarray, tol: float, max_run: int = MAX_RUN) -> np.ndarray:
    """(F, N) bool: the knots of each agent's line through ``paths`` (F, N, 2) [m].

    Point 0 is always a knot. The line drawn at frame f through the knots j < f and the
    point f is within ``tol`` [m] of every point 0..f (module docstring); for the whole
    path, draw through the knots and the last point. ``tol`` 0 keeps every point that is
    not exactly on the segment between its neighbours' knots.
    """
    paths = np.asarray(paths, dtype=float)
    n_frames, n = paths.shape[:2]
    knots = np.zeros((n_frames, n), dtype=bool)
    if n_frames == 0:
        return knots
    knots[0] = True
    anchor = np.zeros(n, dtype=int)  # each agent's last knot
    agents = np.arange(n)[:, None]
    max_run = max(2, int(max_run))
    for f in range(2, n_frames):
        width = f - 1 - int(anchor.min())  # points strictly between anchor and f, at most
        idx = anchor[:, None] + 1 + np.arange(width)[None, :]  # (N, width)
        inside = idx < f
        pts = paths[np.minimum(idx, f - 1), agents]          # (N, width, 2)
        a = paths[anchor, np.arange(n)][:, None, :]          # (N, 1, 2)
        b = paths[f][:, None, :]
        far = (closest_approach(a - pts, b - pts)[0] > tol) & inside  # point-segment distance
        cut = far.any(axis=1) | (f - anchor >= max_run)
        knots[f - 1, cut] = True
        anchor[cut] = f - 1
    return knots


def knots_upto(knots: np.ndarray, f: int) -> np.ndarray:
    """(f+1, N) bool: the points of frames 0..f the line at frame f goes through: the knots
    before f (of :func:`stream_knots`) and f itself."""
    out = knots[: f + 1].copy()
    out[f] = True
    return out
