"""The prioritized planner's search on moves: its transitions against a brute-force reference,
and its plans, which must pass the referee with every limit and margin as they come (no fit)."""
from __future__ import annotations

import numpy as np
import pytest

import planners.classical.prioritized as pp
from pdmsim.constraints import check, second_differences
from pdmsim.generators import generate
from pdmsim.margins import check_with_margins, resolve_margins
from planners.classical.move_space import MoveSpace
from planners.classical.roadmap import RoadmapGroup

from test_prioritized import scenario

WS = np.array([[0.0, 0.0], [1.2, 1.0]])


def test_successors_are_exactly_the_moves_within_the_limit():
    rng = np.random.default_rng(3)
    g = RoadmapGroup.build(WS, rng.uniform(0.2, 1.0, (4, 2)), rng.uniform(0.03, 0.07, 4), (0.02, 0.03),
                           (0.09, 0.1), rng.uniform(0.1, 0.9, (3, 2)), rng=rng)
    accel = 0.04
    space = MoveSpace(g, accel)
    V = g.n_vertices
    moves = rng.choice(len(space.frm), 300, replace=False)
    moves = np.concatenate([moves, np.arange(5)])  # some waits too
    e, b = space.successors(moves)
    got = np.split(np.c_[b, space.excess[e]], np.cumsum([space._cnt[m] for m in moves])[:-1])
    for m, rows in zip(moves, got):
        p, v = space.frm[m], space.to[m]
        # every move out of v: its wait and its candidate edges
        out = np.concatenate([[v], V + np.arange(g.indptr[v], g.indptr[v + 1])])
        dev = np.linalg.norm(g.xy[space.to[out]] - 2 * g.xy[v] + g.xy[p], axis=1)
        want = set(out[dev <= accel].tolist())
        assert set(rows[:, 0].astype(int).tolist()) == want
        exact = np.linalg.norm(g.xy[space.to[rows[:, 0].astype(int)]] - 2 * g.xy[v] + g.xy[p], axis=1)
        assert np.all(rows[:, 1] >= exact - 1e-12) and np.all(rows[:, 1] <= exact * (1 + 1e-6) + 1e-12)
    # asked again, the kept lists are the same
    e2, b2 = space.successors(moves)
    assert np.array_equal(b, b2) and np.array_equal(e, e2)


def moves_plan(scn, **kw):
    res = pp.plan_prioritized(scn, seed=0, time_limit=60, on_moves=True, **kw)
    assert res.solved, res.stats
    assert res.stats["search"] == "moves" and "amax_fit" not in res.stats and "margin_fit" not in res.stats
    return res


@pytest.mark.parametrize("family,n,m,seed", [("obstacle-dense", 4, 20, 0), ("circle-swap", 8, 0, 2),
                                             ("agent-dense", 16, 6, 1)])
def test_plans_on_moves_keep_every_limit_as_they_come(family, n, m, seed):
    scn = generate(family, seed, n_agents=n, n_obstacles=m)
    assert scn.has_amax.all()
    res = moves_plan(scn)
    rep = check_with_margins(scn, res.trajectories)
    assert rep.feasible, rep.details
    acc = np.linalg.norm(second_differences(res.trajectories), axis=-1)
    assert np.all(acc <= scn.accel_limits[:, None] + 1e-9)


def test_capped_starts_keep_the_full_margin_once_left():
    # Starts 1 mm apart (surface to surface), the agents swap sides: each may stand and leave
    # at its capped margin, and must keep the full one everywhere else.
    scn = scenario([[0.3, 0.5], [0.401, 0.5]], [[0.7, 0.5], [0.2, 0.5]], 0.05, 0.5, H=40)
    import dataclasses
    scn = dataclasses.replace(scn, amax=np.full(2, 2.0)).validate()
    res = moves_plan(scn, margin=0.0026)
    assert check_with_margins(scn, res.trajectories, 0.0026).feasible
    # the cap at the starts was needed, and nothing more
    assert not check(scn, res.trajectories, margins=0.0026).feasible
    assert np.all(resolve_margins(scn, 0.0026)[:, 0] < 0.001)


def test_large_fleets_search_on_moves_by_default(monkeypatch):
    scn = generate("obstacle-dense", 4, n_agents=4, n_obstacles=20)
    monkeypatch.setattr(pp, "MOVES_MIN_AGENTS", 4)
    res = pp.plan_prioritized(scn, seed=0, time_limit=60)
    assert res.solved and res.stats["search"] == "moves" and "amax_fit" not in res.stats
    assert check_with_margins(scn, res.trajectories).feasible
    monkeypatch.setattr(pp, "MOVES_MIN_AGENTS", 5)
    res = pp.plan_prioritized(scn, seed=0, time_limit=60)
    assert res.solved and res.stats["search"] == "vertices" and "amax_fit" in res.stats


def test_each_layer_keeps_every_move_once_at_its_least_cost_from_the_least_move_before():
    # The layer's reduction (move_search._cheapest) against sorting by (move, cost, move before):
    # many transitions into few moves, with tied costs, so both tie rules are exercised.
    from planners.classical.move_search import _cheapest

    rng = np.random.default_rng(5)
    S = 500
    best_at, src_at = np.full(S, np.inf), np.full(S, np.iinfo(np.int64).max)
    for _ in range(20):
        src = np.repeat(rng.choice(S, 60, replace=False), 8)  # each move before reaches distinct moves
        b = np.concatenate([rng.choice(S // 5, 8, replace=False) for _ in range(60)])
        cost = rng.integers(0, 4, len(b)) * 0.25
        order = np.lexsort((src, cost, b))
        first = np.ones(len(b), bool)
        first[1:] = b[order][1:] != b[order][:-1]
        want = [x[order][first] for x in (b, cost, src)]
        got = _cheapest(b, cost, src, best_at, src_at)
        for w, g in zip(want, got):
            assert np.array_equal(w, g)
        assert np.all(np.isinf(best_at)) and np.all(src_at == np.iinfo(np.int64).max)  # scratch left clean
