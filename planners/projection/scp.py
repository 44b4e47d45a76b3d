"""Sequential convex programming (Augugliaro et al. 2012): linearised collision half-planes
as QP inequalities.

The same QP as the ALM's (``iterate``), but the collision rows are *hard*: their slack has an
exact-penalty price ``w t`` (w above any multiplier of the problem, so t = 0 whenever the
linearised QP is feasible) plus a moderate quadratic term that keeps ProxQP well scaled
(a tiny slack Hessian beside a large linear weight made it hang). The half-planes lie inside
the true feasible set, so once an iterate is feasible every later accepted one is too.
"""
from __future__ import annotations

import numpy as np

from .iterate import MERIT_W, Linearisation, State, merit

SLACK_HESS = 10.0


class SCP:
    name = "scp"
    form = "rows"
    mu_min = 1e-3
    buffer = 0.0

    def on_stall(self, st: State) -> bool:
        return False

    def initial_rho(self) -> float:
        return SLACK_HESS

    def slack_weights(self, st: State) -> tuple[float, float]:
        return SLACK_HESS, 0.5 * MERIT_W

    def merit(self, prob, Y, X, st: State):
        return merit(prob, Y, X)

    def shift(self, st: State):
        return lambda e, h, i, j, kind: np.zeros(len(e))

    def update(self, st: State, lin: Linearisation, t: np.ndarray, pen_new: float, pen_old: float) -> None:
        """Hard rows carry no multipliers between iterations."""
