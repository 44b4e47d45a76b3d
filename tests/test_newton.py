"""The Newton ALM's parts: the exact line search, the Gram matrices, warm starts, stalls."""
from __future__ import annotations

import dataclasses
import time

import numpy as np
import pytest
import scipy.sparse as sp

from pdmsim.constraints import check
from pdmsim.errors import InputError
from pdmsim.generators import generate
from pdmsim.margins import resolve_margins
from planners.projection import project
from planners.repair import RepairPolicy, repair
from planners.projection.api import certify
from planners.projection.gram import Gram
from planners.projection.newton import _exact_step, _Rows, solve_newton, solve_real_time
from planners.projection.problem import Problem


def _scaled(scn, plans):
    """(Problem at margin 0, plans (..., N, H, 2) [m] scaled and pinned, the referee's callback)."""
    prob = Problem(scn, resolve_margins(scn, 0.0))
    Ys = np.stack([prob.pin(prob.to_scaled(P)) for P in np.reshape(plans, (-1,) + np.shape(plans)[-3:])])
    return prob, Ys, lambda b, Yb: certify(scn, prob.margins, prob.to_metres(Yb))[0]


def _phi(y, x, lam, rho, J, c):
    g = J @ y + c
    return 0.5 * np.sum((y - x) ** 2) + np.sum((np.maximum(0, lam + rho * g) ** 2 - lam ** 2) / (2 * rho))


def test_exact_step_is_the_minimiser_along_the_direction():
    rng = np.random.default_rng(0)
    n, m = 12, 40
    J = sp.random(m, n, density=0.3, random_state=1, format="csr")
    c, x, y = rng.normal(size=m), rng.normal(size=n), rng.normal(size=n)
    lam, rho = np.abs(rng.normal(size=m)) * (rng.random(m) < 0.5), rng.uniform(1, 50, m)
    z = lam + rho * (J @ y + c)
    grad = (y - x) + J.T @ np.maximum(z, 0)
    d = -grad  # any descent direction
    alpha = _exact_step(y - x, d, d, z, rho, J @ d)
    grid = np.linspace(0, 2 * max(alpha, 1e-3), 20001)
    vals = [_phi(y + a * d, x, lam, rho, J, c) for a in grid]
    assert alpha > 0
    assert _phi(y + alpha * d, x, lam, rho, J, c) <= min(vals) + 1e-9


def test_gram_pattern_sums_to_the_explicit_product():
    scn = generate("obstacle-dense", 0, n_agents=4, n_obstacles=20)
    prob = Problem(scn, resolve_margins(scn, 0.0))
    Y = prob.pin(prob.to_scaled(scn.straight_line() + np.random.default_rng(0).normal(0, 0.02, (4, scn.horizon, 2))))
    rows = _Rows(prob, Y[None], np.array([0]), 1, 1e-5)
    rng = np.random.default_rng(1)
    w = rng.uniform(1, 2, rows.J.shape[1])
    q = np.where(rng.random(rows.J.shape[0]) < 0.5, rng.uniform(1, 100, rows.J.shape[0]), 0.0)
    full = (sp.diags(w) + rows.J.T @ sp.diags(q) @ rows.J).toarray()
    np.testing.assert_allclose(Gram(rows.J).matrix(w, q).toarray(), np.triu(full), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(Gram(rows.J, upper=False).matrix(w, q).toarray(), full, rtol=1e-12, atol=1e-12)
    # a Gram of some rows, widened twice, is the one built on all of them at once, bit for bit
    picks = rng.random((3, rows.J.shape[0])) < 0.3
    first, second, third = (np.flatnonzero(p & ~picks[:k].any(0)) for k, p in enumerate(picks))
    grown = Gram(rows.J, first)
    grown.widen(second)
    grown.widen(third)
    union = np.union1d(np.union1d(first, second), third)
    once = Gram(rows.J, union)
    a, b = grown.matrix(w, q), once.matrix(w, q)
    assert np.array_equal(a.indptr, b.indptr) and np.array_equal(a.indices, b.indices) and np.array_equal(a.data, b.data)
    Ju = rows.J[union]
    np.testing.assert_allclose(a.toarray(), np.triu((sp.diags(w) + Ju.T @ sp.diags(q[union]) @ Ju).toarray()),
                               rtol=1e-12, atol=1e-12)


def test_warm_start_from_the_previous_solution_stays_feasible_and_near():
    scn = generate("agent-dense", 0, n_agents=16)
    rng = np.random.default_rng(2)
    X = scn.straight_line() + rng.normal(0, 0.02, (scn.n_agents, scn.horizon, 2))
    cold = project(scn, X, method="newton", margin=0.0)
    assert cold.feasible and check(scn, cold.positions).feasible
    X2 = cold.positions + rng.normal(0, 0.01, X.shape)
    warm = project(scn, X2, method="newton", margin=0.0, warm=cold)
    again = project(scn, X2, method="newton", margin=0.0)
    assert warm.feasible and check(scn, warm.positions).feasible
    assert cold.states[0].Y.shape == (1, scn.n_agents, scn.horizon, 2)  # the solution travels with it
    assert warm.certificate.distance <= 1.05 * again.certificate.distance


def test_a_batch_solved_jointly_matches_the_referee():
    scn = generate("circle-swap", 0, n_agents=4, n_obstacles=0)
    margins = resolve_margins(scn, 0.0)
    prob = Problem(scn, margins)
    rng = np.random.default_rng(3)
    X = np.stack([prob.pin(prob.to_scaled(scn.straight_line() + rng.normal(0, 0.02, (4, scn.horizon, 2))))
                  for _ in range(3)])
    verdicts = []

    def cf(b, Yb):
        verdicts.append(b)
        return certify(scn, margins, prob.to_metres(Yb))[0]

    Y, ok, stats, state = solve_newton(prob, X, X, time.perf_counter() + 60, cf)
    assert ok.all() and sorted(set(verdicts)) == [0, 1, 2]
    for b in range(3):
        assert check(scn, prob.to_metres(Y[b])).feasible
    assert state.Y.shape == X.shape


def test_projected_plans_execute_without_contact_and_the_straight_line_does_not():
    # The product's promise end to end: the default projection (tracking margin included) of a
    # colliding plan runs in MuJoCo with no contact, while the plan it repaired makes contact.
    from pdmsim.execute import simulate

    for scn in (generate("circle-swap", 0, n_agents=6, n_obstacles=0),
                generate("obstacle-dense", 1, n_agents=4, n_obstacles=20)):
        X = scn.straight_line()
        assert simulate(scn, X).contacts > 0
        res = repair(scn, X)
        assert res.feasible and check(scn, res.positions).feasible
        ex = simulate(scn, res.positions)
        assert ex.contacts == 0 and ex.goals_reached == scn.n_agents


def test_a_path_stalled_on_its_input_side_is_rerouted_by_the_shortest_free_path():
    # Obstacle-dense seed 9: two agents' noisy inputs thread a cylinder cluster. The local
    # projection stalls; the repair re-routes them, and the result names its start.
    # (velocity only, the paper's setting: with amax this input certifies from the first start)
    scn = dataclasses.replace(generate("obstacle-dense", 9, n_agents=4, n_obstacles=20), amax=None)
    X = scn.straight_line() + np.random.default_rng(1009).normal(0.0, 0.02, (scn.n_agents, scn.horizon, 2))
    local = project(scn, X, method="newton", margin=0.0)
    assert not local.feasible and local.certificate.start == "input"
    res = repair(scn, X, method="newton", margin=0.0)
    kinds = [a["start"] for a in res.certificate.attempts]
    assert kinds[0] == "input" and not res.certificate.attempts[0]["certified"]  # the local try came first
    assert res.certificate.start == "rerouted" and kinds.count("rerouted") >= 1
    assert res.feasible and check(scn, res.positions).feasible


def test_where_every_local_start_stalls_a_prioritized_plan_is_the_last_start():
    # Obstacle-dense seed 36: a maze of clusters whose gaps are narrower than an agent. Every
    # start derived from the input stalls; without the prioritized start the repair fails,
    # with it the result is feasible and nearer the input than the prioritized plan alone.
    from planners.classical.prioritized import plan_prioritized

    scn = generate("obstacle-dense", 36, n_agents=4, n_obstacles=20)
    X = scn.straight_line() + np.random.default_rng(1036).normal(0.0, 0.02, (scn.n_agents, scn.horizon, 2))
    local = repair(scn, X, method="newton", margin=0.0, policy=RepairPolicy(prioritized=False))
    assert not local.feasible and not check(scn, local.positions).feasible
    res = repair(scn, X, method="newton", margin=0.0)
    assert res.feasible and check(scn, res.positions).feasible
    assert res.certificate.start == "prioritized"
    assert [a["start"] for a in res.certificate.attempts][:len(local.certificate.attempts)] == \
        [a["start"] for a in local.certificate.attempts]  # every local and re-routed start first
    plan = plan_prioritized(scn, margin=0.0).trajectories
    assert np.linalg.norm(res.positions - X) < 0.9 * np.linalg.norm(plan - X)


def test_real_time_iteration_is_feasible_cheaper_and_a_little_farther():
    # velocity only: with amax (the generators' default) this re-projection took 81 Newton
    # steps in the real-time iteration against 65 for the exact warm start
    scn = dataclasses.replace(generate("obstacle-dense", 2, n_agents=8, n_obstacles=20), amax=None)
    X = scn.straight_line() + np.random.default_rng(4).normal(0, 0.02, (scn.n_agents, scn.horizon, 2))
    cold = repair(scn, X, method="newton", margin=0.0)
    X2 = cold.positions + np.random.default_rng(5).normal(0, 0.01, X.shape)
    exact = project(scn, X2, method="newton", margin=0.0, warm=cold)
    rt = project(scn, X2, method="newton", margin=0.0, warm=cold, real_time=True)
    assert rt.feasible and check(scn, rt.positions).feasible and rt.certificate.extra["real_time"]
    assert rt.certificate.inner_iterations < exact.certificate.inner_iterations
    assert exact.certificate.distance <= rt.certificate.distance <= 1.2 * exact.certificate.distance
    with pytest.raises(InputError, match="real_time"):
        project(scn, X2, method="alm", warm=cold, real_time=True)


def test_real_time_iteration_adds_every_face_where_a_step_turns_out_of_its_disc():
    # Agent-dense N = 32: the speed faces chosen from the previous solution's and the target's
    # steps miss a step that the coupled pushes turn (without the added faces this input ended
    # uncertified after RT_MAX_OUTER updates, with a step 3.6 mm over its limit).
    scn = generate("agent-dense", 0, n_agents=32)
    X = scn.straight_line() + np.random.default_rng(1000).normal(0.0, 0.05, (scn.n_agents, scn.horizon, 2))
    cold = project(scn, X, method="newton", margin=0.0)
    X2 = cold.positions + np.random.default_rng(2000).normal(0.0, 0.01, X.shape)
    prob, Xs, referee = _scaled(scn, X2)
    Y, ok, _ = solve_real_time(prob, Xs, _scaled(scn, cold.positions)[1], time.perf_counter() + 60, referee)
    assert ok[0] and check(scn, prob.to_metres(Y[0])).feasible


def test_real_time_iteration_on_a_batch():
    scn = generate("circle-swap", 1, n_agents=6, n_obstacles=0)
    rng = np.random.default_rng(6)
    X = np.stack([scn.straight_line() + rng.normal(0, 0.02, (scn.n_agents, scn.horizon, 2)) for _ in range(3)])
    cold = project(scn, X, method="newton", margin=0.0)
    X2 = cold.positions + rng.normal(0, 0.01, X.shape)
    rt = project(scn, X2, method="newton", margin=0.0, warm=cold, real_time=True)
    assert rt.feasible and all(c.extra["real_time"] for c in rt.certificate)
    for k in range(3):
        assert check(scn, rt.positions[k]).feasible
    # the same three as one stacked problem
    prob, Xs, referee = _scaled(scn, X2)
    Y, ok, _ = solve_real_time(prob, Xs, _scaled(scn, cold.positions)[1], time.perf_counter() + 60, referee)
    assert ok.all()
    for k in range(3):
        assert check(scn, prob.to_metres(Y[k])).feasible


def test_the_stall_rule_ends_a_local_try_that_stops_making_progress():
    # A noisy straight line through a cylinder cluster (the local try does not certify
    # within 20 outer iterations): with the stall rule it gives up once its violation has not
    # halved over 5 iterations, sooner, and says why; a try that certifies is not cut.
    scn = generate("obstacle-dense", 36, n_agents=4, n_obstacles=20)
    X = scn.straight_line() + np.random.default_rng(1036).normal(0.0, 0.02, (scn.n_agents, scn.horizon, 2))
    full = project(scn, X, method="newton", max_outer=20, time_limit=600.0)
    cut = project(scn, X, method="newton", max_outer=20, stall=(5, 0.5), time_limit=600.0)
    assert not full.feasible and full.certificate.outer_iterations == 20
    assert not cut.feasible and cut.certificate.reason.startswith("stalled in its local try")
    assert cut.certificate.outer_iterations < 20
    ok = generate("circle-swap", seed=7_000_001, n_agents=8)
    Y = ok.straight_line() + np.random.default_rng(1).normal(0.0, 0.02, (ok.n_agents, ok.horizon, 2))
    a = project(ok, Y, method="newton", max_outer=20, time_limit=600.0)
    b = project(ok, Y, method="newton", max_outer=20, stall=(5, 0.5), time_limit=600.0)
    assert a.feasible and b.feasible
    np.testing.assert_array_equal(a.positions, b.positions)
