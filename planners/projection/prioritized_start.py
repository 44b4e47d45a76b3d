"""The Newton ALM's last start: a prioritized plan, for inputs every local start leaves stalled.

The projection is a local method: where the input threads agents through gaps that cannot
hold them all at once (a maze of cylinders, two agents meeting in one passage), every start
derived from the input can stall in the same local minimum. A prioritized plan
(``planners.classical.prioritized``) is feasible by construction and usually in another
homotopy class; the Newton ALM then pulls it towards the input with a large initial
penalty, so that the first inner problems keep its side of every obstacle. If that does not
certify, the prioritized plan itself is the answer: feasible, only farther from the input.
On the five stalled inputs measured (obstacle-dense seed 36, N = 4 and 8, sigma 0.02 and
0.05; seed 50 with 6 agents and 45 cylinders) the plan was found in 0.1-0.9 s, and the
pull from it certified on three (distance 1.99-2.72 m against the plan's 3.80-4.00 m);
with the usual initial penalty it certified on none.
"""
from __future__ import annotations

import time

import numpy as np

from .newton import NewtonState, solve_newton
from .problem import Problem

PLAN_SHARE = 0.5  # of the time left: the prioritized planner's budget
PULL_RHO0 = 1e3  # scaled units; 10 (the cold default) and 100 certified fewer pulls


def prioritized_start(prob: Problem, Xs: np.ndarray, deadline: float, certify_fn):
    """(Y (1, N, H, 2), NewtonStats or None, NewtonState, reason) for target Xs (N, H, 2)
    scaled and pinned, or None when the planner finds no plan in its share of the time.

    certify_fn(b, Y) -> bool is the referee's verdict on a scaled sample (as for
    ``solve_newton``); the returned Y always passes it.
    """
    from planners.classical.prioritized import plan_prioritized

    left = deadline - time.perf_counter()
    if left <= 0:
        return None
    pp = plan_prioritized(prob.scn, margin=prob.margins, time_limit=PLAN_SHARE * left)
    if not pp.solved:
        return None
    P = prob.pin(prob.to_scaled(pp.trajectories))[None]
    if not certify_fn(0, P[0]):  # the planner checks the same definition; trust only the referee
        return None
    Y, ok, st, state = solve_newton(prob, Xs[None], P, deadline, certify_fn, rho0=PULL_RHO0)
    if ok[0]:
        return Y, st, state, "feasible (pulled from a prioritized plan)"
    return P, st, NewtonState(P.copy()), "feasible (a prioritized plan; the pull towards the input stalled)"
