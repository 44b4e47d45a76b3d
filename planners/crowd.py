"""The repair's crowd rule: is a start a crowd, and is a crowd's re-routed try affordable.

A start the repair is about to project in its re-route stage (``planners.repair``) — the local
try's result (or the input, where the local try was skipped), then the first re-routed start —
is a crowd (``crowd``) where its robots overlap more than ``CROWD_PARTNERS`` others each on
average, over the horizon, as a fleet's straight line does. There the repair makes the
prioritized plan first and does not pull it: the re-route moves robots off the cylinders, not
apart, so a re-routed start keeps the crowd and its projection often stalls with the rows of
its own linearisation violated; a prioritized plan pulled towards a crowded input stalls the
same way; the prioritized plan itself has no overlap by construction.

One re-routed try follows, within ``CROWD_REROUTE_OUTER`` outer iterations: a crowd's
re-routed projection that certifies mostly does so within a few dozen; one that does not
would run to the method's budget and on to the time limit, and the result would then depend
on the machine's speed. That try is made only within a work limit on each of its two parts,
estimated from counts known before the part runs: the re-route search
(``reroute.search_work``: agents x grid cells, at most ``CROWD_SEARCH_WORK``) and the
projection (``crowd_work``: its outer budget x the overlapping segment pairs of the re-routed
start, ``overlaps``, with which a Newton step's cost grows; at most ``CROWD_REROUTE_WORK``).
A larger fleet's try, which would cost more than the prioritized plan before it and rarely
certifies, stops at the first part over its limit. These constants are the defaults of the
``RepairPolicy`` fields of the same names in lower case.
"""
from __future__ import annotations

import numpy as np

from planners.projection.problem import Problem

# Mean number of other robots each robot's path overlaps (over the horizon, margins included)
# above which the plan the re-route starts from is a crowd: the prioritized start goes first
# (module docstring). Noisy inputs of a few robots stay at or below 3.5 (four robots that
# all meet: 3), a fleet's straight line among cylinders is at 7 and more (docs/projection.md)
CROWD_PARTNERS = 5.0
# Outer iterations of the one re-routed try that follows a crowd's prioritized plan: enough
# for a crowd's re-routed projection that converges, short of the method's own budget, which
# one that stalls would spend (docs/projection.md has the counts)
CROWD_REROUTE_OUTER = 50
# The most work that try may be estimated to need, in two parts, each a count known before
# the part runs (the try is made only where both are within their limits): the re-route
# search in agents searched x grid cells (``reroute.search_work``: each agent's search builds
# and searches a window of that grid, up to the whole arena), and the projection in outer
# iterations x overlapping segment pairs of the re-routed start (``crowd_work``: a crowd's
# outer iteration takes a similar number of Newton steps at every fleet size, and a step's
# cost grows about in proportion to those pairs). Above them the try would cost more than the
# prioritized plan before it. The limits admit the crowds of 64 and 128 robots among
# cylinders, not those of 256 (docs/projection.md has the counts and the costs)
CROWD_SEARCH_WORK = 15_000_000
CROWD_REROUTE_WORK = 200_000


def crowd(prob: Problem, Y: np.ndarray) -> float:
    """Mean number of other robots each robot's path in Y (scaled) overlaps somewhere over the
    horizon (margins and continuous time included): 2 x the overlapping pairs / N."""
    return overlaps(prob, Y)[0]


def overlaps(prob: Problem, Y: np.ndarray) -> tuple[float, int]:
    """(``crowd(prob, Y)``, the number of overlapping segment pairs of Y (scaled): agent pairs
    whose discs overlap between two waypoints, each interval counted, margins and continuous
    time included)."""
    (_, i, j, _), _ = prob.penetrations(Y)
    return 2.0 * len(np.unique(i * prob.N + j)) / prob.N, int(len(i))


def crowd_work(outer: int, segments: int) -> int:
    """The estimated work of a projection of ``outer`` outer iterations from a crowded start
    with ``segments`` overlapping segment pairs (``overlaps``), in outer iterations x segment
    pairs: each outer iteration takes a similar number of Newton steps in a crowd, and a
    step's cost (the sparse factorisation over the active rows) grows in proportion to the
    collision rows that the overlapping segments make."""
    return int(outer) * int(segments)
