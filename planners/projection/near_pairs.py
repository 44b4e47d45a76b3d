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
"""
from __future__ import annotations

import numpy as np

from pdmsim.active_sets import near_agent_pairs
from pdmsim.geometry import closest_approach

SKIN_SHARE = 0.25  # the skin, as a share of the search distance (margin + the largest radius sum)
SAFETY = 1e-9  # scaled: round-off room between the kept set's test and the displacement bound


class NearPairs:
    """Near agent pairs of plans Y (N, H, 2) with fixed radii R (N, H), scaled, per margin."""

    def __init__(self, R: np.ndarray):
        self.R = np.asarray(R, float)
        self.rs = np.maximum(self.R[:, :-1], self.R[:, 1:])  # (N, H-1): the active sets' segment radii
        self._kept: dict[float, tuple] = {}  # margin -> (reference plan, skin, h, i, j)

    def __call__(self, Y: np.ndarray, margin: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(h, i, j), each (K,), i < j: ``near_agent_pairs(Y, R, margin)``."""
        Y = np.asarray(Y, float)
        kept = self._kept.get(margin)
        if kept is None or kept[0].shape != Y.shape or \
                2.0 * float(np.sqrt(np.max(np.sum((Y - kept[0]) ** 2, axis=-1), initial=0.0))) > kept[1] - SAFETY:
            skin = SKIN_SHARE * (margin + 2.0 * float(self.R.max(initial=0.0)))
            kept = (Y.copy(), skin, *near_agent_pairs(Y, self.R, margin + skin))
            self._kept[margin] = kept
        h, i, j = kept[2:]
        dist, _ = closest_approach(Y[i, h] - Y[j, h], Y[i, h + 1] - Y[j, h + 1])
        keep = dist < self.rs[i, h] + self.rs[j, h] + margin
        return h[keep], i[keep], j[keep]
