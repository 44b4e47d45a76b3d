"""The prioritized planner on boxes and moving cylinders: its geometry (box-clear segments,
free space among boxes, movers reserved between waypoints), its plans (the referee and MuJoCo),
and the registry's capability check."""
from __future__ import annotations

import numpy as np
import pytest

from pdmsim.constraints import check
from pdmsim.errors import InputError
from pdmsim.execute import simulate
from pdmsim.generators import generate
from pdmsim.margins import resolve_margins
from pdmsim.solvability import FreeSpace, polyline_length, segments_free
from planners.classical.movers import Movers
from planners.classical.prioritized import plan_prioritized
from planners.registry import entry, handles, plan

WS = np.array([[0.0, 0.0], [1.0, 1.0]])
NO_C, NO_R = np.zeros((0, 2)), np.zeros(0)
WALL = np.array([[0.5, 0.5, 0.02, 0.6, 0.0]])  # a thin vertical wall, x in [0.49, 0.51]


def test_segment_through_a_thin_wall_is_refused_both_ends_free():
    p, q = np.array([[0.45, 0.5]]), np.array([[0.55, 0.5]])
    assert segments_free(p, p, 0.02, WS, NO_C, NO_R, boxes=WALL)[0]
    assert segments_free(q, q, 0.02, WS, NO_C, NO_R, boxes=WALL)[0]
    assert not segments_free(p, q, 0.02, WS, NO_C, NO_R, boxes=WALL)[0]  # tunnels through
    assert segments_free(p, q, 0.02, WS, NO_C, NO_R)[0]  # without the wall: free


def test_segment_past_a_rotated_corner_exact():
    box = np.array([[0.5, 0.5, 0.2, 0.2, np.pi / 4]])  # a diamond, right corner at x = 0.5 + 0.1 sqrt 2
    corner = 0.5 + 0.1 * np.sqrt(2)
    r = 0.03
    up = lambda x: (np.array([[x, 0.3]]), np.array([[x, 0.7]]))  # noqa: E731 - vertical segments
    assert segments_free(*up(corner + r + 1e-4), r, WS, NO_C, NO_R, boxes=box)[0]
    assert not segments_free(*up(corner + r - 1e-4), r, WS, NO_C, NO_R, boxes=box)[0]  # grazes


def test_free_space_goes_around_a_wall():
    fs = FreeSpace(WS, NO_C, NO_R, 0.025, boxes=WALL)
    path = fs.path(np.array([0.3, 0.5]), np.array([0.7, 0.5]))
    assert path is not None and polyline_length(path) > 0.7  # around an end, not 0.4 straight
    assert segments_free(path[:-1], path[1:], 0.025, WS, NO_C, NO_R, boxes=WALL).all()
    closed = np.array([[0.5, 0.5, 0.02, 1.0, 0.0]])  # floor to ceiling
    assert FreeSpace(WS, NO_C, NO_R, 0.025, boxes=closed).path(np.array([0.3, 0.5]), np.array([0.7, 0.5])) is None


def test_a_mover_that_turns_inside_a_step_blocks_a_waiting_agent():
    # Out to x = 0.5 and back within one step (0.1 s): both waypoints see it far away.
    path = np.array([[0.0, 0.2, 0.5], [0.05, 0.5, 0.5], [0.1, 0.2, 0.5]])
    mv = Movers.build(3, 0.1, np.zeros((0, 3, 2)), np.zeros(0), [path], np.array([0.05]))
    here = np.array([[0.5, 0.5]])
    assert mv.blocked(0, here, here)[0]
    assert not mv.blocked(1, here, here)[0]  # it rests at x = 0.2 afterwards
    far = np.array([[0.5, 0.9]])
    assert not mv.blocked(0, far, far)[0]


def _planned_and_run(scn):
    res = plan_prioritized(scn, seed=0, time_limit=120)
    assert res.solved, res.stats
    assert check(scn, res.trajectories).feasible
    assert check(scn, res.trajectories, margins=resolve_margins(scn, None)).feasible
    ex = simulate(scn, res.trajectories)
    assert ex.contacts == 0 and ex.goals_reached == scn.n_agents and ex.ok, ex.causes
    return res


def test_pp_on_a_warehouse_runs_in_mujoco_without_contact():
    scn = generate("warehouse", seed=11)
    assert scn.n_boxes and check(scn, scn.straight_line()).continuous_collisions  # boxes in the way
    _planned_and_run(scn)


def test_pp_on_a_crossing_keeps_clear_of_the_movers_and_runs_without_contact():
    scn = generate("crossing", seed=11)
    assert scn.n_movers
    # the straight line crosses the lanes regardless of the movers and is caught
    assert not check(scn, scn.straight_line()).feasible
    _planned_and_run(scn)


def test_registry_refuses_the_kinds_a_planner_does_not_handle():
    wh = generate("warehouse", seed=3)
    cx = generate("crossing", seed=3)
    assert entry("pp").boxes and entry("pp").movers and handles("pp", wh) and handles("pp", cx)
    for name in ("scp", "project", "pdm", "dm", "gdm"):  # the projection has box and mover rows,
        assert handles(name, wh) and handles(name, cx)  # the model has their tokens
    for name in ("orca",):
        assert not handles(name, wh)
        with pytest.raises(InputError, match="box obstacles are not supported"):
            plan(name, wh)
        with pytest.raises(InputError, match="moving obstacles are not supported"):
            plan(name, cx)
    assert plan("straight", cx).trajectories is not None  # the baseline ignores every obstacle


def test_pp_among_boxes_without_an_acceleration_limit():
    import dataclasses

    scn = dataclasses.replace(generate("rooms", seed=4, n_agents=1), amax=None).validate()
    assert np.isinf(scn.amax).all()
    res = plan_prioritized(scn, seed=0, time_limit=120)
    assert res.solved and check(scn, res.trajectories, margins=resolve_margins(scn, None)).feasible
    assert not check(scn, scn.straight_line()).feasible  # a wall is in the way


def test_the_vertex_search_keeps_clear_of_a_mover_on_its_way():
    import time

    from planners.classical.roadmap import build_roadmap
    from planners.classical.spacetime import Obstacles, astar, search_layers

    H, dt, clear, rho = 80, 0.1, 0.02, 0.05
    start, goal = np.array([0.2, 0.5]), np.array([0.8, 0.5])
    # on the straight way until t = 3 s, then up and away within half a second
    path = np.array([[0.0, 0.5, 0.5], [3.0, 0.5, 0.5], [3.5, 0.5, 0.95]])
    rm = build_roadmap(WS, NO_C, NO_R, clear, 0.05, np.array([start, goal]), rng=np.random.default_rng(0),
                       deadline=time.perf_counter() + 60)
    s, g = int(rm.special[0]), int(rm.special[1])
    fields = rm.distance_fields(g)
    movers = Movers.build(H, dt, np.zeros((0, H, 2)), np.zeros(0), [path], np.array([clear + rho]))
    none = Obstacles.build(np.zeros((0, H, 2)), np.zeros(0), 0.05)

    def hits(vertices):
        xy = rm.xy[vertices]
        return any(movers.blocked(t, xy[t:t + 1], xy[t + 1:t + 2])[0] for t in range(H - 1))

    for run in (astar, search_layers):
        blind = run(rm, s, g, H, none, *fields, wait_cost=0.1 * rm.spacing, deadline=time.perf_counter() + 60)
        seen = run(rm, s, g, H, none, *fields, wait_cost=0.1 * rm.spacing, deadline=time.perf_counter() + 60,
                   movers=movers)
        assert blind.vertices is not None and hits(blind.vertices)  # the shortest way meets it
        assert seen.vertices is not None and not hits(seen.vertices), run.__name__
        assert seen.vertices[-1] == g


def test_pp_on_moves_alone_still_plans_a_crossing():
    # the search on moves is what pp falls back on where the fit fails
    scn = generate("crossing", seed=11)
    res = plan_prioritized(scn, seed=0, time_limit=120, on_moves=True)
    assert res.solved and "amax_fit" not in res.stats
    assert check(scn, res.trajectories, margins=resolve_margins(scn, None)).feasible
