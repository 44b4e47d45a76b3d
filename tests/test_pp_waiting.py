"""pp on moves where the agents still to plan, resting at their starts, are what stands in an
agent's way: another priority order can help there, and the planner stops only where none can."""
from __future__ import annotations

import numpy as np

from pdmsim.margins import check_with_margins
from pdmsim.scenario import Scenario
from planners.classical.prioritized import plan_prioritized


def corridor(horizon: int) -> Scenario:
    """A corridor along y = 0.3 between two walls of cylinders, just wider than agent 0 with its
    margin: agent 0 runs it end to end (0.1 -> 1.1 m, 25 waypoints at the least on its own at
    0.5 m/s and 2 m/s^2); agent 1, slow to start (0.2 m/s, 0.8 m/s^2), stands in it at x = 0.4
    and leaves up through a gap in the upper wall."""
    R, half = 0.05, 0.04
    xs = np.arange(0.0, 1.2001, 0.06)
    low = [(x, 0.3 - half - R) for x in xs]
    up = [(x, 0.3 + half + R) for x in xs if abs(x - 0.4) > 0.045 + R]
    oc = np.array(low + up)
    return Scenario("corridor", "test", np.array([[0.0, 0.0], [1.2, 0.6]]), horizon, 0.1,
                    np.array([[0.1, 0.3], [0.4, 0.3]]), np.array([[1.1, 0.3], [0.4, 0.5]]),
                    np.array([0.03, 0.03]), np.array([0.5, 0.2]), oc, np.full(len(oc), R),
                    amax=np.array([2.0, 0.8])).validate()


def test_an_agent_blocked_only_by_one_waiting_at_its_start_is_planned_after_it():
    # seed 0 plans agent 0 first: agent 1's rest at its start (until it could have covered twice
    # their separation) closes the corridor when agent 0, at full speed, must pass, and agent 0
    # has no path even around no planned agent. The order with agent 1 first (seed 3) plans
    # both: agent 1 is out of the corridor by then. So agent 0 is put back behind agent 1.
    scn = corridor(25)
    assert np.random.default_rng(0).permutation(2).tolist() == [0, 1]
    assert np.random.default_rng(3).permutation(2).tolist() == [1, 0]
    other = plan_prioritized(scn, seed=3, time_limit=60, on_moves=True)
    assert other.solved and other.stats["deferred"] == 0 and other.stats["restarts"] == 0
    res = plan_prioritized(scn, seed=0, time_limit=60, on_moves=True)
    assert res.solved, res.stats
    assert res.stats["deferred"] == 1 and res.stats["restarts"] == 0 and res.stats["repairs"] == 0
    assert check_with_margins(scn, res.trajectories).feasible


def test_an_agent_with_no_path_even_with_nobody_waiting_stops_the_plan_in_every_order():
    # One waypoint fewer than agent 0 needs on its own: no order helps, and in both orders the
    # plan stops at once with that reason.
    scn = corridor(24)
    for seed in (0, 3):
        res = plan_prioritized(scn, seed=seed, time_limit=60, on_moves=True)
        assert not res.solved and res.stats["restarts"] == 0 and res.stats["deferred"] == 0
        assert res.stats["reason"].startswith("agent 0: no path even with no other agent planned or waiting")
