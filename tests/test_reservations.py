"""The prioritized planner's shared structures: roadmap groups cut into class roadmaps, and the
reservation table of fixed agents, each against a brute-force reference on random cases."""
from __future__ import annotations

import numpy as np
import pytest

from pdmsim.geometry import closest_approach, closest_distance_xy
from pdmsim.solvability import segments_free
from planners.classical.reservations import Reservations
from planners.classical.roadmap import EPS, RoadmapGroup
from planners.classical.spacetime import segment_clear

WS = np.array([[0.0, 0.0], [1.5, 1.2]])


def random_group(seed: int) -> tuple[RoadmapGroup, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    oc = rng.uniform(0.2, 1.1, (6, 2))
    orad = rng.uniform(0.03, 0.08, 6)
    special = rng.uniform(0.1, 1.1, (4, 2))
    g = RoadmapGroup.build(WS, oc, orad, (0.02, 0.04), (0.1, 0.115), special, rng=rng)
    return g, oc, orad


def wandering(rng: np.random.Generator, H: int) -> np.ndarray:
    """(H, 2) waypoints that rest and move in random steps (rests give runs of equal steps)."""
    p = rng.uniform(WS[0], WS[1])
    out = [p]
    for _ in range(H - 1):
        if rng.random() < 0.6:
            p = p + rng.normal(size=2) * 0.08
        out.append(p)
    return np.array(out)


def test_closest_distance_xy_is_closest_approach():
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(500, 2)), rng.normal(size=(500, 2))
    b[:50] = a[:50]  # no relative motion
    d, _ = closest_approach(a, b)
    assert np.array_equal(d, closest_distance_xy(a[:, 0], a[:, 1], b[:, 0], b[:, 1]))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_class_roadmap_holds_exactly_the_free_pairs_within_its_step(seed):
    g, oc, orad = random_group(seed)
    for c, s in ((0.02, 0.1), (0.031, 0.108), (0.04, 0.115)):
        rm = g.view(c, s)
        row = np.repeat(np.arange(rm.n_vertices), np.diff(rm.indptr))
        p, q = rm.xy[row], rm.xy[rm.indices]
        assert np.all(np.linalg.norm(q - p, axis=1) <= s)
        assert segments_free(p, q, c, WS, oc, orad).all()
        # every candidate left out is too long or not free with the strict clearance
        kept = np.zeros(len(g.indices), bool)
        kept[rm.entry] = True
        out = np.flatnonzero(~kept)
        pp, qq = g.xy[g.rows[out]], g.xy[g.indices[out]]
        long = np.linalg.norm(qq - pp, axis=1) > s * (1 - 1e-9)
        blocked = ~segments_free(pp, qq, c + EPS, WS, oc, orad)
        special = (g.rows[out] < g.n_special) | (g.indices[out] < g.n_special)
        assert np.all(long | blocked | special)
        # and every kept edge reads the same in the group and in the class roadmap
        assert np.array_equal(g.indices[rm.entry], rm.indices)


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_the_reservation_table_blocks_what_the_direct_test_blocks(seed):
    """Every transition of the group (waits and both directions of each edge) at every step,
    for three clearances: free by the table iff free against each fixed agent directly."""
    g, _, _ = random_group(seed)
    rng = np.random.default_rng(100 + seed)
    H, J = 10, 6
    res = Reservations(g, H)
    trajs = [wandering(rng, H) for _ in range(J)]
    clears = rng.uniform(0.02, 0.04, J)
    for j, (tr, cj) in enumerate(zip(trajs, clears)):
        res.add(tr, cj, j)
    table = res.table()
    row = g.rows
    frm = np.concatenate([g.xy, g.xy[row]])
    to = np.concatenate([g.xy, g.xy[g.indices]])
    blocked_any = False
    for c in (0.02, 0.03, 0.04):
        for t in range(H - 1):
            direct = np.ones(len(frm), bool)
            for tr, cj in zip(trajs, clears):
                direct &= segment_clear(frm, to, tr[t], tr[t + 1], c + cj)
            fast = table[t] >= Reservations.threshold(c)
            assert np.array_equal(fast, direct), (c, t)
            blocked_any |= not direct.all()
    assert blocked_any  # the case tests something


def test_a_transition_at_exactly_its_separation_stays_free():
    """A fixed agent at rest exactly at the separation from a vertex (as capped margins place
    starts and goals) leaves the wait there free; a hair closer blocks it."""
    g, _, _ = random_group(4)
    v = 0  # a special point
    H, c, cj = 6, 0.0286435569, 0.0328085569
    for gap, free in ((c + cj, True), (c + cj - 1e-6, False)):
        res = Reservations(g, H)
        res.add(np.repeat((g.xy[v] + [gap, 0.0])[None], H, axis=0), cj, 0)
        assert bool(res.table()[0, v] >= Reservations.threshold(c)) == free


@pytest.mark.parametrize("seed", [0, 1])
def test_per_step_clearances_are_written_step_by_step(seed):
    """An agent's clearance may change from step to step (a margin capped where it rests at
    its start or goal): each step of the table blocks by that step's clearance, also within a
    rest, whose steps are otherwise written as one run."""
    g, _, _ = random_group(seed)
    rng = np.random.default_rng(200 + seed)
    H, J = 10, 5
    res = Reservations(g, H)
    trajs = [wandering(rng, H) for _ in range(J)]
    trajs[0][3:] = trajs[0][3]  # a rest from waypoint 3 on, its clearance changing within it
    clears = [rng.uniform(0.02, 0.04, H - 1) for _ in range(J)]
    for j, (tr, cj) in enumerate(zip(trajs, clears)):
        res.add(tr, cj, j)
    table = res.table()
    frm = np.concatenate([g.xy, g.xy[g.rows]])
    to = np.concatenate([g.xy, g.xy[g.indices]])
    for c in (0.02, 0.035):
        for t in range(H - 1):
            direct = np.ones(len(frm), bool)
            for tr, cj in zip(trajs, clears):
                direct &= segment_clear(frm, to, tr[t], tr[t + 1], c + cj[t])
            assert np.array_equal(table[t] >= Reservations.threshold(c), direct), (c, t)


def _written(g: RoadmapGroup, H: int, agents: list[tuple[np.ndarray, np.ndarray]]) -> np.ndarray:
    res = Reservations(g, H)
    for j, (tr, cj) in enumerate(agents):
        res.add(tr, cj, j)
    return res.table().copy()


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_a_table_after_a_drop_equals_the_table_of_the_rest(seed):
    """Agents dropped from a written table (some written, some still queued, some added after
    a drop) leave, bit for bit, the table written from the others alone; agents cross and rest
    among each other, so a dropped agent's entries hold others' values too."""
    g, _, _ = random_group(seed)
    rng = np.random.default_rng(300 + seed)
    H, J = 12, 14
    trajs = [wandering(rng, H) for _ in range(J)]
    trajs[1][4:] = trajs[1][4]
    clears = [rng.uniform(0.02, 0.04, H - 1) for _ in range(J)]
    res = Reservations(g, H)
    for k in range(10):
        res.add(trajs[k], clears[k], key=k)
    res.table()
    res.add(trajs[10], clears[10], key=10)  # queued, not written yet
    gone = {int(k) for k in rng.choice(11, 4, replace=False)} | {10}
    res.drop(sorted(gone))
    kept = [k for k in range(11) if k not in gone]
    table = res.table()
    assert table.tobytes() == _written(g, H, [(trajs[k], clears[k]) for k in kept]).tobytes()
    # more agents after the drop, then a second drop (one of them among it)
    for k in (11, 12, 13):
        res.add(trajs[k], clears[k], key=k)
    res.table()
    res.drop([kept[0], 12])
    rest = kept[1:] + [11, 13]
    assert res.table().tobytes() == _written(g, H, [(trajs[k], clears[k]) for k in rest]).tobytes()
    # every agent dropped: the empty table
    res.drop(rest)
    assert np.all(np.isinf(res.table()))


def test_a_drop_past_its_deadline_stops_and_the_next_read_writes_the_rest_afresh():
    """A drop whose deadline has passed raises ``TimeoutError`` before writing anything again;
    the table it leaves is rebuilt on the next read, bit for bit the table of the others."""
    g, _, _ = random_group(1)
    rng = np.random.default_rng(41)
    H = 10
    agents = [(wandering(rng, H), rng.uniform(0.02, 0.04, H - 1)) for _ in range(6)]
    res = Reservations(g, H)
    for k, (tr, cj) in enumerate(agents):
        res.add(tr, cj, key=k)
    res.table()
    with pytest.raises(TimeoutError):
        res.drop([2, 4], deadline=0.0)
    assert not res.ready
    rest = [agents[k] for k in (0, 1, 3, 5)]
    assert res.table().tobytes() == _written(g, H, rest).tobytes()

def test_a_drop_names_agents_in_the_table():
    g, _, _ = random_group(0)
    res = Reservations(g, 6)
    res.add(np.zeros((6, 2)) + 0.5, 0.03, key=0)
    with pytest.raises(ValueError):
        res.add(np.zeros((6, 2)) + 0.5, 0.03, key=0)
    with pytest.raises(KeyError):
        res.drop([1])
