"""The paper's augmented Lagrangian projection (section 5.2), in the distance form.

The non-convex collision constraints ``c = R - n . rel <= 0`` (one normal per segment, at
both of its waypoints) are relaxed into the augmented Lagrangian
``sum rho/2 max(0, c + lambda/rho)^2``. Every Gauss-Newton step minimises it over the convex
set Omega_c (start/goal, inscribed speed polygon, workspace box: hard QP rows): the hinges of
the rows active at the current guess go into the QP's objective, and the QP is re-solved until
that active set settles (``iterate._QPStep``, "penalty" form; the exact slack form
``t >= c + lambda/rho, t >= 0, rho/2 t^2`` needs one QP but ProxQP is far slower on it; docs/projection.md).
After an accepted step the multipliers become ``lambda = rho t`` with t the hinge values
(= max(0, lambda + rho c)); the penalty doubles while the worst penetration fails to halve,
up to RHO_MAX.
"""
from __future__ import annotations

import numpy as np

from .iterate import Linearisation, State
from .problem import segment_excess

RHO0 = 10.0
BUFFER = 2e-5  # scaled: rows aim this far outside contact, so approximate satisfaction is exact
RHO_MAX = 1e4  # scaled units; cold ProxQP misreported infeasibility there, warm-started it copes


class ALM:
    name = "alm"
    form = "penalty"
    mu_min = 1e-3
    buffer = BUFFER

    def on_stall(self, st: State) -> bool:
        """No step lowers the merit: raise the penalty (and reset the proximal weight)."""
        if st.rho >= self.rho_max:
            return False
        st.rho = min(4.0 * st.rho, self.rho_max)
        st.mu = 1.0
        return True

    def __init__(self, rho0: float = RHO0, rho_max: float = RHO_MAX):
        self.rho0, self.rho_max = rho0, rho_max

    def initial_rho(self) -> float:
        return self.rho0

    def slack_weights(self, st: State) -> tuple[float, float]:
        return st.rho, 0.0

    def merit(self, prob, Y: np.ndarray, X: np.ndarray, st: State) -> tuple[float, float, float]:
        """The augmented Lagrangian itself, with true continuous-time constraints per segment.

        ``|Y - X|^2 + sum_seg rho/2 max(0, g_seg + lam_seg/rho)^2`` where g_seg is how far the
        segment comes inside its required distances (``problem.segment_excess``: R minus the
        closest approach where R is the same at both waypoints) and lam_seg the sum of its two
        rows' multipliers.
        Returns (merit, objective, max penetration) in scaled units.
        """
        shift = self.buffer + max(float(st.lam_aa.max(initial=0.0)), float(st.lam_ao.max(initial=0.0))) * 2 / st.rho
        (h, i, j), (ho, io, ko) = prob.near(Y, shift)
        b = self.buffer
        ga = segment_excess(Y[i, h] - Y[j, h], Y[i, h + 1] - Y[j, h + 1],
                            *(R + b for R in prob.pair_radii(h, i, j)))
        la = st.lam_aa[0, h, i, j] + st.lam_aa[1, h, i, j]
        go = prob.obs.excess(Y, prob.R, ho, io, ko, b)
        lo = st.lam_ao[:, ho, io, ko].sum(axis=0)
        g, lam = np.concatenate([ga, go]), np.concatenate([la, lo])
        obj = float(np.sum((Y - X) ** 2))
        phi = obj + 0.5 * st.rho * float(np.sum(np.maximum(0.0, g + lam / st.rho) ** 2))
        return phi, obj, max(float(g.max(initial=0.0)) - self.buffer, 0.0)

    def shift(self, st: State):
        def f(e, h, i, j, kind):
            lam = st.lam_aa if kind == "aa" else st.lam_ao
            return lam[e, h, i, j] / st.rho
        return f

    def update(self, st: State, lin: Linearisation, t: np.ndarray, pen_new: float, pen_old: float) -> None:
        t = np.maximum(t, 0.0)
        ka = len(lin.h_a)
        st.lam_aa = np.zeros_like(st.lam_aa)  # rows that left the active set drop their multiplier
        st.lam_ao = np.zeros_like(st.lam_ao)
        st.lam_aa[lin.e_a, lin.h_a, lin.i_a, lin.j_a] = st.rho * t[:ka]
        st.lam_ao[lin.e_o, lin.h_o, lin.i_o, lin.k_o] = st.rho * t[ka:]
        if pen_new > 0.5 * pen_old and pen_new > 0:
            st.rho = min(2.0 * st.rho, self.rho_max)
