"""The projection's kept near pairs (planners/projection/near_pairs.py) are the referee's active sets."""
import numpy as np

from pdmsim.active_sets import near_agent_pairs
from pdmsim.generators import generate
from planners.projection.near_pairs import NearPairs
from planners.projection.problem import Problem


def _same(a, b):
    return all(np.array_equal(x, y) for x, y in zip(a, b))


def test_kept_pairs_equal_a_fresh_search_through_small_and_large_moves():
    """At every plan of a sequence -- moves within the skin (the kept set is re-tested), a
    move beyond it (a new search), a move that brings pairs together -- the pairs, their
    order and the margins' sets are exactly near_agent_pairs'; a pair that comes near only
    after the search is found."""
    scn = generate("agent-dense", seed=5, n_agents=48, n_obstacles=0)
    prob = Problem(scn, np.full(scn.n_agents, 0.005))
    near = NearPairs(prob.R)
    rng = np.random.default_rng(1)
    Y = prob.to_scaled(scn.straight_line())
    searched = []
    import planners.projection.near_pairs as mod
    orig = mod.near_agent_pairs
    mod.near_agent_pairs = lambda *a: searched.append(1) or orig(*a)
    try:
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
    finally:
        mod.near_agent_pairs = orig
    assert 2 <= len(searched) < 16  # kept sets were re-tested, and searched again after the large moves
