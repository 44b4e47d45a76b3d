"""Constraint evaluation and metrics: the one definition used by ``check``, planners and tests.

A plan ``P`` has shape (N, H, 2); batched functions accept (..., N, H, 2). A violation
*amount* is how far a constraint fails, in metres (<= 0 when it holds); a constraint is
violated when its amount exceeds ``TOL``. Between waypoints each agent moves in a straight
line at constant speed, so the relative motion of two agents over one segment is a segment
too, and the closest approach is a point-to-segment distance.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from .scenario import Scenario

TOL = 1e-6  # metres
DENSE_PAIRS = 20_000  # segment pairs tested all at once (active sets, free-path tests); a KD-tree above
KINDS = ("endpoints", "velocity", "agent_agent", "agent_obstacle", "workspace", "acceleration")
# "acceleration" is present only where some agent carries amax (DESIGN.md)


def closest_approach(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Minimum of ``|a + t (b - a)|`` over t in [0, 1].

    ``a``, ``b``: (..., 2) relative positions at the two ends of a segment.
    Returns (distance (...,), t (...,)).
    """
    d = b - a
    dd = np.einsum("...k,...k->...", d, d)
    t = np.clip(-np.einsum("...k,...k->...", a, d) / np.where(dd > 0, dd, 1.0), 0.0, 1.0)
    t = np.where(dd > 0, t, 0.0)
    return np.linalg.norm(a + t[..., None] * d, axis=-1), t


def pair_indices(n: int) -> tuple[np.ndarray, np.ndarray]:
    """(P,), (P,) agent indices i < j of all N(N-1)/2 pairs, in ``np.triu_indices`` order."""
    return np.triu_indices(n, 1)


def violation_amounts(s: Scenario, P: np.ndarray) -> dict[str, np.ndarray]:
    """Per-constraint violation amounts [m] for plans P (..., N, H, 2).

    Shapes: endpoints (..., N, 2) [start, goal]; velocity (..., N, H-1);
    agent_agent (..., H, N(N-1)/2); agent_obstacle (..., N, H, M); workspace (..., N, H);
    and, only when some agent carries amax, acceleration (..., N_a, H) for those N_a agents
    (``accel_excess``).
    """
    P = np.asarray(P, dtype=float)
    r = s.radii
    ends = np.stack([np.linalg.norm(P[..., :, 0, :] - s.starts, axis=-1),
                     np.linalg.norm(P[..., :, -1, :] - s.goals, axis=-1)], axis=-1)
    vel = speed_excess(s, P)
    i, j = pair_indices(s.n_agents)
    dij = np.linalg.norm(P[..., i, :, :] - P[..., j, :, :], axis=-1)  # (..., P, H)
    aa = np.swapaxes((r[i] + r[j])[:, None] - dij, -1, -2)
    if s.n_obstacles:
        dio = np.linalg.norm(P[..., :, :, None, :] - s.obstacle_centers, axis=-1)
        ao = (r[:, None, None] + s.obstacle_radii) - dio
    else:
        ao = np.zeros(P.shape[:-1] + (0,))
    lo, hi = s.workspace
    rr = r[:, None, None]
    ws = np.maximum((lo + rr) - P, P - (hi - rr)).max(axis=-1)
    out = {"endpoints": ends, "velocity": vel, "agent_agent": aa, "agent_obstacle": ao, "workspace": ws}
    if s.has_amax.any():
        out["acceleration"] = accel_excess(s, P)[..., s.has_amax, :]
    return out


def second_differences(P: np.ndarray) -> np.ndarray:
    """(..., N, H, 2): P[h+1] - 2 P[h] + P[h-1] for h = 0 .. H-1 of P (..., N, H, 2), at rest
    before the start and after the goal (P[-1] = P[0], P[H] = P[H-1])."""
    P = np.asarray(P, dtype=float)
    Pp = np.concatenate([P[..., :1, :], P, P[..., -1:, :]], axis=-2)
    return Pp[..., 2:, :] - 2.0 * Pp[..., 1:-1, :] + Pp[..., :-2, :]


def accel_excess(s: Scenario, P: np.ndarray) -> np.ndarray:
    """(..., N, H) [m]: how far each second difference of P exceeds amax * dt^2 (-inf for
    agents without amax)."""
    return np.linalg.norm(second_differences(P), axis=-1) - s.accel_limits[:, None]


def speed_excess(s: Scenario, P: np.ndarray) -> np.ndarray:
    """(..., N, H-1) [m]: how far each step of P (..., N, H, 2) exceeds vmax * dt."""
    return np.linalg.norm(np.diff(np.asarray(P, dtype=float), axis=-2), axis=-1) - s.step_limits[:, None]


def continuous_penetrations(s: Scenario, P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Worst penetration [m] over the straight-line motion between waypoints.

    Returns (agent pairs (..., N(N-1)/2) in ``pair_indices`` order, agent-obstacle (..., N, M)):
    radius sum minus the closest approach over all segments, waypoints included.
    """
    P = np.asarray(P, dtype=float)
    i, j = pair_indices(s.n_agents)
    rel = P[..., i, :, :] - P[..., j, :, :]  # (..., P, H, 2)
    dist, _ = closest_approach(rel[..., :-1, :], rel[..., 1:, :])
    aa = (s.radii[i] + s.radii[j]) - dist.min(axis=-1, initial=np.inf)
    if s.n_obstacles:
        relo = P[..., :, :, None, :] - s.obstacle_centers  # (..., N, H, M, 2)
        do, _ = closest_approach(relo[..., :-1, :, :], relo[..., 1:, :, :])
        ao = (s.radii[:, None] + s.obstacle_radii) - do.min(axis=-2)
    else:
        ao = np.zeros(P.shape[:-3] + (s.n_agents, 0))
    return aa, ao


def path_length(P: np.ndarray) -> np.ndarray:
    """Total polyline length [m] over agents: (..., N, H, 2) -> (...)."""
    return np.linalg.norm(np.diff(np.asarray(P, dtype=float), axis=-2), axis=-1).sum(axis=(-1, -2))


@dataclass
class ConstraintReport:
    """The DESIGN.md metrics of one plan."""

    feasible: bool
    violation_rate: float
    max_violation: float
    violations: dict
    constraints: dict
    continuous_collisions: int
    path_length: float
    details: list = field(default_factory=list)

    def to_json(self) -> dict:
        return {
            "feasible": self.feasible,
            "violation_rate": self.violation_rate,
            "max_violation": self.max_violation,
            "violations": dict(self.violations),
            "constraints": dict(self.constraints),
            "continuous_collisions": self.continuous_collisions,
            "path_length": self.path_length,
        }


def check(s: Scenario, P: np.ndarray, max_details: int = 10) -> ConstraintReport:
    """Evaluate every DESIGN.md constraint and metric for one plan P (N, H, 2)."""
    P = np.asarray(P, dtype=float)
    amounts = violation_amounts(s, P)
    violated = {k: int(np.count_nonzero(v > TOL)) for k, v in amounts.items()}
    totals = {k: int(v.size) for k, v in amounts.items()}
    worst = max((float(v.max()) for v in amounts.values() if v.size), default=0.0)
    aa, ao = continuous_penetrations(s, P)
    n_cont = int(np.count_nonzero(aa > TOL) + np.count_nonzero(ao > TOL))
    total = sum(totals.values())
    return ConstraintReport(
        feasible=sum(violated.values()) == 0 and n_cont == 0,
        violation_rate=100.0 * sum(violated.values()) / total,
        max_violation=max(worst, 0.0),
        violations=violated,
        constraints=totals,
        continuous_collisions=n_cont,
        path_length=float(path_length(P)),
        details=_details(s, amounts, aa, ao, max_details),
    )


def _details(s: Scenario, amounts: dict, aa: np.ndarray, ao: np.ndarray, limit: int) -> list[str]:
    """Human-readable lines for the worst violations (for ``pdmsim check`` without --json)."""
    out: list[tuple[float, str]] = []
    i_idx, j_idx = pair_indices(s.n_agents)
    for i, e in zip(*np.nonzero(amounts["endpoints"] > TOL)):
        out.append((amounts["endpoints"][i, e], f"agent {i}: {'start' if e == 0 else 'goal'} missed by {amounts['endpoints'][i, e]:.3g} m"))
    for i, h in zip(*np.nonzero(amounts["velocity"] > TOL)):
        out.append((amounts["velocity"][i, h], f"agent {i}: step {h}->{h + 1} exceeds vmax*dt by {amounts['velocity'][i, h]:.3g} m"))
    if "acceleration" in amounts:
        ia = np.flatnonzero(s.has_amax)
        for k, h in zip(*np.nonzero(amounts["acceleration"] > TOL)):
            out.append((amounts["acceleration"][k, h], f"agent {ia[k]}: waypoint {h} turns or brakes harder than "
                        f"amax*dt^2 by {amounts['acceleration'][k, h]:.3g} m"))
    for h, p in zip(*np.nonzero(amounts["agent_agent"] > TOL)):
        out.append((amounts["agent_agent"][h, p], f"agents {i_idx[p]} and {j_idx[p]} overlap by {amounts['agent_agent'][h, p]:.3g} m at waypoint {h}"))
    for i, h, k in zip(*np.nonzero(amounts["agent_obstacle"] > TOL)):
        out.append((amounts["agent_obstacle"][i, h, k], f"agent {i} overlaps obstacle {k} by {amounts['agent_obstacle'][i, h, k]:.3g} m at waypoint {h}"))
    for i, h in zip(*np.nonzero(amounts["workspace"] > TOL)):
        out.append((amounts["workspace"][i, h], f"agent {i} leaves the workspace by {amounts['workspace'][i, h]:.3g} m at waypoint {h}"))
    for p in np.flatnonzero(aa > TOL):
        out.append((aa[p], f"agents {i_idx[p]} and {j_idx[p]} collide in continuous time (penetration {aa[p]:.3g} m)"))
    for i, k in zip(*np.nonzero(ao > TOL)):
        out.append((ao[i, k], f"agent {i} hits obstacle {k} in continuous time (penetration {ao[i, k]:.3g} m)"))
    out.sort(key=lambda x: -x[0])
    return [line for _, line in out[:limit]]


# ------------------------------------------------------------- active sets


def near_agent_pairs(P: np.ndarray, radii: np.ndarray, margin: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Segments where two agents come within ``margin`` of touching.

    P (N, H, 2). Returns (h, i, j), each (K,), i < j: over segment h -> h+1 the closest
    approach of agents i and j is below r_i + r_j + margin. Cost follows the number of
    near pairs (one KD-tree over segment midpoints), not N^2.
    """
    P = np.asarray(P, dtype=float)
    n, H, _ = P.shape
    if n < 2 or H < 2:
        return (np.zeros(0, int),) * 3
    if n * (n - 1) // 2 * (H - 1) <= DENSE_PAIRS:  # few pairs: all at once beats a tree
        ii, jj = pair_indices(n)
        dist, _ = closest_approach(P[ii, :-1] - P[jj, :-1], P[ii, 1:] - P[jj, 1:])  # (pairs, H-1)
        p, h = np.nonzero(dist < (radii[ii] + radii[jj] + margin)[:, None])
        order = np.lexsort((p, h))  # by h, then (i, j) in triu order: as the tree branch sorts
        return h[order], ii[p[order]], jj[p[order]]
    mid = 0.5 * (P[:, 1:] + P[:, :-1])  # (N, H-1, 2)
    half = 0.5 * np.linalg.norm(P[:, 1:] - P[:, :-1], axis=-1)
    reach = 2 * radii.max() + margin + 2 * half.max()
    # Segments of different h are kept apart by a third coordinate larger than the reach.
    pts = np.concatenate([mid.transpose(1, 0, 2).reshape(-1, 2),
                          np.repeat(np.arange(H - 1) * 4.0 * (reach + 1.0), n)[:, None]], axis=1)
    cand = cKDTree(pts).query_pairs(reach, output_type="ndarray")
    if len(cand) == 0:
        return (np.zeros(0, int),) * 3
    h, a = np.divmod(cand[:, 0], n)
    b = cand[:, 1] % n
    i, j = np.minimum(a, b), np.maximum(a, b)
    rel0 = P[i, h] - P[j, h]
    rel1 = P[i, h + 1] - P[j, h + 1]
    dist, _ = closest_approach(rel0, rel1)
    keep = dist < radii[i] + radii[j] + margin
    order = np.lexsort((j[keep], i[keep], h[keep]))
    return h[keep][order], i[keep][order], j[keep][order]


def near_obstacle_pairs(P: np.ndarray, radii: np.ndarray, centers: np.ndarray, orad: np.ndarray,
                        margin: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Segments where an agent comes within ``margin`` of an obstacle.

    Returns (h, i, k), each (K,): over segment h -> h+1 agent i's closest approach to
    obstacle k is below r_i + rho_k + margin.
    """
    P = np.asarray(P, dtype=float)
    n, H, _ = P.shape
    if len(orad) == 0 or H < 2:
        return (np.zeros(0, int),) * 3
    if n * (H - 1) * len(orad) <= DENSE_PAIRS:
        dist, _ = closest_approach(P[:, :-1, None] - centers, P[:, 1:, None] - centers)  # (N, H-1, M)
        i, h, k = np.nonzero(dist < radii[:, None, None] + orad + margin)
        return h, i, k
    mid = 0.5 * (P[:, 1:] + P[:, :-1]).reshape(-1, 2)
    half = 0.5 * np.linalg.norm(P[:, 1:] - P[:, :-1], axis=-1).reshape(-1)
    rad = np.repeat(radii, H - 1) + orad.max() + margin + half
    hits = cKDTree(centers).query_ball_point(mid, rad)
    counts = np.fromiter((len(x) for x in hits), int, len(hits))
    if counts.sum() == 0:
        return (np.zeros(0, int),) * 3
    seg = np.repeat(np.arange(len(hits)), counts)
    k = np.fromiter((kk for x in hits for kk in x), int, counts.sum())
    i, h = np.divmod(seg, H - 1)
    dist, _ = closest_approach(P[i, h] - centers[k], P[i, h + 1] - centers[k])
    keep = dist < radii[i] + orad[k] + margin
    return h[keep], i[keep], k[keep]
