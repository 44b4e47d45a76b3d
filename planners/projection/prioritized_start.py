"""The Newton ALM's last start: a prioritized plan, for inputs every local start leaves stalled.

The projection is a local method: where the input threads agents through gaps that cannot
hold them all at once (a maze of cylinders, two agents meeting in one passage), every start
derived from the input can stall in the same local minimum. A prioritized plan
(``planners.classical.prioritized``) is feasible by construction and usually in another
homotopy class; the Newton ALM then pulls it towards the input with a large initial
penalty, so that the first inner problems keep its side of every obstacle (3e3, then 1e4
if that stalls). If neither certifies, the prioritized plan itself is the answer:
feasible, only farther from the input. The plan takes 0.1-0.9 s at H = 64. Eleven of the
160 obstacle-dense inputs (N = 4 and 8, seeds 0-39, sigma 0.02 and 0.05) need this start
at the default margin, four at margin 0. On nine of the eleven a single pull from 1e3
certified on 2, from 3e3 on 8, from 1e4 on 8 (distances 1.7-3.1 m against the plans'
3.6-5.6 m); the pair 3e3 then 1e4 certified all fifteen. The usual initial penalty of 10
certified on none of five such inputs at margin 0.
"""
from __future__ import annotations

import time

import numpy as np

from .newton import NewtonState, solve_newton
from .problem import Problem

PLAN_SHARE = 0.5  # of the time left: the prioritized planner's budget
RESTARTS_PER_AGENT = 2  # new priority orders per agent before the planner gives up (an
# instance the local starts cannot solve may be infeasible: do not spend the whole share)
PULL_RHO0S = (3e3, 1e4)  # initial penalties of the pulls, tried in turn (scaled units)


def prioritized_start(prob: Problem, Xs: np.ndarray, deadline: float, certify_fn):
    """(Y (1, N, H, 2), NewtonStats of the pulls, NewtonState, reason) for target Xs
    (N, H, 2) scaled and pinned, or None when the planner finds no plan in its share of the
    time.

    certify_fn(b, Y) -> bool is the referee's verdict on a scaled sample (as for
    ``solve_newton``); the returned Y always passes it.
    """
    from planners.classical.prioritized import plan_prioritized

    left = deadline - time.perf_counter()
    if left <= 0:
        return None
    pp = plan_prioritized(prob.scn, margin=prob.margins, time_limit=PLAN_SHARE * left,
                          max_restarts=RESTARTS_PER_AGENT * prob.N)
    if not pp.solved:
        return None
    P = prob.pin(prob.to_scaled(pp.trajectories))[None]
    if not certify_fn(0, P[0]):  # the planner checks the same definition; trust only the referee
        return None
    for rho0 in PULL_RHO0S:
        Y, ok, st, state = solve_newton(prob, Xs[None], P, deadline, certify_fn, rho0=rho0)
        if ok[0]:
            return Y, st, state, "feasible (pulled from a prioritized plan)"
        if time.perf_counter() >= deadline:
            break
    return P, st, NewtonState(P.copy()), "feasible (a prioritized plan; the pull towards the input stalled)"
