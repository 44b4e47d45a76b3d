"""The projection on boxes and moving cylinders: its rows imply the referee's constraints
(boxes, corners, movers between waypoints), its results pass the referee with margins on
planted and generated worlds, MuJoCo runs a projected plan without contact, and the methods
without such rows refuse them."""
from __future__ import annotations

import numpy as np
import pytest

from pdmsim.constraints import check
from pdmsim.execute import simulate
from pdmsim.generators import generate
from pdmsim.margins import resolve_margins
from pdmsim.obstacle_rows import dense_obstacle_penetrations
from pdmsim.scenario import Scenario
from planners.projection.api import problem_of, project
from planners.projection.methods import supports
from planners.projection.problem import normals
from planners.registry import handles
from planners.repair import repair

WS = np.array([[0.0, 0.0], [1.0, 1.0]])


def _scn(starts, goals, H=40, boxes=(), mover_radii=(), mover_paths=(), vmax=0.5):
    n = len(starts)
    return Scenario("t", "test", WS, H, 0.1, np.asarray(starts, float), np.asarray(goals, float),
                    np.full(n, 0.03), np.full(n, vmax), boxes=np.asarray(boxes, float).reshape(-1, 5),
                    mover_radii=np.asarray(mover_radii, float), mover_paths=tuple(mover_paths))


def _rows_hold(prob, Y, Z):
    """Whether Z (N, H, 2, scaled) satisfies every obstacle row linearised at Y, and the
    rows' segments (h, i, k)."""
    h, i, k = prob.obs.near(Y, prob.R, np.inf)
    e, hh, ii, kk, a0, a1, lo = prob.obs.rows(Y, prob.R, h, i, k, 0.0, normals)
    val = np.einsum("kc,kc->k", a0, Z[ii, hh]) + np.einsum("kc,kc->k", a1, Z[ii, hh + 1])
    ok = np.ones(len(h), bool)
    seg = {(a, b, c): n for n, (a, b, c) in enumerate(zip(h, i, k))}
    for r in np.flatnonzero(val < lo - 1e-12):
        ok[seg[(hh[r], ii[r], kk[r])]] = False
    return h, i, k, ok


@pytest.mark.parametrize("kind", ["box", "mover"])
def test_linearised_rows_imply_the_true_constraint(kind):
    """Soundness: wherever a perturbed plan keeps every row of a segment (linearised at
    another plan), that segment keeps its distance to the obstacle, continuous time included
    (the exact excess, which the referee shares), over random boxes, corners, movers."""
    rng = np.random.default_rng(0)
    held = 0
    for trial in range(60):
        if kind == "box":
            boxes = np.column_stack([rng.uniform(0.3, 0.7, (2, 2)), rng.uniform(0.02, 0.3, (2, 2)),
                                     rng.uniform(-np.pi, np.pi, 2)])
            scn = _scn([[0.05, 0.05], [0.95, 0.05]], [[0.95, 0.95], [0.05, 0.95]], H=12, boxes=boxes)
        else:
            paths = [np.column_stack([np.sort(rng.uniform(0, 1.2, 4)), rng.uniform(0.2, 0.8, (4, 2))])
                     for _ in range(2)]
            scn = _scn([[0.05, 0.05], [0.95, 0.05]], [[0.95, 0.95], [0.05, 0.95]], H=12,
                       mover_radii=[0.05, 0.08], mover_paths=paths)
        prob, _ = problem_of(scn, 0.0)
        Y = prob.pin(rng.uniform(0.1, 0.9, (2, 12, 2)))
        Z = prob.pin(Y + rng.normal(0, 0.05, Y.shape))
        h, i, k, ok = _rows_hold(prob, Y, Z)
        exc = prob.obs.excess(Z, prob.R, h, i, k)
        assert np.all(exc[ok] <= 1e-9), trial
        held += int(ok.sum())
        # at the linearisation point itself the rows hold exactly where the segment is clear
        h, i, k, ok0 = _rows_hold(prob, Y, Y)
        clear = prob.obs.excess(Y, prob.R, h, i, k) < -1e-9
        assert np.all(ok0[clear]), trial
    assert held > 100  # the property was exercised


@pytest.mark.parametrize("kind", ["box", "mover"])
def test_excess_agrees_with_the_referee(kind):
    """The projection's penetrations (its merit and its stuck-agent test) are the referee's
    per agent-obstacle pair (``dense_obstacle_penetrations``), continuous time included."""
    rng = np.random.default_rng(1)
    if kind == "box":
        scn = _scn([[0.05, 0.05]], [[0.95, 0.95]], H=20,
                   boxes=[[0.5, 0.5, 0.3, 0.05, 0.4], [0.3, 0.7, 0.1, 0.2, -1.0]])
    else:
        path = np.array([[0.0, 0.2, 0.8], [0.73, 0.8, 0.2], [1.4, 0.5, 0.5]])
        scn = _scn([[0.05, 0.05]], [[0.95, 0.95]], H=20, mover_radii=[0.1], mover_paths=[path])
    prob, _ = problem_of(scn, 0.0)
    Rs = np.full((1, 19), 0.03)
    seen = 0
    for _ in range(30):
        P = scn.straight_line() + np.concatenate([[[0, 0]], rng.normal(0, 0.1, (18, 2)), [[0, 0]]])[None]
        _, (_, _, _, po) = prob.penetrations(prob.to_scaled(P))
        ref = float(dense_obstacle_penetrations(scn, P, Rs).max())
        if ref > 1e-9:
            seen += 1
            assert float(po.max()) * prob.L == pytest.approx(ref, abs=1e-9)
        else:
            assert not len(po)
    assert seen > 5


def test_a_path_grazing_a_corner_is_projected_locally():
    box = [[0.5, 0.5, 0.2, 0.2, np.pi / 4]]  # a diamond, left corner at x = 0.5 - 0.1 sqrt 2 = 0.359
    scn = _scn([[0.37, 0.1]], [[0.37, 0.9]], boxes=box)  # the straight line cuts the corner
    assert not check(scn, scn.straight_line()).feasible
    res = project(scn, scn.straight_line(), method="newton")
    assert res.feasible and res.certificate.start == "input"
    assert check(scn, res.positions, margins=resolve_margins(scn, None)).feasible


def test_a_path_across_a_thin_wall_diagonally_is_repaired():
    wall = [[0.5, 0.5, 0.02, 0.7, 0.3]]  # thin, tilted: every waypoint is clear, a segment tunnels
    scn = _scn([[0.2, 0.3]], [[0.8, 0.7]], H=50, boxes=wall)
    X = scn.straight_line()
    assert check(scn, X).continuous_collisions
    res = repair(scn, X)
    assert res.feasible
    assert check(scn, res.positions).feasible
    assert check(scn, res.positions, margins=resolve_margins(scn, None)).feasible


def test_a_mover_between_waypoints_is_avoided():
    # a cylinder crosses the agent's waiting spot and leaves within one step: only the
    # time-indexed rows at its path times see it
    path = np.array([[1.0, 0.2, 0.5], [1.05, 0.5, 0.5], [1.1, 0.8, 0.5], [1.15, 0.5, 0.5], [1.2, 0.2, 0.5]])
    scn = _scn([[0.5, 0.45]], [[0.5, 0.55]], H=30, mover_radii=[0.05], mover_paths=[path])
    X = scn.straight_line()
    assert not check(scn, X).feasible
    res = project(scn, X, method="newton")
    assert res.feasible
    assert check(scn, res.positions, margins=resolve_margins(scn, None)).feasible
    assert check(scn, res.positions).feasible


@pytest.mark.parametrize("method", ["alm", "scp"])
def test_the_qp_methods_project_boxes_and_movers(method):
    box = [[0.5, 0.5, 0.2, 0.2, np.pi / 4]]
    path = np.array([[0.5, 0.1, 0.6], [3.0, 0.9, 0.6]])
    scn = _scn([[0.1, 0.2], [0.5, 0.9]], [[0.45, 0.85], [0.5, 0.1]], boxes=box,
               mover_radii=[0.04], mover_paths=[path], H=60)
    assert not check(scn, scn.straight_line()).feasible
    res = repair(scn, scn.straight_line(), method=method)
    assert res.feasible and check(scn, res.positions, margins=resolve_margins(scn, None)).feasible


@pytest.mark.parametrize("family,seed,agents", [("warehouse", 3, 1), ("crossing", 5, 2)])
def test_ipopt_projects_boxes_and_movers_to_a_plan_the_referee_accepts(family, seed, agents):
    scn = generate(family, seed=seed, n_agents=agents)
    X = scn.straight_line()
    assert not check(scn, X).feasible  # a shelf or a mover is in the way
    res = repair(scn, X, method="ipopt", time_limit=300)  # a box-deep input is re-routed first
    assert res.feasible and res.certificate.method == "ipopt", res.certificate.reason
    assert check(scn, res.positions).feasible
    assert check(scn, res.positions, margins=resolve_margins(scn, None)).feasible
    for method in ("ipopt", "hybrid", "newton", "alm", "scp"):
        assert supports(method, scn)
    assert handles("project", scn) and handles("scp", scn)


@pytest.mark.parametrize("family,seed", [("warehouse", 7), ("rooms", 7), ("crossing", 7)])
def test_the_default_projection_of_the_straight_line_on_generated_worlds(family, seed):
    scn = generate(family, seed=seed)
    X = scn.straight_line()
    assert not check(scn, X).feasible  # the obstacles are in the way
    res = repair(scn, X)  # as ``pdmsim project``
    assert res.feasible, res.certificate.reason
    assert check(scn, res.positions).feasible
    assert check(scn, res.positions, margins=resolve_margins(scn, None)).feasible


def test_a_projected_crossing_runs_in_mujoco_without_contact():
    scn = generate("crossing", seed=8)
    X = scn.straight_line()
    assert not check(scn, X).feasible
    res = repair(scn, X)
    assert res.feasible
    ex = simulate(scn, res.positions)
    assert ex.contacts == 0 and ex.goals_reached == scn.n_agents and ex.ok, ex.causes
    # the straight line, which ignores the movers, is caught in MuJoCo too
    assert simulate(scn, X).contacts > 0


def test_a_local_failure_on_shelves_is_reported_as_such():
    scn = generate("warehouse", seed=7)
    res = project(scn, scn.straight_line(), method="newton", max_outer=2)
    # two outer iterations cannot clear the shelves: the certificate says so, as the referee does
    assert not res.feasible
    assert not check(scn, res.positions, margins=resolve_margins(scn, None)).feasible
