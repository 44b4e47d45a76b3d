"""Contact accounting of a MuJoCo run: events, contact steps, clearances, contact points.

Definitions in ``pdmsim.execute`` (its module docstring): a pair *touches* below
``-TOUCH_TOL``; an event ends once the pair has stayed more than ``SEPARATION_M`` apart for
``SEPARATION_S``. Obstacles are named by the scenario file's index (``pdmsim.world``).
"""
from __future__ import annotations

import numpy as np

from .geometry import box_frame, box_signed_distance
from .scenario import Scenario
from .world import KIND_AGENT, KIND_OBSTACLE, KIND_WALL, World

TOUCH_TOL = 1e-6         # m
SEPARATION_M = 1e-4      # m: an event ends only once the pair is this far apart ...
SEPARATION_S = 0.01      # s: ... for this long without a break

PAIR_KINDS = ("agent_agent", "agent_obstacle", "agent_wall")


def far_clearance(scn: Scenario, Q: np.ndarray, kinds=("agent_agent", "agent_obstacle"),
                   chunk: int = 256, times: np.ndarray | None = None) -> dict:
    """Smallest surface distance [m] per kind in ``kinds`` from the simulated centres Q (K, N, 2)
    at ``times`` (K,) [s] (where the moving cylinders are).

    Used only for kinds MuJoCo never reported within its gap; ``None`` where a kind has no pair.
    """
    out = {k: None for k in kinds}
    n = scn.n_agents
    if n >= 2 and "agent_agent" in kinds:
        i, j = np.triu_indices(n, 1)
        rsum = scn.radii[i] + scn.radii[j]
        out["agent_agent"] = float(min(
            (np.linalg.norm(Q[k:k + chunk, i] - Q[k:k + chunk, j], axis=-1) - rsum).min()
            for k in range(0, len(Q), chunk)))
    if scn.n_all_obstacles and "agent_obstacle" in kinds:
        r = scn.radii[:, None]
        best = np.inf
        for k in range(0, len(Q), chunk):
            q = Q[k:k + chunk]
            if scn.n_obstacles:
                best = min(best, float((np.linalg.norm(q[:, :, None] - scn.obstacle_centers, axis=-1)
                                        - scn.obstacle_radii - r).min()))
            if scn.n_boxes:
                best = min(best, float((box_signed_distance(q, scn.boxes) - r).min()))
            if scn.n_movers:
                c = scn.mover_centers(times[k:k + chunk])  # (k, Mm, 2)
                best = min(best, float((np.linalg.norm(q[:, :, None] - c[:, None], axis=-1)
                                        - scn.mover_radii - r).min()))
        out["agent_obstacle"] = best
    return out


def account_contacts(world: World, times: np.ndarray, steps: np.ndarray, geoms: np.ndarray,
             dists: np.ndarray, Q: np.ndarray, movers: np.ndarray | None = None) -> dict:
    """Contact events, contact steps and clearances from the per-step contact records.

    ``steps`` (R,) step index, ``geoms`` (R, 2) geom ids, ``dists`` (R,) MuJoCo's distance;
    ``Q`` (K, N, 2) the agents' positions at every step and ``movers`` (K, Mm, 2) the moving
    cylinders' (for the contact points).
    """
    kind = world.geom_kind
    k0, k1 = kind[geoms[:, 0]], kind[geoms[:, 1]]
    other = np.where(k0 == KIND_AGENT, k1, k0)  # the kind of the pair's non-agent side (agent: both)
    valid = (k0 == KIND_AGENT) | (k1 == KIND_AGENT)
    pair_kind = np.select([other == KIND_AGENT, other == KIND_OBSTACLE, other == KIND_WALL], [0, 1, 2], -1)
    valid &= pair_kind >= 0   # filtering makes every contact one of these; be safe anyway

    clearance = {}
    for code, name in ((0, "agent_agent"), (1, "agent_obstacle")):
        sel = valid & (pair_kind == code)
        clearance[name] = float(dists[sel].min()) if sel.any() else None

    # Only records within SEPARATION_M matter from here on (the gap reports pairs up to
    # CLEARANCE_MARGIN apart every step): filter before sorting.
    close = valid & (dists <= SEPARATION_M)
    g, steps, dists, pair_kind = np.sort(geoms[close], axis=1), steps[close], dists[close], pair_kind[close]
    # name each pair agent first (agents are built last, so their ids sort second)
    swap = (kind[g[:, 0]] != KIND_AGENT) & (kind[g[:, 1]] == KIND_AGENT)
    g[swap] = g[swap][:, ::-1]
    # one record per (pair, step): the deepest of MuJoCo's contact points for that pair
    ngeom = len(kind)
    key = g[:, 0] * ngeom + g[:, 1]
    order = np.lexsort((steps, key))
    key, steps, dists, pair_kind = key[order], steps[order], dists[order], pair_kind[order]
    first = np.ones(len(key), bool)
    first[1:] = (key[1:] != key[:-1]) | (steps[1:] != steps[:-1])
    starts = np.flatnonzero(first)
    key, steps, pair_kind = key[starts], steps[starts], pair_kind[starts]
    dists = np.minimum.reduceat(dists, starts) if len(starts) else dists[:0]

    touching = dists < -TOUCH_TOL
    contact_steps = int(np.unique(steps[touching]).size)

    # events: a new one only after SEPARATION_S of steps with the pair separated by more than
    # SEPARATION_M (no record within it), per pair; an event is a run that touches somewhere
    h = float(times[1] - times[0]) if len(times) > 1 else 1.0
    sep_steps = max(int(round(SEPARATION_S / h)), 1)
    new_run = np.ones(len(key), bool)
    new_run[1:] = (key[1:] != key[:-1]) | (steps[1:] - steps[:-1] - 1 >= sep_steps)
    run_id = np.cumsum(new_run) - 1
    pairs = []
    if len(key):
        # the records are sorted by (pair, step), so each run is one contiguous segment
        run_start = np.flatnonzero(new_run)
        any_touch = np.logical_or.reduceat(touching, run_start)
        big = np.iinfo(np.int64).max
        first_touch = np.minimum.reduceat(np.where(touching, steps, big), run_start)
        last_touch = np.maximum.reduceat(np.where(touching, steps, -1), run_start)
        # the depth at the first touch, for the contact point
        rec_first = np.flatnonzero(touching & (steps == first_touch[run_id]))
        depth = np.zeros(len(run_start))
        depth[run_id[rec_first]] = -dists[rec_first]
        run_key = key[new_run]
        run_kind = pair_kind[new_run]
        index = _GeomIndex(world)
        for r in np.flatnonzero(any_touch):
            a, b = divmod(int(run_key[r]), ngeom)
            k = int(first_touch[r])
            pairs.append({"geoms": [world.geom_name(a), world.geom_name(b)],
                          "kind": PAIR_KINDS[int(run_kind[r])],
                          "start_s": float(times[k]),
                          "end_s": float(times[last_touch[r]]),
                          "pos": _contact_point(world, a, b, Q[k], float(depth[r]),
                                                None if movers is None else movers[k], index)})
        pairs.sort(key=lambda e: (e["start_s"], e["geoms"]))
    return {"contacts": len(pairs), "contact_steps": contact_steps, "pairs": pairs,
            "min_clearance": clearance}


class _GeomIndex:
    """Geom id -> agent index, wall side, and an obstacle's kind and index among its kind (the
    inverses of ``World``'s id arrays; an obstacle's geom is ``world.obstacle_geom`` at its
    file index)."""

    def __init__(self, world: World):
        scn = world.scenario
        self.agent = {int(g): i for i, g in enumerate(world.agent_geom)}
        self.wall = {int(g): i for i, g in enumerate(world.wall_geom)}
        self.obstacle = {int(world.obstacle_geom[k]): (kind, j)
                         for ids, kind in ((scn.cylinder_ids, "cylinder"), (scn.box_ids, "box"), (scn.mover_ids, "mover"))
                         for j, k in enumerate(ids)}


def _contact_point(world: World, a: int, b: int, q: np.ndarray, depth: float,
                   movers: np.ndarray | None, index: _GeomIndex) -> list[float]:
    """[x, y] midway through the overlap of agent geom ``a`` with geom ``b``, agents at q (N, 2),
    moving cylinders at ``movers`` (Mm, 2); ``index`` the world's geom index."""
    scn = world.scenario
    i = index.agent[a]
    p, r = q[i], float(scn.radii[i])
    kind = world.geom_kind[b]
    if kind == KIND_WALL:
        side = index.wall[b]
        u = np.array([[-1.0, 0.0], [1.0, 0.0], [0.0, -1.0], [0.0, 1.0]])[side]  # WALL_SIDES order
    else:
        if kind == KIND_AGENT:
            c = q[index.agent[b]]
        else:
            c = _obstacle_point(scn, *index.obstacle[b], p, movers)
        d = c - p
        nd = float(np.linalg.norm(d))
        u = d / nd if nd > 0 else np.array([1.0, 0.0])
    return [float(x) for x in p + (r - 0.5 * depth) * u]


def _obstacle_point(scn: Scenario, kind: str, j: int, p: np.ndarray, movers: np.ndarray | None) -> np.ndarray:
    """The point of obstacle j of its ``kind`` ("cylinder", "box", "mover") the contact
    direction from p (2,) aims at: a cylinder's centre (a moving one's at this step,
    ``movers`` (Mm, 2)), a box's nearest point."""
    if kind == "cylinder":
        return scn.obstacle_centers[j]
    if kind == "mover":
        return movers[j]
    c, half, rot = box_frame(scn.boxes[j:j + 1])
    local = np.clip((p - c[0]) @ rot[0], -half[0], half[0])
    if np.all(np.abs((p - c[0]) @ rot[0]) <= half[0]):  # centre inside: aim at the box's centre
        return c[0]
    return c[0] + rot[0] @ local
