"""The crowd's re-routed try and its work budget (``RepairPolicy.crowd_reroute_work``)."""
from __future__ import annotations

import numpy as np
import pytest

from pdmsim.bench.suites import load_suite
from pdmsim.constraints import check
from pdmsim.generators import generate
from planners.projection.api import problem_of, scaled
from planners.crowd import CROWD_REROUTE_OUTER, CROWD_REROUTE_WORK, CROWD_SEARCH_WORK, crowd, crowd_work, overlaps
from planners.repair import RepairPolicy, repair
from planners.reroute import clustered_agents, search_work


def _noisy(scn, seed: int, sigma: float = 0.02) -> np.ndarray:
    return scn.straight_line() + np.random.default_rng(seed).normal(0.0, sigma, (scn.n_agents, scn.horizon, 2))


def _kinds(cert) -> list:
    return [(a["start"], a["method"]) for a in cert.attempts]


def test_overlaps_count_the_crowd_and_its_overlapping_segment_pairs():
    # A circle swap of 8: every pair of straight lines meets at the centre (7 others each), in
    # at least one interval each; two robots of which one stays at its start never meet.
    scn = generate("circle-swap", 0, n_agents=8)
    prob, _ = problem_of(scn, None)
    Y = scaled(prob, scn.straight_line(), "m")
    partners, segments = overlaps(prob, Y)
    assert partners == pytest.approx(crowd(prob, Y)) == pytest.approx(7.0)
    assert segments >= 28 and isinstance(segments, int)
    assert crowd_work(50, segments) == 50 * segments
    two = generate("circle-swap", 0, n_agents=2)
    prob2, _ = problem_of(two, None)
    held = np.repeat(two.starts[:, None], two.horizon, axis=1)
    held[0] = two.straight_line()[0]
    assert overlaps(prob2, scaled(prob2, held, "m")) == (0.0, 0)


def test_a_crowds_re_routed_try_is_made_only_within_its_work_limits():
    # Obstacle-dense seed 0, 4 agents, the crowd limit at 1 (its robots overlap 1.5 others each):
    # the prioritized plan first, then the one re-routed try, which certifies and is the
    # result. The try's two parts are estimated before each runs: the re-route search (agents
    # x grid cells) and the projection (its outer budget x the overlapping segment pairs of
    # the re-routed start). With each limit at its estimate the try is made; one below it, the
    # try stops there and the prioritized plan is the result as it came.
    scn = generate("obstacle-dense", 0, n_agents=4, n_obstacles=20)
    X = _noisy(scn, 1000)
    prob, _ = problem_of(scn, None)

    def run(**kw):
        return repair(scn, X, method="newton", time_limit=600.0, policy=RepairPolicy(crowd_partners=1.0, **kw))

    made = run()
    rec = made.certificate.extra["repair"]
    search, work = rec["crowd_search_work"], rec["crowd_work"]
    assert rec["crowd_at"] == "crowd_start" and "crowd_try" not in rec
    assert (rec["crowd_search_work_limit"], rec["crowd_work_limit"]) == (CROWD_SEARCH_WORK, CROWD_REROUTE_WORK)
    cells = search_work(prob, np.arange(1))  # the grid's cells: the search's work per agent
    assert 0 < search <= scn.n_agents * cells and search % cells == 0
    assert 0 < work <= CROWD_REROUTE_WORK and work % CROWD_REROUTE_OUTER == 0
    assert made.feasible and made.certificate.start == "rerouted"
    at = run(crowd_search_work=search, crowd_reroute_work=work).certificate
    assert _kinds(at) == [("input", "newton"), ("prioritized", "pp"), ("rerouted", "newton")]
    assert at.start == "rerouted" and at.distance == pytest.approx(made.certificate.distance)
    for kw, part in (({"crowd_reroute_work": work - 1}, "its projection"),
                     ({"crowd_search_work": search - 1}, "the re-route search")):
        res = run(**kw)
        c = res.certificate
        assert _kinds(c) == [("input", "newton"), ("prioritized", "pp")]
        assert res.feasible and c.start == "prioritized" and check(scn, res.positions).feasible
        assert c.extra["repair"]["crowd_try"].startswith(f"skipped: {part}") and c.extra["repair"]["order"] == ["prioritized"]
        assert "work limit" in c.reason and (c.outer_iterations, c.inner_iterations) == (0, 0)
        # a search not made leaves no re-routed start to estimate
        assert ("crowd_work" in c.extra["repair"]) == (part == "its projection")
    # the projection's estimate scales with the try's outer budget; without limits there is no rule
    short = run(crowd_reroute_outer=10, crowd_reroute_work=work - 1).certificate
    assert short.extra["repair"]["crowd_work"] * CROWD_REROUTE_OUTER == work * 10 and short.start == "rerouted"
    free = run(crowd_search_work=None, crowd_reroute_work=None).certificate
    assert not {"crowd_work", "crowd_search_work"} & set(free.extra["repair"]) and free.start == "rerouted"


def test_a_crowd_seen_at_the_re_routed_start_over_the_work_limit_leaves_that_start_unprojected():
    # OD1-00's straight line with the crowd limit at 0.5: the crowd is seen at the re-routed
    # start, after the re-route search. With no work allowed for its projection that start
    # is not projected; the prioritized plan is the result.
    scn = load_suite("OD1").scenarios[0]
    X = scn.straight_line()
    res = repair(scn, X, method="newton", time_limit=600.0,
                 policy=RepairPolicy(crowd_partners=0.5, crowd_reroute_work=0))
    c = res.certificate
    rec = c.extra["repair"]
    assert rec["crowd_at"] == "crowd_rerouted" and rec["crowd_work"] > 0 and rec["crowd_try"].startswith("skipped")
    assert "crowd_search_work" not in rec  # the search came before the crowd was seen
    assert _kinds(c) == [("input", "newton"), ("prioritized", "pp")]
    assert res.feasible and c.start == "prioritized"


def test_a_negative_work_limit_is_rejected():
    with pytest.raises(ValueError, match="crowd_reroute_work"):
        RepairPolicy(crowd_reroute_work=-1)
    with pytest.raises(ValueError, match="crowd_search_work"):
        RepairPolicy(crowd_search_work=-1)


def test_the_shipped_search_limit_admits_a_128_robot_crowd_and_not_a_256_robot_one():
    # The straight lines of SCALE128-00 and SCALE256-00 (the local try is skipped on both: most
    # robots run through cylinder clusters, which the re-route would search): the 128-robot
    # crowd's search is made, the 256-robot one's is not (docs/projection.md has the try's
    # measured costs at both sizes, its projection's estimates among them).
    for suite, admitted in (("SCALE128", True), ("SCALE256", False)):
        scn = load_suite(suite).scenarios[0]
        prob, _ = problem_of(scn, None)
        Y = scaled(prob, scn.straight_line(), "m")
        assert crowd(prob, Y) > RepairPolicy().crowd_partners
        agents = clustered_agents(prob, Y, depth=prob.r.min())
        assert len(agents) > scn.n_agents / 2
        assert (search_work(prob, agents) <= CROWD_SEARCH_WORK) == admitted
