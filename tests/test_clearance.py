"""One clearance grid for discs of every radius (pdmsim.clearance) and the searches on it."""
from __future__ import annotations

import numpy as np

from pdmsim.clearance import ClearanceGrid
from pdmsim.geometry import box_signed_distance
from pdmsim.solvability import FreeSpace, _connections, _search, _window_search, polyline_length, segments_free

WS = np.array([[0.0, 0.0], [2.0, 1.0]])


def _obstacles(seed):
    rng = np.random.default_rng(seed)
    oc = rng.uniform([0.2, 0.1], [1.8, 0.9], (25, 2))
    orad = rng.uniform(0.03, 0.09, 25)
    boxes = np.array([[0.7, 0.5, 0.3, 0.05, 0.4], [1.4, 0.3, 0.08, 0.25, -0.2]])
    return oc, orad, boxes


def test_the_free_cells_of_every_radius_are_those_of_its_own_occupancy_test():
    oc, orad, boxes = _obstacles(0)
    g = ClearanceGrid(WS, oc, orad, 0.01, boxes)
    pts = np.stack(np.broadcast_arrays(g.xs[:, None], g.ys[None, :]), axis=-1)
    for r in (0.0013, 0.0213, 0.0337, 0.0613):  # off the cell centres, so no cell sits on a wall bound
        inside = np.all((pts >= WS[0] + r) & (pts <= WS[1] - r), axis=-1)
        clear_of_cyl = np.all(np.linalg.norm(pts[..., None, :] - oc, axis=-1) >= r + orad, axis=-1)
        clear_of_box = box_signed_distance(pts, boxes).min(axis=-1) >= r
        direct = inside & clear_of_cyl & clear_of_box
        differ = g.free(r) != direct
        assert differ.sum() <= 2, (r, differ.sum())  # only cells within round-off of a boundary
        assert 0 < direct.sum() < direct.size


def test_one_grid_serves_a_disc_that_fits_a_gap_and_one_that_does_not():
    # Two cylinders leave a gap from y = 0.45 to 0.65 m (0.2 m) and 0.05 m at each wall; the
    # straight line at y = 0.15 runs through the lower one. On one grid a 0.03 m disc goes up
    # through the gap, a 0.11 m disc (0.22 m across) finds no way.
    oc, orad = np.array([[1.0, 0.25], [1.0, 0.85]]), np.array([0.2, 0.2])
    g = ClearanceGrid(WS, oc, orad, 0.01)
    s, e = np.array([0.3, 0.15]), np.array([1.7, 0.15])
    small = FreeSpace.on(g, 0.03).path(s, e)
    assert small is not None and 1.5 < polyline_length(small) < 2.0
    assert segments_free(small[:-1], small[1:], 0.03, WS, oc, orad).all()
    assert FreeSpace.on(g, 0.11).path(s, e) is None
    assert FreeSpace.on(g, 0.09).path(s, e) is not None


def test_the_goal_directed_search_is_as_short_as_a_search_of_the_whole_grid():
    oc, orad, boxes = _obstacles(3)
    g = ClearanceGrid(WS, oc, orad, 0.01, boxes)
    rng = np.random.default_rng(7)
    found = 0
    for r in (0.02, 0.03):
        space = FreeSpace.on(g, r)
        free = np.argwhere(g.free(r + 0.01))
        for _ in range(8):
            a, b = (g.points([i * g.shape[1] + j])[0] for i, j in free[rng.integers(len(free), size=2)])
            ends = []
            for p in (a, b):
                cand, dist = _connections(g, p, r, WS, oc, orad, boxes)
                k = np.argsort(cand, kind="stable")
                ends.append((cand[k], dist[k]))
            whole = _window_search(g, (0, g.shape[0], 0, g.shape[1]), a, b, np.inf, None, r, ends)
            goal_directed = _search(g, a, b, None, None, space)
            assert (whole is None) == (goal_directed is None)
            if whole is not None:
                found += 1
                assert abs(polyline_length(whole) - polyline_length(goal_directed)) < 1e-9
    assert found >= 12
