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
    g = np.sort(geoms, axis=1)
    ka, kb = kind[g[:, 0]], kind[g[:, 1]]
    # name each pair agent first (agents are built last, so their ids sort second)
    swap = (ka != KIND_AGENT) & (kb == KIND_AGENT)
    g[swap] = g[swap][:, ::-1]
    ka, kb = kind[g[:, 0]], kind[g[:, 1]]
    valid = ka == KIND_AGENT
    pair_kind = np.select([kb == KIND_AGENT, kb == KIND_OBSTACLE, kb == KIND_WALL], [0, 1, 2], -1)
    valid &= pair_kind >= 0   # filtering makes every contact one of these; be safe anyway
    g, steps, dists, pair_kind = g[valid], steps[valid], dists[valid], pair_kind[valid]

    clearance = {}
    for code, name in ((0, "agent_agent"), (1, "agent_obstacle")):
        sel = pair_kind == code
        clearance[name] = float(dists[sel].min()) if sel.any() else None

    # Only records within SEPARATION_M matter from here on (the gap reports pairs up to
    # CLEARANCE_MARGIN apart every step): filter before sorting.
    close = dists <= SEPARATION_M
    g, steps, dists, pair_kind = g[close], steps[close], dists[close], pair_kind[close]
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
        n_runs = int(run_id[-1]) + 1
        any_touch = np.zeros(n_runs, bool)
        np.logical_or.at(any_touch, run_id, touching)
        big = np.iinfo(np.int64).max
        first_touch = np.full(n_runs, big)
        np.minimum.at(first_touch, run_id[touching], steps[touching])
        last_touch = np.full(n_runs, -1)
        np.maximum.at(last_touch, run_id[touching], steps[touching])
        # the depth at the first touch, for the contact point
        rec_first = np.flatnonzero(touching & (steps == first_touch[run_id]))
        depth = np.zeros(n_runs)
        depth[run_id[rec_first]] = -dists[rec_first]
        run_key = key[new_run]
        run_kind = pair_kind[new_run]
        for r in np.flatnonzero(any_touch):
            a, b = divmod(int(run_key[r]), ngeom)
            k = int(first_touch[r])
            pairs.append({"geoms": [world.geom_name(a), world.geom_name(b)],
                          "kind": PAIR_KINDS[int(run_kind[r])],
                          "start_s": float(times[k]),
                          "end_s": float(times[last_touch[r]]),
                          "pos": _contact_point(world, a, b, Q[k], float(depth[r]),
                                                None if movers is None else movers[k])})
        pairs.sort(key=lambda e: (e["start_s"], e["geoms"]))
    return {"contacts": len(pairs), "contact_steps": contact_steps, "pairs": pairs,
            "min_clearance": clearance}


def _contact_point(world: World, a: int, b: int, q: np.ndarray, depth: float,
                   movers: np.ndarray | None = None) -> list[float]:
    """[x, y] midway through the overlap of agent geom ``a`` with geom ``b``, agents at q (N, 2),
    moving cylinders at ``movers`` (Mm, 2)."""
    scn = world.scenario
    i = int(np.flatnonzero(world.agent_geom == a)[0])
    p, r = q[i], float(scn.radii[i])
    kind = world.geom_kind[b]
    if kind == KIND_WALL:
        side = int(np.flatnonzero(world.wall_geom == b)[0])
        u = np.array([[-1.0, 0.0], [1.0, 0.0], [0.0, -1.0], [0.0, 1.0]])[side]  # WALL_SIDES order
    else:
        if kind == KIND_AGENT:
            c = q[int(np.flatnonzero(world.agent_geom == b)[0])]
        else:
            c = _obstacle_point(scn, int(np.flatnonzero(world.obstacle_geom == b)[0]), p, movers)
        d = c - p
        nd = float(np.linalg.norm(d))
        u = d / nd if nd > 0 else np.array([1.0, 0.0])
    return [float(x) for x in p + (r - 0.5 * depth) * u]


def _obstacle_point(scn: Scenario, k: int, p: np.ndarray, movers: np.ndarray | None) -> np.ndarray:
    """The point of obstacle k (file index) the contact direction from p (2,) aims at: a
    cylinder's centre (a moving one's at this step, ``movers`` (Mm, 2)), a box's nearest point."""
    for ids, kind in ((scn.cylinder_ids, "cylinder"), (scn.box_ids, "box"), (scn.mover_ids, "mover")):
        hit = np.flatnonzero(ids == k)
        if hit.size:
            j = int(hit[0])
            break
    if kind == "cylinder":
        return scn.obstacle_centers[j]
    if kind == "mover":
        return movers[j]
    c, half, rot = box_frame(scn.boxes[j:j + 1])
    local = np.clip((p - c[0]) @ rot[0], -half[0], half[0])
    if np.all(np.abs((p - c[0]) @ rot[0]) <= half[0]):  # centre inside: aim at the box's centre
        return c[0]
    return c[0] + rot[0] @ local
