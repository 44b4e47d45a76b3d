"""The reference peer: the exact non-convex projection solved by IPOPT through CasADi.

``min |Y - X|^2`` over the free waypoints (the same objective as ALM/SCP, so distances are
comparable) subject to the true speed discs ``|Y[i,h+1] - Y[i,h]|^2 <= (vmax dt)^2``, for
agents with amax the true acceleration discs ``|Y[i,h+1] - 2 Y[i,h] + Y[i,h-1]|^2 <=
(amax dt^2)^2`` (at rest at both ends), the
workspace as variable bounds, and *continuous-time* collision avoidance in its exact smooth
form: one separating normal ``n`` (2 extra variables, ``|n|^2 <= 1``) per near segment pair,
with ``n . rel(h) >= R`` and ``n . rel(h+1) >= R`` at both ends of the segment h -> h+1.

Why this is exact (not a surrogate): over one segment the relative motion ``rel(t)`` of two
agents (or of an agent and a cylinder centre) is a line segment, and a line segment keeps a
distance >= R from the origin iff some |n| <= 1 has ``n . p >= R`` at both of its ends (the
half-plane contains the segment, a convex combination of its ends; conversely the unit vector
to the segment's closest point is such an n). So a point satisfying these rows passes the
referee's continuous check, waypoints included -- no sampling, no sagitta bound needed.

Boxes and moving cylinders (``obstacles.py``'s column space) have the same exact form. A box
is convex and its support in a direction n is the largest ``n . corner``, so a segment keeps
R from it iff some |n| <= 1 has ``n . (p - corner) >= R`` at both ends for each of its four
corners (eight smooth rows, one normal). Against a moving cylinder the relative motion is a
segment on each piece between the waypoint times and the path's times
(``pdmsim.obstacle_rows.mover_pieces``); each piece inside segment h -> h+1 gets its own
normal and a row at both of its ends, an end at fraction f of the step being
``(1 - f) Y[h] + f Y[h+1] - c(t)`` (R: the waypoint's radius at a waypoint, the step's smaller
one between, as the referee).

Rows exist only for segment pairs near in the initial iterate (``near_agent_pairs`` /
``near_obstacle_pairs`` with a generous margin). A solution can still bring a pair that had
no rows into contact; those pairs are then added and IPOPT re-solves from its last solution
(a few rounds, within the deadline), so a returned "converged" solution has rows for every
segment pair that touches.
"""
from __future__ import annotations

import time

import numpy as np
import scipy.sparse as sp

from .bounded import Cut, run_bounded
from .problem import ROW_EPS, Problem, normals

CAND_FACTOR = 2.0  # candidate margin = CAND_FACTOR * prob.reach (scaled): pairs this near get rows
MAX_ROUNDS = 6  # re-solves after adding pairs the previous solution brought into contact
# Seconds past the deadline that a round's child may take to return the iterate at which the
# iteration callback stopped IPOPT, before it is killed and the round's work lost.
REPLY_GRACE = 1.0


def _selector(prob: Problem, i: np.ndarray, h: np.ndarray) -> tuple[sp.csr_matrix, np.ndarray]:
    """Affine map ``y -> positions`` of waypoints (i, h): (2K, n_y) matrix S and (2K,) constant b.

    Row 2k + c is coordinate c of waypoint (i[k], h[k]); fixed endpoints go into b.
    """
    K = len(i)
    rows, cols = [], []
    b = np.zeros((K, 2))
    free = (h >= 1) & (h <= prob.H - 2)
    k = np.flatnonzero(free)
    col = prob.var(i[k], h[k])
    for c in range(2):
        rows.append(2 * k + c), cols.append(col + c)
    s0, s1 = h == 0, h == prob.H - 1
    b[s0], b[s1] = prob.start[i[s0]], prob.goal[i[s1]]
    r, c = np.concatenate(rows), np.concatenate(cols)
    S = sp.csr_matrix((np.ones(len(r)), (r, c)), shape=(2 * K, prob.n_y))
    return S, b.reshape(-1)


def _casadi_sparse(S: sp.spmatrix):
    import casadi as ca

    S = S.tocsc()
    S.sort_indices()
    sp_ = ca.Sparsity(S.shape[0], S.shape[1], S.indptr.tolist(), S.indices.tolist())
    return ca.DM(sp_, S.data.tolist())


class _PairSet:
    """Segment pairs with rows: agent-agent (h, i, j) and agent-obstacle (h, i, k), deduplicated."""

    def __init__(self, prob: Problem):
        self.prob = prob
        self.aa: set = set()
        self.ao: set = set()

    def add(self, Y: np.ndarray, margin: float) -> int:
        """Add segment pairs within ``margin`` (scaled) in Y; returns how many were new."""
        (h, i, j), (ho, io, ko) = self.prob.near(Y, margin)
        new_aa = set(zip(h.tolist(), i.tolist(), j.tolist())) - self.aa
        new_ao = set(zip(ho.tolist(), io.tolist(), ko.tolist())) - self.ao
        self.aa |= new_aa
        self.ao |= new_ao
        return len(new_aa) + len(new_ao)

    def arrays(self):
        aa = np.array(sorted(self.aa), int).reshape(-1, 3)
        ao = np.array(sorted(self.ao), int).reshape(-1, 3)
        return aa, ao


def _relative_maps(prob: Problem, aa: np.ndarray, ao: np.ndarray):
    """Affine maps of the relative positions at both segment ends, rows of all pairs stacked.

    Returns ([(D0, c0), (D1, c1)], [R0, R1]) where ``D_e y + c_e`` (2K,) is rel at end e
    (e = 0: waypoint h, 1: h+1) for the K = len(aa) + len(ao) pairs (ao: static cylinders)
    and R_e (K,) their required distance there (inflated radii, scaled, plus ROW_EPS).
    """
    maps = []
    for e in (0, 1):
        Si, bi = _selector(prob, aa[:, 1], aa[:, 0] + e)
        Sj, bj = _selector(prob, aa[:, 2], aa[:, 0] + e)
        So, bo = _selector(prob, ao[:, 1], ao[:, 0] + e)
        D = sp.vstack([Si - Sj, So]).tocsr()
        c = np.concatenate([bi - bj, bo - prob.centers[ao[:, 2]].reshape(-1)])
        maps.append((D, c))
    Ra = prob.pair_radii(aa[:, 0], aa[:, 1], aa[:, 2])
    Ro = prob.obstacle_radii(ao[:, 0], ao[:, 1], ao[:, 2])
    return maps, [np.concatenate([Ra[e], Ro[e]]) + ROW_EPS for e in (0, 1)]


class _ObstacleRows:
    """The exact rows of the agent-box and agent-mover pairs ``ao`` (h, i, k), k in the column
    space of ``obstacles.py`` (static cylinders, k < M, are left to ``_relative_maps``): row r
    reads ``n[q[r]] . (D_r y + c_r) >= R[r]`` with one normal q per box pair and per mover
    piece (module docstring).

    ``q`` (K,), ``D`` (2K, n_y), ``c`` (2K,), ``R`` (K,) (scaled, plus ROW_EPS); ``keys``
    (n_normals,) tuples ("o", h, i, k, piece) naming each normal; ``at`` (n_normals, 3) its
    (h, i, k) and ``piece`` (n_normals,) its piece within the segment (0 but for movers).
    """

    def __init__(self, prob: Problem, ao: np.ndarray):
        obs = prob.obs
        h, i, k = ao[:, 0], ao[:, 1], ao[:, 2]
        R0, R1 = prob.R[i, h], prob.R[i, h + 1]
        Rs = np.minimum(R0, R1)
        parts = []  # (normal (K,), i, h, w0, w1, point (K, 2), R)
        at, piece = [], []
        n_norm = 0

        def normals_for(sel, pc):
            nonlocal n_norm
            idx = np.arange(n_norm, n_norm + len(sel))
            at.append(ao[sel]), piece.append(pc)
            n_norm += len(sel)
            return idx

        box = np.flatnonzero((k >= obs.M) & (k < obs.M + obs.B))
        if len(box):
            q = normals_for(box, np.zeros(len(box), int))
            b = k[box] - obs.M
            one, zero = np.ones(len(box)), np.zeros(len(box))
            for corner in _corners(obs)[b].transpose(1, 0, 2):  # (K_box, 2) each of the four
                parts += [(q, i[box], h[box], one, zero, corner, R0[box]),
                          (q, i[box], h[box], zero, one, corner, R1[box])]
        for m in range(obs.Mm):
            sel = np.flatnonzero(k == obs.M + obs.B + m)
            if not len(sel):
                continue
            mp, rho = obs.pieces[m], obs.mrad[m]
            cnt = mp.count[h[sel]]
            row = np.repeat(sel, cnt)  # one normal per (pair, piece inside its segment)
            local = np.arange(len(row)) - np.repeat(np.cumsum(cnt) - cnt, cnt)
            pq = mp.first[h[row]] + local
            q = normals_for(row, local)
            f0, f1 = mp.f0[pq], mp.f1[pq]
            ra = np.where(f0 == 0.0, R0[row], Rs[row]) + rho
            rb = np.where(f1 == 1.0, R1[row], Rs[row]) + rho
            parts += [(q, i[row], h[row], 1.0 - f0, f0, mp.c[pq], ra),
                      (q, i[row], h[row], 1.0 - f1, f1, mp.c[pq + 1], rb)]
        self.n_normals = n_norm
        self.at = np.concatenate(at).reshape(-1, 3) if at else np.zeros((0, 3), int)
        self.piece = np.concatenate(piece) if piece else np.zeros(0, int)
        self.keys = [("o",) + tuple(r) + (int(p),) for r, p in zip(self.at.tolist(), self.piece)]
        if not parts:
            self.q, self.R, self.c = np.zeros(0, int), np.zeros(0), np.zeros(0)
            self.D = sp.csr_matrix((0, prob.n_y))
            return
        qq, ii, hh, w0, w1, pt, RR = (np.concatenate(x) for x in zip(*parts))
        S0, b0 = _selector(prob, ii, hh)
        S1, b1 = _selector(prob, ii, hh + 1)
        W0, W1 = sp.diags(np.repeat(w0, 2)), sp.diags(np.repeat(w1, 2))
        self.q, self.R = qq, RR + ROW_EPS
        self.D = (W0 @ S0 + W1 @ S1).tocsr()
        self.c = np.repeat(w0, 2) * b0 + np.repeat(w1, 2) * b1 - pt.reshape(-1)

    def initial_normals(self, prob: Problem, Y: np.ndarray) -> np.ndarray:
        """(n_normals, 2) the linearised rows' normals at Y (``ObstacleSet.rows``: n = a0 + a1)."""
        out = np.tile([1.0, 0.0], (self.n_normals, 1))
        if not self.n_normals:
            return out
        h, i, k = self.at[:, 0], self.at[:, 1], self.at[:, 2]
        first = np.unique(np.column_stack([h, i, k]), axis=0)  # each pair once (movers: several pieces)
        e, rh, ri, rk, a0, a1, _ = prob.obs.rows(Y, prob.R, first[:, 0], first[:, 1], first[:, 2], 0.0, normals)
        n = {(a, b, c, int(d) // 2): v for a, b, c, d, v in zip(rh.tolist(), ri.tolist(), rk.tolist(), e, a0 + a1)}
        for r, key in enumerate(zip(h.tolist(), i.tolist(), k.tolist(), self.piece.tolist())):
            if key in n:
                out[r] = n[key]
        return out


def _corners(obs) -> np.ndarray:
    """(B, 4, 2) the scaled boxes' corners (``pdmsim.geometry.box_corners`` in the problem's units)."""
    unit = np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]])
    local = unit[None] * obs.bhalf[:, None]
    return obs.bc[:, None] + np.einsum("bkl,bml->bkm", local, obs.brot)


def _deadline_callback(nx: int, ng: int, deadline: float):
    """An IPOPT iteration callback that asks IPOPT to stop once ``time.perf_counter()``
    passes ``deadline`` (IPOPT then returns ``User_Requested_Stop`` with its current iterate).
    IPOPT's own ``max_wall_time`` counts from the start of its solve only, not from CasADi's
    construction of the solver (its derivatives and their sparsity), which at fleet size can
    take a large part of the time left: the callback holds the hard stop from the deadline."""
    import casadi as ca

    class _Stop(ca.Callback):
        def __init__(self):
            ca.Callback.__init__(self)
            self.construct("deadline", {})

        def get_n_in(self):
            return ca.nlpsol_n_out()

        def get_n_out(self):
            return 1

        def get_name_in(self, i):
            return ca.nlpsol_out(i)

        def get_name_out(self, i):
            return "stop"

        def get_sparsity_in(self, i):
            name = ca.nlpsol_out(i)
            if name == "f":
                return ca.Sparsity.scalar()
            if name in ("x", "lam_x"):
                return ca.Sparsity.dense(nx)
            if name in ("g", "lam_g"):
                return ca.Sparsity.dense(ng)
            return ca.Sparsity(0, 0)

        def eval(self, arg):
            return [1 if time.perf_counter() >= deadline else 0]

    return _Stop()


def _solve_round(prob: Problem, x: np.ndarray, y0: np.ndarray, aa: np.ndarray, ao: np.ndarray,
                 n_prev: dict, deadline: float):
    """One IPOPT solve with rows for the given pairs, from y0, stopped at ``deadline`` (a
    ``time.perf_counter()`` value). Returns (y, normals dict, stats)."""
    import casadi as ca

    N, H = prob.N, prob.H
    cyl = ao[:, 2] < prob.obs.M
    ao, orows = ao[cyl], _ObstacleRows(prob, ao[~cyl])
    K0 = len(aa) + len(ao)  # pairs of agents and of static cylinders
    K = K0 + orows.n_normals
    y = ca.SX.sym("y", prob.n_y)
    nv = ca.SX.sym("n", 2 * K)
    g, lbg, ubg = [], [], []
    # speed discs, exact (squared form is smooth and convex)
    i_all = np.repeat(np.arange(N), H - 1)
    h_all = np.tile(np.arange(H - 1), N)
    S0, b0 = _selector(prob, i_all, h_all)
    S1, b1 = _selector(prob, i_all, h_all + 1)
    dstep = ca.mtimes(_casadi_sparse((S1 - S0).tocsr()), y) + ca.DM(b1 - b0)
    g.append(dstep[0::2] ** 2 + dstep[1::2] ** 2)
    ubg.append(np.repeat((prob.step * (1 - 1e-9)) ** 2, H - 1))
    lbg.append(np.full(N * (H - 1), -np.inf))
    ia = prob.accel_agents
    if len(ia):  # acceleration discs, exact: |Y[h+1] - 2 Y[h] + Y[h-1]|^2 <= (amax dt^2)^2, at rest at both ends
        i_a = np.repeat(ia, H)
        h_a = np.tile(np.arange(H), len(ia))
        (Sp, bp), (Sc, bc), (Sm, bm) = (_selector(prob, i_a, hh) for hh in
                                        (np.minimum(h_a + 1, H - 1), h_a, np.maximum(h_a - 1, 0)))
        dacc = ca.mtimes(_casadi_sparse((Sp - 2 * Sc + Sm).tocsr()), y) + ca.DM(bp - 2 * bc + bm)
        g.append(dacc[0::2] ** 2 + dacc[1::2] ** 2)
        ubg.append(np.repeat((prob.accel[ia] * (1 - 1e-9)) ** 2, H))
        lbg.append(np.full(len(ia) * H, -np.inf))
    keys = [("a",) + tuple(r) for r in aa.tolist()] + [("o",) + tuple(r) for r in ao.tolist()] + orows.keys
    n0 = np.zeros((K, 2))
    if K:
        nx, ny = nv[0::2], nv[1::2]
        geo = []
        if K0:
            maps, R = _relative_maps(prob, aa, ao)
            nx0, ny0 = nx[:K0], ny[:K0]
            for D, c in maps:  # n . rel(end) >= R(end) at both ends of each segment
                r = ca.mtimes(_casadi_sparse(D), y) + ca.DM(c)
                g.append(nx0 * r[0::2] + ny0 * r[1::2])
            lbg += R
            ubg += [np.full(K0, np.inf)] * 2
            r0 = (maps[0][0] @ y0 + maps[0][1]).reshape(-1, 2)
            r1 = (maps[1][0] @ y0 + maps[1][1]).reshape(-1, 2)
            geo.append(normals(r0, r1, np.minimum(*R))[0])
        if orows.n_normals:  # boxes and movers: n[q] . rel >= R, several rows per normal
            r = ca.mtimes(_casadi_sparse(orows.D), y) + ca.DM(orows.c)
            sel = (K0 + orows.q).tolist()
            g.append(nx[sel] * r[0::2] + ny[sel] * r[1::2])
            lbg.append(orows.R)
            ubg.append(np.full(len(orows.R), np.inf))
            geo.append(orows.initial_normals(prob, prob.unflat(y0)))
        g.append(nx ** 2 + ny ** 2)
        lbg.append(np.full(K, -np.inf))
        ubg.append(np.ones(K))
        # initial normals: kept from the previous round, else from the geometry of y0
        geo = np.concatenate(geo)
        n0 = np.array([n_prev.get(k, geo[q]) for q, k in enumerate(keys)]).reshape(K, 2)
    f = ca.sumsqr(y - ca.DM(x))
    rr = prob.box_r
    lbx = np.concatenate([np.tile(prob.lo, N * (H - 2)) + rr + ROW_EPS, np.full(2 * K, -1.0)])
    ubx = np.concatenate([np.tile(prob.hi, N * (H - 2)) - rr - ROW_EPS, np.full(2 * K, 1.0)])
    w, gall = ca.vertcat(y, nv), ca.vertcat(*g)
    stop = _deadline_callback(w.numel(), gall.numel(), deadline)  # referenced until the solve ends
    opts = {"print_time": False, "ipopt.print_level": 0, "ipopt.sb": "yes",
            "ipopt.max_wall_time": max(deadline - time.perf_counter(), 0.1), "iteration_callback": stop,
            "ipopt.max_iter": 3000, "ipopt.tol": 2e-8, "ipopt.constr_viol_tol": 2e-10}
    solver = ca.nlpsol("proj", "ipopt", {"x": w, "f": f, "g": gall}, opts)
    w0 = np.clip(np.concatenate([y0, n0.reshape(-1)]), lbx, ubx)
    sol = solver(x0=w0, lbx=lbx, ubx=ubx, lbg=np.concatenate(lbg), ubg=np.concatenate(ubg))
    wsol = np.asarray(sol["x"]).reshape(-1)
    nsol = wsol[prob.n_y:].reshape(K, 2)
    return wsol[:prob.n_y], {k: nsol[q] for q, k in enumerate(keys)}, solver.stats()


def solve_ipopt(prob: Problem, X: np.ndarray, deadline: float, y0: np.ndarray | None = None,
                max_rounds: int = MAX_ROUNDS) -> tuple[np.ndarray, dict]:
    """IPOPT towards the target X from y0 (both scaled, pinned (N, H, 2); y0 None: X itself).
    Returns (Y scaled, info).

    info: converged (IPOPT succeeded and no segment pair without rows touches), outer (solve
    rounds, at most ``max_rounds``), inner (IPOPT iterations, all rounds), reason, rows
    (segment pairs with rows), timed_out (the deadline, a ``time.perf_counter()`` value, cut
    the solve: IPOPT's wall-time limit is the time left).
    """
    if prob.n_y == 0:
        return X.copy(), {"converged": True, "outer": 0, "inner": 0, "reason": "no free waypoints",
                          "timed_out": False}
    x = prob.flat(X)
    pairs = _PairSet(prob)
    pairs.add(X, CAND_FACTOR * prob.reach)
    if y0 is not None:
        pairs.add(y0, CAND_FACTOR * prob.reach)
    y = x.copy() if y0 is None else prob.flat(y0)
    n_prev, iters, rounds, status, ok, timed_out = {}, 0, 0, "time limit", False, False
    while rounds < max_rounds:
        budget = deadline - time.perf_counter()
        if budget <= 0.05:
            timed_out = True
            break
        aa, ao = pairs.arrays()
        try:  # in a child process: building the solver is one call that no callback can stop
            y, n_prev, st = run_bounded(lambda: _solve_round(prob, x, y, aa, ao, n_prev, deadline),
                                        deadline + REPLY_GRACE)
        except Cut:
            timed_out, status = True, "time limit (the solver was still being built)"
            break
        rounds += 1
        iters += int(st.get("iter_count", 0))
        status, ok = str(st.get("return_status", "")), bool(st.get("success", False))
        if "CpuTime" in status or "WallTime" in status or status == "User_Requested_Stop":
            timed_out = True
            break
        # pairs the solution brought within touching distance but that had no rows yet
        if pairs.add(prob.unflat(y), CAND_FACTOR * prob.reach) and _touching_unrowed(prob, y, pairs):
            ok, status = False, f"{status}; new near pairs added"
            continue
        break
    return prob.unflat(y), {"converged": ok, "outer": rounds, "inner": iters, "reason": status,
                            "rows": len(pairs.aa) + len(pairs.ao), "timed_out": timed_out}


def _touching_unrowed(prob: Problem, y: np.ndarray, pairs: _PairSet) -> bool:
    """Whether any segment pair of y penetrates (margin ROW_EPS) -- a re-solve is needed then.

    Called after the new near pairs were added to ``pairs``; a penetration means a pair that
    had no rows in the last solve (pairs with rows meet them when IPOPT succeeded) or a failed
    solve, and in both cases solving again with the enlarged row set is the remedy.
    """
    (h, i, j), (ho, io, ko) = prob.near(prob.unflat(y), -ROW_EPS)
    return bool(len(h) or len(ho))
