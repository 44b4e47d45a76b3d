"""Smoothing a prioritized plan: the time filter's guarantees and the keep-only-if-feasible rule."""
from __future__ import annotations

import numpy as np
import pytest

from pdmsim.constraints import check, path_length, speed_excess
from pdmsim.generators import generate
from pdmsim.margins import resolve_margins
from pdmsim.scenario import Scenario
from planners.classical.prioritized import plan_prioritized
from planners.classical.smooth import smooth_plan, time_smooth


def test_time_smooth_keeps_endpoints_speeds_and_shortens_a_zigzag():
    h = np.arange(21, dtype=float)
    zig = np.stack([0.02 * h, 0.01 * (h % 2)], axis=-1)[None]  # (1, 21, 2): a lattice zig-zag
    Y = time_smooth(zig, passes=4, weight=0.5)
    np.testing.assert_array_equal(Y[:, [0, -1]], zig[:, [0, -1]])
    steps = lambda P: np.linalg.norm(np.diff(P, axis=1), axis=-1)  # noqa: E731
    assert steps(Y).max() <= steps(zig).max() + 1e-12  # convex combinations: no faster step
    assert path_length(Y) < 0.9 * path_length(zig)
    # the zig-zag is damped, not only shifted: its second differences shrink
    assert np.abs(np.diff(Y[0, 2:-2, 1], 2)).max() < 0.2 * np.abs(np.diff(zig[0, :, 1], 2)).max()
    with pytest.raises(ValueError, match="weight"):
        time_smooth(zig, weight=0.0)


@pytest.mark.parametrize("family,n", [("obstacle-dense", 4), ("agent-dense", 8), ("narrow-corridor", 2)])
def test_kept_plan_is_feasible_with_margins_and_not_longer(family, n):
    scn = generate(family, seed=3, n_agents=n)
    X = plan_prioritized(scn, seed=3).trajectories
    r = smooth_plan(scn, X)
    assert check(scn, r.trajectories, margins=resolve_margins(scn)).feasible
    assert r.length_before == pytest.approx(path_length(X))
    assert r.length_after == pytest.approx(path_length(r.trajectories))
    assert r.length_after <= r.length_before
    assert r.smoothed and r.rounds >= 1
    assert not np.array_equal(r.trajectories, X)


def test_a_plan_the_projection_cannot_repair_in_time_is_returned_unchanged():
    # One agent detours round a cylinder; smoothing cuts the corner into it, and a projection
    # given no time cannot push it out again, so the input plan must come back untouched.
    scn = Scenario(name="corner", family="test", workspace=np.array([[0.0, 0.0], [1.0, 1.0]]),
                   horizon=32, dt=0.1, starts=np.array([[0.2, 0.5]]), goals=np.array([[0.8, 0.5]]),
                   radii=np.array([0.025]), vmax=np.array([0.5]),
                   obstacle_centers=np.array([[0.5, 0.5]]), obstacle_radii=np.array([0.1]))
    X = plan_prioritized(scn, seed=0).trajectories
    assert check(scn, X, margins=resolve_margins(scn)).feasible
    cut = time_smooth(X, 4, 0.5)
    assert not check(scn, cut, margins=resolve_margins(scn)).feasible  # the premise
    r = smooth_plan(scn, X, time_limit=1e-9)
    assert not r.smoothed and r.reason in ("projection infeasible", "check failed")
    assert r.trajectories is X and r.length_after == r.length_before
    assert not np.any(speed_excess(scn, r.trajectories) > 1e-6)
