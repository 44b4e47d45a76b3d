"""pdmsim.plan_metrics: each measure catches a planted case and passes a clean one."""
import math

import numpy as np

from pdmsim.plan_metrics import (agent_lengths, cylinder_entry, dithering, loops, shortest_free_lengths,
                                 turn_backs)
from pdmsim.scenario import Scenario

WS = np.array([[0.0, 0.0], [1.0, 1.0]])


def _scn(starts, goals, centers=(), orad=(), radius=0.025, H=32, vmax=0.5):
    starts, goals = np.asarray(starts, float), np.asarray(goals, float)
    n = len(starts)
    return Scenario("m", "test", WS, H, 0.1, starts, goals, np.full(n, radius), np.full(n, vmax),
                    np.asarray(centers, float).reshape(-1, 2), np.asarray(orad, float)).validate()


def _polyline(points, H):
    """(H, 2) waypoints evenly spaced by arc length along the polyline ``points``."""
    pts = np.asarray(points, float)
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    u = np.linspace(0.0, s[-1], H)
    return np.stack([np.interp(u, s, pts[:, 0]), np.interp(u, s, pts[:, 1])], axis=1)


def test_cylinder_entry_between_waypoints_is_caught_and_a_clear_path_passes():
    scn = _scn([[0.1, 0.5], [0.1, 0.2], [0.1, 0.8]], [[0.9, 0.5], [0.9, 0.2], [0.9, 0.8]],
               centers=[[0.5, 0.5]], orad=[0.1], H=4, vmax=5.0)
    P = np.stack([np.linspace(s, g, 4) for s, g in zip(scn.starts, scn.goals)])
    P[0, 1:3] = [[0.35, 0.5], [0.65, 0.5]]  # agent 0: waypoints clear, the move between them crosses the axis
    P[2, 1:3] = [[0.4, 0.62], [0.6, 0.62]]  # agent 2: its centre passes 0.12 from the axis, its disc overlaps
    entered, touched = cylinder_entry(scn, P)
    assert not np.any(np.linalg.norm(P[0] - scn.obstacle_centers[0], axis=1) < 0.1)  # waypoints alone miss it
    assert entered.tolist() == [True, False, False]
    assert touched.tolist() == [True, False, True]
    free = _scn([[0.1, 0.5]], [[0.9, 0.5]], H=4, vmax=5.0)
    assert cylinder_entry(free, np.linspace(free.starts, free.goals, 4).transpose(1, 0, 2))[0].tolist() == [False]


def test_shortest_free_length_goes_around_a_cylinder():
    scn = _scn([[0.1, 0.5], [0.1, 0.1]], [[0.9, 0.5], [0.9, 0.1]], centers=[[0.5, 0.5]], orad=[0.2])
    L = shortest_free_lengths(scn)
    R = 0.2 + 0.025  # the disc's centre keeps this far from the axis
    # tangent, arc, tangent: the start and goal lie 0.4 from the axis on opposite sides
    around = 2 * math.sqrt(0.4 ** 2 - R ** 2) + R * (math.pi - 2 * math.acos(R / 0.4))
    assert around * 0.999 <= L[0] <= around * 1.05
    assert abs(L[1] - 0.8) < 1e-12  # the straight line is free


def test_a_path_that_loops_back_is_caught_and_a_detour_around_the_cylinder_passes():
    scn = _scn([[0.1, 0.5]], [[0.9, 0.5]], centers=[[0.5, 0.5]], orad=[0.2], H=48)
    shortest = shortest_free_lengths(scn)
    good = _polyline([[0.1, 0.5], [0.3, 0.75], [0.7, 0.75], [0.9, 0.5]], 48)  # round the top: 1.08 x shortest
    bad = _polyline([[0.1, 0.5], [0.3, 0.75], [0.5, 0.9], [0.15, 0.9], [0.3, 0.75], [0.7, 0.75],
                     [0.9, 0.5]], 48)  # back to the left on the way: a loop
    assert agent_lengths(good[None])[0] < 1.3 * shortest[0] < agent_lengths(bad[None])[0]
    assert loops(scn, good[None], shortest).tolist() == [False]
    assert loops(scn, bad[None], shortest).tolist() == [True]
    assert loops(scn, bad[None]).tolist() == [True]  # the shortest path computed inside


def test_dithering_near_an_endpoint_is_caught_and_an_arrival_at_rest_passes():
    scn = _scn([[0.1, 0.5], [0.1, 0.2], [0.1, 0.8], [0.1, 0.35]], [[0.9, 0.5], [0.9, 0.2], [0.9, 0.8], [0.9, 0.35]])
    P = np.stack([_polyline([s, g], 32) for s, g in zip(scn.starts, scn.goals)])
    rest = P.copy()
    rest[:, :24] = np.stack([_polyline([s, g], 24) for s, g in zip(scn.starts, scn.goals)])
    rest[:, 24:] = scn.goals[:, None]  # arrives at waypoint 23 and rests: zero moves do not count
    D = rest.copy()
    wobble = np.array([[-0.003, 0.0], [0.0, 0.0]])  # one step back, one forward: two turns each cycle
    D[0, 24:31] = scn.goals[0] + np.tile(wobble, (4, 1))[:7]  # agent 0: seven turns at its goal
    D[1, 24:27] = scn.goals[1] + np.array([[-0.003, 0.0], [0.0, 0.0], [0.003, 0.0]])  # agent 1: two turns
    D[2, 1:8] = scn.starts[2] + np.tile(np.array([[0.003, 0.0], [0.0, 0.0]]), (4, 1))[:7]  # at its start
    D[3, 12:19] = D[3, 12] + np.tile(np.array([[0.003, 0.0], [0.0, 0.0]]), (4, 1))[:7]  # mid-path, far
    assert turn_backs(D, scn.goals).tolist()[:2] == [7, 2]
    assert dithering(scn, D).tolist() == [True, False, True, False]
    assert not dithering(scn, rest).any() and not dithering(scn, P).any()
    big = rest.copy()
    big[0, 24:31] = scn.goals[0] + np.tile(np.array([[-0.02, 0.0], [0.0, 0.0]]), (4, 1))[:7]  # 2 cm moves
    assert not dithering(scn, big)[0]
