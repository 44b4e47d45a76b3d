"""Projection by an augmented Lagrangian over *all* rows, inner problems by semismooth Newton.

The rows are those of the paper's ALM and of SCP (``problem.Problem``): the inscribed speed
polygon, the workspace box, and one collision half-plane per near segment at both of its
waypoints (``iterate.linearise``, which makes the plan safe between waypoints too), all
linearised at the outer iterate Y_k. Unlike the paper's ALM (``alm.py``), which keeps the
convex rows as hard QP constraints, every row ``g = J y + c <= 0`` sits in

    phi(y) = 1/2 |y - x|^2 + sum_r (max(0, lam_r + rho_r g_r)^2 - lam_r^2) / (2 rho_r),

a strictly convex, piecewise quadratic function (as in QPALM). Its minimiser is found by
semismooth Newton: on the current active set the Hessian ``I + J_a^T diag(rho) J_a`` is sparse
and positive definite (a sparse LDL^T factorisation by QDLDL on the active rows' pattern),
and the step length is the *exact* minimiser of phi along the direction (a sort of the
rows' breakpoints), so no line-search parameter is tuned and a step on the right active set
lands on the exact minimiser. Then ``lam <- max(0, lam + rho g)``, the rows are re-linearised at the new iterate (normals, polygon orientation, active
segments; multipliers follow each row's identity), and the penalty of a sample grows while
its violation does not fall fast enough (see ``solve_newton`` for the safeguards).

Every row is tightened by ``DELTA_M`` so that the ALM's asymptotic feasibility arrives in
finitely many steps with room for the referee's 1e-6 m; a sample is declared feasible only
by the referee's check (``certify_fn``). ``solve_newton`` also takes a batch as one
block-diagonal problem (each sample with its own penalty and test, finished samples leaving
it); ``api.project`` solves a batch's samples one by one, which is faster (docs/projection.md).
``solve_real_time`` is the cheap re-projection
for a nearby target: the same rows, linearised once at the previous solution. The rows
themselves, with the keys their multipliers follow, are built in ``newton_rows.py``.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import qdldl

from .gram import Gram
from .newton_rows import _Multipliers, _Rows  # noqa: F401 - _Rows is part of this module's API
from .problem import Problem

DELTA_M = 2e-5  # metres: every row aims this far inside its bound
RHO0 = 10.0  # penalty (dimensionless: phi's terms are all squared lengths, so any unit frame gives the same)
RHO_MAX = 1e4
RHO_GROW = 10.0
# Newton steps per inner problem of ``solve_newton``. Each step changes the active set by the
# rows its exact line search crosses, and at a large penalty in a crowd that is a few dozen
# of the hundreds that change between linearisations, so an inner problem there needs more
# steps than a small one; cut short, its multiplier update comes from a point far from the
# inner minimiser and the outer iterations are spent (docs/projection.md, the schedule).
MAX_NEWTON = 50
RT_MAX_NEWTON = 25  # per inner problem of the real-time iteration (a fixed, moderate penalty)
STALL_WINDOW = 12  # outer iterations at RHO_MAX without halving the violation: a stall
TOL_IMPROVE = 1e-2  # once feasible, go on while |Y - X|^2 falls by more than this share
LAM_PROGRESS = 0.9  # multipliers move only where the violation fell at least this much
MU_STEP, MU_GROW, MU_SHRINK, MU_MAX = 0.5, 4.0, 0.5, 1e3  # the proximal weight's schedule
MAX_RESTARTS = 3  # after a stall: fresh multipliers and penalty, from where it stalled
NEAR_ACTIVE = 0.5  # of the smallest radius: rows this close to active join the Hessian's pattern
RHO_PROGRESS = 0.25  # the penalty grows unless the violation fell below this share of the last
# Acceleration rows join the Hessian's pattern within this share of their own offset of
# their bound (other rows: NEAR_ACTIVE of the smallest radius, which is larger than the whole
# acceleration disc at the generated scales and would put every acceleration face in it).
ACCEL_NEAR = 0.5


@dataclass
class NewtonState:
    """A warm start: the solution Y (B, N, H, 2), scaled. The next projection starts there,
    with fresh multipliers and the initial penalty: a nearby target (a small perturbation,
    a Langevin step) needs small multipliers, and this projection's, sized by its own
    |Y - X|, pushed the next iterate far off (fewer Newton steps and nearer results than
    carried multipliers or a larger initial penalty: docs/projection.md has the figures)."""

    Y: np.ndarray

    def compatible(self, prob: Problem, batch: int = 1) -> bool:
        return self.Y.shape == (batch, prob.N, prob.H, 2)


@dataclass
class NewtonStats:
    outer: int = 0
    newton: int = 0
    factor_time: float = 0.0
    converged: list = field(default_factory=list)
    reason: list = field(default_factory=list)


def _exact_step(r0: np.ndarray, d: np.ndarray, wd: np.ndarray, z: np.ndarray, rho: np.ndarray,
                a: np.ndarray) -> float:
    """argmin over alpha >= 0 of phi(y + alpha d), phi as in the module docstring.

    r0 = w (y - x), wd = w d, z = lam + rho g at y, a = J d. phi' is piecewise linear and
    increasing: ``r0.d + alpha d.wd + sum_r a_r max(0, z_r + alpha rho_r a_r)``; walk its breakpoints.
    """
    act = (z > 0) | ((z == 0) & (a > 0))
    curv = rho * a * a
    s0 = float(r0 @ d + a @ np.maximum(z, 0.0))  # inactive rows have z <= 0: no term
    if s0 >= 0:
        return 0.0
    s1 = float(d @ wd + curv @ act)
    # A leaving row's term a max(0, z + alpha rho a) is >= a z, so phi' >= s0 + alpha s1 with
    # the leaving rows' curvature left out: the root lies before alpha_max, and only rows
    # that switch before alpha_max matter (usually a few of thousands).
    alpha_max = -s0 / (s1 - float(curv @ (act & (a < 0))))
    tog = np.flatnonzero(act != (z + alpha_max * rho * a > 0))
    order = tog[np.argsort(-z[tog] / (rho[tog] * a[tog]))]
    at, zt, rt = a[order], z[order], rho[order]
    beta = -zt / (rt * at)  # > 0: where each row's term switches, ascending
    sgn = np.sign(at)  # +1 entering, -1 leaving
    cs0 = s0 + np.concatenate([[0.0], np.cumsum(sgn * at * zt)])
    cs1 = s1 + np.concatenate([[0.0], np.cumsum(sgn * rt * at * at)])
    k = np.flatnonzero(cs0[:-1] + beta * cs1[:-1] >= 0)
    k = k[0] if len(k) else len(order)
    return float(-cs0[k] / cs1[k])


class _Factor:
    """The Hessian's sparsity pattern over one set of rows and its factorisation; kept across
    inner problems on the same rows and penalties (``solve_real_time``)."""

    def __init__(self, n_rows: int):
        self.pattern = np.zeros(n_rows, bool)
        self.solver = self.gram = None


def _inner(rows: _Rows, lam: np.ndarray, rho: np.ndarray, x: np.ndarray, w: np.ndarray, y: np.ndarray,
           deadline: float, stats: NewtonStats, near, tol: float = 2e-8,
           fac: _Factor | None = None, max_steps: int = MAX_NEWTON) -> np.ndarray:
    """The minimiser of phi (module docstring, with ``1/2 sum w (y - x)^2`` as the objective)
    from y, by semismooth Newton with exact steps, at most ``max_steps`` of them.

    The Hessian's sparsity pattern holds the active rows and those within ``near`` (scaled; a
    number or one per row)
    of their bound; inactive rows enter it with zero weight. A step whose active set stays
    inside the pattern is a numeric refactorisation only (``qdldl.Solver.update``); one that
    leaves it widens the pattern (a new symbolic factorisation). Active rows change by a few
    each step (the steps are those of a primal active-set method), so most steps reuse it.
    """
    J, c, JT = rows.J, rows.c, rows.JT
    fac = fac or _Factor(len(c))
    g = J @ y + c
    r = w * (y - x)
    for _ in range(max_steps):
        z = lam + rho * g
        grad = r + JT @ np.maximum(z, 0.0)
        if np.abs(grad).max(initial=0.0) <= tol or time.perf_counter() >= deadline:
            break
        t0 = time.perf_counter()
        active = z > 0
        if fac.solver is None or np.any(active & ~fac.pattern):
            new = np.flatnonzero((active | (g > -near)) & ~fac.pattern)
            fac.pattern[new] = True
            if fac.gram is None:
                fac.gram = Gram(J, new)
            else:
                fac.gram.widen(new)
            fac.solver = qdldl.Solver(fac.gram.matrix(w, rho * active), upper=True)
        else:
            fac.solver.update(fac.gram.matrix(w, rho * active), upper=True)
        d = fac.solver.solve(-grad)
        stats.factor_time += time.perf_counter() - t0
        stats.newton += 1
        a, wd = J @ d, w * d
        alpha = _exact_step(r, d, wd, z, rho, a)
        # g and r are linear in y: update them along the step instead of recomputing
        y, g, r = y + alpha * d, g + alpha * a, r + alpha * wd
        if alpha * np.abs(d).max(initial=0.0) < 2e-13:
            break
    return y


def _near(prob: Problem, rows: "_Rows") -> np.ndarray:
    """(rows,) how close (scaled) to its bound each row joins the Hessian's pattern."""
    near = np.full(len(rows.c), NEAR_ACTIVE * float(prob.r.min(initial=1.0)))
    if len(prob.accel_agents):
        near[rows.kind == 4] = ACCEL_NEAR * float(prob.accel[prob.accel_agents].min())
    return near


def _stalled(hist: list) -> bool:
    """No halving of the violation over the last STALL_WINDOW outer iterations at RHO_MAX: a
    local infeasibility of the linearisations (jammed agents, a path threading a gap too
    narrow) that more iterations at that penalty do not cure."""
    if len(hist) <= STALL_WINDOW:
        return False
    return min(hist[-STALL_WINDOW:]) > 0.5 * hist[-STALL_WINDOW - 1]


def solve_newton(prob: Problem, X: np.ndarray, Y0: np.ndarray, deadline: float, certify_fn,
                 max_outer: int = 100, rho0: float = RHO0, stall: tuple | None = None):
    """Project B samples at once.

    prob: ``problem.Problem``; X, Y0: (B, N, H, 2) scaled and pinned (target and start).
    certify_fn(b, Y (N, H, 2) scaled) -> bool: the referee's verdict for sample b.
    A sample is done once an iterate that the referee passes is no nearer to X than the
    last one passed (by TOL_IMPROVE), or when it stalls after MAX_RESTARTS restarts; done
    samples leave the stacked problem.
    rho0: the initial penalty (a larger one keeps a feasible start's homotopy class).
    stall: (k, factor) or None: a sample not yet feasible whose worst row violation has not
    fallen below ``factor`` times its value k outer iterations earlier is given up ("stalled
    in its local try"; for a local try that a repair follows).
    Returns (Y (B, N, H, 2): per sample the feasible iterate, else the last one; feasible
    (B,) bool; NewtonStats; NewtonState for a warm start).
    """
    B = len(X)
    delta = DELTA_M / prob.L
    stats = NewtonStats(converged=[False] * B, reason=["time limit"] * B)
    Y = np.array(Y0, float)
    if prob.H <= 2:
        return Y, np.zeros(B, bool), stats, None
    mult, rho = _Multipliers(B), np.full(B, rho0)
    done = np.zeros(B, bool)
    best, best_d = [None] * B, np.full(B, np.inf)
    prev_viol, mu = np.full(B, np.inf), np.zeros(B)
    hist = [[] for _ in range(B)]
    vhist = [[] for _ in range(B)]  # every outer iteration's violation (the ``stall`` rule)
    restarts = np.zeros(B, int)
    for _ in range(max_outer):
        act = np.flatnonzero(~done)
        if time.perf_counter() >= deadline or not len(act):
            break
        stats.outer += 1
        rows = _Rows(prob, Y[act], act, B, delta)
        lam = mult.get(rows.key)
        rho_r = rho[act][rows.sample]
        x = np.concatenate([prob.flat(X[b]) for b in act])
        y0 = np.concatenate([prob.flat(Y[b]) for b in act])
        # A proximal weight damps the step where the last one raised the violation (the rows
        # are linearised, so a long step at a large penalty can overshoot): objective
        # 1/2 |y - x|^2 + mu/2 |y - y0|^2 = (1 + mu)/2 |y - (x + mu y0)/(1 + mu)|^2 + const.
        wv = np.repeat(1.0 + mu[act], prob.n_y)
        y = _inner(rows, lam, rho_r, (x + (wv - 1.0) * y0) / wv, wv, y0, deadline, stats, _near(prob, rows))
        g = rows.J @ y + rows.c
        viol_a = np.zeros(len(act))
        np.maximum.at(viol_a, rows.sample, np.maximum(g, 0.0))
        # Multipliers move only for samples that made progress (a safeguarded first-order
        # update): on a stalled linearisation they would grow without bound.
        progress = (viol_a <= LAM_PROGRESS * prev_viol[act])[rows.sample]
        lam = np.where(progress, np.maximum(0.0, lam + rho_r * g), lam)
        for pos, b in enumerate(act):
            Y[b] = prob.unflat(y[pos * prob.n_y:(pos + 1) * prob.n_y])
            v = viol_a[pos]
            if v <= delta and certify_fn(b, Y[b]):
                d2 = float(np.sum((Y[b] - X[b]) ** 2))
                if d2 < best_d[b]:
                    best[b] = Y[b].copy()
                if d2 > best_d[b] * (1 - TOL_IMPROVE):
                    done[b] = stats.converged[b] = True
                    stats.reason[b] = "feasible"
                    continue
                best_d[b] = min(best_d[b], d2)
            if v > prev_viol[b]:
                mu[b] = min(MU_GROW * mu[b] + MU_STEP, MU_MAX)
            else:
                mu[b] = mu[b] * MU_SHRINK if mu[b] > MU_STEP else 0.0
                if v > RHO_PROGRESS * prev_viol[b]:
                    rho[b] = min(rho[b] * RHO_GROW, RHO_MAX)
            prev_viol[b] = v
            vhist[b].append(v)
            if stall is not None and best[b] is None and len(vhist[b]) > stall[0] \
                    and v > stall[1] * vhist[b][-stall[0] - 1]:
                done[b], stats.reason[b] = True, "stalled in its local try: violation no longer falling"
                continue
            if rho[b] >= RHO_MAX:
                hist[b].append(v)
            if _stalled(hist[b]):
                if best[b] is not None:  # feasible already: keep that
                    done[b], stats.converged[b], stats.reason[b] = True, True, "feasible"
                elif restarts[b] < MAX_RESTARTS:  # from here, with a fresh penalty and multipliers
                    restarts[b] += 1
                    hist[b], prev_viol[b], rho[b], mu[b] = [], np.inf, RHO0, 0.0
                    lam[rows.sample == pos] = 0.0
                else:
                    done[b], stats.reason[b] = True, "stalled: violation no longer falling at the largest penalty"
        mult.put(act, rows.key, lam)
    feasible = np.array([bb is not None for bb in best])
    for b in range(B):
        if feasible[b]:  # the nearest passed iterate, whatever came after it
            Y[b] = best[b]
        elif stats.reason[b] == "time limit" and time.perf_counter() < deadline:
            stats.reason[b] = "outer iteration limit"
    return Y, feasible, stats, NewtonState(Y.copy())


RT_RHO = 300.0  # the real-time iteration's penalty (scaled units): 1e2 left some inputs uncertified, 1e3 and up took more Newton steps
RT_MAX_OUTER = 20


def solve_real_time(prob: Problem, X: np.ndarray, Y0: np.ndarray, deadline: float, certify_fn):
    """One linearisation at the previous solution Y0, solved to the first certified point: the
    real-time iteration of nonlinear MPC, for a target X near Y0 (the next Langevin step).

    The rows are linearised once, at Y0, with the speed faces that the steps of Y0 or of X
    reach (faces chosen at Y0 alone missed the steps the target turns); the half-planes imply
    the true constraints, so the convex problem's solution is feasible once its rows hold. It
    is solved by the augmented Lagrangian at the fixed penalty RT_RHO, from Y0 (fewer Newton
    steps than from X), keeping one Hessian pattern, until the rows hold and the referee
    agrees; a step that still leaves its speed disc gets every face of its polygon and the
    problem goes on. Not re-linearising costs nearness: the result is a little farther from X
    than ``solve_newton``'s from the same start, in a fraction of its time.

    X, Y0: (B, N, H, 2) scaled and pinned. Returns (Y (B, N, H, 2), feasible (B,) bool,
    NewtonStats); a sample not certified within RT_MAX_OUTER multiplier updates keeps Y0.
    """
    B = len(X)
    delta = DELTA_M / prob.L
    stats = NewtonStats(converged=[False] * B, reason=["not certified"] * B)
    Y, feasible = np.array(Y0, float), np.zeros(B, bool)
    if prob.H <= 2:
        return Y, feasible, stats
    samples = np.arange(B)
    x = np.concatenate([prob.flat(X[b]) for b in samples])
    y, w = np.concatenate([prob.flat(Y0[b]) for b in samples]), np.ones(len(x))
    full = np.zeros((B, prob.N, prob.H - 1), bool)
    full_a = np.zeros((B, len(prob.accel_agents), prob.H), bool)
    mult, rows = _Multipliers(B), None
    for _ in range(RT_MAX_OUTER):
        if time.perf_counter() >= deadline:
            break
        if rows is None:  # (re)build with the faces of ``full``; multipliers follow their rows
            rows = _Rows(prob, Y0, samples, B, delta, also=X, full=full, full_a=full_a)
            lam, rho = mult.get(rows.key), np.full(len(rows.c), RT_RHO)
            fac = _Factor(len(rows.c))
            near = _near(prob, rows)
        stats.outer += 1
        y = _inner(rows, lam, rho, x, w, y, deadline, stats, near, fac=fac, max_steps=RT_MAX_NEWTON)
        g = rows.J @ y + rows.c
        lam = np.maximum(0.0, lam + rho * g)
        viol = np.zeros(B)
        np.maximum.at(viol, rows.sample, np.maximum(g, 0.0))
        grown = False
        for b in np.flatnonzero(~feasible & (viol <= delta)):
            Yb = prob.unflat(y[b * prob.n_y:(b + 1) * prob.n_y])
            if certify_fn(b, Yb):
                Y[b], feasible[b] = Yb, True
                stats.converged[b], stats.reason[b] = True, "feasible (real-time iteration)"
                continue
            # The rows hold but the referee disagrees: a step turned where it has no face.
            over = prob.convex_violations(Yb)[0] > 0
            over_a = prob.accel_violations(Yb) > 0
            grown |= bool(np.any(over & ~full[b])) or bool(np.any(over_a & ~full_a[b]))
            full[b] |= over
            full_a[b] |= over_a
        if feasible.all():
            break
        if grown:
            mult.put(samples, rows.key, lam)
            rows = None
    return Y, feasible, stats
