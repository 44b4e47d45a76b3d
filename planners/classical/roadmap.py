"""Roadmaps for one class of agent (one clearance, one step length) among cylinders and boxes.

A roadmap is a graph whose vertices lie in the free space of a disc of radius ``clearance``
(the agent radius plus the tracking margin) and whose edges are straight segments no longer
than ``step`` (the agent's ``vmax * dt``) that stay in that free space all along: clear of
every static cylinder and of every box (the exact least signed distance of the segment to the
solid rotated rectangle, ``pdmsim.solvability.segments_free``). One edge is one time step, so
any walk on the roadmap respects the speed limit. Moving cylinders are not part of the
roadmap: the space-time search avoids them.

Vertices: a triangular lattice of spacing ``step / density`` (isotropic: about 30 headings at
density 3), plus points on the centre lines of narrow gaps between two cylinders or between a
cylinder and a wall (a lattice coarser than the gap would miss the passage), plus any
``special`` points (the agents' starts and goals), which are always kept. Gaps next to boxes
get no extra points: the lattice alone must cover them (at density 3 its spacing is a third
of a step, well under the free width of the generators' aisles and doors).

Units: metres. Shapes are given in each docstring.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra
from scipy.spatial import cKDTree

from pdmsim.solvability import segments_free

MAX_VERTICES = 20000  # lattice budget; the spacing is coarsened (down to one step) beyond it
_EPS = 2e-6  # metres: more than segments_free's tolerance, so free means strictly free


@dataclass(frozen=True)
class Roadmap:
    """Undirected graph in CSR form.

    ``xy`` (V, 2) vertex positions; the neighbours of ``v`` are
    ``indices[indptr[v]:indptr[v+1]]`` with edge lengths ``lengths[...]`` (no self loops);
    ``special`` (S,) the vertex index of each requested special point, in order.
    """

    xy: np.ndarray
    indptr: np.ndarray
    indices: np.ndarray
    lengths: np.ndarray
    special: np.ndarray
    clearance: float
    step: float
    spacing: float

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
        m = self.matrix()
        length = dijkstra(m, directed=False, indices=target)
        hops = dijkstra(m, directed=False, indices=target, unweighted=True)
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
                spacing: float, reach: float) -> np.ndarray:
    """(K, 2) points along the centre lines of gaps narrower than a few lattice spacings.

    For two obstacles the line crosses the segment joining their centres at the middle of the
    free gap and runs perpendicular to it; for an obstacle and a wall it runs parallel to the
    wall, halfway between the obstacle's surface and the wall. Points are ``spacing / 2`` apart
    and reach ``reach`` metres either side.
    """
    wide = 2 * clearance + 3 * spacing  # gaps wider than this are covered by the lattice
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
    """Roadmap for a disc of radius ``clearance`` [m] moving at most ``step`` [m] per edge.

    ``workspace`` (2, 2), ``centers`` (M, 2), ``orad`` (M,), ``boxes`` (B, 5) or None,
    ``special`` (S, 2) points that
    become vertices whether or not a lattice point is near (the caller checks they are free).
    ``rng`` shifts the lattice by a random offset (a new roadmap per seed); None: no shift.
    ``deadline`` (``time.perf_counter()`` seconds): ``TimeoutError`` once passed.
    """
    workspace = np.asarray(workspace, float)
    centers = np.asarray(centers, float).reshape(-1, 2)
    orad = np.asarray(orad, float).reshape(-1)
    special = np.asarray(special, float).reshape(-1, 2)
    area = float(np.prod(workspace[1] - workspace[0]))
    spacing = step / density
    # A triangular lattice of spacing s has 2 / (sqrt(3) s^2) points per unit area.
    while spacing < step and 2.0 * area / (np.sqrt(3.0) * spacing ** 2) > MAX_VERTICES:
        spacing = min(step, spacing * 1.25)
    offset = rng.uniform(0.0, spacing, 2) if rng is not None else np.zeros(2)
    pts = _lattice(workspace, spacing, offset)
    gaps = _gap_points(workspace, centers, orad, clearance, spacing, reach=1.5 * step)
    cand = np.concatenate([pts, gaps])
    cand = cand[segments_free(cand, cand, clearance + _EPS, workspace, centers, orad, deadline, boxes)]
    # Special points first so their indices are known; identical special points share a vertex.
    sp_unique, sp_index = np.unique(special, axis=0, return_inverse=True)
    xy = np.concatenate([sp_unique, cand])
    pairs = cKDTree(xy).query_pairs(step * (1 - 1e-9), output_type="ndarray")
    a, b = pairs[:, 0], pairs[:, 1]
    keep = segments_free(xy[a], xy[b], clearance + _EPS, workspace, centers, orad, deadline, boxes)
    # A start or goal may lie exactly at the clearance (a margin capped to its endpoint's
    # clearance, ``pdmsim.margins``): its edges need only keep the clearance itself (within
    # segments_free's tolerance, the referee's), else it would have none.
    sp = ~keep & ((a < len(sp_unique)) | (b < len(sp_unique)))
    keep[sp] = segments_free(xy[a[sp]], xy[b[sp]], clearance, workspace, centers, orad, deadline, boxes)
    a, b = a[keep], b[keep]
    length = np.linalg.norm(xy[a] - xy[b], axis=1)
    n = len(xy)
    m = csr_matrix((np.concatenate([length, length]), (np.concatenate([a, b]), np.concatenate([b, a]))),
                   shape=(n, n))
    m.sort_indices()
    return Roadmap(xy=xy, indptr=m.indptr.astype(np.int64), indices=m.indices.astype(np.int64),
                   lengths=m.data.astype(float), special=np.asarray(sp_index, int).reshape(-1),
                   clearance=float(clearance), step=float(step), spacing=float(spacing))
