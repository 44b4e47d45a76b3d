"""The repair's order of work: when the local try runs, and the re-route's hard stop."""
from __future__ import annotations

import time

import numpy as np
import pytest

from pdmsim.constraints import check
from pdmsim.generators import generate
from planners.projection.api import problem_of, scaled
from planners.repair import RepairPolicy, repair
from planners.reroute import clustered_agents, reroute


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
