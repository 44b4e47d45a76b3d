"""The repair's order of work: when the local try runs, and the re-route's hard stop."""
from __future__ import annotations

import time

import numpy as np
import pytest

from pdmsim.constraints import check
from pdmsim.bench.suites import load_suite
from pdmsim.generators import generate
from pdmsim.margins import check_with_margins
from pdmsim.scenario import Scenario
from planners.projection.api import problem_of, scaled
from planners.projection.methods import NewtonSolver
from planners.registry import plan
from planners.crowd import CROWD_PARTNERS, crowd
from planners.repair import RepairPolicy, finished_verdict, repair
from planners.reroute import clustered_agents, reroute


def cylinder_start(horizon: int = 30) -> Scenario:
    """One disc (r 0.05, vmax 0.5, dt 0.1) whose start is 1 mm from a cylinder at (0.5, 0.5),
    r 0.1, heading right to (0.9, 0.5)."""
    return Scenario("capped", "test", np.array([[0.0, 0.0], [1.0, 1.0]]), horizon, 0.1, np.array([[0.651, 0.5]]),
                    np.array([[0.9, 0.5]]), np.array([0.05]), np.array([0.5]), np.array([[0.5, 0.5]]),
                    np.array([0.1])).validate()


def _noisy(scn, seed: int, sigma: float = 0.02) -> np.ndarray:
    return scn.straight_line() + np.random.default_rng(seed).normal(0.0, sigma, (scn.n_agents, scn.horizon, 2))


def test_an_input_with_most_agents_in_cylinder_clusters_is_re_routed_without_a_local_try():
    # Obstacle-dense seed 0, 4 agents: the noisy straight line runs 3 of the 4 agents deep
    # through cylinder clusters. The default repair spends no outer iteration on the input's
    # own projection there; without the rule the local try runs first (up to its 20).
    scn = generate("obstacle-dense", 0, n_agents=4, n_obstacles=20)
    X = _noisy(scn, 1000)
    prob, _ = problem_of(scn, None)
    assert len(clustered_agents(prob, scaled(prob, X, "m"), depth=prob.r.min())) > scn.n_agents / 2
    res = repair(scn, X, method="newton", time_limit=600.0)
    first = res.certificate.attempts[0]
    assert first["start"] == "input" and first["outer"] == 0 and not first["certified"]
    assert res.feasible and res.certificate.start == "rerouted" and check(scn, res.positions).feasible
    old = repair(scn, X, method="newton", time_limit=600.0, policy=RepairPolicy(crowded_share=None))
    assert old.certificate.attempts[0]["outer"] > 0


def test_a_few_clustered_agents_keep_the_local_try():
    # Obstacle-dense seed 4, 8 agents: three of them thread a cluster (not more than half):
    # the local try runs first, as before the rule.
    scn = generate("obstacle-dense", 4, n_agents=8, n_obstacles=20)
    X = _noisy(scn, 1004)
    prob, _ = problem_of(scn, None)
    n = len(clustered_agents(prob, scaled(prob, X, "m"), depth=prob.r.min()))
    assert 0 < n <= scn.n_agents / 2
    res = repair(scn, X, method="newton", time_limit=600.0)
    assert res.certificate.attempts[0]["start"] == "input" and res.certificate.attempts[0]["outer"] > 0


def test_the_re_route_stops_at_its_deadline():
    # A deadline already passed: no agent is searched, the plan comes back as it went in
    # (pinned); with no deadline the same call moves the clustered agents.
    scn = generate("obstacle-dense", 0, n_agents=4, n_obstacles=20)
    prob, _ = problem_of(scn, None)
    Y = scaled(prob, _noisy(scn, 1000), "m")
    agents = clustered_agents(prob, Y, depth=prob.r.min())
    assert len(agents)
    np.testing.assert_array_equal(reroute(prob, Y, agents, deadline=time.perf_counter() - 1.0), prob.pin(Y))
    moved = reroute(prob, Y, agents)
    assert not np.allclose(moved[agents], Y[agents])


def test_where_no_start_certifies_the_least_violated_projection_is_returned():
    # Obstacle-dense seed 36: a maze of clusters whose gaps are narrower than an agent; without
    # the prioritized start nothing certifies. The result is not the untouched input (the
    # local try is skipped there) but the re-routed projection that ended least violated.
    scn = generate("obstacle-dense", 36, n_agents=4, n_obstacles=20)
    X = _noisy(scn, 1036)
    prob, _ = problem_of(scn, 0.0)
    res = repair(scn, X, method="newton", margin=0.0, time_limit=600.0, policy=RepairPolicy(prioritized=False))
    c = res.certificate
    assert not res.feasible and not check(scn, res.positions).feasible
    assert c.attempts[0]["outer"] == 0 and c.start == "rerouted"
    assert c.max_violation < prob.verdict(X)[1]
    assert c.max_violation == pytest.approx(prob.verdict(res.positions)[1])


def test_crowd_counts_the_robots_each_path_overlaps():
    # A circle swap of 8: every straight line crosses the centre, so every pair overlaps
    # there (7 others each). Two agents: their lines cross (1 each); with one held at its start
    # (its goal missed, which the crowd does not look at) they never meet (0).
    scn = generate("circle-swap", 0, n_agents=8)
    prob, _ = problem_of(scn, None)
    X = scn.straight_line()
    assert crowd(prob, scaled(prob, X, "m")) == pytest.approx(7.0)
    two = generate("circle-swap", 0, n_agents=2)
    prob2, _ = problem_of(two, None)
    held = two.straight_line()
    held[1, :-1] = two.starts[1]
    held[1, -1] = two.starts[1]
    assert crowd(prob2, scaled(prob2, two.straight_line(), "m")) == pytest.approx(1.0)
    assert crowd(prob2, scaled(prob2, held, "m")) == pytest.approx(0.0)


def test_a_crowd_gets_the_prioritized_start_before_the_re_routed_ones():
    # Obstacle-dense seed 0, 4 agents: the re-route starts from the noisy input, whose robots
    # overlap 1.5 others each. Under the default limit (5) the re-routed start goes first and
    # certifies. With the limit below the crowd the prioritized plan is made first (no pull),
    # the re-routed start still runs and, certified, is the result (nearer the input);
    # without re-routing the prioritized plan itself is (outside a crowd it is pulled). The
    # certificate says which.
    scn = generate("obstacle-dense", 0, n_agents=4, n_obstacles=20)
    X = _noisy(scn, 1000)
    prob, _ = problem_of(scn, None)
    assert 0 < crowd(prob, scaled(prob, X, "m")) < CROWD_PARTNERS
    res = repair(scn, X, method="newton", time_limit=600.0)
    assert res.certificate.start == "rerouted"
    assert res.certificate.extra["repair"]["order"] == ["rerouted", "prioritized"]
    assert [a["start"] for a in res.certificate.attempts] == ["input", "rerouted"]
    first = repair(scn, X, method="newton", time_limit=600.0, policy=RepairPolicy(crowd_partners=1.0))
    c = first.certificate
    assert c.extra["repair"]["order"] == ["prioritized", "rerouted"] and c.extra["repair"]["crowd_at"] == "crowd_start"
    assert c.extra["repair"]["crowd_start"] > 1.0
    assert [(a["start"], a["method"]) for a in c.attempts] == [("input", "newton"), ("prioritized", "pp"),
                                                              ("rerouted", "newton")]
    assert first.feasible and c.start == "rerouted" and c.distance == pytest.approx(res.certificate.distance)
    # without a re-route there is nothing to put the prioritized plan before: pulled as always
    alone = repair(scn, X, method="newton", time_limit=600.0,
                   policy=RepairPolicy(crowd_partners=1.0, reroute=False, local_outer=0)).certificate
    assert alone.start == "prioritized" and "crowd_at" not in alone.extra["repair"]
    assert ("prioritized", "newton") in [(a["start"], a["method"]) for a in alone.attempts]


def test_in_a_crowd_whose_re_routed_try_fails_within_its_budget_the_prioritized_plan_comes_as_it_is():
    # Obstacle-dense seed 36 at margin 0: a maze of clusters where no re-routed start
    # certifies. Outside a crowd the prioritized plan is pulled towards the input; in one
    # (the limit at 0) it is made first and, the re-routed start failing within its budget,
    # returned unpulled.
    scn = generate("obstacle-dense", 36, n_agents=4, n_obstacles=20)
    X = _noisy(scn, 1036)
    pulled = repair(scn, X, method="newton", margin=0.0, time_limit=600.0).certificate
    assert pulled.start == "prioritized" and ("prioritized", "newton") in [(a["start"], a["method"]) for a in pulled.attempts]
    res = repair(scn, X, method="newton", margin=0.0, time_limit=600.0, policy=RepairPolicy(crowd_partners=0.0))
    c = res.certificate
    assert res.feasible and c.start == "prioritized" and check(scn, res.positions).feasible
    # no projection made the plan returned: no iterations, no solver details of another try
    assert (c.outer_iterations, c.inner_iterations) == (0, 0) and set(c.extra) == {"seed", "repair"}
    kinds = [(a["start"], a["method"]) for a in c.attempts]
    assert kinds[:2] == [("input", "newton"), ("prioritized", "pp")] and ("rerouted", "newton") in kinds
    assert ("prioritized", "newton") not in kinds and c.distance > pulled.distance
    # with the prioritized plan in hand, one re-routed try within its outer budget
    tries = [a for a in c.attempts if a["start"] == "rerouted"]
    assert len(tries) == 1 and 0 < tries[0]["outer"] <= RepairPolicy().crowd_reroute_outer
    short = repair(scn, X, method="newton", margin=0.0, time_limit=600.0,
                   policy=RepairPolicy(crowd_partners=0.0, crowd_reroute_outer=3)).certificate
    assert [a["outer"] for a in short.attempts if a["start"] == "rerouted"] == [3] and short.start == "prioritized"
    both = repair(scn, X, method="newton", margin=0.0, time_limit=600.0,
                  policy=RepairPolicy(crowd_partners=0.0, crowd_reroute_outer=None)).certificate
    # no crowd budget: each re-routed try runs past it, to the method's own end (stall or budget)
    outers = [a["outer"] for a in both.attempts if a["start"] == "rerouted"]
    assert len(outers) == 2 and all(RepairPolicy().crowd_reroute_outer < n <= NewtonSolver.MAX_OUTER for n in outers)


def test_a_crowd_seen_first_at_the_re_routed_start_gets_the_prioritized_plan_before_its_projection():
    # OD1-00's straight line: the local try (20 outer iterations) leaves no robot overlapping
    # another, and the re-routed start has 2 overlapping pairs (1 other robot each on
    # average). With the limit at 0.5 the crowd is seen at the re-routed start: the
    # prioritized plan is made then, before that start is projected, and the re-routed
    # projection, certified, is still the result.
    scn = load_suite("OD1").scenarios[0]
    X = scn.straight_line()
    res = repair(scn, X, method="newton", time_limit=600.0, policy=RepairPolicy(crowd_partners=0.5))
    c = c0 = res.certificate
    rec = c.extra["repair"]
    assert rec["crowd_start"] <= 0.5 < rec["crowd_rerouted"] and rec["crowd_at"] == "crowd_rerouted"
    assert [(a["start"], a["method"]) for a in c.attempts] == [("input", "newton"), ("prioritized", "pp"),
                                                              ("rerouted", "newton")]
    assert res.feasible and c.start == "rerouted"
    plain = repair(scn, X, method="newton", time_limit=600.0).certificate
    assert plain.extra["repair"]["order"] == ["rerouted", "prioritized"] and "crowd_at" not in plain.extra["repair"]
    assert [a["start"] for a in plain.attempts] == ["input", "rerouted"] and plain.distance == pytest.approx(c0.distance)


def test_a_prioritized_plan_that_waits_at_a_capped_endpoint_is_judged_with_its_rests():
    # One disc whose start is 1 mm from a cylinder (below its 2.6 mm margin): a plan that
    # waits there passes the referee with the margins of its rest (it runs without contact)
    # but not with the projection's plan-independent margins, which allow no wait there.
    scn = cylinder_start()
    wait = scn.straight_line()
    wait[0, :6] = scn.starts[0]
    wait[0, 5:] = scn.starts[0] + np.linspace(0.0, 1.0, 25)[:, None] * (scn.goals[0] - scn.starts[0])
    prob, _ = problem_of(scn, None)
    assert not prob.verdict(wait)[0]
    feas, viol, M = finished_verdict(scn, wait)
    assert feas and viol <= 1e-6 and np.all(M <= prob.margins) and M.min() < prob.margins.min() + 1e-12
    assert check_with_margins(scn, wait).feasible
    # a plan that moves 0.5 mm off the start while the cylinder is that close is still refused
    hover = wait.copy()
    hover[0, 1:5] += [0.0005, 0.0]
    assert not finished_verdict(scn, hover)[0]


def test_in_a_crowd_whose_prioritized_plan_fails_the_re_routed_try_still_runs_and_the_least_violated_plan_comes():
    # Narrow corridor of 8, seed 2: the prioritized planner's first priority order fails, so
    # with no restart allowed (a count budget) it gives no plan. In a crowd (the limit at 0)
    # the re-routed try still runs after it, and the result, certified by nothing, is the
    # least violated plan the repair saw, never more violated than the input.
    scn = generate("narrow-corridor", 2, n_agents=8)
    X = scn.straight_line()
    prob, _ = problem_of(scn, None)
    policy = RepairPolicy(crowd_partners=0.0, local_outer=1, clustered_outer=None, crowd_reroute_outer=3,
                          restarts_per_agent=0)
    res = repair(scn, X, method="newton", time_limit=600.0, policy=policy)
    c = res.certificate
    assert not res.feasible and not c.feasible and not c.timed_out
    kinds = [(a["start"], a["method"], a["certified"]) for a in c.attempts]
    assert kinds == [("input", "newton", False), ("prioritized", "pp", False), ("rerouted", "newton", False)]
    assert "after 0 restarts" in c.attempts[1]["reason"]
    seen = c.extra["repair"]["seen"]
    # local try, re-routed try, the input as given
    assert [(kind, projected) for kind, projected, _ in seen] == [("input", True), ("rerouted", True),
                                                                  ("input", False)]
    assert c.max_violation == min(v for _, _, v in seen) < prob.verdict(X)[1]
    assert c.start == seen[[v for _, _, v in seen].index(c.max_violation)][0]
    assert c.max_violation == pytest.approx(prob.verdict(res.positions)[1])


def test_a_repair_never_returns_a_plan_more_violated_than_its_input():
    # A pp plan with one waypoint moved 1 cm: slightly infeasible. With no time at all (the
    # deadline already passed) the local try is its smoothed start, which cuts pp's corners
    # into the cylinders' margins and is more violated than the input: the input comes back.
    scn = generate("obstacle-dense", 3, n_agents=4, n_obstacles=20)
    prob, _ = problem_of(scn, None)
    X = plan("pp", scn, seed=0).trajectories.copy()
    X[2, 20, 1] += 0.01
    feasible, v_in = prob.verdict(X)
    assert not feasible and 0 < v_in < 0.005
    res = repair(scn, X, deadline=time.perf_counter() - 1.0)
    c = res.certificate
    assert not res.feasible and c.timed_out and c.start == "input"
    seen = c.extra["repair"]["seen"]
    # the local try (projected), then the input as given
    assert seen[0][:2] == ["input", True] and seen[0][2] > v_in and seen[-1] == ["input", False, c.max_violation]
    assert c.max_violation == pytest.approx(v_in)
    # the certificate says it is the input as given, with none of the local try's solver details
    assert "the input as given" in c.reason and c.outer_iterations == 0 and c.inner_iterations == 0
    assert set(c.extra) == {"seed", "repair"}
    np.testing.assert_allclose(res.positions, X, atol=1e-12)


def test_a_negative_restart_budget_is_rejected():
    with pytest.raises(ValueError, match="restarts_per_agent"):
        RepairPolicy(restarts_per_agent=-1)


def test_without_unprojected_plans_the_least_violated_projection_comes_even_above_the_input():
    # As the test above, with judge_unprojected off (PDM's sampling loop): the local try's
    # result comes back though the input is less violated, and only projections were compared.
    scn = generate("obstacle-dense", 3, n_agents=4, n_obstacles=20)
    prob, _ = problem_of(scn, None)
    X = plan("pp", scn, seed=0).trajectories.copy()
    X[2, 20, 1] += 0.01
    v_in = prob.verdict(X)[1]
    res = repair(scn, X, deadline=time.perf_counter() - 1.0, policy=RepairPolicy(judge_unprojected=False))
    c = res.certificate
    assert not res.feasible and c.start == "input" and c.max_violation > v_in
    assert all(projected for _, projected, _ in c.extra["repair"]["seen"])
    assert not np.allclose(res.positions, X, atol=1e-6)  # the local try's plan, not the input
