"""Projection by an augmented Lagrangian over *all* rows, inner problems by semismooth Newton.

The rows are those of the paper's ALM and of SCP (``problem.Problem``): the inscribed speed
polygon, the workspace box, and one collision half-plane per near segment at both of its
waypoints (``iterate.linearise``, which makes the plan safe between waypoints too), all
linearised at the outer iterate Y_k. Unlike the paper's ALM (``alm.py``), which keeps the
convex rows as hard QP constraints, every row ``g = J y + c <= 0`` sits in

    phi(y) = 1/2 |y - x|^2 + sum_r (max(0, lam_r + rho_r g_r)^2 - lam_r^2) / (2 rho_r),

a strictly convex, piecewise quadratic function (as in QPALM). Its minimiser is found by
semismooth Newton: on the current active set the Hessian ``I + J_a^T diag(rho) J_a`` is sparse
and positive definite (one SuperLU factorisation), and the step length is the *exact*
minimiser of phi along the direction (a sort of the rows' breakpoints), so no line-search
parameter is tuned and a few steps reach the exact minimiser. Then ``lam <- max(0, lam + rho
g)``, the rows are re-linearised at the new iterate (normals, polygon orientation, active
segments; multipliers follow each row's identity), and the penalty of a sample grows while
its violation does not fall fast enough.

Every row is tightened by ``DELTA_M`` so that the ALM's asymptotic feasibility arrives in
finitely many steps with room for the referee's 1e-6 m; a sample is declared feasible only
by the referee's check (``certify_fn``). A batch of samples is one block-diagonal problem: one
factorisation per Newton step for all of them, each sample with its own penalty and test.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import splu

from .iterate import linearise
from .problem import Problem, Rows

DELTA_M = 2e-5  # metres: every row aims this far inside its bound
RHO0 = 10.0
RHO_MAX = 1e4
RHO_GROW = 10.0
MAX_NEWTON = 25  # per inner problem; exact line search usually needs far fewer
DEBUG = False
STALL_WINDOW = 12
LAM_PROGRESS = 0.9
MU_STEP, MU_GROW, MU_SHRINK, MU_MAX = 0.5, 4.0, 0.5, 1e3  # the proximal weight's schedule
MAX_RESTARTS = 3
RESTART_NOISE = 0.5
KINDS = 4  # row families in the keys: speed, box, agent pairs, obstacles


@dataclass
class NewtonState:
    """A warm start: iterate (B, N, H, 2) scaled, multipliers by row key, penalties (B,)."""

    Y: np.ndarray
    keys: np.ndarray
    lam: np.ndarray
    rho: np.ndarray

    def compatible(self, prob: Problem, batch: int = 1) -> bool:
        return self.Y.shape == (batch, prob.N, prob.H, 2)


@dataclass
class NewtonStats:
    outer: int = 0
    newton: int = 0
    factor_time: float = 0.0
    converged: list = field(default_factory=list)
    reason: list = field(default_factory=list)


def _one_sided(rows: Rows, key: np.ndarray, kind: int, delta: float):
    """COO (row, col, val), constant c and key of the rows ``g = a . z + c <= 0`` of a
    two-sided block ``lo <= A z <= hi``, each side tightened by ``delta``."""
    out = []
    for side, bound, sign in ((0, rows.hi, 1.0), (1, rows.lo, -1.0)):
        fin = np.isfinite(bound)
        if not np.any(fin):
            continue
        keep = fin[rows.row]
        new_id = np.cumsum(fin) - 1
        out.append((new_id[rows.row[keep]], rows.col[keep], sign * rows.val[keep],
                    -sign * bound[fin] + delta, (key[fin] * 2 + side) * KINDS + kind))
    return out


def _rows_at(prob: Problem, Y: np.ndarray, delta: float):
    """All linearised rows of one sample at Y (N, H, 2): COO parts and keys."""
    N, H = prob.N, prob.H
    full = np.zeros((N, H - 1), bool)
    speed = prob.speed_rows(Y, full)
    box = prob.box_rows(Y, np.ones(prob.n_y, bool))
    lin = linearise(prob, Y, None, lambda e, h, i, j, kind: 0.0, delta)
    ka = len(lin.h_a)
    key_a = ((lin.e_a * (H - 1) + lin.h_a) * N + lin.i_a) * N + lin.j_a
    key_o = ((lin.e_o * (H - 1) + lin.h_o) * N + lin.i_o) * max(len(prob.orad), 1) + lin.k_o
    parts = _one_sided(speed, speed.key, 0, delta) + _one_sided(box, box.key, 1, delta)
    coll = _one_sided(lin.rows, np.concatenate([key_a, key_o]), 2, 0.0)
    for r, c, v, const, key in coll:  # obstacle rows are kind 3
        key = key + (np.arange(len(key)) >= ka)
        parts.append((r, c, v, const, key))
    return parts


class _Rows:
    """The rows of a batch at one linearisation: g = J y + c (y all samples' free variables)."""

    def __init__(self, prob: Problem, Ys: np.ndarray, delta: float):
        B = len(Ys)
        rr, cc, vv, consts, keys, samp = [], [], [], [], [], []
        n0 = 0
        for b in range(B):
            for r, c, v, const, key in _rows_at(prob, Ys[b], delta):
                rr.append(r + n0), cc.append(c + b * prob.n_y), vv.append(v)
                consts.append(const), keys.append(key * B + b), samp.append(np.full(len(const), b))
                n0 += len(const)
        cat = (lambda x, dt=float: np.concatenate(x) if x else np.zeros(0, dt))  # noqa: E731
        J = sp.csr_matrix((cat(vv), (cat(rr, int), cat(cc, int))), shape=(n0, B * prob.n_y))
        has = np.diff(J.indptr) > 0  # rows on fixed waypoints only are constants: drop them
        self.J = J[np.flatnonzero(has)]
        self.c = cat(consts)[has]
        self.key = cat(keys, np.int64)[has]
        self.sample = cat(samp, int)[has]


def _exact_step(r0: np.ndarray, d: np.ndarray, wd: np.ndarray, z: np.ndarray, rho: np.ndarray,
                a: np.ndarray) -> float:
    """argmin over alpha >= 0 of phi(y + alpha d), phi as in the module docstring.

    r0 = w (y - x), wd = w d, z = lam + rho g at y, a = J d. phi' is piecewise linear and
    increasing: ``r0.d + alpha d.wd + sum_r a_r max(0, z_r + alpha rho_r a_r)``; walk its breakpoints.
    """
    act = (z > 0) | ((z == 0) & (a > 0))
    s0 = float(r0 @ d + np.sum(a[act] * z[act]))
    s1 = float(d @ wd + np.sum(rho[act] * a[act] ** 2))
    if s0 >= 0:
        return 0.0
    nz = a != 0
    beta = np.full(len(z), -1.0)
    beta[nz] = -z[nz] / (rho[nz] * a[nz])
    tog = np.flatnonzero(nz & (beta > 0) & (act != (a > 0)))  # rows entering (a > 0) or leaving
    if len(tog) == 0:
        return -s0 / s1
    tog = tog[np.argsort(beta[tog])]
    sgn = np.where(a[tog] > 0, 1.0, -1.0)
    cs0 = s0 + np.concatenate([[0.0], np.cumsum(sgn * a[tog] * z[tog])])
    cs1 = s1 + np.concatenate([[0.0], np.cumsum(sgn * rho[tog] * a[tog] ** 2)])
    k = np.flatnonzero(cs0[:-1] + beta[tog] * cs1[:-1] >= 0)
    k = k[0] if len(k) else len(tog)
    return float(-cs0[k] / cs1[k])


class _Gram:
    """The Hessians ``diag(w) + J^T diag(q) J`` of one linearisation, pattern computed once.

    Rows of J have at most 4 entries, so J^T diag(q) J is the sum of at most 16 products per
    row; their positions in a CSC pattern (the diagonal included) are found once, and each
    Newton step only sums weighted products into it (``np.bincount``), instead of building
    sparse products anew.
    """

    def __init__(self, J: sp.csr_matrix):
        n = J.shape[1]
        lens = np.diff(J.indptr)
        row = np.repeat(np.arange(J.shape[0]), lens)
        pos = np.arange(J.nnz) - J.indptr[row]  # slot of each entry within its row
        m = int(lens.max(initial=0))
        cols = np.full((J.shape[0], m), -1)
        vals = np.zeros((J.shape[0], m))
        cols[row, pos], vals[row, pos] = J.indices, J.data
        a, b = np.nonzero(np.ones((m, m), bool))
        ok = (cols[:, a] >= 0) & (cols[:, b] >= 0)
        self.t_row = np.nonzero(ok)[0]
        ca, cb = cols[:, a][ok], cols[:, b][ok]
        self.t_val = (vals[:, a] * vals[:, b])[ok]
        lin = np.concatenate([cb * n + ca, np.arange(n) * (n + 1)])  # column-major: CSC order
        uniq, self.t_pos = np.unique(lin, return_inverse=True)
        self.indices = (uniq % n).astype(np.int32)
        self.indptr = np.searchsorted(uniq // n, np.arange(n + 1)).astype(np.int32)
        self.n, self.nnz, self.n_t = n, len(uniq), len(self.t_val)

    def matrix(self, w: np.ndarray, q: np.ndarray) -> sp.csc_matrix:
        weights = np.concatenate([self.t_val * q[self.t_row], w])
        data = np.bincount(self.t_pos, weights=weights, minlength=self.nnz)
        return sp.csc_matrix((data, self.indices, self.indptr), shape=(self.n, self.n))


def _inner(rows: _Rows, lam: np.ndarray, rho: np.ndarray, x: np.ndarray, w: np.ndarray, y: np.ndarray,
           deadline: float, stats: NewtonStats, tol: float = 1e-8) -> np.ndarray:
    """The minimiser of phi (module docstring, with ``1/2 sum w (y - x)^2`` as the objective)
    from y, by semismooth Newton with exact steps."""
    J, c = rows.J, rows.c
    JT = J.T.tocsr()
    gram = _Gram(J)
    for _ in range(MAX_NEWTON):
        z = lam + rho * (J @ y + c)
        za = np.maximum(z, 0.0)
        grad = w * (y - x) + JT @ za
        if np.abs(grad).max(initial=0.0) <= tol or time.perf_counter() >= deadline:
            break
        t0 = time.perf_counter()
        d = splu(gram.matrix(w, np.where(z > 0, rho, 0.0)), permc_spec="MMD_AT_PLUS_A").solve(-grad)
        stats.factor_time += time.perf_counter() - t0
        stats.newton += 1
        alpha = _exact_step(w * (y - x), d, w * d, z, rho, J @ d)
        y = y + alpha * d
        if DEBUG:
            print(f"    newton |grad|={np.abs(grad).max():.2e} alpha={alpha:.3g} |d|={np.abs(d).max():.2e}")
        if alpha * np.abs(d).max(initial=0.0) < 1e-13:
            break
    return y


def _stalled(hist: list, rho: float) -> bool:
    """No halving of the violation over the last STALL_WINDOW outer iterations at RHO_MAX: a
    local infeasibility of the linearisations (jammed agents, a path threading a gap too
    narrow) that more iterations do not cure; the caller's fallback gets the time instead."""
    if len(hist) <= STALL_WINDOW:
        return False
    return min(hist[-STALL_WINDOW:]) > 0.5 * hist[-STALL_WINDOW - 1]


def solve_newton(prob: Problem, X: np.ndarray, Y0: np.ndarray, deadline: float, certify_fn,
                 state: NewtonState | None = None, max_outer: int = 100, tol_improve: float = 1e-3):
    """Project B samples at once.

    prob: ``problem.Problem``; X, Y0: (B, N, H, 2) scaled and pinned (target and start).
    certify_fn(b, Y (N, H, 2) scaled) -> bool: the referee's verdict for sample b.
    Returns (Y (B, N, H, 2): per sample the best feasible iterate, else the last one;
    feasible (B,) bool; NewtonStats; NewtonState for a warm start).
    """
    B = len(X)
    delta = DELTA_M / prob.L
    stats = NewtonStats(converged=[False] * B, reason=["time limit"] * B)
    Y = np.array(Y0, float)
    if prob.H <= 2:
        return Y, np.zeros(B, bool), stats, None
    x = np.concatenate([prob.flat(Xb) for Xb in X])
    if state is not None and state.compatible(prob, B):
        keys, lams, rho = state.keys, state.lam, state.rho.copy()
    else:
        keys, lams, rho = np.zeros(0, np.int64), np.zeros(0), np.full(B, RHO0)
    best, best_d = [None] * B, np.full(B, np.inf)
    done = np.zeros(B, bool)
    prev_viol = np.full(B, np.inf)
    hist = [[] for _ in range(B)]
    restarts = np.zeros(B, int)
    mu = np.zeros(B)
    for _ in range(max_outer):
        if time.perf_counter() >= deadline or done.all():
            break
        stats.outer += 1
        rows = _Rows(prob, Y, delta)
        pos = np.clip(np.searchsorted(keys, rows.key), 0, max(len(keys) - 1, 0))
        lam = np.where(keys[pos] == rows.key, lams[pos], 0.0) if len(keys) else np.zeros(len(rows.key))
        rho_r = rho[rows.sample]
        y0 = np.concatenate([prob.flat(Yb) for Yb in Y])
        # A proximal weight damps the step where the last one raised the violation (the rows
        # are linearised, so a long step at a large penalty can overshoot): objective
        # 1/2 |y - x|^2 + mu/2 |y - y0|^2 = (1 + mu)/2 |y - (x + mu y0)/(1 + mu)|^2 + const.
        wv = np.repeat(1.0 + mu, prob.n_y)
        y = _inner(rows, lam, rho_r, (x + (wv - 1.0) * y0) / wv, wv, y0, deadline, stats)
        g = rows.J @ y + rows.c
        Y = np.stack([prob.unflat(y[b * prob.n_y:(b + 1) * prob.n_y]) for b in range(B)])
        viol = np.zeros(B)
        np.maximum.at(viol, rows.sample, np.maximum(g, 0.0))
        # Multipliers move only for samples that made progress (a safeguarded first-order
        # update): on a stalled linearisation they would grow without bound.
        progress = (viol <= LAM_PROGRESS * prev_viol)[rows.sample]
        lam = np.where(progress, np.maximum(0.0, lam + rho_r * g), lam)
        order = np.argsort(rows.key)
        keys, lams = rows.key[order], lam[order]
        if DEBUG:
            w = np.argsort(-g)[:6]
            print("   worst rows kind", (rows.key[w] // B) % KINDS, "g", g[w].round(4), "lam", lam[w].round(1))
            loc = rows.key[w] // B // KINDS // 2
            M = max(len(prob.orad), 1)
            k_, rest = loc % M, loc // M
            i_, rest = rest % prob.N, rest // prob.N
            h_, e_ = rest % (prob.H - 1), rest // (prob.H - 1)
            print("    e h i k", np.c_[e_, h_, i_, k_][:3].tolist(), "J row", rows.J[w[0]].toarray().ravel()[rows.J[w[0]].indices], rows.J[w[0]].indices, rows.c[w[0]])
            print(f"  outer viol={viol} rho={rho} newton={stats.newton} rows={len(g)} dist={np.sum((Y - X) ** 2):.4f}")
        for b in np.flatnonzero(~done):
            if viol[b] <= delta and certify_fn(b, Y[b]):
                dist = float(np.sum((Y[b] - X[b]) ** 2))
                improving = dist < best_d[b] * (1 - tol_improve)
                if dist < best_d[b]:
                    best[b], best_d[b] = Y[b].copy(), dist
                if not improving or viol[b] <= 1e-3 * delta:
                    done[b], stats.converged[b], stats.reason[b] = True, True, "feasible and stationary"
            if viol[b] > prev_viol[b]:
                mu[b] = min(MU_GROW * mu[b] + MU_STEP, MU_MAX)
            else:
                mu[b] = mu[b] * MU_SHRINK if mu[b] > MU_STEP else 0.0
                if viol[b] > 0.25 * prev_viol[b]:
                    rho[b] = min(rho[b] * RHO_GROW, RHO_MAX)
            prev_viol[b] = viol[b]
            if rho[b] >= RHO_MAX:
                hist[b].append(viol[b])
            if not done[b] and best[b] is None and _stalled(hist[b], rho[b]):
                if restarts[b] < MAX_RESTARTS:
                    restarts[b] += 1
                    hist[b], prev_viol[b], rho[b], mu[b] = [], np.inf, RHO0, 0.0
                    mine = rows.sample == b
                    lam[mine] = 0.0
                    lams = lam[order]
                else:
                    done[b], stats.reason[b] = True, "stalled: violation no longer falling at the largest penalty"
    feasible = np.array([bb is not None for bb in best])
    out = np.stack([best[b] if feasible[b] else Y[b] for b in range(B)])
    for b in np.flatnonzero(~feasible):
        if stats.reason[b] == "time limit" and time.perf_counter() < deadline:
            stats.reason[b] = "outer iteration limit"
    return out, feasible, stats, NewtonState(out.copy(), keys, lams, np.maximum(rho / RHO_GROW, RHO0))
