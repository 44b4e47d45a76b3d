"""The agent pairs near each other, kept across the iterates of one projection (a Verlet list).

``pdmsim.active_sets.near_agent_pairs(Y, R, margin)`` finds the segments h -> h+1 where two
agents come within ``margin`` of touching through a KD-tree over every segment. Between outer
iterations the waypoints move little, so ``NearPairs`` keeps the pairs within
``margin + skin`` of the plan it last searched, and at a later plan whose waypoints have all
moved less than ``skin / 2`` from it only tests those again: two waypoints that each moved at
most d change a pair's relative segment by at most 2 d at every point, hence its closest
approach by at most 2 d, so every pair within ``margin`` now is in the kept set. The test is
the referee's own (the same closest approach, the same radii), so the result is exactly
``near_agent_pairs(Y, R, margin)``, in its order (by h, then i, then j).

The kept sets are per margin; a caller whose margin changes every outer iteration (the ALM's
shifted margins) would otherwise keep a set per iteration, so at most ``KEPT_MARGINS`` are
kept, the least recently used dropped (a dropped margin is searched afresh when it returns).
"""
from __future__ import annotations

from collections import OrderedDict

import numpy as np

from pdmsim.active_sets import near_agent_pairs, pairs_within, reach_radii

SKIN_SHARE = 0.25  # the skin, as a share of the search distance (margin + the largest radius sum)
SAFETY = 1e-9  # scaled: round-off room between the kept set's test and the displacement bound
KEPT_MARGINS = 3  # kept sets (one per margin), the least recently used dropped beyond


class NearPairs:
    """Near agent pairs of plans Y (N, H, 2) with fixed radii R (N, H), scaled, per margin."""

    def __init__(self, R: np.ndarray):
        self.R = np.asarray(R, float)
        self.rs = reach_radii(self.R, self.R.shape[1])  # (N, H-1): the active sets' segment radii
        # margin -> (reference plan, skin, h, i, j), least recently used first
        self._kept: OrderedDict[float, tuple] = OrderedDict()

    def __call__(self, Y: np.ndarray, margin: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(h, i, j), each (K,), i < j: ``near_agent_pairs(Y, R, margin)``."""
        Y = np.asarray(Y, float)
        kept = self._kept.get(margin)
        # reuse only where the largest move is known to be within the bound (NaN: search afresh)
        if kept is None or kept[0].shape != Y.shape or not (
                2.0 * float(np.sqrt(np.max(np.sum((Y - kept[0]) ** 2, axis=-1), initial=0.0))) <= kept[1] - SAFETY):
            skin = SKIN_SHARE * (margin + 2.0 * float(self.R.max(initial=0.0)))
            kept = (Y.copy(), skin, *near_agent_pairs(Y, self.R, margin + skin))
            self._kept[margin] = kept
        self._kept.move_to_end(margin)
        while len(self._kept) > KEPT_MARGINS:
            self._kept.popitem(last=False)
        h, i, j = kept[2:]
        keep = pairs_within(Y, self.rs, h, i, j, margin)
        return h[keep], i[keep], j[keep]
