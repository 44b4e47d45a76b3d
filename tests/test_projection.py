"""The projection P_Omega: outputs pass the referee (continuous time included), start and goal
are exact, feasible inputs are fixed points, infeasibility is reported, and ProxQP agrees with a
second QP solver on an inner QP."""
from __future__ import annotations

import time

import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import given, settings, strategies as st

from pdmsim.constraints import check
from pdmsim.errors import InputError
from pdmsim.generators import generate
from pdmsim.scenario import Scenario
from planners.projection import METHODS, Certificate, ProjectionResult, project
from planners.projection.alm import ALM
from planners.projection.iterate import State, Stats, _QPStep, _stack, convex_rows, linearise
from pdmsim.margins import endpoint_capped, resolve_margins
from planners.projection.problem import Problem
from planners.projection.qp import DENSE_MAX_VARS, QPSolver, _Worker, solve_qpsolvers

UNIT = np.array([[0.0, 0.0], [1.0, 1.0]])


def random_scenario(seed: int, n: int = 3, m: int = 4, H: int = 16) -> Scenario:
    """n agents with random starts/goals among m cylinders in the unit square, reachable."""
    rng = np.random.default_rng(seed)
    centers: list = []
    while len(centers) < m:
        c = rng.uniform(0.2, 0.8, 2)
        if all(np.linalg.norm(c - d) > 0.16 for d in centers):
            centers.append(c)
    centers = np.array(centers).reshape(-1, 2)
    pts: list = []
    while len(pts) < 2 * n:
        p = rng.uniform(0.06, 0.94, 2)
        if (not m or np.min(np.linalg.norm(centers - p, axis=1)) > 0.1) and all(np.linalg.norm(p - q) > 0.1 for q in pts):
            pts.append(p)
    pts = np.array(pts)
    return Scenario(f"rand-{seed}", "test", UNIT, H, 0.1, pts[:n], pts[n:], np.full(n, 0.03), np.full(n, 1.2),
                    centers, np.full(m, 0.05)).validate()


def circle_swap(n: int = 4, H: int = 24) -> Scenario:
    ang = np.linspace(0, 2 * np.pi, n, endpoint=False)
    s = 0.5 + 0.38 * np.stack([np.cos(ang), np.sin(ang)], 1)
    return Scenario("swap", "circle-swap", UNIT, H, 0.1, s, 1.0 - s, np.full(n, 0.05), np.full(n, 0.6)).validate()


def assert_feasible(scn: Scenario, res: ProjectionResult, X: np.ndarray) -> None:
    P = res.positions
    assert P.shape == X.shape
    rep = check(scn, P)
    assert rep.feasible, rep.details
    assert rep.continuous_collisions == 0
    np.testing.assert_array_equal(P[:, 0], scn.starts)  # exact, not to tolerance
    np.testing.assert_array_equal(P[:, -1], scn.goals)
    assert res.feasible and res.certificate.feasible and res.certificate.converged
    assert res.certificate.max_violation <= 1e-6


@pytest.mark.parametrize("method", ["newton", "alm", "scp", "hybrid"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_noisy_random_instances_become_feasible(method, seed):
    scn = random_scenario(seed)
    X = scn.straight_line() + np.random.default_rng(seed).normal(0, 0.02, (scn.n_agents, scn.horizon, 2))
    assert not check(scn, X).feasible  # noisy endpoints at least
    res = project(scn, X, method=method, margin=0.0, time_limit=30)
    assert_feasible(scn, res, X)


@settings(derandomize=True, max_examples=30, deadline=None)
@given(seed=st.integers(0, 10 ** 6), n=st.integers(2, 4), m=st.integers(0, 5), sigma=st.sampled_from([0.0, 0.02, 0.05]),
       margin=st.sampled_from([0.0, 0.01]))
def test_the_default_projection_is_feasible_and_its_certificate_is_the_referees(seed, n, m, sigma, margin):
    # Random instances, the straight line or noise on it: the default method's output passes
    # the referee with the margin-inflated radii, continuous time included, and its verdict
    # is exactly the referee's (it may never call an infeasible plan feasible).
    scn = random_scenario(seed, n=n, m=m)
    X = scn.straight_line() + np.random.default_rng(seed).normal(0, sigma, (n, scn.horizon, 2))
    res = project(scn, X, margin=margin, time_limit=30)
    rep = check(scn, res.positions, margins=resolve_margins(scn, margin))
    assert res.feasible == (rep.feasible and rep.continuous_collisions == 0)
    assert res.feasible, (res.certificate.reason, rep.details)
    np.testing.assert_array_equal(res.positions[:, 0], scn.starts)
    np.testing.assert_array_equal(res.positions[:, -1], scn.goals)


@settings(derandomize=True, max_examples=20, deadline=None)
@given(family=st.sampled_from(["obstacle-dense", "circle-swap", "narrow-corridor", "agent-dense"]),
       seed=st.integers(0, 10 ** 6), n=st.sampled_from([2, 4, 6]), sigma=st.sampled_from([0.0, 0.03]))
def test_newton_certificate_is_the_referees_verdict_on_generated_instances(family, seed, n, sigma):
    # Unseen generated instances, hard ones included: whatever the outcome, the Newton ALM's
    # verdict is the referee's (margin 0: the plain check, continuous time included).
    scn = generate(family, seed, n_agents=n if family != "agent-dense" else 2 * n)
    X = scn.straight_line() + np.random.default_rng(seed).normal(0, sigma, (scn.n_agents, scn.horizon, 2))
    res = project(scn, X, method="newton", margin=0.0, time_limit=10)
    rep = check(scn, res.positions)
    assert res.feasible == (rep.feasible and rep.continuous_collisions == 0)
    assert res.certificate.feasible == res.feasible and res.certificate.converged <= res.feasible
    np.testing.assert_array_equal(res.positions[:, 0], scn.starts)
    np.testing.assert_array_equal(res.positions[:, -1], scn.goals)


def test_circle_swap_from_the_straight_line():
    scn = circle_swap(4)
    X = scn.straight_line()
    assert check(scn, X).violations["agent_agent"] > 0
    res = project(scn, X, method="alm", margin=0.0)   # the paper's ALM alone
    assert_feasible(scn, res, X)
    assert isinstance(res.certificate, Certificate) and res.certificate.method == "alm"
    assert set(res.certificate.to_dict()) >= {"converged", "max_violation", "outer_iterations", "inner_iterations", "time_s", "method", "margin"}


def test_feasible_input_comes_back_unchanged():
    scn = Scenario("apart", "test", UNIT, 12, 0.1, np.array([[0.1, 0.1], [0.1, 0.9]]),
                   np.array([[0.9, 0.1], [0.9, 0.9]]), np.full(2, 0.05), np.full(2, 1.0)).validate()
    X = scn.straight_line() + 0.01 * np.sin(np.arange(12))[None, :, None] * np.array([0.0, 1.0])
    X[:, 0], X[:, -1] = scn.starts, scn.goals
    assert check(scn, X).feasible
    for method in METHODS:
        res = project(scn, X, method=method, margin=0.0)
        np.testing.assert_allclose(res.positions, X, atol=1e-9)
        assert res.feasible


def test_collision_only_between_waypoints_is_repaired():
    # Two agents cross at the centre at t = 1.5 dt: every waypoint pair is apart, the middle
    # segments are not -- only the continuous-time check sees it.
    a = 0.2
    scn = Scenario("cross", "test", UNIT, 4, 0.1, np.array([[0.5 - 1.5 * a, 0.5], [0.5, 0.5 - 1.5 * a]]),
                   np.array([[0.5 + 1.5 * a, 0.5], [0.5, 0.5 + 1.5 * a]]), np.full(2, 0.04), np.full(2, 3.0)).validate()
    X = scn.straight_line()
    rep = check(scn, X)
    assert sum(rep.violations.values()) == 0 and rep.continuous_collisions == 1
    for method in ("newton", "alm", "scp"):
        assert_feasible(scn, project(scn, X, method=method, margin=0.0), X)


def test_walled_in_goal_is_reported_infeasible():
    goal = np.array([0.7, 0.5])
    ang = np.linspace(0, 2 * np.pi, 12, endpoint=False)
    ring = goal + 0.16 * np.stack([np.cos(ang), np.sin(ang)], 1)  # 12 cylinders that overlap
    scn = Scenario("walled", "test", UNIT, 16, 0.1, np.array([[0.15, 0.5]]), goal[None], np.array([0.03]),
                   np.array([1.0]), ring, np.full(12, 0.05)).validate()
    for method in ("newton", "alm", "scp"):
        res = project(scn, scn.straight_line(), method=method, margin=0.0, time_limit=8)
        assert not res.feasible
        assert not res.certificate.converged
        assert res.certificate.max_violation > 1e-6
        assert not check(scn, res.positions).feasible


def test_margin_inflates_agent_radii():
    scn = circle_swap(4)
    m = 0.01
    res = project(scn, scn.straight_line(), margin=m)
    assert res.feasible
    assert res.certificate.margin == m and res.certificate.margin_applied == pytest.approx(m)
    assert check(scn, res.positions, margins=resolve_margins(scn, m)).feasible
    d = np.linalg.norm(res.positions[0] - res.positions[2], axis=-1).min()
    assert d >= 2 * (0.05 + m) - 1e-6


def test_margin_is_capped_by_the_endpoints_clearance():
    scn = Scenario("wall", "test", UNIT, 8, 0.1, np.array([[0.05, 0.5]]), np.array([[0.5, 0.5]]),
                   np.array([0.04]), np.array([1.0])).validate()
    np.testing.assert_allclose(endpoint_capped(scn, np.full(scn.n_agents, 0.05)), [0.01])


def test_batch_and_warm_start():
    scn = circle_swap(4)
    rng = np.random.default_rng(3)
    X = scn.straight_line()[None] + rng.normal(0, 0.02, (2, scn.n_agents, scn.horizon, 2))
    res = project(scn, X, margin=0.0)
    assert res.positions.shape == X.shape and len(res.certificate) == 2 and res.feasible
    for k in range(2):
        assert check(scn, res.positions[k]).feasible
    X2 = res.positions + rng.normal(0, 0.01, X.shape)
    again = project(scn, X2, margin=0.0, warm=res)
    assert again.feasible
    for k in range(2):
        assert check(scn, again.positions[k]).feasible


def test_ipopt_certificate_matches_the_check():
    scn = circle_swap(2, H=16)
    res = project(scn, scn.straight_line(), method="ipopt", margin=0.0)
    assert res.feasible == check(scn, res.positions).feasible
    assert res.certificate.method == "ipopt"


def _alm_inner_qp(scn):
    """The paper's ALM's first inner QP at the straight line of ``scn`` (margin 0, every hinge
    on): (Problem, scaled X, State, _QPStep, convex rows A, lo, hi, all-hinges mask)."""
    prob = Problem(scn, np.zeros(scn.n_agents))
    X = prob.pin(prob.to_scaled(scn.straight_line()))
    st = State.fresh(prob, X, 50.0, 1.0)
    meth = ALM()
    lin = linearise(prob, X, st, meth.shift(st), meth.buffer)
    step = _QPStep(prob, lin, st, meth, QPSolver(guard=False), prob.flat(X), Stats())
    A, lo, hi = _stack(convex_rows(prob, X, st), prob.n_y)
    return prob, X, st, step, A, lo, hi, np.ones(lin.rows.n, bool)


def test_proxqp_and_a_second_solver_agree_on_an_inner_qp():
    prob, X, st, step, A, lo, hi, act = _alm_inner_qp(circle_swap(4))
    H, g = step.penalty_objective(prob.flat(X), act)
    ours = QPSolver(guard=True).solve(H, g, A, lo, hi)
    assert ours.status == "solved" and ours.solver.startswith("proxqp")
    for other in ("osqp", "clarabel"):
        ref = solve_qpsolvers(H, g, A, lo, hi, solver=other)
        assert ref.ok
        np.testing.assert_allclose(ours.x, ref.x, atol=2e-5)
    # the QP is not trivial: its solution moves the waypoints and meets speed faces
    assert np.abs(ours.x - prob.flat(X)).max() > 1e-2


def test_alm_warm_start_stays_feasible_and_as_near_as_a_cold_projection():
    scn = circle_swap(4)
    X = scn.straight_line() + np.random.default_rng(4).normal(0, 0.02, (scn.n_agents, scn.horizon, 2))
    first = project(scn, X, method="alm", margin=0.0)
    assert first.feasible and first.states[0].rho > 10.0  # the penalty grew on the way
    X2 = first.positions + np.random.default_rng(5).normal(0, 0.01, X.shape)
    again = project(scn, X2, method="alm", margin=0.0, warm=first)
    assert again.feasible and check(scn, again.positions).feasible
    cold = project(scn, X2, method="alm", margin=0.0)
    assert np.linalg.norm(again.positions - X2) <= 1.05 * np.linalg.norm(cold.positions - X2)


def test_proxqp_warm_start_gives_the_cold_answer_in_fewer_iterations():
    # The ALM's semismooth loop re-solves one pattern with a new Hessian and gradient: the
    # warm-started object must land where a fresh one does, and sooner.
    prob, X, st, step, A, lo, hi, act = _alm_inner_qp(generate("obstacle-dense", 1, n_agents=4, n_obstacles=20))
    first = step.penalty_objective(prob.flat(X), act)
    st.rho = 50.0  # the penalty grows between solves: same pattern, new values
    H, g = step.penalty_objective(prob.flat(X), act)
    warm = QPSolver(guard=True, warm=True)
    assert warm.solve(*first, A, lo, hi, key="p").ok
    again = warm.solve(H, g, A, lo, hi, key="p")
    cold = QPSolver(guard=True, warm=False).solve(H, g, A, lo, hi, key="p")
    assert again.status == cold.status == "solved"
    assert again.iters < cold.iters
    np.testing.assert_allclose(again.x, cold.x, atol=1e-6)
    assert np.abs(cold.x - prob.flat(X)).max() > 1e-2  # a real move, not the start


def test_bad_input_raises_input_error():
    scn = circle_swap(2, H=16)
    with pytest.raises(InputError):
        project(scn, np.zeros((3, 16, 2)))
    with pytest.raises(InputError):
        project(scn, scn.straight_line(), method="nope")
    with pytest.raises(InputError):
        project(scn, scn.straight_line(), margin=-1.0)
    with pytest.raises(InputError):
        project(scn, scn.straight_line(), method="alm", qp_solver="nope")
    with pytest.raises(InputError):
        project(scn, scn.straight_line(), method="newton", qp_solver="clarabel")
    with pytest.raises(InputError):
        project(scn, scn.straight_line(), method="hybrid", qp_solver="proxqp")


def test_alm_with_clarabel_as_its_inner_solver_matches_proxqp():
    scn = random_scenario(1)
    X = scn.straight_line() + np.random.default_rng(1).normal(0, 0.02, (scn.n_agents, scn.horizon, 2))
    prox = project(scn, X, method="alm", margin=0.0, time_limit=30, qp_solver="proxqp")
    clar = project(scn, X, method="alm", margin=0.0, time_limit=30)  # Clarabel: the default
    assert_feasible(scn, clar, X)
    assert set(clar.certificate.extra["qp_solvers"]) == {"clarabel"}  # not one QP went to ProxQP
    assert "proxqp-sparse" in prox.certificate.extra["qp_solvers"] or "proxqp-dense" in prox.certificate.extra["qp_solvers"]
    assert abs(clar.certificate.distance - prox.certificate.distance) <= 0.02 * prox.certificate.distance


def test_a_qp_that_proxqp_leaves_unsolved_within_its_budget_goes_to_clarabel():
    # The switch is decided by ProxQP's own status: with an iteration budget of one, ProxQP
    # does not solve the ALM's real inner QP (it says so), and Clarabel answers; the same
    # answer as ProxQP's with its full budget, and the same decision on every run.
    from collections import OrderedDict

    from planners.projection.qp import _proxqp_solve

    prob, X, st, step, A, lo, hi, act = _alm_inner_qp(circle_swap(4))
    H, g = step.penalty_objective(prob.flat(X), act)
    short = _proxqp_solve(OrderedDict(), None, H, g, A, lo, hi, 1e-9, 1, False)
    assert short[2] == "inaccurate"  # ProxQP's iteration limit reached: not solved
    full = QPSolver(guard=True).solve(H, g, A, lo, hi)
    assert full.status == "solved" and full.solver.startswith("proxqp")
    runs = []
    for guard in (True, False, True):
        solver = QPSolver(guard=guard, max_iter=1)
        res = solver.solve(H, g, A, lo, hi)
        assert res.status == "solved" and res.solver == "clarabel" and solver.n_fallbacks == 1
        assert not solver.timed_out
        runs.append(res.x)
    np.testing.assert_allclose(runs[0], full.x, atol=2e-5)
    np.testing.assert_array_equal(runs[0], runs[1])
    np.testing.assert_array_equal(runs[0], runs[2])


def test_the_hard_stop_kills_a_proxqp_solve_and_is_reported_as_a_timeout():
    # A deadline that passes during a ProxQP solve (a millisecond after the call: the worker
    # cannot even read a QP of 60 000 variables by then) kills the worker; the result
    # is a timeout, not a switch to Clarabel. The standby worker serves the next solve.
    H4, g4, C4 = sp.diags(np.full(4, 2.0), format="csc"), -2.0 * np.array([1.0, 2.0, 3.0, 4.0]), sp.csc_matrix(np.eye(4))
    assert QPSolver(guard=True).solve(H4, g4, C4, np.full(4, -np.inf), np.full(4, 2.5)).ok  # the worker is up
    n = 60_000
    rng = np.random.default_rng(0)
    H = sp.diags(np.full(n, 2.0), format="csc")
    C = (sp.eye(n, format="csc") + sp.eye(n, k=1, format="csc")).tocsc()  # neighbour differences
    solver = QPSolver(guard=True)
    res = solver.solve(H, rng.normal(size=n), C, np.full(n, -1.0), np.full(n, 1.0),
                       deadline=time.perf_counter() + 1e-3)
    assert res.status == "timeout" and res.x is None and solver.timed_out and solver.n_fallbacks == 0
    assert _Worker.proc is None  # killed
    standby = _Worker.spare
    assert standby is not None and standby.poll() is None  # importing beside the killed one
    again = QPSolver(guard=True).solve(H4, g4, C4, np.full(4, -np.inf), np.full(4, 2.5))
    assert again.status == "solved" and again.solver.startswith("proxqp")
    assert _Worker.proc is standby and _Worker.spare is not None  # swapped in, and replaced
    np.testing.assert_allclose(again.x, [1.0, 2.0, 2.5, 2.5], atol=1e-6)
    # a deadline already past: no solve at all, the same report
    late = QPSolver(guard=True)
    assert late.solve(H4, g4, C4, np.full(4, -np.inf), np.full(4, 2.5), deadline=0.0).status == "timeout"
    assert late.timed_out and late.n_fallbacks == 0


def test_ipopt_is_continuous_time_safe_with_inflated_radii():
    # The crossing that only the continuous check sees (waypoints apart, middle segments not),
    # plus a noisy random instance with cylinders: a converged IPOPT solution must pass the
    # referee with the margin-inflated radii, between waypoints included (its separating-normal
    # rows are exact, not a waypoint/midpoint surrogate).
    a, m = 0.2, 0.01
    cross = Scenario("cross", "test", UNIT, 4, 0.1, np.array([[0.5 - 1.5 * a, 0.5], [0.5, 0.5 - 1.5 * a]]),
                     np.array([[0.5 + 1.5 * a, 0.5], [0.5, 0.5 + 1.5 * a]]), np.full(2, 0.04), np.full(2, 3.0)).validate()
    rand = random_scenario(1)  # (seed 0 with this margin: IPOPT reports local infeasibility)
    X_rand = rand.straight_line() + np.random.default_rng(1).normal(0, 0.02, (rand.n_agents, rand.horizon, 2))
    for scn, X in ((cross, cross.straight_line()), (rand, X_rand)):
        res = project(scn, X, method="ipopt", margin=m, time_limit=30)
        assert res.certificate.converged, res.certificate.reason
        rep = check(scn, res.positions, margins=resolve_margins(scn, m))
        assert rep.feasible and rep.continuous_collisions == 0, rep.details
        assert check(scn, res.positions).feasible
        np.testing.assert_array_equal(res.positions[:, 0], scn.starts)
        np.testing.assert_array_equal(res.positions[:, -1], scn.goals)


# ------------------------------------------------------------------ acceleration rows


def accel_scenario(seed: int, amax: float = 2.0) -> Scenario:
    """The circle swap of 4 at vmax 0.6 with amax (H = 24: 2.3 s for 0.76 m, room for both limits)."""
    import dataclasses
    return dataclasses.replace(circle_swap(4, 24), amax=np.full(4, amax)).validate()


@pytest.mark.parametrize("method", ["hybrid", "newton", "alm", "scp", "ipopt"])
def test_projection_respects_the_acceleration_bound(method):
    scn = accel_scenario(0)
    fast = method in ("hybrid", "newton", "ipopt")
    for seed in ((0, 1) if fast else (0,)):  # the QP methods are slow here: one input, less noise
        X = scn.straight_line() + np.random.default_rng(seed).normal(0.0, 0.02 if fast else 0.01, (4, 24, 2))
        assert check(scn, X).violations["acceleration"] > 0       # the input breaks it
        res = project(scn, X, method=method, time_limit=60)
        assert_feasible(scn, res, X)
        rep = check(scn, res.positions)
        assert rep.constraints["acceleration"] == 4 * 24 and rep.violations["acceleration"] == 0
        # and the same with the margin-inflated radii (what the certificate claims)
        amounts = np.linalg.norm(np.diff(np.concatenate(
            [res.positions[:, :1], res.positions, res.positions[:, -1:]], 1), 2, axis=1), axis=-1)
        assert amounts.max() <= 2.0 * 0.1 ** 2 + 1e-6


def test_acceleration_rows_only_for_agents_with_amax():
    import dataclasses
    base = circle_swap(4, 24)
    scn = dataclasses.replace(base, amax=np.array([2.0, np.inf, 2.0, np.inf])).validate()
    prob = Problem(scn, np.zeros(4))
    X = prob.pin(prob.to_scaled(scn.straight_line() + np.random.default_rng(0).normal(0, 0.02, (4, 24, 2))))
    rows = prob.accel_rows(X, full=np.ones((2, 24), bool))
    assert prob.accel_agents.tolist() == [0, 2]
    assert rows.n == 2 * 24 * 16               # every face of every waypoint of agents 0 and 2
    cols = np.unique(rows.col)
    agents = (cols // 2) % 4                   # time-major columns: ((h - 1) N + i) 2 + c
    assert set(agents.tolist()) == {0, 2}
    assert Problem(base, np.zeros(4)).accel_rows(X).n == 0


def test_real_time_reprojection_keeps_the_acceleration_bound():
    scn = accel_scenario(1)
    X = scn.straight_line() + np.random.default_rng(3).normal(0.0, 0.02, (4, 24, 2))
    first = project(scn, X, method="newton")
    assert first.feasible
    X2 = first.positions + np.random.default_rng(4).normal(0.0, 0.01, X.shape)
    again = project(scn, X2, method="newton", warm=first, real_time=True)
    assert_feasible(scn, again, X2)


@pytest.mark.parametrize("method", ["hybrid", "newton", "alm", "scp", "ipopt"])
def test_a_capped_agent_keeps_the_full_margin_away_from_its_start(method):
    # Start 1 mm from a cylinder (cap 1 mm), margin 2.6 mm; the straight line passes a second
    # cylinder 2 mm away mid-path. The per-waypoint margins (the cap only at the start) make
    # the line infeasible, and every method's result keeps them (rows per waypoint).
    m = 0.0026
    scn = Scenario("capped", "test", UNIT, 12, 0.1, np.array([[0.651, 0.5]]), np.array([[0.9, 0.5]]),
                   np.array([0.05]), np.array([0.5]), np.array([[0.5, 0.5], [0.78, 0.602]]),
                   np.array([0.1, 0.05])).validate()
    margins = resolve_margins(scn, m)
    assert margins[0, 0] == pytest.approx(0.001) and np.all(margins[0, 1:] == m)
    X = scn.straight_line()
    assert not check(scn, X, margins=margins).feasible
    res = project(scn, X, method=method, margin=m, time_limit=30)
    assert res.feasible and res.certificate.margin_applied == pytest.approx(0.001)
    assert check(scn, res.positions, margins=margins).feasible
    gap = np.linalg.norm(res.positions[0] - scn.obstacle_centers[1], axis=-1) - 0.1
    assert gap.min() >= m - 1e-6


# ------------------------------------------------------------------ one frame


def test_the_unit_frame_entry_point_gives_the_metres_entry_points_result():
    # PDM's loop hands its samples over in the unit frame (the one the methods solve in): the
    # result, cold and warm-started, and the repair's, is the metres entry point's to 1e-9 m,
    # with the certificate in metres and the plan's exact endpoints once back in metres.
    from pdmsim.frame import frame_of
    from planners.repair import repair

    scn = generate("obstacle-dense", seed=7_000_003, n_agents=4)
    f = frame_of(scn)
    X = scn.straight_line() + np.random.default_rng(3).normal(0, 0.05, (scn.n_agents, scn.horizon, 2))
    U = f.to_unit(X)
    for fn in (project, repair):
        a = fn(scn, f.to_metres(U), time_limit=600.0)
        b = fn(scn, U, time_limit=600.0, units="unit")
        assert b.units == "unit" and a.units == "m" and b.feasible == a.feasible
        assert np.abs(b.in_metres(scn) - a.positions).max() <= 1e-9
        assert np.abs(b.positions - f.to_unit(a.positions)).max() <= 1e-9
        np.testing.assert_array_equal(b.in_metres(scn)[:, 0], scn.starts)
        np.testing.assert_array_equal(b.in_metres(scn)[:, -1], scn.goals)
        assert abs(b.certificate.distance - a.certificate.distance) <= 1e-9
        assert b.certificate.start == a.certificate.start
        U2 = U + np.random.default_rng(4).normal(0, 0.005, U.shape)
        a2 = fn(scn, f.to_metres(U2), warm=a, time_limit=600.0)
        b2 = fn(scn, U2, warm=b, time_limit=600.0, units="unit")
        assert b2.certificate.start == a2.certificate.start == "warm"
        assert np.abs(b2.in_metres(scn) - a2.positions).max() <= 1e-9
    assert check(scn, b.in_metres(scn), margins=resolve_margins(scn)).feasible
    # a metres warm start read by a unit call, and the other way round
    c = project(scn, U2, warm=a, time_limit=600.0, units="unit")
    assert np.abs(c.in_metres(scn) - a2.positions).max() <= 1e-9
    with pytest.raises(ValueError):
        project(scn, U, units="km")


def test_proxqp_dense_backend_solves_a_real_alm_inner_qp_as_clarabel_does():
    # The backend is chosen by the QP's size alone (``DENSE_MAX_VARS``): the ALM's first inner
    # QP on a 20-cylinder map of 4 (hundreds of variables) sent to the dense backend must be
    # solved by ProxQP itself (no Clarabel re-solve) and land where Clarabel does.
    prob, X, st, step, A, lo, hi, act = _alm_inner_qp(generate("obstacle-dense", 0, n_agents=4, n_obstacles=20))
    H, g = step.penalty_objective(prob.flat(X), act)
    n = len(g)
    assert n > DENSE_MAX_VARS  # beyond the default dense limit: dense only because asked
    solver = QPSolver(guard=True, dense_max_vars=n)
    ours = solver.solve(H, g, A, lo, hi)
    assert ours.status == "solved" and ours.solver == "proxqp-dense" and solver.n_fallbacks == 0
    # Clarabel to tight tolerances (its defaults stop about 1e-5 short of the optimum here)
    import qpsolvers
    import scipy.sparse as sp

    C = sp.csr_matrix(A)
    up, dn = np.isfinite(hi) & (hi < 1e20), np.isfinite(lo) & (lo > -1e20)
    ref = qpsolvers.solve_qp(sp.csc_matrix(H), g, sp.vstack([C[up], -C[dn]]).tocsc(),
                             np.concatenate([hi[up], -lo[dn]]), solver="clarabel",
                             tol_gap_abs=1e-12, tol_gap_rel=1e-12, tol_feas=1e-12)
    assert ref is not None
    np.testing.assert_allclose(ours.x, ref, atol=1e-6)
    assert np.abs(ours.x - prob.flat(X)).max() > 1e-2  # a real move, not the start
    # one variable over the limit: the sparse backend's object
    from collections import OrderedDict

    from planners.projection.qp import _proxqp_solve

    assert _proxqp_solve(OrderedDict(), None, H, g, A, lo, hi, 1e-9, 1, False, n - 1)[5] == "proxqp-sparse"


def test_an_ipopt_round_stops_at_a_deadline_that_passed_while_its_solver_was_built():
    # IPOPT's own wall-time limit counts from the start of its solve; the hard stop counts
    # from the deadline, so a round whose deadline passed during CasADi's construction of the
    # solver stops at its first iteration, and one with time left solves.
    from planners.projection import ipopt as IP
    from planners.projection.api import problem_of, scaled

    scn = circle_swap(4)
    prob, _ = problem_of(scn, 0.0)
    X = scaled(prob, scn.straight_line(), "m")
    pairs = IP._PairSet(prob)
    pairs.add(X, IP.CAND_FACTOR * prob.reach)
    aa, ao = pairs.arrays()
    x = prob.flat(X)
    _, _, st = IP._solve_round(prob, x, x.copy(), aa, ao, {}, time.perf_counter())
    assert st["return_status"] == "User_Requested_Stop" and st["iter_count"] == 0
    _, _, st = IP._solve_round(prob, x, x.copy(), aa, ao, {}, time.perf_counter() + 600)
    assert st["success"], st["return_status"]
