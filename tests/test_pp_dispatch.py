"""Which search ``plan_prioritized`` picks by default (``on_moves=None``): a crowd of agents with
amax on moves from the start, no fit; a few agents, or agents without amax, on vertices."""
from __future__ import annotations

import dataclasses

import planners.classical.prioritized as pp
from pdmsim.generators import generate
from pdmsim.margins import check_with_margins


def test_a_crowd_with_amax_is_searched_on_moves_and_passes_as_it_comes():
    # 24 agents among 9 cylinders in a 1.22 m square: the agent-dense densities of the scale suites
    scn = generate("agent-dense", 0, n_agents=24, n_obstacles=9)
    assert scn.has_amax.all() and scn.n_agents >= pp.MOVES_MIN_AGENTS
    res = pp.plan_prioritized(scn, seed=0, time_limit=60)
    assert res.solved, res.stats
    assert res.stats["search"] == "moves"
    assert "amax_fit" not in res.stats and "margin_fit" not in res.stats and "fit_fallback" not in res.stats
    assert check_with_margins(scn, res.trajectories).feasible


def test_a_few_agents_are_searched_on_vertices_and_fitted():
    scn = generate("obstacle-dense", 0, n_agents=4, n_obstacles=20)
    res = pp.plan_prioritized(scn, seed=0, time_limit=60)
    assert res.solved, res.stats
    assert res.stats["search"] == "vertices" and "amax_fit" in res.stats
    assert check_with_margins(scn, res.trajectories).feasible


def test_a_crowd_without_amax_stays_on_vertices():
    # the search on moves needs every agent's acceleration limit; without one there is no fit either
    scn = dataclasses.replace(generate("agent-dense", 0, n_agents=24, n_obstacles=9), amax=None)
    res = pp.plan_prioritized(scn, seed=0, time_limit=60)
    assert res.solved, res.stats
    assert res.stats["search"] == "vertices" and "amax_fit" not in res.stats
    assert check_with_margins(scn, res.trajectories).feasible


def test_a_crowd_reaches_a_local_repair_at_the_shipped_constants_and_the_plan_passes():
    # 40 agents among 15 cylinders: in the first order one agent finds no path around those
    # planned before it; the few agents its path crosses are planned again after it, no restart
    scn = generate("agent-dense", 5, n_agents=40, n_obstacles=15)
    res = pp.plan_prioritized(scn, seed=0, time_limit=60)
    assert res.solved, res.stats
    assert res.stats["search"] == "moves" and res.stats["restarts"] == 0
    assert res.stats["repairs"] >= 1 and res.stats["replanned"] >= 1
    assert check_with_margins(scn, res.trajectories).feasible
