"""Constraint evaluation and metrics: the one definition used by ``check``, planners and tests.

A plan ``P`` has shape (N, H, 2); batched functions accept (..., N, H, 2). A violation
*amount* is how far a constraint fails, in metres (<= 0 when it holds); a constraint is
violated when its amount exceeds ``TOL``. Between waypoints each agent moves in a straight
line at constant speed, so the relative motion of two agents over one segment is a segment
too, and the closest approach is a point-to-segment distance; against boxes and moving
cylinders the exact minimum is in ``pdmsim.obstacle_rows``.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from . import active_sets
from .active_sets import near_agent_pairs, near_obstacle_pairs, pair_indices  # noqa: F401 (part of this API)
from .geometry import closest_approach  # noqa: F401 (part of this API)
from .obstacle_rows import (dense_obstacle_amounts, dense_obstacle_penetrations, obstacle_pairs,
                            worst_per_pair)
from .scenario import Scenario

TOL = 1e-6  # metres
DENSE_PAIRS = active_sets.DENSE_PAIRS  # (the threshold lives in ``active_sets``)
KINDS = ("endpoints", "velocity", "agent_agent", "agent_obstacle", "workspace", "acceleration")
# "acceleration" is present only where some agent carries amax (docs/formats.md)


def waypoint_radii(s: Scenario, margins=None) -> np.ndarray:
    """(N, H) [m] the radius each agent keeps at each waypoint: r_i plus its margin there.

    ``margins``: None (the plain radii), a number or (N,) one per agent, or (N, H) one per
    waypoint (``pdmsim.margins.resolve_margins``). A broadcast view where nothing varies in time.
    """
    n, H = s.n_agents, s.horizon
    if margins is None:
        return np.broadcast_to(s.radii[:, None], (n, H))
    m = np.asarray(margins, dtype=float)
    if m.shape in ((), (n,)):
        return np.broadcast_to((s.radii + m)[:, None], (n, H))
    if m.shape != (n, H):
        from .errors import InputError
        raise InputError(f"margins: expected a number or shape ({n},) or ({n}, {H}), got {m.shape}")
    return s.radii[:, None] + m


def segment_radii(R: np.ndarray) -> np.ndarray:
    """(N, H-1) [m] the radius kept between waypoints h and h+1: the smaller of the two
    waypoints' radii R (N, H) (``waypoint_radii``)."""
    return np.minimum(R[:, :-1], R[:, 1:])


def violation_amounts(s: Scenario, P: np.ndarray, pairs: bool = True, margins=None) -> dict[str, np.ndarray]:
    """Per-constraint violation amounts [m] for plans P (..., N, H, 2).

    Shapes: endpoints (..., N, 2) [start, goal]; velocity (..., N, H-1);
    agent_agent (..., H, N(N-1)/2); agent_obstacle (..., N, H, M_all) (every obstacle kind, by its index in the file);
    workspace (..., N, H);
    and, only when some agent carries amax, acceleration (..., N_a, H) for those N_a agents
    (``accel_excess``). ``pairs=False`` leaves out the two separation kinds, whose dense arrays grow as N^2 H
    and N H M (``check`` evaluates those on the active sets instead). ``margins`` as
    ``waypoint_radii``: each radius grows by its margin at that waypoint.
    """
    P = np.asarray(P, dtype=float)
    R = waypoint_radii(s, margins)  # (N, H)
    ends = np.stack([np.linalg.norm(P[..., :, 0, :] - s.starts, axis=-1),
                     np.linalg.norm(P[..., :, -1, :] - s.goals, axis=-1)], axis=-1)
    vel = speed_excess(s, P)
    lo, hi = s.workspace
    rr = R[:, :, None]
    ws = np.maximum((lo + rr) - P, P - (hi - rr)).max(axis=-1)
    out = {"endpoints": ends, "velocity": vel, "workspace": ws}
    if s.has_amax.any():
        out["acceleration"] = accel_excess(s, P)[..., s.has_amax, :]
    if not pairs:
        return out
    i, j = pair_indices(s.n_agents)
    dij = np.linalg.norm(P[..., i, :, :] - P[..., j, :, :], axis=-1)  # (..., P, H)
    aa = np.swapaxes((R[i] + R[j]) - dij, -1, -2)
    ao = dense_obstacle_amounts(s, P, R)
    return {"endpoints": ends, "velocity": vel, "agent_agent": aa, "agent_obstacle": ao, **out}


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


def continuous_penetrations(s: Scenario, P: np.ndarray, margins=None) -> tuple[np.ndarray, np.ndarray]:
    """Worst penetration [m] over the straight-line motion between waypoints.

    Returns (agent pairs (..., N(N-1)/2) in ``pair_indices`` order, agent-obstacle (..., N, M_all) by the file's obstacle index):
    radius sum minus the closest approach, worst over all segments, waypoints included. With
    ``margins`` (as ``waypoint_radii``) a segment keeps its ``segment_radii``.
    """
    P = np.asarray(P, dtype=float)
    Rs = segment_radii(waypoint_radii(s, margins))  # (N, H-1)
    i, j = pair_indices(s.n_agents)
    rel = P[..., i, :, :] - P[..., j, :, :]  # (..., P, H, 2)
    dist, _ = closest_approach(rel[..., :-1, :], rel[..., 1:, :])
    aa = ((Rs[i] + Rs[j]) - dist).max(axis=-1, initial=-np.inf)
    ao = dense_obstacle_penetrations(s, P, Rs)
    return aa, ao


def path_length(P: np.ndarray) -> np.ndarray:
    """Total polyline length [m] over agents: (..., N, H, 2) -> (...)."""
    return np.linalg.norm(np.diff(np.asarray(P, dtype=float), axis=-2), axis=-1).sum(axis=(-1, -2))


MAX_ABS_POSITION = 1e9  # m: the referee refuses positions beyond this (their differences overflow)


@dataclass
class ConstraintReport:
    """The metrics of one plan (docs/formats.md); ``details`` lists the worst problems, ``more`` how
    many further ones were left out of it."""

    feasible: bool
    violation_rate: float
    max_violation: float
    violations: dict
    constraints: dict
    continuous_collisions: int
    path_length: float
    details: list = field(default_factory=list)
    more: int = 0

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


@dataclass
class _Evaluation:
    """Every constraint of one plan, as ``check`` and ``worst_violation`` read it.

    ``dense``: the per-kind arrays of ``violation_amounts(pairs=False)``; ``aa_way`` /
    ``ao_way``: (h, i, j or k, amount) at the candidate waypoints of the active sets;
    ``aa_cont`` / ``ao_cont``: (i, j or k, penetration) of the pairs colliding between
    waypoints; ``cont_worst``: the largest between-waypoint amount over the near segments
    (below TOL included; -inf where there are none).
    """

    dense: dict
    aa_way: tuple
    ao_way: tuple
    aa_cont: tuple
    ao_cont: tuple
    cont_worst: float


def _finite_plan(s: Scenario, P) -> tuple[np.ndarray, tuple[int, int] | None]:
    """(P as floats, None) or (P, (agent, waypoint) of its first position that is non-finite or
    beyond ``MAX_ABS_POSITION``); raises ``InputError`` on a wrong shape."""
    from .errors import InputError

    P = np.asarray(P, dtype=float)
    n, H = s.n_agents, s.horizon
    if P.shape != (n, H, 2):
        raise InputError(f"trajectories: expected shape ({n}, {H}, 2), got {P.shape}")
    bad = ~(np.abs(P) <= MAX_ABS_POSITION).all(axis=-1)
    if bad.any():
        return P, tuple(int(v[0]) for v in np.nonzero(bad))
    return P, None


def _evaluate(s: Scenario, P: np.ndarray, margins) -> _Evaluation:
    """All constraints of a finite plan P (N, H, 2) with radii grown by ``margins``."""
    R = waypoint_radii(s, margins)
    dense = violation_amounts(s, P, pairs=False, margins=margins)
    aa_way, aa_cont, aa_worst = _agent_pairs(s, P, R)
    ao_way, ao_cont, ao_worst = obstacle_pairs(s, P, R, TOL)
    return _Evaluation(dense, aa_way, ao_way, aa_cont, ao_cont, max(aa_worst, ao_worst))


def worst_violation(s: Scenario, P: np.ndarray, margins=None) -> float:
    """The largest violation amount [m] of plan P (N, H, 2) over every constraint ``check``
    evaluates, between waypoints included, with radii grown by ``margins`` (as
    ``waypoint_radii``); at least 0. P is feasible exactly when this is <= TOL (``check``'s
    ``feasible``). A position that is non-finite or beyond ``MAX_ABS_POSITION``, or an amount
    that is not a number, gives ``inf``: such a plan is never feasible.
    """
    P, bad = _finite_plan(s, P)
    if bad is not None:
        return float("inf")
    ev = _evaluate(s, P, margins)
    vals = [_worst(v) for v in ev.dense.values()] + [_worst(ev.aa_way[3]), _worst(ev.ao_way[3])]
    worst = max(max(vals, default=0.0), ev.cont_worst, 0.0)
    return float("inf") if worst >= np.finfo(float).max else float(worst)


def check(s: Scenario, P: np.ndarray, max_details: int = 10, *, margins=None) -> ConstraintReport:
    """Evaluate every constraint and metric of docs/formats.md for one plan P (N, H, 2).

    Obstacles of every kind (static and moving cylinders, boxes) are agent-obstacle rows,
    numbered as in the scenario file (``pdmsim.obstacle_rows``).

    ``margins``: None (the referee of docs/formats.md), (N,) or (N, H) [m] (``pdmsim.margins``): each
    radius grows by its margin at each waypoint, and between waypoints h and h+1 by the
    smaller of the two (``waypoint_radii``, ``segment_radii``).

    Memory is linear in N H (plus the near pairs): agent-agent and agent-obstacle
    separation, at waypoints and between them, are evaluated on the segments that the
    active-set queries (``near_agent_pairs``, ``near_obstacle_pairs``) return; they test each
    segment against the larger radius of its two waypoints. A waypoint closer than its radii
    lies on a segment whose closest approach is closer still, so the queries cannot miss one.
    A non-finite position, or one beyond ``MAX_ABS_POSITION``, is an ``InputError``; an
    amount that is not a number counts as violated.
    """
    from .errors import InputError

    P, bad = _finite_plan(s, P)
    if bad is not None:
        i, h = bad
        raise InputError(f"trajectories: agent {i}: waypoint {h}: position {P[i, h].tolist()} is "
                         f"non-finite or beyond {MAX_ABS_POSITION:g} m")
    n, H = s.n_agents, s.horizon
    ev = _evaluate(s, P, margins)
    dense, aa_way, ao_way, aa_cont, ao_cont = ev.dense, ev.aa_way, ev.ao_way, ev.aa_cont, ev.ao_cont
    counts = {k: _violated(v) for k, v in dense.items()}
    totals = {k: int(v.size) for k, v in dense.items()}
    worst = [_worst(v) for v in dense.values()]
    problems = _dense_details(dense, np.flatnonzero(s.has_amax))

    counts["agent_agent"], totals["agent_agent"] = _violated(aa_way[3]), H * n * (n - 1) // 2
    counts["agent_obstacle"], totals["agent_obstacle"] = _violated(ao_way[3]), H * n * s.n_all_obstacles
    worst += [_worst(aa_way[3]), _worst(ao_way[3])]
    for h, i, j, amt in zip(*aa_way):
        if _bad(amt):
            problems.append((amt, f"agents {i} and {j} overlap by {amt:.3g} m at waypoint {h}"))
    for h, i, k, amt in zip(*ao_way):
        if _bad(amt):
            problems.append((amt, f"agent {i} overlaps obstacle {k} by {amt:.3g} m at waypoint {h}"))
    for i, j, amt in zip(*aa_cont):
        problems.append((amt, f"agents {i} and {j} collide in continuous time (penetration {amt:.3g} m)"))
    for i, k, amt in zip(*ao_cont):
        problems.append((amt, f"agent {i} hits obstacle {k} in continuous time (penetration {amt:.3g} m)"))
    n_cont = len(aa_cont[0]) + len(ao_cont[0])

    order = [k for k in KINDS if k in counts] + [k for k in counts if k not in KINDS]
    violations = {k: counts[k] for k in order}
    constraints = {k: totals[k] for k in order}
    n_bad = sum(violations.values())
    problems.sort(key=lambda x: -x[0] if np.isfinite(x[0]) else -np.inf)
    return ConstraintReport(
        feasible=n_bad == 0 and n_cont == 0,
        violation_rate=100.0 * n_bad / sum(constraints.values()),
        max_violation=max(max(worst, default=0.0), 0.0),
        violations=violations,
        constraints=constraints,
        continuous_collisions=n_cont,
        path_length=float(path_length(P)),
        details=[line for _, line in problems[:max_details]],
        more=max(len(problems) - max_details, 0),
    )


def _bad(amount) -> bool:
    """Violated: beyond TOL, or not a number (never trusted as satisfied)."""
    return not amount <= TOL


def _violated(v: np.ndarray) -> int:
    return int(np.count_nonzero(~(np.asarray(v) <= TOL)))


def _worst(v: np.ndarray) -> float:
    """The largest amount [m]; NaN (an overflowed amount) reads as the largest float."""
    v = np.nan_to_num(np.asarray(v, dtype=float), nan=np.finfo(float).max, posinf=np.finfo(float).max)
    return float(v.max()) if v.size else 0.0


def _dense_details(amounts: dict, accel_agents: np.ndarray) -> list[tuple[float, str]]:
    """(amount, line) for every violated endpoint, speed, workspace and acceleration
    constraint; ``accel_agents`` (N_a,) the agents whose rows ``amounts["acceleration"]`` holds."""
    out = []
    ends, vel, ws = amounts["endpoints"], amounts["velocity"], amounts["workspace"]
    acc = amounts.get("acceleration")
    for i, e in zip(*np.nonzero(~(ends <= TOL))):
        out.append((ends[i, e], f"agent {i}: {'start' if e == 0 else 'goal'} missed by {ends[i, e]:.3g} m"))
    for i, h in zip(*np.nonzero(~(vel <= TOL))):
        out.append((vel[i, h], f"agent {i}: step {h}->{h + 1} exceeds vmax*dt by {vel[i, h]:.3g} m"))
    for i, h in zip(*np.nonzero(~(ws <= TOL))):
        out.append((ws[i, h], f"agent {i} leaves the workspace by {ws[i, h]:.3g} m at waypoint {h}"))
    if acc is not None:
        for k, h in zip(*np.nonzero(~(acc <= TOL))):
            out.append((acc[k, h], f"agent {accel_agents[k]}: waypoint {h} turns or brakes harder than "
                        f"amax*dt^2 by {acc[k, h]:.3g} m"))
    return out


def _agent_pairs(s: Scenario, P: np.ndarray, R: np.ndarray):
    """Agent-agent separation on the near segments of P (N, H, 2) for radii R (N, H).

    Returns (waypoint amounts (h, i, j, amount) over the candidate waypoints,
    continuous collisions (i, j, penetration) of the pairs whose closest approach over some
    segment is more than TOL inside the radius sum, the largest between-waypoint amount of
    the near segments or -inf).
    """
    h, i, j = near_agent_pairs(P, R, 0.0)
    Rs = segment_radii(R)
    rsum = Rs[i, h] + Rs[j, h]
    # waypoints h and h+1 of every near segment, each (waypoint, i, j) once
    wh = np.concatenate([h, h + 1])
    wi, wj = np.concatenate([i, i]), np.concatenate([j, j])
    key = np.unique((wh * s.n_agents + wi) * s.n_agents + wj)
    wh, rest = np.divmod(key, s.n_agents * s.n_agents)
    wi, wj = np.divmod(rest, s.n_agents)
    with np.errstate(over="ignore", invalid="ignore"):
        way = (R[wi, wh] + R[wj, wh]) - np.linalg.norm(P[wi, wh] - P[wj, wh], axis=-1)
        dist, _ = closest_approach(P[i, h] - P[j, h], P[i, h + 1] - P[j, h + 1])
    pen = rsum - dist
    return (wh, wi, wj, way), worst_per_pair(i, j, pen, s.n_agents, TOL), _worst(pen) if pen.size else -np.inf
