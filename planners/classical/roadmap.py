"""Roadmaps for classes of agents (a clearance, a step length) among cylinders and boxes.

A roadmap is a graph whose vertices lie in the free space of a disc of radius ``clearance``
(the agent radius plus the tracking margin) and whose edges are straight segments no longer
than ``step`` (the agent's ``vmax * dt``) that stay in that free space all along: clear of
every static cylinder and of every box (the exact least clearance of the segment,
``pdmsim.clearance.segment_clearance``). One edge is one time step, so any walk on the
roadmap respects the speed limit. Moving cylinders are not part of the roadmap: the
space-time search avoids them.

Vertices: a triangular lattice of spacing ``step / density`` (isotropic: about 30 headings at
density 3), plus points on the centre lines of narrow gaps between two cylinders or between a
cylinder and a wall (a lattice coarser than the gap would miss the passage), plus any
``special`` points (the agents' starts and goals), which are always kept. Gaps next to boxes
get no extra points: the lattice alone must cover them (at density 3 its spacing is a third
of a step, well under the free width of the generators' aisles and doors).

Classes share one lattice (``RoadmapGroup``): its vertices are free for the group's smallest
clearance, its candidate edges join vertices within its longest step, and each candidate keeps
its exact clearance, so the roadmap of one class (``RoadmapGroup.view``) is a mask over them:
the geometry is tested once for every radius. A group of one class gives exactly that class's
own roadmap (``build_roadmap``).

Units: metres. Shapes are given in each docstring.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra
from scipy.spatial import cKDTree

from pdmsim.clearance import segment_clearance
from pdmsim.scenario import TOL

MAX_VERTICES = 20000  # lattice budget; the spacing is coarsened (down to one step) beyond it
EPS = 2e-6  # metres: more than the referee's tolerance, so free means strictly free


@dataclass(frozen=True)
class Roadmap:
    """Undirected graph in CSR form.

    ``xy`` (V, 2) vertex positions; the neighbours of ``v`` are
    ``indices[indptr[v]:indptr[v+1]]`` with edge lengths ``lengths[...]`` (no self loops);
    ``special`` (S,) the vertex index of each requested special point, in order; ``entry``
    (E,) each CSR entry's index among the entries of the ``RoadmapGroup`` it was cut from.
    """

    xy: np.ndarray
    indptr: np.ndarray
    indices: np.ndarray
    lengths: np.ndarray
    special: np.ndarray
    clearance: float
    step: float
    spacing: float
    entry: np.ndarray

    @property
    def n_vertices(self) -> int:
        return len(self.xy)

    def neighbours(self, v: int) -> tuple[np.ndarray, np.ndarray]:
        a, b = self.indptr[v], self.indptr[v + 1]
        return self.indices[a:b], self.lengths[a:b]

    def matrix(self) -> csr_matrix:
        n = self.n_vertices
        return csr_matrix((self.lengths, self.indices, self.indptr), shape=(n, n))

    def distance_fields(self, target: int) -> tuple[np.ndarray, np.ndarray]:
        """(V,) shortest roadmap length [m] and (V,) fewest edges from every vertex to ``target``.

        ``inf`` where ``target`` cannot be reached. The graph is symmetric, so a search from the
        target gives the distances *to* it.
        """
        m = self.matrix()  # symmetric: as a directed graph, with no transpose built
        length = dijkstra(m, directed=True, indices=target)
        hops = dijkstra(m, directed=True, indices=target, unweighted=True)
        return length, hops


def _lattice(workspace: np.ndarray, spacing: float, offset: np.ndarray) -> np.ndarray:
    """(K, 2) triangular lattice covering the workspace, shifted by ``offset`` (2,)."""
    lo, hi = workspace
    dy = spacing * np.sqrt(3.0) / 2.0
    ys = np.arange(lo[1] + offset[1] % dy, hi[1], dy)
    xs = np.arange(lo[0] + offset[0] % spacing - spacing, hi[0] + spacing, spacing)
    X = xs[None, :] + 0.5 * spacing * (np.arange(len(ys)) % 2)[:, None]
    Y = np.broadcast_to(ys[:, None], X.shape)
    pts = np.stack([X.ravel(), Y.ravel()], axis=1)
    return pts[(pts[:, 0] >= lo[0]) & (pts[:, 0] <= hi[0])]


def _gap_points(workspace: np.ndarray, centers: np.ndarray, orad: np.ndarray, clearance: float,
                spacing: float, reach: float, clearance_hi: float | None = None) -> np.ndarray:
    """(K, 2) points along the centre lines of gaps that a disc of radius ``clearance`` passes
    and that are narrower than a few lattice spacings beyond ``clearance_hi`` (None: the same).

    For two obstacles the line crosses the segment joining their centres at the middle of the
    free gap and runs perpendicular to it; for an obstacle and a wall it runs parallel to the
    wall, halfway between the obstacle's surface and the wall. Points are ``spacing / 2`` apart
    and reach ``reach`` metres either side.
    """
    wide = 2 * (clearance if clearance_hi is None else clearance_hi) + 3 * spacing  # wider: the lattice covers them
    ts = np.arange(-reach, reach + 1e-12, spacing / 2.0)
    out = []
    m = len(orad)
    if m >= 2:
        for k, l in cKDTree(centers).query_pairs(2 * orad.max() + wide, output_type="ndarray"):
            d = centers[l] - centers[k]
            D = np.linalg.norm(d)
            gap = D - orad[k] - orad[l]
            if gap < 2 * clearance or gap > wide:
                continue
            u = d / D
            mid = centers[k] + u * (orad[k] + 0.5 * gap)
            out.append(mid + ts[:, None] * np.array([-u[1], u[0]]))
    lo, hi = workspace
    for k in range(m):
        c, r = centers[k], orad[k]
        for axis in (0, 1):
            for wall, sign in ((lo[axis], -1.0), (hi[axis], 1.0)):
                gap = sign * (wall - c[axis]) - r
                if gap < 2 * clearance or gap > wide:
                    continue
                base = c.copy()
                base[axis] = c[axis] + sign * (r + 0.5 * gap)
                line = np.repeat(base[None], len(ts), axis=0)
                line[:, 1 - axis] += ts
                out.append(line)
    return np.concatenate(out) if out else np.zeros((0, 2))


def build_roadmap(workspace: np.ndarray, centers: np.ndarray, orad: np.ndarray, clearance: float,
                  step: float, special: np.ndarray, *, density: float = 3.0,
                  rng: np.random.Generator | None = None, deadline: float | None = None,
                  boxes: np.ndarray | None = None) -> Roadmap:
    """Roadmap for a disc of radius ``clearance`` [m] moving at most ``step`` [m] per edge:
    the one class of a ``RoadmapGroup`` (arguments as ``RoadmapGroup.build``)."""
    group = RoadmapGroup.build(workspace, centers, orad, (clearance, clearance), (step, step), special,
                               density=density, rng=rng, deadline=deadline, boxes=boxes)
    return group.view(clearance, step)


@dataclass(frozen=True)
class RoadmapGroup:
    """One lattice and its candidate edges for classes of clearance in ``clearances`` (lo, hi)
    and step in ``steps`` (lo, hi) [m].

    ``xy`` (V, 2): the special points first (``special`` (S,) the vertex of each requested
    one; ``n_special`` distinct), then the lattice and gap points free for the smallest
    clearance. Candidate edges in CSR form (``indptr`` (V+1,), ``indices``, ``lengths`` (E,)),
    every pair within the longest step, both directions; ``clear`` (E,) each one's exact
    clearance (capped at the largest clearance + a tolerance), ``vclear`` (V,) each vertex's.
    """

    xy: np.ndarray
    indptr: np.ndarray
    indices: np.ndarray
    lengths: np.ndarray
    clear: np.ndarray
    vclear: np.ndarray
    special: np.ndarray
    n_special: int
    clearances: tuple[float, float]
    steps: tuple[float, float]
    spacing: float
    rows: np.ndarray  # (E,) each entry's source vertex
    at_special: np.ndarray  # (E,) bool: the entry touches a special point

    @property
    def n_vertices(self) -> int:
        return len(self.xy)

    @classmethod
    def build(cls, workspace: np.ndarray, centers: np.ndarray, orad: np.ndarray, clearances, steps,
              special: np.ndarray, *, density: float = 3.0, rng: np.random.Generator | None = None,
              deadline: float | None = None, boxes: np.ndarray | None = None) -> "RoadmapGroup":
        """``workspace`` (2, 2), ``centers`` (M, 2), ``orad`` (M,), ``boxes`` (B, 5) or None;
        ``clearances``, ``steps`` (lo, hi) [m]; ``special`` (S, 2) points that become vertices
        whether or not a lattice point is near (the caller checks they are free). The lattice
        spacing is the shortest step / ``density``. ``rng`` shifts the lattice by a random
        offset (a new roadmap per seed); None: no shift. ``deadline``
        (``time.perf_counter()`` seconds): ``TimeoutError`` once passed."""
        workspace = np.asarray(workspace, float)
        centers = np.asarray(centers, float).reshape(-1, 2)
        orad = np.asarray(orad, float).reshape(-1)
        special = np.asarray(special, float).reshape(-1, 2)
        c_lo, c_hi = (float(c) for c in clearances)
        s_lo, s_hi = (float(s) for s in steps)
        area = float(np.prod(workspace[1] - workspace[0]))
        spacing = s_lo / density
        # A triangular lattice of spacing s has 2 / (sqrt(3) s^2) points per unit area.
        while spacing < s_lo and 2.0 * area / (np.sqrt(3.0) * spacing ** 2) > MAX_VERTICES:
            spacing = min(s_lo, spacing * 1.25)
        offset = rng.uniform(0.0, spacing, 2) if rng is not None else np.zeros(2)
        pts = _lattice(workspace, spacing, offset)
        gaps = _gap_points(workspace, centers, orad, c_lo, spacing, 1.5 * s_lo, clearance_hi=c_hi)
        cand = np.concatenate([pts, gaps])
        cap = c_hi + EPS
        cand_clear = segment_clearance(cand, cand, cap, workspace, centers, orad, deadline, boxes)
        keep = cand_clear >= c_lo + EPS - TOL
        # Special points first so their indices are known; identical special points share a vertex.
        sp_unique, sp_index = np.unique(special, axis=0, return_inverse=True)
        xy = np.concatenate([sp_unique, cand[keep]])
        vclear = np.concatenate([segment_clearance(sp_unique, sp_unique, cap, workspace, centers, orad,
                                                   deadline, boxes), cand_clear[keep]])
        pairs = cKDTree(xy).query_pairs(s_hi * (1 - 1e-9), output_type="ndarray")
        a, b = pairs[:, 0], pairs[:, 1]
        clear = segment_clearance(xy[a], xy[b], cap, workspace, centers, orad, deadline, boxes)
        # a pair no class can use is dropped here: below the smallest clearance (the special
        # points' edges need only the clearance itself, ``view``)
        ok = clear >= c_lo - TOL
        a, b, clear = a[ok], b[ok], clear[ok]
        length = np.linalg.norm(xy[a] - xy[b], axis=1)
        n = len(xy)
        row, col = np.concatenate([a, b]), np.concatenate([b, a])
        order = np.lexsort((col, row))
        indptr = np.concatenate([[0], np.cumsum(np.bincount(row, minlength=n))]).astype(np.int64)
        row, col = row[order].astype(np.int64), col[order].astype(np.int64)
        return cls(xy=xy, indptr=indptr, indices=col, rows=row,
                   at_special=(row < len(sp_unique)) | (col < len(sp_unique)),
                   lengths=np.concatenate([length, length])[order],
                   clear=np.concatenate([clear, clear])[order], vclear=vclear,
                   special=np.asarray(sp_index, int).reshape(-1), n_special=len(sp_unique),
                   clearances=(c_lo, c_hi), steps=(s_lo, s_hi), spacing=float(spacing))

    def view(self, clearance: float, step: float) -> Roadmap:
        """The roadmap of one class: clearance [m] in ``clearances``, step [m] in ``steps``.

        Its vertices are the group's (those it cannot stand on have no edges); an edge is a
        candidate no longer than ``step`` whose clearance is at least ``clearance`` + a
        tolerance, between vertices that keep it too. A start or goal may lie exactly at the
        clearance (a margin capped to its endpoint's clearance, ``pdmsim.margins``): an edge
        that touches a special point needs only the clearance itself (within the referee's
        tolerance), else it would have none.
        """
        V = self.n_vertices
        row, col = self.rows, self.indices
        strict = self.clear >= clearance + EPS - TOL
        vok = (self.vclear >= clearance + EPS - TOL) | (np.arange(V) < self.n_special)
        keep = strict | (self.at_special & (self.clear >= clearance - TOL))
        if not vok.all():
            keep &= vok[row] & vok[col]
        if step < self.steps[1]:
            keep &= self.lengths <= step * (1 - 1e-9)
        entry = np.flatnonzero(keep)
        counts = np.concatenate([[0], np.cumsum(keep)])
        return Roadmap(xy=self.xy, indptr=counts[self.indptr].astype(np.int64), indices=col[entry],
                       lengths=self.lengths[entry], special=self.special, clearance=float(clearance),
                       step=float(step), spacing=self.spacing, entry=entry)


def step_groups(classes: dict, share: float) -> list[list[tuple]]:
    """The classes (keys (clearance, step, ...)) grouped by step: sorted by step, a group
    starts at its shortest and takes every class up to ``share`` times it. Groups come in
    the order of their first agent, classes within a group in ``classes``' order."""
    steps = sorted({key[1] for key in classes})
    group_of_step, lo = {}, None
    for s in steps:
        if lo is None or s > lo * share:
            lo = s
        group_of_step[s] = lo
    out: dict[float, list] = {}
    for key in classes:  # insertion order: the order of each class's first agent
        out.setdefault(group_of_step[key[1]], []).append(key)
    return list(out.values())
