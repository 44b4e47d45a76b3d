"""The projection problem P_Omega set up once per scenario: variables, convex rows, collision rows.

Everything here works in *scaled* units, the unit frame of ``pdmsim.frame`` (the diffusion
model's: metres about the workspace centre divided by ``L``, half the larger workspace side),
so that the QPs are well conditioned whatever the arena size; ``Problem.to_metres`` undoes it.

Variables: the free waypoints Y[i, h] for 1 <= h <= H-2 (start and goal are fixed, hence
exact), ordered *time-major*: ``var(i, h, c) = ((h - 1) * N + i) * 2 + c``. Time-major keeps
the KKT bandwidth per time step (agent-major ordering made ProxQP's sparse solver hang).

Rows are built as COO triplets ``(row, col, val)`` plus a constant, so that a row of waypoint
positions ``sum a . Y[i, h]`` with fixed endpoints folds those into its bound.

Radii are per waypoint (``pdmsim.margins``): R[i, h] = r_i + M[i, h], scaled. Continuous-time
safety: for a segment h -> h+1 of a pair with unit normal n, the two rows ``n . rel(h) >= R(h)``
and ``n . rel(h+1) >= R(h+1)`` (R(h) the pair's radius sum at waypoint h) hold each waypoint at
its own distance and put the whole relative segment (a convex combination of its ends) in the
half-plane ``n . p >= min(R(h), R(h+1))``, hence ``|p| >= min(R(h), R(h+1))`` between the
waypoints as well, the referee's between-waypoint radius (``pdmsim.constraints.check``).
"""
from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass

import numpy as np

from pdmsim import constraints as C
from pdmsim.frame import frame_of
from pdmsim.scenario import Scenario
from pdmsim.clearance import ClearanceGrid
from pdmsim.solvability import CELL_FRACTION, FreeSpace

from .near_pairs import NearPairs
from .obstacles import ObstacleSet, segment_excess  # noqa: F401 (part of this module's API)

N_FACES = 16  # inscribed polygon of the speed disc; its faces lie at cos(pi/16) = 0.981 of vmax*dt
FACE_GAMMA = 0.35  # a face enters the QP once the current step reaches this share of its offset
ROW_EPS = 2e-7  # scaled units (0.1 micrometre per metre of the larger workspace side): rows aim this far inside so round-off never crosses TOL


@dataclass
class Rows:
    """A block of linear rows ``l <= A z <= u`` in COO form (columns index the variables)."""

    row: np.ndarray
    col: np.ndarray
    val: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    key: np.ndarray | None = None  # (n,) int identity of each row where the builder gives one

    @property
    def n(self) -> int:
        return len(self.lo)

    @staticmethod
    def empty() -> "Rows":
        z = np.zeros(0)
        return Rows(z.astype(int), z.astype(int), z, z, z)


def certify(scn: Scenario, margins: np.ndarray, P: np.ndarray) -> tuple[bool, float]:
    """(feasible with radii inflated by ``margins`` (N,) or (N, H) >= 0, worst violation [m])
    for P (N, H, 2).

    The referee's own definition (``pdmsim.constraints.worst_violation``, which ``check``
    shares): feasible when no constraint, continuous time included, fails by more than TOL.
    Inflating radii only tightens constraints, so this implies the plain check. A plan with
    a non-finite position is (False, inf).
    """
    worst = C.worst_violation(scn, P, margins=margins)
    return worst <= C.TOL, worst


class Problem:
    """Scaled data of one projection: ``scn`` with radii inflated by ``margins`` [m], (N, H)
    per waypoint (``pdmsim.margins.resolve_margins``) or (N,) the same at every waypoint."""

    def __init__(self, scn: Scenario, margins: np.ndarray):
        self.scn = scn
        self.N, self.H = scn.n_agents, scn.horizon
        m = np.asarray(margins, float)
        self.margins = np.repeat(m[:, None], self.H, axis=1) if m.ndim == 1 else m  # (N, H) [m]
        ws = scn.workspace
        self.frame = frame_of(scn)
        self.L = self.frame.scale  # metres per scaled unit
        self.R = (scn.radii[:, None] + self.margins) / self.L  # (N, H) inflated radii, scaled
        self.r = self.R.min(axis=1)  # (N,) each agent's smallest inflated radius (for heuristics)
        # (n_y,) the inflated radius of each free coordinate, time-major as ``flat``
        self.box_r = np.repeat(self.R[:, 1:-1].T.reshape(-1), 2)
        self.step = scn.step_limits / self.L  # (N,) vmax*dt, scaled
        self.accel = scn.accel_limits / self.L  # (N,) amax*dt^2, scaled (inf: no limit)
        self.accel_agents = np.flatnonzero(scn.has_amax)  # (N_a,)
        self.lo = self.frame.to_unit(np.asarray(ws[0], float))
        self.hi = self.frame.to_unit(np.asarray(ws[1], float))
        self.start = self.frame.to_unit(scn.starts)
        self.goal = self.frame.to_unit(scn.goals)
        self.centers = self.frame.to_unit(np.asarray(scn.obstacle_centers, float).reshape(-1, 2))
        self.orad = scn.obstacle_radii / self.L
        # every obstacle kind, one column space: cylinders, boxes, movers (``obstacles.py``)
        self.obs = ObstacleSet(scn, self.frame)
        self.n_obs = self.obs.n_cols
        self.n_y = self.N * max(self.H - 2, 0) * 2
        self.reach = 1.0 * self.step.max() + 2.0 * self.R.max()  # active-set margin
        self._near_pairs = NearPairs(self.R)  # the agent pairs' active sets, kept across iterates
        self._grid: ClearanceGrid | None = None
        self._verdicts: OrderedDict = OrderedDict()

    def plan(self, Y: np.ndarray) -> np.ndarray:
        """Y (N, H, 2) scaled as a plan in metres with the scenario's exact starts and goals."""
        P = self.to_metres(Y)
        P[:, 0], P[:, -1] = self.scn.starts, self.scn.goals
        return P

    def verdict(self, P: np.ndarray) -> tuple[bool, float]:
        """``certify(scn, margins, P)`` for a plan P (N, H, 2) [m], remembered for the last few
        plans: the solver's last certified iterate is the plan ``project`` returns, so the
        final check is a lookup (a third of a real-time re-projection's checks)."""
        P = np.asarray(P, dtype=float)
        key = (P.shape, P.tobytes())
        if key not in self._verdicts:
            self._verdicts[key] = certify(self.scn, self.margins, P)
            while len(self._verdicts) > 8:
                self._verdicts.popitem(last=False)
        return self._verdicts[key]

    def free_space(self, radius: float, cell: float | None = None) -> FreeSpace:
        """The free space of a disc of ``radius`` [m] among the cylinders and boxes (re-routed
        starts search it for every stuck agent; moving cylinders are left to the projection).
        Every radius shares one clearance grid, built on the first call with cells of ``cell``
        [m] (default: a third of the smallest agent's radius with its least margin)."""
        if self._grid is None:
            scn = self.scn
            if cell is None:
                cell = CELL_FRACTION * float(np.min(scn.radii + self.margins.min(axis=1)))
            self._grid = ClearanceGrid(scn.workspace, scn.obstacle_centers, scn.obstacle_radii, cell, boxes=scn.boxes)
        return FreeSpace.on(self._grid, radius)

    # ---------------------------------------------------------------- conversions

    def to_scaled(self, P: np.ndarray) -> np.ndarray:
        return self.frame.to_unit(np.asarray(P, float))

    def to_metres(self, Y: np.ndarray) -> np.ndarray:
        return self.frame.to_metres(Y)

    def pin(self, Y: np.ndarray) -> np.ndarray:
        """Copy of Y (N, H, 2) with the exact start and goal."""
        Y = np.array(Y, float)
        Y[:, 0], Y[:, -1] = self.start, self.goal
        return Y

    def flat(self, Y: np.ndarray) -> np.ndarray:
        """(n_y,) free variables of Y (N, H, 2), time-major."""
        return np.ascontiguousarray(Y[:, 1:-1].transpose(1, 0, 2)).reshape(-1)

    def unflat(self, y: np.ndarray) -> np.ndarray:
        Y = np.empty((self.N, self.H, 2))
        Y[:, 0], Y[:, -1] = self.start, self.goal
        Y[:, 1:-1] = y.reshape(self.H - 2, self.N, 2).transpose(1, 0, 2)
        return Y

    def var(self, i: np.ndarray, h: np.ndarray) -> np.ndarray:
        """Column of coordinate x of waypoint (i, h) (y is +1); only valid for free h."""
        return ((h - 1) * self.N + i) * 2

    # ------------------------------------------------------------------ row terms

    def _terms(self, rows, i, h, a, sign):
        """COO of ``sign * a . Y[i, h]`` for each row, plus the constant from fixed waypoints.

        rows, i, h: (K,) ints; a: (K, 2); sign: scalar or (K,). Returns (r, c, v), const (K,).
        """
        sign = np.broadcast_to(np.asarray(sign, float), rows.shape)
        free = (h >= 1) & (h <= self.H - 2)
        const = np.zeros(len(rows))
        fix0, fix1 = h == 0, h == self.H - 1
        const[fix0] = sign[fix0] * np.einsum("kc,kc->k", a[fix0], self.start[i[fix0]])
        const[fix1] = sign[fix1] * np.einsum("kc,kc->k", a[fix1], self.goal[i[fix1]])
        col = self.var(i[free], h[free])
        r = np.repeat(rows[free], 2)
        c = np.stack([col, col + 1], axis=1).reshape(-1)
        v = (sign[free, None] * a[free]).reshape(-1)
        return (r, c, v), const

    def linear_rows(self, terms: list, lo: np.ndarray, hi: np.ndarray) -> Rows:
        """Rows ``lo <= sum_terms sign * a . Y[i, h] <= hi``; terms = [(i, h, a, sign), ...]."""
        k = len(lo)
        rows = np.arange(k)
        rr, cc, vv, const = [], [], [], np.zeros(k)
        for i, h, a, sign in terms:
            (r, c, v), cst = self._terms(rows, i, h, a, sign)
            rr.append(r), cc.append(c), vv.append(v)
            const += cst
        cat = (lambda x: np.concatenate(x)) if rr else (lambda x: np.zeros(0))
        return Rows(cat(rr).astype(int), cat(cc).astype(int), cat(vv), lo - const, hi - const)

    # ---------------------------------------------------------------- convex rows

    def speed_rows(self, Y: np.ndarray, full: np.ndarray | None = None, also: np.ndarray | None = None,
                   gamma: float = FACE_GAMMA, extra: np.ndarray | None = None) -> Rows:
        """Faces of the inscribed N_FACES-gon of each speed disc, chosen lazily.

        The polygon of segment (i, h) has a vertex on the current step direction, so the current
        step is inside whenever it is within vmax*dt. A face is included when the current step
        reaches ``gamma`` of its offset, or every face where ``full`` (N, H-1) bool says so
        (a segment whose step once left the disc), or the faces ``extra`` (N, H-1, N_FACES)
        bool names (``violated_faces``), or where the steps of ``also`` (N, H, 2, another
        plan, e.g. the target) reach ``gamma`` of it. Each face implies the true constraint.
        """
        d = np.diff(Y, axis=1)  # (N, H-1, 2)
        theta0 = np.arctan2(d[..., 1], d[..., 0])
        phi = _face_angles()
        off = self._face_offset()
        # the step's projection on face f is |d| cos(phi_f): no trigonometry per segment
        proj = np.linalg.norm(d, axis=-1)[..., None] * np.cos(phi)
        use = proj >= gamma * off
        if full is not None:
            use |= full[..., None]
        if extra is not None:
            use |= extra
        if also is not None:
            use |= _face_projections(theta0, np.diff(also, axis=1)) >= gamma * off
        i, h, f = np.nonzero(use)
        ang = theta0[i, h] + phi[f]
        af = np.stack([np.cos(ang), np.sin(ang)], axis=1)
        rows = self.linear_rows([(i, h + 1, af, 1.0), (i, h, af, -1.0)],
                                np.full(len(i), -np.inf), off[i, 0, 0])
        rows.key = (i * (self.H - 1) + h) * N_FACES + f
        return rows

    def _face_offset(self) -> np.ndarray:
        """(N, 1, 1) scaled offset of every polygon face (just inside the inscribed polygon)."""
        return (self.step * np.cos(np.pi / N_FACES))[:, None, None] * (1 - 1e-9) - ROW_EPS

    def violated_faces(self, Y: np.ndarray, Ynew: np.ndarray) -> np.ndarray:
        """(N, H-1, N_FACES) bool: faces of the polygons oriented at Y's steps (as in
        ``speed_rows``) that the steps of Ynew cross."""
        d = np.diff(Y, axis=1)
        return _face_projections(np.arctan2(d[..., 1], d[..., 0]), np.diff(Ynew, axis=1)) > self._face_offset()

    # ---------------------------------------------------------- acceleration rows

    def second_diff(self, Y: np.ndarray) -> np.ndarray:
        """(N_a, H, 2) second differences of the agents with amax, at rest at both ends
        (``pdmsim.constraints.second_differences``)."""
        return C.second_differences(Y[self.accel_agents])

    def accel_rows(self, Y: np.ndarray, full: np.ndarray | None = None, also: np.ndarray | None = None,
                   gamma: float = FACE_GAMMA, extra: np.ndarray | None = None) -> Rows:
        """Faces of the inscribed N_FACES-gon of each acceleration disc
        |Y[h+1] - 2 Y[h] + Y[h-1]| <= amax dt^2 (Y[-1] = start, Y[H] = goal), for the agents
        with amax, chosen lazily exactly as ``speed_rows`` chooses speed faces: the polygon
        of (i, h) has a vertex on the current second difference; a face enters when that
        difference reaches ``gamma`` of its offset, or where ``full`` (N_a, H) bool,
        ``extra`` (N_a, H, N_FACES) bool or the second differences of ``also`` say so.
        Each face implies the true constraint. ``key``: (a * H + h) * N_FACES + f, a the
        position in ``accel_agents``."""
        if not len(self.accel_agents):
            return Rows.empty()
        H = self.H
        d = self.second_diff(Y)  # (N_a, H, 2)
        theta0 = np.arctan2(d[..., 1], d[..., 0])
        phi = _face_angles()
        off = self._accel_offset()
        use = (np.linalg.norm(d, axis=-1)[..., None] * np.cos(phi)) >= gamma * off
        if full is not None:
            use |= full[..., None]
        if extra is not None:
            use |= extra
        if also is not None:
            use |= _face_projections(theta0, self.second_diff(also)) >= gamma * off
        a, h, f = np.nonzero(use)
        i = self.accel_agents[a]
        ang = theta0[a, h] + phi[f]
        af = np.stack([np.cos(ang), np.sin(ang)], axis=1)
        rows = self.linear_rows([(i, np.minimum(h + 1, H - 1), af, 1.0), (i, h, af, -2.0),
                                 (i, np.maximum(h - 1, 0), af, 1.0)],
                                np.full(len(i), -np.inf), off[a, 0, 0])
        rows.key = (a * H + h) * N_FACES + f
        return rows

    def _accel_offset(self) -> np.ndarray:
        """(N_a, 1, 1) scaled offset of every acceleration polygon face."""
        return (self.accel[self.accel_agents] * np.cos(np.pi / N_FACES))[:, None, None] * (1 - 1e-9) - ROW_EPS

    def accel_violations(self, Y: np.ndarray) -> np.ndarray:
        """(N_a, H) true (not polygonal) acceleration violations, scaled."""
        return np.linalg.norm(self.second_diff(Y), axis=-1) - self.accel[self.accel_agents][:, None]

    def violated_accel_faces(self, Y: np.ndarray, Ynew: np.ndarray) -> np.ndarray:
        """(N_a, H, N_FACES) bool: faces of the polygons oriented at Y's second differences
        (as in ``accel_rows``) that those of Ynew cross."""
        d = self.second_diff(Y)
        return _face_projections(np.arctan2(d[..., 1], d[..., 0]), self.second_diff(Ynew)) > self._accel_offset()

    def box_rows(self, Y: np.ndarray, sticky: np.ndarray) -> Rows:
        """Workspace bounds lo + r <= y <= hi - r on free coordinates near a wall (or ``sticky``).

        sticky: (n_y,) bool. A coordinate within ``reach`` of its bound gets a row.
        """
        y = self.flat(Y)
        rr = self.box_r
        lo = np.tile(self.lo, self.N * (self.H - 2)) + rr + ROW_EPS
        hi = np.tile(self.hi, self.N * (self.H - 2)) - rr - ROW_EPS
        near = (y - lo < self.reach) | (hi - y < self.reach) | sticky
        idx = np.flatnonzero(near)
        return Rows(np.arange(len(idx)), idx, np.ones(len(idx)), lo[idx], hi[idx], key=idx)

    def convex_violations(self, Y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """True (not polygonal) speed and box violations, scaled: (N, H-1) and (n_y,)."""
        step = np.linalg.norm(np.diff(Y, axis=1), axis=-1) - self.step[:, None]
        y = self.flat(Y)
        rr = self.box_r
        lo = np.tile(self.lo, self.N * (self.H - 2)) + rr
        hi = np.tile(self.hi, self.N * (self.H - 2)) - rr
        return step, np.maximum(lo - y, y - hi)

    # ------------------------------------------------------------- collision rows

    def near(self, Y: np.ndarray, margin: float):
        """Active sets (h, i, j) agent pairs and (h, i, k) agent-obstacle over segments h->h+1,
        k in the obstacle column space of ``obstacles.py`` (cylinders first)."""
        aa = self._near_pairs(Y, margin)  # = C.near_agent_pairs(Y, self.R, margin)
        ao = self.obs.near(Y, self.R, margin)
        return aa, ao

    def pair_radii(self, h, i, j):
        """((K,), (K,)) the required distances of agent pairs (i, j) at waypoints h and h+1 (scaled)."""
        return self.R[i, h] + self.R[j, h], self.R[i, h + 1] + self.R[j, h + 1]

    def obstacle_radii(self, h, i, k):
        """((K,), (K,)) the required distances of agent i to static cylinder k at waypoints h
        and h+1 (scaled)."""
        return self.R[i, h] + self.orad[k], self.R[i, h + 1] + self.orad[k]

    def penetrations(self, Y: np.ndarray):
        """Penetrations of the inflated problem over near segments (scaled), continuous time
        included (``segment_excess``).

        Returns (aa (h, i, j, pen), ao (h, i, k, pen)) with pen > 0 only.
        """
        (h, i, j), (ho, io, ko) = self.near(Y, 0.0)
        pa = segment_excess(Y[i, h] - Y[j, h], Y[i, h + 1] - Y[j, h + 1], *self.pair_radii(h, i, j))
        po = self.obs.excess(Y, self.R, ho, io, ko)
        a, o = pa > 0, po > 0
        return (h[a], i[a], j[a], pa[a]), (ho[o], io[o], ko[o], po[o])


def _face_angles() -> np.ndarray:
    """(N_FACES,) face normals of the speed polygon relative to the step direction [rad]."""
    return np.pi / N_FACES * (2 * np.arange(N_FACES) + 1)


def _face_projections(theta0: np.ndarray, d: np.ndarray) -> np.ndarray:
    """(N, H-1, N_FACES): steps d (N, H-1, 2) projected on the face normals of polygons
    oriented at step directions theta0 (N, H-1) [rad]: |d| cos(phi_f - (angle(d) - theta0)).
    (Any leading shape: second differences (N_a, H, 2) too.)"""
    rel = np.arctan2(d[..., 1], d[..., 0]) - theta0
    return np.linalg.norm(d, axis=-1)[..., None] * np.cos(_face_angles() - rel[..., None])


def normals(rel0: np.ndarray, rel1: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit normals of the segment half-planes ``n . p >= R`` for relative segments rel0->rel1.

    rel0, rel1: (K, 2); R: (K,) required distance. The normal points at the segment's closest
    point to the origin (the SCP half-plane, tangent to the disc there; the whole segment lies
    in ``n . p >= dist``). A penetrating pair whose relative motion d = rel1 - rel0 runs
    through the origin (dead centre) takes the perpendicular on the right of d instead:
    pairs that meet head-on both keep right and pass like a roundabout instead of pushing
    straight back. Sides follow the geometry at every linearisation: a side fixed per pair
    can force segments across obstacles. Returns (n (K, 2), dist (K,)).
    """
    dist, t = C.closest_approach(rel0, rel1)
    d = rel1 - rel0
    c = rel0 + t[:, None] * d
    dn = np.linalg.norm(d, axis=1)
    cross = d[:, 0] * c[:, 1] - d[:, 1] * c[:, 0]
    dead = (np.abs(cross) <= 1e-3 * np.maximum(dn * R, 1e-12)) & (dist < R) & (dn > 1e-9)
    n = np.where(dist[:, None] > 1e-12, c / np.maximum(dist, 1e-12)[:, None], 0.0)
    right = np.stack([d[:, 1], -d[:, 0]], axis=1) / np.maximum(dn, 1e-12)[:, None]
    n[dead] = right[dead]
    # Degenerate: no motion and no separation; any fixed direction is a valid half-plane.
    deg = np.linalg.norm(n, axis=1) < 0.5
    n[deg] = np.array([1.0, 0.0])
    return n / np.linalg.norm(n, axis=1, keepdims=True), dist
