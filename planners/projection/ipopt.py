"""The reference peer: the exact non-convex projection solved by IPOPT through CasADi.

``min |Y - X|^2`` over the free waypoints with the true constraints in squared form:
``|Y[i,h+1] - Y[i,h]|^2 <= (vmax dt)^2``, the workspace as variable bounds, and
``|rel|^2 >= R^2`` for agent pairs and agent-obstacle pairs at every waypoint *and* at every
segment midpoint (the continuous-time check is non-smooth; the midpoint rows are the usual
smooth surrogate, so a result may still fail the continuous check -- the benchmark counts it
as a failure). Pairs that stay far apart in the input are left out when the problem is large
(a fixed candidate set: IPOPT cannot add rows on the way).
"""
from __future__ import annotations

import time

import numpy as np

from pdmsim.constraints import pair_indices

from .problem import ROW_EPS, Problem

FAR = 0.35  # scaled: pairs farther apart than this everywhere in the input are dropped (large N)


def _candidates(prob: Problem, X: np.ndarray):
    """Agent pairs (i, j) and agent-obstacle pairs (i, k) that the projection may bring together."""
    i, j = pair_indices(prob.N)
    if len(i) * prob.H > 20000:
        d = np.linalg.norm(X[i] - X[j], axis=-1).min(axis=1) - prob.r[i] - prob.r[j]
        i, j = i[d < FAR], j[d < FAR]
    M = len(prob.orad)
    io, ko = np.repeat(np.arange(prob.N), M), np.tile(np.arange(M), prob.N)
    if M and prob.N * M * prob.H > 20000:
        d = np.linalg.norm(X[io] - prob.centers[ko][:, None], axis=-1).min(axis=1) - prob.r[io] - prob.orad[ko]
        io, ko = io[d < FAR], ko[d < FAR]
    return i, j, io, ko


def solve_ipopt(prob: Problem, X: np.ndarray, deadline: float, **_ignored) -> tuple[np.ndarray, dict]:
    """IPOPT from the input X (scaled, pinned (N, H, 2)). Returns (Y scaled, info)."""
    import casadi as ca

    N, H = prob.N, prob.H
    if prob.n_y == 0:
        return X.copy(), {"converged": True, "outer": 0, "inner": 0, "reason": "no free waypoints"}
    y = ca.SX.sym("y", prob.n_y)
    coords = []
    for c in range(2):
        free = ca.reshape(y[c::2], N, H - 2)  # column h-1 holds waypoint h of every agent
        coords.append(ca.horzcat(ca.DM(prob.start[:, c]), free, ca.DM(prob.goal[:, c])))
    Px, Py = coords
    g, lbg, ubg = [], [], []
    # speed discs
    dx, dy = Px[:, 1:] - Px[:, :-1], Py[:, 1:] - Py[:, :-1]
    g.append(ca.vec(dx ** 2 + dy ** 2))
    s2 = np.repeat((prob.step * (1 - 1e-9)) ** 2, 1)[:, None] * np.ones((1, H - 1))
    ubg.append(s2.reshape(-1, order="F"))
    lbg.append(np.full(N * (H - 1), -np.inf))
    i, j, io, ko = _candidates(prob, X)
    mx, my = 0.5 * (Px[:, 1:] + Px[:, :-1]), 0.5 * (Py[:, 1:] + Py[:, :-1])
    if len(i):
        ii, jj = i.tolist(), j.tolist()
        R2 = ((prob.r[i] + prob.r[j] + ROW_EPS) ** 2)[:, None]
        for ax, ay, w in ((Px, Py, H), (mx, my, H - 1)):
            ex, ey = ax[ii, :] - ax[jj, :], ay[ii, :] - ay[jj, :]
            g.append(ca.vec(ex ** 2 + ey ** 2))
            lbg.append((R2 * np.ones((1, w))).reshape(-1, order="F"))
            ubg.append(np.full(len(i) * w, np.inf))
    if len(io):
        R2 = ((prob.r[io] + prob.orad[ko] + ROW_EPS) ** 2)[:, None]
        cx, cy = prob.centers[ko, 0][:, None], prob.centers[ko, 1][:, None]
        iol = io.tolist()
        for ax, ay, w in ((Px, Py, H), (mx, my, H - 1)):
            ex, ey = ax[iol, :] - ca.repmat(ca.DM(cx), 1, w), ay[iol, :] - ca.repmat(ca.DM(cy), 1, w)
            g.append(ca.vec(ex ** 2 + ey ** 2))
            lbg.append((R2 * np.ones((1, w))).reshape(-1, order="F"))
            ubg.append(np.full(len(io) * w, np.inf))
    x = prob.flat(X)
    f = ca.sumsqr(y - ca.DM(x))
    rr = np.tile(np.repeat(prob.r, 2), H - 2)
    lbx = np.tile(prob.lo, N * (H - 2)) + rr + ROW_EPS
    ubx = np.tile(prob.hi, N * (H - 2)) - rr - ROW_EPS
    budget = max(deadline - time.perf_counter(), 1.0)
    opts = {"print_time": False, "ipopt.print_level": 0, "ipopt.sb": "yes", "ipopt.max_cpu_time": budget,
            "ipopt.max_iter": 3000, "ipopt.tol": 1e-8, "ipopt.constr_viol_tol": 1e-10}
    solver = ca.nlpsol("proj", "ipopt", {"x": y, "f": f, "g": ca.vertcat(*g)}, opts)
    sol = solver(x0=np.clip(x, lbx, ubx), lbx=lbx, ubx=ubx, lbg=np.concatenate(lbg), ubg=np.concatenate(ubg))
    st = solver.stats()
    Y = prob.unflat(np.asarray(sol["x"]).reshape(-1))
    return Y, {"converged": bool(st.get("success", False)), "outer": int(st.get("iter_count", 0)),
               "inner": int(st.get("iter_count", 0)), "reason": str(st.get("return_status", ""))}
