"""Agent-obstacle rows of the projection for every obstacle kind: static cylinders, solid
rotated boxes and moving cylinders, in the problem's scaled units (``problem.Problem``).

Obstacles are numbered in one *column* space: the M static cylinders 0 .. M-1, then the B
boxes M .. M+B-1, then the moving cylinders M+B .. (the order of ``Scenario.obstacle_ids``).

Every row is a half-plane of one agent's positions over a segment h -> h+1:

    a0 . Y[i, h] + a1 . Y[i, h+1] >= lo,

chosen so that the rows of a segment together imply the referee's constraint on it
(``pdmsim.constraints.check``: each waypoint at its own radius, the points between at the
smaller one):

- cylinder: the normal n of the relative segment's closest point (``problem.normals``), at
  both waypoints: ``n . Y >= n . c + rho + R``.
- box: a separating direction n of the segment and the rectangle (towards the segment's point
  nearest the box when they are apart; the separating axis of least overlap when they meet)
  and the box's support ``s(n) = max_q n . q`` over its points: ``n . Y >= s(n) + R`` at both
  waypoints puts the whole segment at distance >= R from the box. Outside the box the normal
  turns continuously round a corner (it is the gradient of the distance to the rectangle).
- mover: the relative motion Y_i(t) - c(t) is linear between the waypoint times and the
  mover's path times (``pdmsim.obstacle_rows.mover_pieces``); each piece is a cylinder's
  segment: its own normal n (towards its closest point), a row at each of its two ends, an
  end at time t = (h + f) dt being the interpolated position:
  ``(1 - f) n . Y[i, h] + f n . Y[i, h+1] >= n . c(t) + rho + R`` (R: the waypoint's radius
  at a waypoint, the segment's smaller one between).

Row identity within a segment: ``e`` = 2 q + end for the q-th piece of the segment (end 0 or
1; cylinders and boxes have one piece: e = 0 at waypoint h, 1 at h+1).
"""
from __future__ import annotations

import numpy as np

from pdmsim.active_sets import near_obstacle_pairs
from pdmsim.geometry import box_frame, closest_approach, mover_positions, rect_signed_distance
from pdmsim.obstacle_rows import mover_pieces


class ObstacleSet:
    """Scaled obstacles of one problem: ``frame`` (``pdmsim.frame``) maps metres to the
    problem's unit coordinates (lengths divided by ``frame.scale``)."""

    def __init__(self, scn, frame):
        self.H, self.dt = scn.horizon, float(scn.dt)
        L = frame.scale
        unit = lambda x: frame.to_unit(np.asarray(x, float).reshape(-1, 2))  # noqa: E731
        self.centers = unit(scn.obstacle_centers)  # (M, 2)
        self.orad = scn.obstacle_radii / L  # (M,)
        b = np.array(scn.boxes, float).reshape(-1, 5)
        b[:, :2] = unit(b[:, :2])
        b[:, 2:4] /= L
        self.bc, self.bhalf, self.brot = box_frame(b)  # (B, 2), (B, 2), (B, 2, 2)
        self.bcirc = np.linalg.norm(self.bhalf, axis=1)  # (B,) circumradius
        self.mrad = scn.mover_radii / L  # (Mm,)
        self.mpaths = [np.column_stack([p[:, 0], unit(p[:, 1:])]) for p in scn.mover_paths]
        self.M, self.B, self.Mm = len(self.orad), len(self.bc), len(self.mrad)
        self.n_cols = self.M + self.B + self.Mm
        # per mover: its pieces (``_MoverPieces``), fixed for the problem
        self.pieces = [_MoverPieces(self.H, self.dt, p) for p in self.mpaths]
        e_max = max([2] + [2 * int(mp.count.max(initial=1)) for mp in self.pieces])
        self.E = e_max  # row identities per segment

    # --------------------------------------------------------------- active sets

    def near(self, Y: np.ndarray, R: np.ndarray, margin: float):
        """(h, i, k) segments of agents Y (N, H, 2) with radii R (N, H) within ``margin`` of
        an obstacle, k in the column space (boxes through their circumcircle)."""
        parts = [near_obstacle_pairs(Y, R, self.centers, self.orad, margin)]
        if self.B:
            h, i, k = near_obstacle_pairs(Y, R, self.bc, self.bcirc, margin)
            parts.append((h, i, k + self.M))
        Rs = np.minimum(R[:, :-1], R[:, 1:])
        for m in range(self.Mm):
            d = self._mover_segment_distance(self._mover_rel(Y, m), m)  # (N, H-1)
            i, h = np.nonzero(d < Rs + self.mrad[m] + margin)
            parts.append((h, i, np.full(len(h), self.M + self.B + m)))
        return tuple(np.concatenate(x).astype(int) for x in zip(*parts))

    def _mover_rel(self, Y: np.ndarray, m: int) -> np.ndarray:
        """(N, T, 2) agents' positions relative to mover m at its piece ends."""
        mp = self.pieces[m]
        f = mp.frac[:, None]
        return (1.0 - f) * Y[:, mp.seg] + f * Y[:, mp.seg + 1] - mp.c

    def _mover_segment_distance(self, rel: np.ndarray, m: int) -> np.ndarray:
        """(N, H-1) the closest approach of every agent segment to mover m (over its pieces),
        from the relative positions rel (N, T, 2) of ``_mover_rel``."""
        dist, _ = closest_approach(rel[:, :-1], rel[:, 1:])  # (N, T-1); piece q lies in seg[q]
        return np.minimum.reduceat(dist, self.pieces[m].first, axis=1)  # every segment has a piece

    # ------------------------------------------------------------- excesses

    def excess(self, Y: np.ndarray, R: np.ndarray, h, i, k, buffer: float = 0.0) -> np.ndarray:
        """(K,) how far segment h of agent i comes inside obstacle k's required distance
        (R (N, H) inflated radii, plus ``buffer``): each waypoint at its own radius, between
        them the smaller; continuous time exact for every kind. <= 0 where it holds."""
        out = np.empty(len(h))
        R0, R1 = R[i, h] + buffer, R[i, h + 1] + buffer
        cyl = k < self.M
        if np.any(cyl):
            kk = k[cyl]
            c = self.centers[kk]
            out[cyl] = segment_excess(Y[i[cyl], h[cyl]] - c, Y[i[cyl], h[cyl] + 1] - c,
                                      R0[cyl] + self.orad[kk], R1[cyl] + self.orad[kk])
        box = (k >= self.M) & (k < self.M + self.B)
        if np.any(box):
            b = k[box] - self.M
            q0, q1 = self._in_box(Y[i[box], h[box]], b), self._in_box(Y[i[box], h[box] + 1], b)
            half = self.bhalf[b]
            u = _segment_rect_argmin(q0, q1, half)
            sd = rect_signed_distance(q0 + u[:, None] * (q1 - q0), half)
            out[box] = np.maximum.reduce([R0[box] - rect_signed_distance(q0, half),
                                          R1[box] - rect_signed_distance(q1, half),
                                          np.minimum(R0[box], R1[box]) - sd])
        mov = k >= self.M + self.B
        for m in np.unique(k[mov]) - self.M - self.B:
            sel = k == self.M + self.B + m
            out[sel] = self._mover_excess(Y, m, h[sel], i[sel], R0[sel], R1[sel])
        return out

    def _in_box(self, p: np.ndarray, b: np.ndarray) -> np.ndarray:
        return np.einsum("kc,kcd->kd", p - self.bc[b], self.brot[b])

    def _mover_excess(self, Y, m, h, i, R0, R1) -> np.ndarray:
        rho = self.mrad[m]
        rel = self._mover_rel(Y, m)  # (N, T, 2)
        way_pos = self.pieces[m].way_pos  # piece ends at waypoints 0 .. H-1
        a = R0 + rho - np.linalg.norm(rel[i, way_pos[h]], axis=-1)
        b = R1 + rho - np.linalg.norm(rel[i, way_pos[h + 1]], axis=-1)
        dmin = self._mover_segment_distance(rel, m)[i, h]
        return np.maximum.reduce([a, b, np.minimum(R0, R1) + rho - dmin])

    # ---------------------------------------------------------------- rows

    def rows(self, Y: np.ndarray, R: np.ndarray, h, i, k, extra: float, normals_fn):
        """Linearised rows of the near segments (h, i, k) at Y, required distances R (N, H)
        plus ``extra`` (scaled). normals_fn: ``problem.normals``.

        Returns (e, h, i, k, a0 (K, 2), a1 (K, 2), lo (K,)) with the rows
        ``a0 . Y[i, h] + a1 . Y[i, h+1] >= lo``.
        """
        out = []
        R0, R1 = R[i, h] + extra, R[i, h + 1] + extra
        cyl = k < self.M
        box = (k >= self.M) & (k < self.M + self.B)
        if np.any(cyl):
            hh, ii, kk = h[cyl], i[cyl], k[cyl]
            c = self.centers[kk]
            r0, r1 = R0[cyl] + self.orad[kk], R1[cyl] + self.orad[kk]
            n, _ = normals_fn(Y[ii, hh] - c, Y[ii, hh + 1] - c, np.minimum(r0, r1))
            s = np.einsum("kc,kc->k", n, c)
            out.append(_two_ends(hh, ii, kk, n, s + r0, s + r1))
        if np.any(box):
            hh, ii, kk = h[box], i[box], k[box]
            b = kk - self.M
            n = self._box_normals(self._in_box(Y[ii, hh], b), self._in_box(Y[ii, hh + 1], b), b)
            s = np.einsum("kc,kc->k", n, self.bc[b]) + np.einsum(
                "kd,kd->k", np.abs(np.einsum("kc,kcd->kd", n, self.brot[b])), self.bhalf[b])
            out.append(_two_ends(hh, ii, kk, n, s + R0[box], s + R1[box]))
        mov = k >= self.M + self.B
        for m in np.unique(k[mov]) - self.M - self.B:
            sel = k == self.M + self.B + m
            out.append(self._mover_rows(Y, m, h[sel], i[sel], R0[sel], R1[sel], normals_fn))
        if not out:
            z = np.zeros(0, int)
            return z, z, z, z, np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0)
        return tuple(np.concatenate(x) for x in zip(*out))

    def _box_normals(self, q0: np.ndarray, q1: np.ndarray, b: np.ndarray) -> np.ndarray:
        """(K, 2) separating directions (world frame) of segments q0 -> q1 (K, 2, box frames)
        from boxes b: towards the segment's nearest point where they are apart, else the
        separating axis of least overlap among the box's axes and the segment's normal."""
        half = self.bhalf[b]
        u = _segment_rect_argmin(q0, q1, half)
        p = q0 + u[:, None] * (q1 - q0)
        gap = p - np.clip(p, -half, half)
        dist = np.linalg.norm(gap, axis=1)
        n = gap / np.maximum(dist, 1e-300)[:, None]
        inside = dist <= 1e-12
        if np.any(inside):
            n[inside] = _least_overlap_axis(q0[inside], q1[inside], half[inside])
        return np.einsum("kd,kcd->kc", n, self.brot[b])  # back to the world frame

    def _mover_rows(self, Y, m, h, i, R0, R1, normals_fn):
        """Rows of the near segments (h, i) against mover m: for each piece q inside segment
        h, its normal and a row at both of its ends (e = 2 (q - first piece of h) + end),
        ordered by piece, then end, then the order of (h, i)."""
        mp = self.pieces[m]
        rho = self.mrad[m]
        rel = self._mover_rel(Y, m)  # (N, T, 2)
        cnt = mp.count[h]  # pieces inside each near segment
        row = np.repeat(np.arange(len(h)), cnt)  # the near segment of each (segment, piece)
        q = mp.first[h][row] + (np.arange(len(row)) - np.repeat(np.cumsum(cnt) - cnt, cnt))
        order = np.lexsort((row, q))  # by piece, then by near segment
        row, q = row[order], q[order]
        ii, r0, r1 = i[row], R0[row], R1[row]
        f0, f1 = mp.f0[q], mp.f1[q]
        ra = np.where(f0 == 0.0, r0, np.minimum(r0, r1)) + rho
        rb = np.where(f1 == 1.0, r1, np.minimum(r0, r1)) + rho
        n, _ = normals_fn(rel[ii, q], rel[ii, q + 1], np.minimum(ra, rb))
        e0 = 2 * (q - mp.first[mp.seg[q]])
        # per piece: its end-0 rows, then its end-1 rows
        k = np.full(len(q), self.M + self.B + m)
        ends = [(e0, h[row], ii, k, (1.0 - f0)[:, None] * n, f0[:, None] * n, _dot_by_piece(n, mp.c, q) + ra),
                (e0 + 1, h[row], ii, k, (1.0 - f1)[:, None] * n, f1[:, None] * n, _dot_by_piece(n, mp.c, q + 1) + rb)]
        grp = np.repeat(np.arange(2), len(q))
        piece = np.concatenate([q, q])
        o = np.lexsort((grp, piece))  # stable within (piece, end): the near segments' order
        return tuple(np.concatenate(x)[o] for x in zip(*ends))


class _MoverPieces:
    """One mover's pieces of relative motion on the plan's time grid (``mover_pieces``):
    ``seg``, ``frac`` (T,), ``c`` (T, 2) its centre at each piece end (scaled), ``way_pos``
    (H,) the piece ends at waypoints; for the T-1 pieces, ``f0``, ``f1`` (T-1,) the segment
    fractions of each piece's two ends; per segment, ``first`` (H-1,) its first piece and
    ``count`` (H-1,) how many lie inside it."""

    def __init__(self, H: int, dt: float, path: np.ndarray):
        self.seg, self.frac, t = mover_pieces(H, dt, path)
        self.c = mover_positions([path], t)[:, 0]
        seg, frac = self.seg, self.frac
        is_way = (frac == 0.0) | ((frac == 1.0) & (seg == H - 2))
        self.way_pos = np.flatnonzero(is_way)
        self.count = np.bincount(seg[:-1], minlength=H - 1)
        self.first = np.searchsorted(seg[:-1], np.arange(H - 1), side="left")
        self.f0 = frac[:-1]
        # a piece's far end: the next waypoint (f = 1) unless a path time inside the segment
        same = (seg[1:] == seg[:-1]) & (frac[1:] > frac[:-1])
        self.f1 = np.where(same, frac[1:], 1.0)


def _dot_by_piece(n: np.ndarray, c: np.ndarray, q: np.ndarray) -> np.ndarray:
    """(K,) ``n[k] . c[q[k]]`` for normals n (K, 2), centres c (T, 2), piece indices q (K,)."""
    cq = c[q]
    return n[:, 0] * cq[:, 0] + n[:, 1] * cq[:, 1]


def segment_excess(rel0: np.ndarray, rel1: np.ndarray, R0: np.ndarray, R1: np.ndarray) -> np.ndarray:
    """(K,) how far relative segments rel0 -> rel1 (K, 2) come inside their required distances
    R0 at the first waypoint, R1 at the second and min(R0, R1) between (the referee's radii).

    Where R0 == R1 it is R0 minus the closest approach (which no waypoint can exceed).
    """
    d, _ = closest_approach(rel0, rel1)
    cont = np.minimum(R0, R1) - d
    vary = R0 != R1
    if not np.any(vary):
        return cont
    way = np.maximum(R0 - np.linalg.norm(rel0, axis=-1), R1 - np.linalg.norm(rel1, axis=-1))
    return np.where(vary, np.maximum(cont, way), cont)


def _two_ends(h, i, k, n, lo0, lo1):
    """Rows ``n . Y[i, h] >= lo0`` (e = 0) and ``n . Y[i, h+1] >= lo1`` (e = 1)."""
    z = np.zeros_like(n)
    return (np.repeat([0, 1], len(h)), np.tile(h, 2), np.tile(i, 2), np.tile(k, 2),
            np.concatenate([n, z]), np.concatenate([z, n]), np.concatenate([lo0, lo1]))


def _segment_rect_argmin(q0: np.ndarray, q1: np.ndarray, half: np.ndarray) -> np.ndarray:
    """(K,) the parameter u in [0, 1] where segment q0 -> q1 (K, 2) comes nearest (least
    signed distance) to the rectangle [-a, a] x [-b, b] (half (K, 2)): the candidates of
    ``pdmsim.geometry.segment_rect_min_sd`` (piece boundaries of the convex, piecewise simple
    signed distance along the segment), the first best."""
    d = q1 - q0
    a, b = half[:, 0], half[:, 1]
    x0, y0, dx, dy = q0[:, 0], q0[:, 1], d[:, 0], d[:, 1]
    cands = [np.zeros_like(x0), np.ones_like(x0)]
    with np.errstate(divide="ignore", invalid="ignore"):
        for v0, dv, lim in ((x0, dx, a), (y0, dy, b)):
            for target in (-lim, 0.0 * lim, lim):
                cands.append((target - v0) / dv)
        for sx in (-1.0, 1.0):
            for sy in (-1.0, 1.0):
                cands.append(((a - b) - (sx * x0 - sy * y0)) / (sx * dx - sy * dy))
        dd = dx * dx + dy * dy
        for sx in (-1.0, 1.0):
            for sy in (-1.0, 1.0):
                cands.append(-((x0 - sx * a) * dx + (y0 - sy * b) * dy) / dd)
    u = np.clip(np.nan_to_num(np.stack(cands, axis=1), nan=0.0, posinf=0.0, neginf=0.0), 0.0, 1.0)
    q = q0[:, None] + u[..., None] * d[:, None]
    sd = rect_signed_distance(q, half[:, None])
    return u[np.arange(len(u)), np.argmin(sd, axis=1)]


def _least_overlap_axis(q0: np.ndarray, q1: np.ndarray, half: np.ndarray) -> np.ndarray:
    """(K, 2) box-frame unit axis n among +-x, +-y and +- the segment's normal that needs the
    least motion to separate segment q0 -> q1 from the rectangle: the smallest
    ``max_rect n . q - min(n . q0, n . q1)``."""
    d = q1 - q0
    dn = np.linalg.norm(d, axis=1)
    perp = np.stack([-d[:, 1], d[:, 0]], axis=1) / np.maximum(dn, 1e-300)[:, None]
    K = len(q0)
    axes = [np.broadcast_to(v, (K, 2)) for v in ([1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0])]
    axes += [perp, -perp]
    A = np.stack(axes, axis=1)  # (K, 6, 2)
    support = np.einsum("kac,kc->ka", np.abs(A), half)
    low = np.minimum(np.einsum("kac,kc->ka", A, q0), np.einsum("kac,kc->ka", A, q1))
    over = support - low
    over[:, 4:][dn <= 1e-12] = np.inf  # a point has no segment normal
    return A[np.arange(K), np.argmin(over, axis=1)]
