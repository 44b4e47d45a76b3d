"""The prioritized planner's search on moves: its transitions against a brute-force reference,
and its plans, which must pass the referee with every limit and margin as they come (no fit)."""
from __future__ import annotations

import numpy as np
import pytest

import planners.classical.move_repair as move_repair
import planners.classical.prioritized as pp
from pdmsim.constraints import check, closest_approach, second_differences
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
    e, b, n = space.successors(moves)
    got = np.split(np.c_[b, space.excess[e]], np.cumsum(n)[:-1])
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
    e2, b2, _ = space.successors(moves)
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
    # fewer agents than MOVES_MIN_AGENTS stay on vertices: test_pp_dispatch


def test_each_layer_keeps_every_move_once_at_its_least_cost_from_the_least_move_before():
    # The layer's reduction (move_search._cheapest) against sorting by (move, cost, move before):
    # many transitions into few moves, with tied costs, so both tie rules are exercised; the
    # moves before come in order, as a layer lists them.
    from planners.classical.move_search import _cheapest

    rng = np.random.default_rng(5)
    S = 500
    best_at, pos_at = np.full(S, np.inf), np.full(S, np.iinfo(np.int64).max)
    for _ in range(20):
        src = np.repeat(np.sort(rng.choice(S, 60, replace=False)), 8)  # each reaches distinct moves
        b = np.concatenate([rng.choice(S // 5, 8, replace=False) for _ in range(60)])
        cost = rng.integers(0, 4, len(b)) * 0.25
        order = np.lexsort((src, cost, b))
        first = np.ones(len(b), bool)
        first[1:] = b[order][1:] != b[order][:-1]
        want = [x[order][first] for x in (b, cost, src)]
        got = _cheapest(b, cost, src, best_at, pos_at)
        for w, g in zip(want, got):
            assert np.array_equal(w, g)
        assert np.all(np.isinf(best_at)) and np.all(pos_at == np.iinfo(np.int64).max)  # scratch left clean
    assert all(len(x) == 0 for x in _cheapest(np.zeros(0, int), np.zeros(0), np.zeros(0, int), best_at, pos_at))


def test_fleet_order_puts_starts_on_others_lines_first_and_goals_on_them_last():
    from planners.classical.move_plan import fleet_order

    # A (0) crosses B's start (1); D's goal (3) lies on C's line (2); E (4) touches nobody's
    starts = np.array([[0.0, 0.0], [0.5, 0.01], [0.0, 2.0], [0.5, 3.0], [3.0, 3.0]])
    goals = np.array([[1.0, 0.0], [0.5, 1.0], [1.0, 2.0], [0.5, 2.01], [3.0, 4.0]])
    sep = np.full((5, 5), 0.1)
    for perm in (np.arange(5), np.array([4, 3, 2, 1, 0])):
        order = fleet_order(starts, goals, sep, perm).tolist()
        assert order[0] == 1 and order[-1] == 3  # B first, D last
        ties = [k for k in perm.tolist() if k in (0, 2, 4)]
        assert order[1:4] == ties  # the rest as the permutation has them


def test_cost_to_go_matches_its_recursion_and_stays_below_it_outside_a_region():
    from planners.classical.cost_to_go import cost_to_go
    from planners.classical.move_space import MoveAgent
    from planners.classical.reservations import Reservations

    rng = np.random.default_rng(2)
    g = RoadmapGroup.build(WS, rng.uniform(0.2, 1.0, (3, 2)), rng.uniform(0.03, 0.06, 3), (0.03, 0.03),
                           (0.1, 0.1), np.array([[0.1, 0.1], [1.1, 0.9]]), rng=rng)
    space = MoveSpace(g, 0.04)
    V, H = g.n_vertices, 12
    a = MoveAgent(int(g.special[0]), int(g.special[1]), 0.1, 0.04, 0.03, 0.03, 0.03, 0.01)
    res = Reservations(g, H)
    res.add(np.linspace([1.1, 0.1], [0.1, 0.9], H), 0.03, 0)  # one agent across the way
    table = res.table()
    thr = np.full(3, Reservations.threshold(0.03 - 1e-9), np.float32)
    hold = np.ones(H, bool)
    edges = space.edges_of(a)
    C = cost_to_go(space, a, edges, table, thr, hold, H)
    ref = np.full((H, V), np.inf)
    ref[H - 1, a.goal] = 0.0
    for t in range(H - 2, -1, -1):
        for v in range(V):
            best = a.wait_cost + ref[t + 1, v] if table[t, v] >= thr[0] else np.inf
            for p in range(g.indptr[v], g.indptr[v + 1]):
                if edges[p] and table[t, V + p] >= thr[0]:
                    best = min(best, g.lengths[p] + ref[t + 1, g.indices[p]])
            ref[t, v] = best
        ref[t, a.goal] = 0.0
    assert np.allclose(C, ref, rtol=0, atol=1e-12) and np.array_equal(np.isinf(C), np.isinf(ref))
    h = space.fields(a)[0]
    region = rng.random(V) < 0.5
    region[[a.start, a.goal]] = True
    Cr = cost_to_go(space, a, edges, table, thr, hold, H, region=region, outside=h)
    assert np.all(Cr <= C + 1e-12) and np.all(Cr[:, ~region] == h[~region])


def test_an_agent_with_no_path_is_repaired_in_place_and_the_plan_passes_the_referee(monkeypatch):
    """Narrow corridors on moves: in the first order an agent finds no path, and its path alone
    crosses 3 of the 7 agents planned, more than BLOCKER_SHARE of them: the repair is refused
    (its reason in the stats) and the order restarts. With the share lifted those 3 are dropped
    and planned again after it (no restart), and the plan passes the referee with the margins.
    Without repairs the same order restarts."""
    scn = generate("narrow-corridor", 29, n_agents=8)
    res = moves_plan(scn)
    assert res.stats["repairs"] == 0 and res.stats["unrepaired"] == 1 and res.stats["restarts"] == 1
    assert res.stats["unrepaired_why"] == "agent 0: 3 blockers of 7 agents planned"
    assert check_with_margins(scn, res.trajectories).feasible
    monkeypatch.setattr(move_repair, "BLOCKER_SHARE", 1.0)
    res = moves_plan(scn)
    assert res.stats["repairs"] >= 1 and res.stats["replanned"] >= 1 and res.stats["restarts"] == 0
    assert check_with_margins(scn, res.trajectories).feasible
    acc = np.linalg.norm(second_differences(res.trajectories), axis=-1)
    assert np.all(acc <= scn.accel_limits[:, None] + 1e-9)
    monkeypatch.setattr(move_repair, "REPAIRS_PER_AGENT", 0)
    res = moves_plan(scn)
    assert res.stats["repairs"] == 0 and res.stats["restarts"] >= 1


def test_distance_fields_take_only_the_kept_edges_and_the_start_field_is_kept_per_agent():
    import heapq

    from planners.classical.move_space import MoveAgent

    rng = np.random.default_rng(4)
    g = RoadmapGroup.build(WS, rng.uniform(0.2, 1.0, (3, 2)), rng.uniform(0.03, 0.06, 3), (0.03, 0.03),
                           (0.1, 0.1), np.array([[0.1, 0.1], [1.1, 0.9]]), rng=rng)
    space = MoveSpace(g, 0.04)
    V = g.n_vertices
    a = MoveAgent(int(g.special[0]), int(g.special[1]), 0.1, 0.04, 0.03, 0.03, 0.03, 0.01)

    def reference(edges, source):  # Dijkstra over the kept edges only
        d = np.full(V, np.inf)
        d[source], heap = 0.0, [(0.0, source)]
        while heap:
            dv, v = heapq.heappop(heap)
            if dv > d[v]:
                continue
            for p in range(g.indptr[v], g.indptr[v + 1]):
                u = g.indices[p]
                if edges[p] and dv + g.lengths[p] < d[u]:
                    d[u] = dv + g.lengths[p]
                    heapq.heappush(heap, (d[u], u))
        return d

    edges = space.edges_of(a)
    free = rng.random(len(space.frm)) < 0.9  # some waits and moves held
    free[[a.start, a.goal]] = True
    kept = edges & free[V:] & free[g.rows] & free[g.indices]
    assert 0 < kept.sum() < edges.sum()
    assert not np.array_equal(reference(kept, a.goal), reference(edges, a.goal))  # the held moves matter
    for got, want in ((space.fields(a)[0], reference(edges, a.goal)),
                      (space.fields(a, free)[0], reference(kept, a.goal)),
                      (space.fields(a, None, kept, source=a.start)[0], reference(kept, a.start)),
                      (space.fields(a)[0], reference(edges, a.goal))):  # the matrix is set anew each call
        assert np.allclose(got, want, rtol=0, atol=1e-12) and np.array_equal(np.isinf(got), np.isinf(want))
    d_s = space.from_start(a)
    assert np.allclose(d_s, reference(edges, a.start), rtol=0, atol=1e-12) and not d_s.flags.writeable
    assert space.from_start(a) is d_s


def test_a_path_around_no_agent_that_crosses_none_is_taken_with_nothing_dropped(monkeypatch):
    """Where an agent's search around the planned agents stops (here: its first search told it
    ran out of its budget) and its path around no agent crosses none of them, the agent takes
    that path: no restart, no agent dropped, and the plan passes the referee with the margins."""
    from planners.classical.move_plan import MovePlanner
    from planners.classical.spacetime import SearchResult

    scn = generate("obstacle-dense", 0, n_agents=4, n_obstacles=20)
    real, cut = MovePlanner.search, []

    def search(self, i, traj, done):
        if len(done) == 1 and not cut:  # the second agent's first search
            cut.append(i)
            return SearchResult(None, 0, "search budget"), None
        return real(self, i, traj, done)

    monkeypatch.setattr(MovePlanner, "search", search)
    res = moves_plan(scn)
    assert cut and res.stats["restarts"] == 0 and res.stats["reused"] == 0
    assert res.stats["repairs"] == res.stats["replanned"] == res.stats["unrepaired"] == 0
    assert check_with_margins(scn, res.trajectories).feasible


def test_an_agent_with_no_path_even_around_no_agent_ends_the_plan_at_once(monkeypatch):
    """Where an agent finds no path around the planned agents nor around none, even with no
    agent waiting at its start (here: each of its searches told it ran out of its budget), and
    has no path kept from an earlier attempt, the plan fails at once with that reason: no order
    can give it a path. Where only the search with the others waiting fails, the plan goes on
    (tests/test_pp_waiting.py)."""
    from planners.classical.move_plan import MovePlanner
    from planners.classical.spacetime import SearchResult

    scn = generate("obstacle-dense", 0, n_agents=4, n_obstacles=20)
    search, alone, stuck, asked = MovePlanner.search, MovePlanner.alone, [], []

    def no_search(self, i, traj, done):
        if len(done) == 1 and not stuck:  # the second agent in the first order
            stuck.append(i)
        if i in stuck:
            return SearchResult(None, 0, "search budget"), None
        return search(self, i, traj, done)

    def no_path_alone(self, i, waiting):
        if i in stuck:
            asked.append(waiting)
            return SearchResult(None, 0, "search budget"), None
        return alone(self, i, waiting)

    monkeypatch.setattr(MovePlanner, "search", no_search)
    monkeypatch.setattr(MovePlanner, "alone", no_path_alone)
    res = pp.plan_prioritized(scn, seed=0, time_limit=60, on_moves=True)
    assert asked == [True, False]  # with the others waiting at their starts, then with nobody
    assert not res.solved and res.stats["restarts"] == 0 and res.stats["unrepaired"] == 1
    assert res.stats["reason"] == (f"agent {stuck[0]}: no path even with no other agent planned or waiting "
                                   "(search budget)")
