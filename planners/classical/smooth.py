"""Shorten and smooth a feasible plan while it stays feasible (training data for the model).

The prioritized planner's paths live on a lattice: they zig-zag between lattice points and
wait in place. ``smooth_plan`` removes that jitter in two steps:

1. ``time_smooth``: each free waypoint moves toward the midpoint of its neighbours in time,
   ``Y[h] <- (1 - w) Y[h] + w (Y[h-1] + Y[h+1]) / 2``, ``passes`` times, start and goal
   fixed. Every new waypoint is a convex combination of old ones, so speed limits and the
   workspace still hold and no agent's polyline gets longer; agents may now cut into
   obstacles or each other.
2. the projection (``planners.projection.project``, its default method) back onto the
   feasible set with the tracker's margins.

A round's result is kept only when ``pdmsim.constraints.check`` finds it feasible with
every radius inflated by its margin (``pdmsim.margins``) and its total path length is not
above the plan it started from. ``rounds`` repeats smooth-then-project from the last kept
plan, stopping at the first refused round; when the first round is refused the input plan
is returned unchanged, with the reason.

``shorten_rounds`` then goes on shortening from the kept plan: smooth-then-project rounds
kept only when feasible and shorter by at least ``MIN_GAIN``; a refused round halves the
passes (a gentler pull, which keeps the homotopy the stronger one lost) until one pass is
refused. The projection minimises the distance to the smoothed plan while it keeps every
constraint, so each kept round is a projected step down the path length.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from pdmsim.constraints import path_length
from pdmsim.margins import check_with_margins, resolve_margins
from pdmsim.scenario import Scenario

# Chosen on 20 instances of each family (docs/dataset.md, scripts/bench_smooth.py).
DEFAULT_PASSES = 4
DEFAULT_WEIGHT = 0.5
DEFAULT_ROUNDS = 3
DEFAULT_TIME_LIMIT = 10.0  # seconds for the projection of one plan
DEFAULT_SHORTEN_ROUNDS = 8
MIN_GAIN = 1e-4  # relative length gain a shortening round must bring


@dataclass
class SmoothResult:
    """``trajectories`` (N, H, 2) [m]: the smoothed plan if ``smoothed``, else the input.

    ``length_before`` / ``length_after`` [m]: total path length of the input and of the
    returned plan; ``rounds``: rounds kept; ``reason``: why the last round tried was
    refused ("" when every round was kept); ``time_s``: wall time of the whole step.
    """

    trajectories: np.ndarray
    smoothed: bool
    length_before: float
    length_after: float
    rounds: int
    reason: str
    time_s: float


def time_smooth(X: np.ndarray, passes: int = DEFAULT_PASSES, weight: float = DEFAULT_WEIGHT) -> np.ndarray:
    """X (N, H, 2) [m] with each free waypoint pulled ``weight`` (0-1] of the way to its
    neighbours' midpoint, ``passes`` times (Jacobi sweeps); first and last waypoint kept."""
    if not 0.0 < weight <= 1.0:
        raise ValueError(f"weight: must be in (0, 1], got {weight!r}")
    Y = np.array(X, dtype=float, copy=True)
    for _ in range(int(passes)):
        mid = 0.5 * (Y[:, :-2] + Y[:, 2:])
        Y[:, 1:-1] += weight * (mid - Y[:, 1:-1])
    return Y


def smooth_plan(scn: Scenario, X: np.ndarray, *, passes: int = DEFAULT_PASSES,
                weight: float = DEFAULT_WEIGHT, rounds: int = DEFAULT_ROUNDS,
                margin: float | None = None, time_limit: float = DEFAULT_TIME_LIMIT,
                shorten_rounds: int = DEFAULT_SHORTEN_ROUNDS) -> SmoothResult:
    """Smooth and re-project the feasible plan X (N, H, 2) [m] of ``scn`` (module docstring).

    ``margin`` [m] as ``pdmsim.margins.resolve_margins`` (None: the tracker's bound), used by
    the projection and by the check; ``time_limit`` [s] bounds each round's projection;
    ``shorten_rounds``: the most shortening rounds after the smoothing (0: none).
    """
    from planners.projection import project

    t0 = time.perf_counter()
    X = np.asarray(X, dtype=float)
    margins = resolve_margins(scn, margin)
    before = float(path_length(X))
    def attempt(start, p):
        res = project(scn, time_smooth(start, p, weight), margin=margin, time_limit=time_limit)
        Y = np.array(res.positions, dtype=float)
        Y[:, 0], Y[:, -1] = scn.starts, scn.goals
        if not check_with_margins(scn, Y, margins).feasible:
            return None, float("inf"), "projection infeasible" if not res.feasible else "check failed"
        return Y, float(path_length(Y)), ""

    best, best_len, kept, reason = X, before, 0, ""
    for _ in range(int(rounds)):
        Y, length, why = attempt(best, passes)
        if Y is None or length > best_len:
            reason = why or "longer"
            break
        best, best_len, kept = Y, length, kept + 1
    if kept:
        p = int(passes)
        for _ in range(int(shorten_rounds)):
            Y, length, _why = attempt(best, p)
            if Y is not None and length < best_len * (1 - MIN_GAIN):
                best, best_len, kept = Y, length, kept + 1
            elif p > 1:
                p //= 2
            else:
                break
    return SmoothResult(best, kept > 0, before, best_len, kept, reason, time.perf_counter() - t0)
