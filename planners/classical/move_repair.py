"""Local repair of a prioritized plan on moves: where an agent finds no path around the agents
planned before it, re-plan only the agents in its way instead of the whole priority order.

The agent's path is searched around no agent (``MovePlanner.blockers``: it still keeps clear of
every other agent's start early on and of the moving cylinders), the planned agents whose paths
it crosses (its blockers) are dropped from the reservation tables (``Reservations.drop``, exact)
and go back to the front of the agents still to plan, in their old order: agent i now comes
before them. That path is one the search around the remaining agents could return (it crosses
none of them), so agent i takes it as it is; where it crosses none of the planned agents at all
(the search around them stopped at its budget), agent i takes it with nothing dropped. A repair
is counted in agents (``RepairBudget``); where it cannot be made (too many blockers, a blocker
that an earlier repair put before this agent, the budget spent) the planner restarts the order
instead (``prioritized._attempt``).

Where agent i has no path even around no agent, the agents still to plan, resting at their
starts early on, may be what is in its way: planned before it, they could leave first. So its
path is searched once more with no other agent at all (``MovePlanner.alone``). Where that finds
none either, no priority order gives agent i a path and the planner stops (unless agent i kept
a path from an earlier attempt); where it finds one, the agents waiting at their starts that
the path crosses are planned first and agent i after them (``Outcome.ahead``, a repair of agent
i in the budget; refused, and the order restarted, where one of them was put after agent i by
an earlier repair). This is the idea of repairing the colliding neighbourhood of an initial
solution (MAPF-LNS2, Li et al. 2022), here applied agent by agent inside prioritized planning.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .move_plan import MovePlanner

# Local repairs of the search on moves (``repair``): an agent that finds no path is planned
# around no agent and the agents its path crosses are planned again after it, each agent
# repaired at most this many times an attempt, ...
REPAIRS_PER_AGENT = 2
# ... and at most this share of the fleet planned again an attempt; past either the attempt
# restarts with that agent in front.
REPLAN_SHARE = 0.5
# A repair drops at most this share of the agents planned so far (more, and a restart with the
# agent in front, which re-plans at most those, loses less of the order).
BLOCKER_SHARE = 0.25


@dataclass
class RepairBudget:
    """What the local repairs of one attempt (``repair``) may still spend, in agents: each
    agent is repaired at most ``REPAIRS_PER_AGENT`` times, and at most ``REPLAN_SHARE`` x the
    fleet's agents are planned again over the attempt. ``n``: the fleet's agents;
    ``replanned``: the agents planned again so far; ``tries``: agent -> its repairs so far;
    ``before``: agent -> the agents a repair put it before (a later repair does not undo that:
    it restarts instead)."""

    n: int
    replanned: int = 0
    tries: dict[int, int] = field(default_factory=dict)
    before: dict[int, set[int]] = field(default_factory=dict)

    def allows(self, i: int, blockers: int) -> bool:
        return (self.tries.get(i, 0) < REPAIRS_PER_AGENT
                and self.replanned + blockers <= REPLAN_SHARE * self.n)

    def spend(self, i: int, blockers: int) -> None:
        self.tries[i] = self.tries.get(i, 0) + 1
        self.replanned += blockers


@dataclass
class Outcome:
    """What a repair of agent i (``repair``) leaves to the planner: ``path`` agent i's path (H, 2)
    or None; ``again`` the dropped agents to plan next, in their old order, after agent i;
    ``ahead`` the agents waiting at their starts to plan before agent i (then agent i), where it
    is put back behind them; ``stop`` the search's reason where no priority order gives agent i
    a path. All empty (``path`` None): no repair, the attempt restarts."""

    path: np.ndarray | None = None
    again: list[int] = field(default_factory=list)
    ahead: list[int] = field(default_factory=list)
    stop: str | None = None


def repair(planner: MovePlanner, i: int, traj: np.ndarray, done: list[int], budget: RepairBudget,
           stats: dict) -> Outcome:
    """Agent i found no path around the agents ``done`` (their waypoints in ``traj`` (N, H, 2)):
    its path searched around no agent, and the agents it crosses (its blockers) dropped from
    ``done`` and the tables, to be planned again after it (priority: agent i before them):
    ``Outcome(path, blockers)``; a path that crosses none of ``done`` comes with no blockers,
    nothing dropped and the budget untouched. Where agent i has no path around no agent but
    one with no other agent waiting either: ``Outcome(ahead=...)``, the agents waiting in its
    way to plan first (module docstring); with none at all: ``Outcome(stop=reason)``. Where
    the repair is not made (the budget does not allow it, the deadline passes): ``Outcome()``.
    ``stats``: ``repairs`` and ``replanned`` count the drops, ``deferred`` the agents put back
    behind those waiting in their way, ``unrepaired`` the failures that restarted or stopped
    (``unrepaired_why`` says why the last one was not made)."""

    def give_up(why: str) -> Outcome:
        stats["unrepaired"] += 1
        stats["unrepaired_why"] = f"agent {i}: {why}"
        return Outcome()

    if not budget.allows(i, 0):
        return give_up(f"repaired {REPAIRS_PER_AGENT} times")
    res, path, blockers = planner.blockers(i, traj, done)
    stats["expanded"] += res.expanded
    if path is None:
        if res.reason == "time limit":
            return give_up("time limit (its search around no agent)")
        return _behind_the_waiting(planner, i, done, budget, stats, give_up)
    if not blockers:
        return Outcome(path)
    if len(blockers) > BLOCKER_SHARE * len(done):
        return give_up(f"{len(blockers)} blockers of {len(done)} agents planned")
    if not budget.allows(i, len(blockers)):
        return give_up(f"{len(blockers)} blockers, past the attempt's budget")
    ahead = [j for j in blockers if i in budget.before.get(j, ())]
    if ahead:
        return give_up(f"its path crosses agent {ahead[0]}, which a repair put before it")
    try:
        planner.drop(blockers)
    except TimeoutError:
        return give_up("time limit (dropping its blockers)")
    budget.spend(i, len(blockers))
    budget.before.setdefault(i, set()).update(blockers)
    gone = set(blockers)
    done[:] = [j for j in done if j not in gone]
    stats["repairs"] += 1
    stats["replanned"] += len(blockers)
    return Outcome(path, blockers)


def _behind_the_waiting(planner: MovePlanner, i: int, done: list[int], budget: RepairBudget, stats: dict,
                        give_up) -> Outcome:
    """Agent i has no path around no agent with the others waiting at their starts: its search
    with no other agent at all decides (module docstring)."""
    res, path = planner.alone(i, waiting=False)
    stats["expanded"] += res.expanded
    if path is None:
        if res.reason == "time limit":
            return give_up("time limit (its search around no agent)")
        give_up(f"no path even with no other agent planned or waiting ({res.reason})")
        return Outcome(stop=res.reason)
    ahead = planner.waiting_in_way(i, path, done)
    if not ahead:
        return give_up("no path around the starts of the agents planned before it")
    after = [j for j in ahead if j in budget.before.get(i, ())]
    if after:
        return give_up(f"agent {after[0]} waits in its way, which a repair put after it")
    budget.spend(i, 0)
    for j in ahead:
        budget.before.setdefault(j, set()).add(i)
    stats["deferred"] += 1
    return Outcome(ahead=ahead)
