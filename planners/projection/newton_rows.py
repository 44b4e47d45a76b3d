"""The rows of the Newton ALM (``newton.py``): every row of one linearisation as ``g = J y + c <= 0``.

``_rows_at`` turns the two-sided blocks of ``problem.Problem`` (speed polygon, workspace box,
acceleration polygon) and the collision half-planes of ``iterate.linearise`` into one-sided
rows, each with a key that names it across linearisations (kind, end, waypoint, agent, other
agent or obstacle), so that its multiplier follows it when the rows are rebuilt at a new
iterate (``_Multipliers``). ``_Rows`` stacks the rows of several samples of a batch.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from .iterate import linearise
from .problem import Problem, Rows

# An acceleration face enters the rows once the second difference reaches this share of its
# offset (speed faces: ``problem.FACE_GAMMA``).
ACCEL_GAMMA = 0.9
KINDS = 5  # row families in the keys: speed, box, agent pairs, obstacles, acceleration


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


def _rows_at(prob: Problem, Y: np.ndarray, delta: float, also: np.ndarray | None = None,
             full: np.ndarray | None = None, full_a: np.ndarray | None = None):
    """All linearised rows of one sample at Y (N, H, 2): COO parts and keys. ``also`` (N, H, 2):
    a second plan whose steps choose speed and acceleration faces too; ``full`` (N, H-1) bool:
    segments with every speed face (``Problem.speed_rows``), ``full_a`` (N_a, H) bool:
    waypoints with every acceleration face (``Problem.accel_rows``)."""
    N, H = prob.N, prob.H
    speed = prob.speed_rows(Y, np.zeros((N, H - 1), bool) if full is None else full, also)
    accel = prob.accel_rows(Y, full_a, also, gamma=ACCEL_GAMMA)
    box = prob.box_rows(Y, np.zeros(prob.n_y, bool))  # coordinates near a wall only
    lin = linearise(prob, Y, None, lambda e, h, i, j, kind: 0.0, delta)
    ka = len(lin.h_a)
    key_a = ((lin.e_a * (H - 1) + lin.h_a) * N + lin.i_a) * N + lin.j_a
    key_o = ((lin.e_o * (H - 1) + lin.h_o) * N + lin.i_o) * max(prob.n_obs, 1) + lin.k_o
    parts = _one_sided(speed, speed.key, 0, delta) + _one_sided(box, box.key, 1, delta)
    if accel.n:
        parts += _one_sided(accel, accel.key, 4, delta)
    coll = _one_sided(lin.rows, np.concatenate([key_a, key_o]), 2, 0.0)
    for r, c, v, const, key in coll:  # obstacle rows are kind 3
        key = key + (np.arange(len(key)) >= ka)
        parts.append((r, c, v, const, key))
    return parts


class _Rows:
    """The rows of some samples at one linearisation: g = J y + c, y their free variables
    stacked; keys are unique over the whole batch (``key * B + sample``)."""

    def __init__(self, prob: Problem, Ys: np.ndarray, samples: np.ndarray, B: int, delta: float,
                 also: np.ndarray | None = None, full: np.ndarray | None = None,
                 full_a: np.ndarray | None = None):
        rr, cc, vv, consts, keys, samp = [], [], [], [], [], []
        n0 = 0
        for pos, b in enumerate(samples):
            parts = _rows_at(prob, Ys[pos], delta, None if also is None else also[pos],
                             None if full is None else full[pos], None if full_a is None else full_a[pos])
            for r, c, v, const, key in parts:
                rr.append(r + n0), cc.append(c + pos * prob.n_y), vv.append(v)
                consts.append(const), keys.append(key * B + b), samp.append(np.full(len(const), pos))
                n0 += len(const)
        cat = (lambda x, dt=float: np.concatenate(x) if x else np.zeros(0, dt))  # noqa: E731
        rr = cat(rr, int)
        has = np.bincount(rr, minlength=n0) > 0  # rows on fixed waypoints only are constants: drop them
        renum = np.cumsum(has) - 1
        self.J = sp.csr_matrix((cat(vv), (renum[rr], cat(cc, int))), shape=(int(has.sum()), len(samples) * prob.n_y))
        self.c = cat(consts)[has]
        self.key = cat(keys, np.int64)[has]
        self.sample = cat(samp, int)[has]  # position in ``samples``
        self.kind = (self.key // B) % KINDS  # row family (``_rows_at``): 4 = acceleration
        self.JT = self.J.T.tocsr()  # for the gradients of every inner problem on these rows


class _Multipliers:
    """Multipliers of a batch by row key (rows come and go between linearisations)."""

    def __init__(self, B: int):
        self.B = B
        self.keys = np.zeros(0, np.int64)
        self.lams = np.zeros(0)

    def get(self, keys: np.ndarray) -> np.ndarray:
        if not len(self.keys):
            return np.zeros(len(keys))
        pos = np.clip(np.searchsorted(self.keys, keys), 0, len(self.keys) - 1)
        return np.where(self.keys[pos] == keys, self.lams[pos], 0.0)

    def put(self, samples: np.ndarray, keys: np.ndarray, lams: np.ndarray) -> None:
        """Replace the multipliers of ``samples`` by (keys, lams)."""
        keep = ~np.isin(self.keys % self.B, samples)
        k = np.concatenate([self.keys[keep], keys])
        v = np.concatenate([self.lams[keep], lams])
        order = np.argsort(k)
        self.keys, self.lams = k[order], v[order]
