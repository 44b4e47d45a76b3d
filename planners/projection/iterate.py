"""The Gauss-Newton / sequential-QP loop shared by the ALM and SCP projections.

One iteration, at the current iterate Y (scaled, (N, H, 2)):

1. active sets: segments where a pair (or agent-obstacle) comes within ``Problem.reach``;
2. one unit normal per active segment (``problem.normals``: towards the closest point,
   "keep right" for dead-centre pairs), imposed at both of its waypoints: ``n . rel + t >= R + shift`` with a slack
   ``t >= 0`` per row -- the linearisation of ``g = R - |rel|`` is exactly this half-plane;
3. one QP: ``|y - x|^2 + mu |y - y_k|^2 + sum(rho_t / 2 t^2 + w_t t)`` over the convex set
   (inscribed speed polygon, inscribed acceleration polygon for agents with amax, workspace
   box: hard rows, added lazily and verified against the true constraints after each solve);
4. the step is accepted when it lowers the merit ``|Y - X|^2 + W * sum(penetration)``
   (true continuous-time penetrations); the proximal weight mu grows on rejection and shrinks
   on acceptance. The best feasible iterate is kept.

The method object (``alm.ALM``, ``scp.SCP``) decides the slack weights and row shifts and
updates its multipliers/penalty after an accepted step. Stopping: feasible and the merit no
longer improving (iterates may oscillate without meeting a step tolerance).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from pdmsim.constraints import TOL

from .gram import Gram
from .problem import N_FACES, ROW_EPS, Problem, Rows, normals
from .qp import QPSolver

SS_PASSES = 6  # semismooth passes per step (hinge active set re-guessed from the last solution)
SS_GROW_FROM = 4  # from this pass on the active set only grows
SS_KINK = 2e-6  # scaled: rows this close to their kink count as settled either way
MERIT_W = 40.0  # exact-penalty weight of the merit (scaled units, per unit length; above any multiplier seen)
# A speed face enters a QP once the iterate's step reaches this share of its offset; the faces
# a solution then crosses join for the rest of that linearisation. ProxQP's time grows with
# its row count far faster than linearly, so the QPs hold only the faces a step approaches.
QP_FACE_GAMMA = 0.9
# ProxQP's absolute tolerance as a share of ``convex_tol``: five times finer than the check its
# solutions must pass: finer costs ProxQP iterations (and hangs), coarser re-solves QPs for
# the rows their solutions broke (docs/projection.md).
QP_EPS_SHARE = 0.2


@dataclass
class State:
    """The working state of one sample (scaled units); a warm start reuses only its Y."""

    Y: np.ndarray  # (N, H, 2) last iterate
    lam_aa: np.ndarray  # (2, H-1, N, N) multipliers of the agent rows, [end, h, i, j]
    lam_ao: np.ndarray  # (E, H-1, N, M_all) [row identity e (``obstacles.py``), h, i, k]
    sticky: np.ndarray  # (n_y,) bool: coordinates that carry their box rows
    rho: float
    mu: float

    @staticmethod
    def fresh(prob: Problem, Y: np.ndarray, rho: float, mu: float) -> "State":
        N, H, M = prob.N, prob.H, prob.n_obs
        return State(Y.copy(), np.zeros((2, H - 1, N, N)), np.zeros((prob.obs.E, H - 1, N, M)),
                     np.zeros(prob.n_y, bool), rho, mu)

    def compatible(self, prob: Problem) -> bool:
        return (self.Y.shape == (prob.N, prob.H, 2) and self.lam_ao.shape[0] == prob.obs.E
                and self.lam_ao.shape[-1] == prob.n_obs)


@dataclass
class Stats:
    outer: int = 0
    qp_solves: int = 0
    qp_iters: int = 0
    qp_time: float = 0.0
    rejected: int = 0
    converged: bool = False
    reason: str = ""
    solvers: dict = field(default_factory=dict)
    polished: bool = False


@dataclass
class Linearisation:
    """The collision rows of one iteration: which (end, h, i, j|k) each row stands for."""

    rows: Rows
    e_a: np.ndarray
    h_a: np.ndarray
    i_a: np.ndarray
    j_a: np.ndarray
    e_o: np.ndarray
    h_o: np.ndarray
    i_o: np.ndarray
    k_o: np.ndarray

    def multipliers(self, st: "State") -> np.ndarray:
        """(rows,) each row's multiplier in ``st`` (agent rows first, as in ``rows``)."""
        return np.concatenate([st.lam_aa[self.e_a, self.h_a, self.i_a, self.j_a],
                               st.lam_ao[self.e_o, self.h_o, self.i_o, self.k_o]])


def linearise(prob: Problem, Y: np.ndarray, st: State, shift_fn, buffer: float = 0.0) -> Linearisation:
    """Collision rows at Y (one normal per active segment, at both ends; a moving obstacle's
    rows also at its path times inside the segment: ``obstacles.py``).
    shift_fn(e, h, i, j, kind) -> (K,).

    ``buffer`` (scaled) is added to every required distance (the ALM only meets its rows in
    the limit, so it aims a hair outside).
    """
    (h, i, j), (ho, io, ko) = prob.near(Y, prob.reach)
    # agent pairs: each row at its own waypoint's distance, the normal for the segment's smaller one
    R0, R1 = (R + ROW_EPS + buffer for R in prob.pair_radii(h, i, j))
    n, _ = normals(Y[i, h] - Y[j, h], Y[i, h + 1] - Y[j, h + 1], np.minimum(R0, R1))
    # obstacles, every kind: a0 . Y[i, h] + a1 . Y[i, h+1] >= lo
    e_o, h_o, i_o, k_o, a0, a1, lo_o = prob.obs.rows(Y, prob.R, ho, io, ko, ROW_EPS + buffer, normals)

    e_a = np.repeat([0, 1], len(h))
    h_a, i_a, j_a, na, Ra = np.tile(h, 2), np.tile(i, 2), np.tile(j, 2), np.tile(n, (2, 1)), np.concatenate([R0, R1])
    wa = h_a + e_a
    lo = np.concatenate([Ra + shift_fn(e_a, h_a, i_a, j_a, "aa"), lo_o + shift_fn(e_o, h_o, i_o, k_o, "ao")])
    ka, ko_ = len(h_a), len(h_o)
    agent = prob.linear_rows([(i_a, wa, na, 1.0), (j_a, wa, na, -1.0)], lo[:ka], np.full(ka, np.inf))
    obst = prob.linear_rows([(i_o, h_o, a0, 1.0), (i_o, h_o + 1, a1, 1.0)], lo[ka:], np.full(ko_, np.inf))
    rows = Rows(np.concatenate([agent.row, obst.row + ka]), np.concatenate([agent.col, obst.col]),
                np.concatenate([agent.val, obst.val]), np.concatenate([agent.lo, obst.lo]),
                np.concatenate([agent.hi, obst.hi]))
    keep = rows.val != 0  # a waypoint's row has no term on the segment's other end
    rows = Rows(rows.row[keep], rows.col[keep], rows.val[keep], rows.lo, rows.hi)
    return Linearisation(rows, e_a, h_a, i_a, j_a, e_o, h_o, i_o, k_o)


def _stack(blocks: list[Rows], n_cols: int):
    off, r, c, v, lo, hi = 0, [], [], [], [], []
    for b in blocks:
        r.append(b.row + off), c.append(b.col), v.append(b.val), lo.append(b.lo), hi.append(b.hi)
        off += b.n
    A = sp.csc_matrix((np.concatenate(v), (np.concatenate(r), np.concatenate(c))), shape=(off, n_cols))
    return A, np.concatenate(lo), np.concatenate(hi)


def convex_rows(prob: Problem, Y: np.ndarray, st: State, extra: np.ndarray | None = None,
                extra_a: np.ndarray | None = None) -> list[Rows]:
    """The hard convex rows of one QP at the iterate Y: the speed polygons' faces that Y's
    steps reach QP_FACE_GAMMA of, those ``extra`` (N, H-1, N_FACES) bool names (faces an
    earlier solution of this linearisation crossed), the same for the acceleration polygons
    of the agents with amax (``extra_a`` (N_a, H, N_FACES)), and the box rows near a wall or
    sticky."""
    return [prob.speed_rows(Y, gamma=QP_FACE_GAMMA, extra=extra),
            prob.accel_rows(Y, gamma=QP_FACE_GAMMA, extra=extra_a), prob.box_rows(Y, st.sticky)]


def convex_tol(prob: Problem) -> float:
    """Scaled tolerance within which a QP solution must keep the true convex constraints (half
    the referee's TOL, so that round-off cannot fail the final check)."""
    return 0.5 * TOL / prob.L


def qp_eps(prob: Problem) -> float:
    """ProxQP's absolute tolerance for this problem's QPs (scaled units)."""
    return QP_EPS_SHARE * convex_tol(prob)


def merit(prob: Problem, Y: np.ndarray, X: np.ndarray) -> tuple[float, float, float]:
    """Exact-penalty merit: (|Y - X|^2 + W sum(penetration), objective |Y - X|^2, max
    penetration), scaled units, true continuous-time penetrations; convex rows assumed."""
    (_, _, _, pa), (_, _, _, po) = prob.penetrations(Y)
    pen = np.concatenate([pa, po])
    obj = float(np.sum((Y - X) ** 2))
    return obj + MERIT_W * float(pen.sum()), obj, float(pen.max(initial=0.0))


class _QPStep:
    """Builds and solves the QP of one linearisation, in one of the two forms.

    ``rows`` (SCP): collision rows are QP rows with a slack ``t >= 0`` priced
    ``rho_t/2 t^2 + w_t t``. ``penalty`` (ALM): the hinge ``rho/2 max(0, lo - a.y)^2`` of each
    row goes into the objective (H += rho a a', g -= rho lo a) for the rows active at the
    current guess, and a semismooth loop re-solves until the active set settles; the QP then
    holds only the convex rows (ten times fewer rows for ProxQP than the slack form). Both give
    the same minimiser; ``t`` (the hinge values) feeds the multiplier update.
    """

    deadline = float("inf")  # perf_counter() value, the hard stop: semismooth passes and QP solves stop there
    act = None  # (rows,) bool: the hinge rows active at the last solution
    gram = None

    def __init__(self, prob: Problem, lin: Linearisation, st: State, method, solver: QPSolver, x, stats: Stats):
        self.prob, self.lin, self.st, self.method, self.solver, self.x, self.stats = prob, lin, st, method, solver, x, stats
        n_y = prob.n_y
        r = lin.rows
        self.J = sp.csr_matrix((r.val, (r.row, r.col)), shape=(r.n, n_y))
        self.lo = r.lo

    def _solve(self, H, g, A, lo, hi):
        key = (A.shape, H.nnz, hash(A.indices.tobytes()), hash(A.indptr.tobytes()),
               hash(H.indices.tobytes()), hash(H.indptr.tobytes()))
        res = self.solver.solve(H, g, A, lo, hi, key=key, deadline=self.deadline)
        self.stats.qp_solves += 1
        self.stats.qp_iters += res.iters
        self.stats.qp_time += res.time_s
        self.stats.solvers[res.solver] = self.stats.solvers.get(res.solver, 0) + 1
        return res

    def penalty_objective(self, yk: np.ndarray, act: np.ndarray):
        """(H csc (n_y, n_y), g (n_y,)) of the penalty form with the hinge rows ``act`` on.

        Inactive rows keep a negligible weight so that the Hessian's pattern (and ProxQP's
        persistent object) stays the same through the semismooth loop.
        """
        st, n_y = self.st, self.prob.n_y
        D = np.full(n_y, 2.0 * (1.0 + st.mu))
        w = np.where(act, st.rho, 1e-12 * st.rho)
        if self.gram is None:  # one pattern for every QP of this linearisation
            self.gram = Gram(self.J, upper=False)
        H = self.gram.matrix(D, w).copy()
        g = -2.0 * self.x - 2.0 * st.mu * yk - self.J.T @ (w * self.lo)
        return H, g

    def solve(self, convex: list[Rows], yk: np.ndarray):
        """(y (n_y,) or None, hinge values t (rows,)) of the QP at proximal centre yk."""
        prob, st, n_y = self.prob, self.st, self.prob.n_y
        D = np.full(n_y, 2.0 * (1.0 + st.mu))
        g0 = -2.0 * self.x - 2.0 * st.mu * yk
        n_t = self.lin.rows.n
        if self.method.form == "rows":
            rho_t, w_t = self.method.slack_weights(st)
            r = self.lin.rows
            coll = Rows(np.concatenate([r.row, np.arange(n_t)]), np.concatenate([r.col, n_y + np.arange(n_t)]),
                        np.concatenate([r.val, np.ones(n_t)]), r.lo, r.hi)
            slack = Rows(np.arange(n_t), n_y + np.arange(n_t), np.ones(n_t), np.zeros(n_t), np.full(n_t, np.inf))
            A, lo, hi = _stack(convex + [coll, slack], n_y + n_t)
            H = sp.diags(np.concatenate([D, np.full(n_t, rho_t)]), format="csc")
            res = self._solve(H, np.concatenate([g0, np.full(n_t, w_t)]), A, lo, hi)
            if not res.ok:
                return None, None
            return res.x[:n_y], np.maximum(res.x[n_y:], 0.0)
        A, lo, hi = _stack(convex, n_y)
        if A.shape[0] == 0:  # ProxQP needs at least one row
            A, lo, hi = sp.csc_matrix((np.zeros(1), ([0], [0])), shape=(1, n_y)), np.array([-np.inf]), np.array([np.inf])
        # The first guess of the hinge rows: the last solve's (an earlier lazy pass or a
        # rejected attempt of this linearisation), else the rows violated at yk or carrying a
        # multiplier (active at the last accepted step, though the re-linearised row and the
        # grown penalty may put yk just inside it). Each better guess means fewer semismooth
        # passes, hence fewer QPs (docs/projection.md has the counts).
        if self.act is not None:
            act = self.act
        else:
            act = (self.lo - self.J @ yk > 0.0) | (self.lin.multipliers(self.st) > 0.0)
        y = None
        for p in range(SS_PASSES):
            if p and (self.solver.timed_out or time.perf_counter() > self.deadline):  # keep the last pass's solution
                break
            H, g = self.penalty_objective(yk, act)
            res = self._solve(H, g, A, lo, hi)
            if not res.ok:
                return None, None
            y = res.x
            s = self.lo - self.J @ y
            new = s > 0.0
            # a row at the kink (|s| tiny) may sit on either side: the hinge is C^1 there
            if not np.any((new != act) & (np.abs(s) > SS_KINK)):
                break
            nxt = new | act if p + 1 >= SS_GROW_FROM else new  # later passes only grow (no cycling)
            if np.array_equal(nxt, act):  # only rows that may not leave want to: the same QP again
                break
            act = nxt
        self.act = new if y is not None else None
        # (Giving the rows that cycle an exact slack form cut the QP count by half but made
        # ProxQP's sparse solver hang on some of those QPs, so the active set just grows.)
        return y, np.maximum(self.lo - self.J @ y, 0.0)


def run(prob: Problem, X: np.ndarray, st: State, method, solver: QPSolver, deadline: float,
        max_outer: int = 80, tol_improve: float = 1e-4) -> tuple[np.ndarray | None, np.ndarray, Stats]:
    """Iterate from ``st.Y`` towards the projection of X (scaled, pinned (N, H, 2)).

    Returns (best feasible iterate or None, last iterate, Stats); ``st`` is left ready for a
    warm start. ``deadline`` is a ``time.perf_counter()`` value.
    """
    stats = Stats()
    solver.timed_out = False

    def expired() -> bool:  # the hard stop: the deadline passed, or a QP solve met it
        return solver.timed_out or time.perf_counter() > deadline

    tol = convex_tol(prob)
    Y = prob.pin(st.Y)
    phi, obj, pmax = method.merit(prob, Y, X, st)
    best, best_obj = (Y.copy(), obj) if pmax <= tol else (None, np.inf)
    x = prob.flat(X)
    if prob.n_y == 0:
        stats.converged, stats.reason = best is not None, "no free waypoints"
        return best, Y, stats
    while stats.outer < max_outer:
        if expired():
            stats.reason = "time limit"
            break
        stats.outer += 1
        phi, obj, pmax = method.merit(prob, Y, X, st)  # the multipliers may have moved
        lin = linearise(prob, Y, st, method.shift(st), method.buffer)
        step = _QPStep(prob, lin, st, method, solver, x, stats)
        step.deadline = deadline
        yk = prob.flat(Y)
        accepted = False
        extra = np.zeros((prob.N, prob.H - 1, N_FACES), bool)  # faces a solution crossed
        extra_a = np.zeros((len(prob.accel_agents), prob.H, N_FACES), bool)
        for _attempt in range(6):
            if expired():
                break
            for _lazy in range(4):  # add convex rows the last solution broke, then re-solve
                if _lazy and expired():
                    break
                y, t = step.solve(convex_rows(prob, Y, st, extra, extra_a), yk)
                if y is None:
                    break
                Yn = prob.unflat(y)
                sv, bv = prob.convex_violations(Yn)
                bad_s, bad_b, bad_a = sv > tol, bv > tol, prob.accel_violations(Yn) > tol
                if not (bad_s.any() or bad_b.any() or bad_a.any()):
                    break
                extra |= prob.violated_faces(Y, Yn) & bad_s[..., None]
                extra_a |= prob.violated_accel_faces(Y, Yn) & bad_a[..., None]
                st.sticky |= bad_b
            if y is None or bad_s.any() or bad_b.any() or bad_a.any():
                st.mu = max(4.0 * st.mu, 1e-2)
                stats.rejected += 1
                continue
            phin, objn, pmaxn = method.merit(prob, Yn, X, st)
            if phin <= phi * (1 + 1e-12) + 1e-15 or (pmaxn <= tol and objn < obj):
                accepted = True
                break
            st.mu = max(4.0 * st.mu, 1e-2)
            stats.rejected += 1
        if not accepted and expired():
            stats.reason = "time limit"
            break
        if not accepted:
            if method.on_stall(st):  # e.g. the ALM raises its penalty and tries again
                continue
            # even tiny proximal steps no longer lower the merit: a stationary point; it
            # counts as converged when the best iterate is feasible
            stats.converged = best is not None
            stats.reason = "no acceptable step"
            break
        method.update(st, lin, t, pmaxn, pmax)
        improve = abs(obj - objn)
        Y, phi, obj, pmax = Yn, phin, objn, pmaxn
        st.Y = Y
        st.mu = max(st.mu / 3.0, method.mu_min)
        if pmax <= tol:
            if obj < best_obj:
                best, best_obj = Y.copy(), obj
            if improve <= tol_improve * max(obj, 1e-12):
                stats.converged, stats.reason = True, "feasible, no further improvement"
                break
    else:
        stats.reason = "iteration limit"
    return best, Y, stats
