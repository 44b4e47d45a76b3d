"""The projection's kept near pairs (planners/projection/near_pairs.py) are the referee's active sets."""
import numpy as np

import planners.projection.near_pairs as mod
from pdmsim.active_sets import near_agent_pairs
from pdmsim.generators import generate
from planners.projection.near_pairs import KEPT_MARGINS, SAFETY, SKIN_SHARE, NearPairs
from planners.projection.problem import Problem


def _same(a, b):
    return all(np.array_equal(x, y) for x, y in zip(a, b))


def _count_searches(monkeypatch) -> list:
    """Each new search of NearPairs appends to the returned list."""
    searched = []
    monkeypatch.setattr(mod, "near_agent_pairs", lambda *a: searched.append(1) or near_agent_pairs(*a))
    return searched


def test_kept_pairs_equal_a_fresh_search_through_small_and_large_moves(monkeypatch):
    """At every plan of a sequence -- moves within the skin (the kept set is re-tested), a
    move beyond it (a new search), a move that brings pairs together -- the pairs, their
    order and the margins' sets are exactly near_agent_pairs'; a pair that comes near only
    after the search is found."""
    scn = generate("agent-dense", seed=5, n_agents=48, n_obstacles=0)
    prob = Problem(scn, np.full(scn.n_agents, 0.005))
    near = NearPairs(prob.R)
    rng = np.random.default_rng(1)
    Y = prob.to_scaled(scn.straight_line())
    searched = _count_searches(monkeypatch)
    for step, sigma in enumerate([0.0, 1e-4, 1e-3, 2e-3, 0.05, 1e-3, 0.0]):
        Y = Y + rng.normal(0.0, sigma, Y.shape)
        for margin in (prob.reach, 0.0):
            assert _same(near(Y, margin), near_agent_pairs(Y, prob.R, margin)), (step, margin)
    # two agents moved onto each other's path after the last search: found all the same
    Z = Y.copy()
    h, i, j = near(Z, 0.0)
    far = [(a, b) for a in range(5) for b in range(a + 1, 48) if not np.any((i == a) & (j == b))]
    a, b = far[0]
    Z[b, 10:12] = Z[a, 10:12] + 1e-4
    assert _same(near(Z, 0.0), near_agent_pairs(Z, prob.R, 0.0))
    assert np.any((near(Z, 0.0)[1] == a) & (near(Z, 0.0)[2] == b))
    assert 2 <= len(searched) < 16  # kept sets were re-tested, and searched again after the large moves


def _two_agents(gap: float, r: float = 0.05, H: int = 4) -> np.ndarray:
    """(2, H, 2): two agents standing still, their discs ``gap`` apart along x."""
    Y = np.zeros((2, H, 2))
    Y[1, :, 0] = 2 * r + gap
    return Y


def test_the_rebuild_bound_is_the_sum_of_both_moves(monkeypatch):
    """Two agents just outside the kept set's reach (margin + skin + eps) when it is searched,
    then each moved towards the other: up to (skin - SAFETY) / 2 each the kept set is re-tested
    (no search) and equals a fresh one; a little further each -- where the pair is now near,
    which the kept set does not hold -- a new search must run and find it."""
    r, margin, eps, eps2 = 0.05, 0.01, 1e-7, 1e-6  # eps2 > eps: past the bound the pair is near
    R = np.full((2, 4), r)
    near = NearPairs(R)
    skin = SKIN_SHARE * (margin + 2 * r)
    searched = _count_searches(monkeypatch)
    Y = _two_agents(margin + skin + eps)
    assert len(near(Y, margin)[0]) == 0 and len(searched) == 1
    for d, searches, pairs in (((skin - SAFETY) / 2 - eps2, 1, 0), ((skin - SAFETY) / 2 + eps2, 2, 3)):
        Z = Y.copy()
        Z[0, :, 0] += d
        Z[1, :, 0] -= d
        got = near(Z, margin)
        assert _same(got, near_agent_pairs(Z, R, margin)), d
        assert len(got[0]) == pairs and len(searched) == searches, d


def test_a_nan_plan_is_searched_afresh(monkeypatch):
    """A plan with NaN cannot be shown to lie within the skin: a new search runs."""
    near = NearPairs(np.full((2, 4), 0.05))
    searched = _count_searches(monkeypatch)
    Y = _two_agents(0.2)
    near(Y, 0.0)
    Y[0, 1, 0] = np.nan
    assert _same(near(Y, 0.0), near_agent_pairs(Y, np.full((2, 4), 0.05), 0.0))
    assert len(searched) == 2


def test_kept_sets_are_bounded_over_changing_margins(monkeypatch):
    """A new margin every call (the ALM's shifts) keeps at most KEPT_MARGINS sets, each result
    still a fresh search's; the most recently used margins stay kept."""
    scn = generate("agent-dense", seed=5, n_agents=16, n_obstacles=0)
    prob = Problem(scn, np.full(scn.n_agents, 0.005))
    near = NearPairs(prob.R)
    Y = prob.to_scaled(scn.straight_line())
    searched = _count_searches(monkeypatch)
    margins = [prob.reach * (1 + 0.1 * k) for k in range(10)]
    for m in margins:
        assert _same(near(Y, m), near_agent_pairs(Y, prob.R, m))
        assert len(near._kept) <= KEPT_MARGINS
    assert len(searched) == len(margins)
    near(Y, margins[-1])  # still kept: no new search
    assert len(searched) == len(margins)
    near(Y, margins[0])  # dropped long ago: searched again
    assert len(searched) == len(margins) + 1
