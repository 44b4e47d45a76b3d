"""Execute a plan in MuJoCo with the tracker and account for every contact.

``simulate(scn, trajectories) -> Execution``. The run starts ``blend/2`` before the plan's
t = 0 (when the blended reference starts to move), lasts the plan's (H-1) dt and then
``SETTLE_S`` holding the goals. All times reported are on the plan's clock (waypoint h at h dt).

Per step the Python loop does only: forces = F0[k] - kp q - kd v (F0 precomputed by the tracker
for the whole run), ``mj_step``, a copy of the agent positions and, if MuJoCo reported any
contact, a copy of the contact geoms and distances. Everything else (events, clearances,
tracking error) is computed afterwards from those records, vectorised.

Definitions (``Execution.to_json``, DESIGN.md's ``simulate --json``):

- A geom pair *touches* at a step when MuJoCo's contact distance is below ``-TOUCH_TOL``
  (1e-6 m, the project's tolerance; a disc resting exactly on a wall reads 0, not contact).
  A contact *event* is a run of steps during which the pair stays within ``TOUCH_TOL``
  (``dist <= +TOUCH_TOL``) and touches at least once: it counts once until it separates.
  ``pairs``: one entry per event, ``start_s`` the first step it touched, ``end_s`` the last.
- ``contact_steps``: steps with at least one touching pair.
- ``min_clearance``: the smallest surface-to-surface distance [m] MuJoCo reported, per kind
  (negative: penetration depth). MuJoCo reports only pairs closer than the geom margin
  (``world.CLEARANCE_MARGIN`` = 0.05 m); for a kind never that close the distance is taken
  from the simulated disc centres (surface distance of upright cylinders = centre distance
  minus both radii), so it is still a number. It is ``null`` only when the kind has no pair
  (one agent; no obstacles).
- ``max_tracking_error``: max over agents and steps of |p - p_lin|, the distance from the
  plan's constant-speed polyline (the thing ``check`` verified), blending included.
- ``goals_reached``: agents within ``goal_tolerance(r) = max(GOAL_TOL_RADII r, GOAL_TOL_MIN)``
  of their goal at the end.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import mujoco
import numpy as np

from controllers.tracker import Tracker
from .errors import InputError
from .scenario import Scenario
from .world import (CLEARANCE_MARGIN, KIND_AGENT, KIND_OBSTACLE, KIND_WALL, World,
                    build_world)

SETTLE_S = 0.5           # s holding the goal after the plan ends
TOUCH_TOL = 1e-6         # m
GOAL_TOL_RADII = 0.25    # goal tolerance in agent radii ...
GOAL_TOL_MIN = 0.005     # ... but never below 5 mm

PAIR_KINDS = ("agent_agent", "agent_obstacle", "agent_wall")


def goal_tolerance(radii: np.ndarray) -> np.ndarray:
    """(N,) distance [m] from the goal within which an agent counts as arrived."""
    return np.maximum(GOAL_TOL_RADII * np.asarray(radii, dtype=float), GOAL_TOL_MIN)


@dataclass(eq=False)
class Execution:
    """The outcome of one simulated plan (arrays: N agents, F frames; metres, seconds)."""

    n_agents: int
    contacts: int
    contact_steps: int
    pairs: list[dict]
    min_clearance: dict[str, float | None]
    max_tracking_error: float
    max_servo_error: float
    goals_reached: int
    sim_time_s: float
    wall_time_s: float                         # build + run + accounting
    loop_wall_time_s: float                    # the stepping loop alone
    final_xy: np.ndarray                       # (N, 2)
    frame_times: np.ndarray | None = None      # (F,)  plan clock
    frames_qpos: np.ndarray | None = None      # (F, nq)
    frame_xy: np.ndarray | None = None         # (F, N, 2)
    world: World | None = field(default=None, repr=False)

    @property
    def ok(self) -> bool:
        """No contact at all (``pdmsim simulate`` exits 0 exactly then)."""
        return self.contacts == 0

    def to_json(self) -> dict:
        """DESIGN.md's ``simulate --json`` object (plus n_agents, wall time and two extras)."""
        return {
            "contacts": int(self.contacts),
            "contact_steps": int(self.contact_steps),
            "pairs": self.pairs,
            "min_clearance": {k: (None if v is None else float(v)) for k, v in self.min_clearance.items()},
            "max_tracking_error": float(self.max_tracking_error),
            "goals_reached": int(self.goals_reached),
            "sim_time_s": float(self.sim_time_s),
            "n_agents": int(self.n_agents),
            "wall_time_s": float(self.wall_time_s),
            "max_servo_error": float(self.max_servo_error),
            "clearance_margin": CLEARANCE_MARGIN,
        }


def simulate(scn: Scenario, trajectories: np.ndarray, *, record_every: int | None = None,
             tracker_kwargs: dict | None = None, world: World | None = None,
             settle_s: float = SETTLE_S) -> Execution:
    """Run ``trajectories`` (N, H, 2) in ``scn``'s world with the tracker.

    ``record_every``: keep every k-th step's state as a frame (for the renderer).
    ``tracker_kwargs``: passed to :class:`controllers.tracker.Tracker` (kp, kd, blend_s,
    feedforward, fmax); mass and sim_dt come from the world. The motors' ctrlrange clamps
    the force whatever ``fmax`` says: build the world with ``build_world(scn, fmax=...)`` to
    change that hard limit.
    ``world``: reuse a world built by :func:`build_world` for this scenario.
    """
    traj = np.asarray(trajectories, dtype=float)
    n = scn.n_agents
    if traj.ndim != 3 or traj.shape[0] != n or traj.shape[2] != 2:
        raise InputError(f"trajectories: expected shape ({n}, H, 2), got {traj.shape}")
    if traj.shape[1] < 2:
        raise InputError("trajectories: need at least 2 waypoints")
    if not np.all(np.isfinite(traj)):
        raise InputError("trajectories: non-finite waypoint")
    if record_every is not None and (int(record_every) != record_every or record_every < 1):
        raise InputError(f"record_every: expected a positive integer, got {record_every!r}")
    wall0 = time.perf_counter()
    world = build_world(scn) if world is None else world
    m = world.model
    if not world.contiguous:
        raise RuntimeError("world: agent joints/actuators are not laid out as (N, 2) blocks")
    h = m.opt.timestep
    kw = {"fmax": world.force_limit, **(tracker_kwargs or {})}
    tracker = Tracker(traj, scn.dt, world.mass, sim_dt=h, **kw)

    t0 = -tracker.blend / 2           # the reference is at rest at the start until here
    steps = int(math.ceil((tracker.duration - t0 + settle_s) / h - 1e-9))
    times = t0 + h * np.arange(steps)  # state k (before step k) is at times[k]
    sched = tracker.schedule(times)    # p_ref, v_ref, a_ff, each (K, N, 2)
    F0 = tracker.bias_from(*sched)     # (K, N, 2)
    kp, kd = tracker.kp, tracker.kd    # (N, 1)

    d = mujoco.MjData(m)
    d.qpos[:] = world.initial_qpos()
    q, v, u = d.qpos.reshape(n, 2), d.qvel.reshape(n, 2), d.ctrl.reshape(n, 2)
    Q = np.empty((steps, n, 2))
    rec_step, rec_geom, rec_dist = [], [], []
    tmp1, tmp2 = np.empty((n, 2)), np.empty((n, 2))
    step = mujoco.mj_step
    loop0 = time.perf_counter()
    for k in range(steps):
        Q[k] = q
        np.multiply(kp, q, out=tmp1)
        np.multiply(kd, v, out=tmp2)
        np.add(tmp1, tmp2, out=tmp1)
        np.subtract(F0[k], tmp1, out=u)   # MuJoCo clamps ctrl to ctrlrange (ctrllimited)
        step(m, d)                        # its collision pass sees the state at times[k]
        if d.ncon:
            c = d.contact
            rec_step.append(np.full(d.ncon, k, dtype=np.int64))
            rec_geom.append(c.geom.copy())
            rec_dist.append(c.dist.copy())
    final = q.copy()
    loop_wall = time.perf_counter() - loop0

    steps_arr = np.concatenate(rec_step) if rec_step else np.zeros(0, np.int64)
    geoms = np.concatenate(rec_geom) if rec_geom else np.zeros((0, 2), np.int64)
    dists = np.concatenate(rec_dist) if rec_dist else np.zeros(0)
    acc = _account(world, times, steps_arr, geoms, dists)
    for name, value in _far_clearance(scn, Q).items():
        if acc["min_clearance"][name] is None:
            acc["min_clearance"][name] = value

    p_lin = tracker.polyline(times)
    p_ref = sched[0]
    ex = Execution(
        n_agents=n,
        contacts=acc["contacts"],
        contact_steps=acc["contact_steps"],
        pairs=acc["pairs"],
        min_clearance=acc["min_clearance"],
        max_tracking_error=float(np.linalg.norm(Q - p_lin, axis=-1).max()),
        max_servo_error=float(np.linalg.norm(Q - p_ref, axis=-1).max()),
        goals_reached=int(np.sum(np.linalg.norm(final - scn.goals, axis=1) <= goal_tolerance(scn.radii))),
        sim_time_s=float(steps * h),
        wall_time_s=0.0,
        loop_wall_time_s=loop_wall,
        final_xy=final,
        world=world,
    )
    if record_every is not None:
        sel = np.arange(0, steps, int(record_every))
        ex.frame_times = times[sel]
        ex.frame_xy = Q[sel]
        ex.frames_qpos = Q[sel].reshape(len(sel), -1).copy()  # nq == 2N, (N, 2) blocks
    ex.wall_time_s = time.perf_counter() - wall0
    return ex


def _far_clearance(scn: Scenario, Q: np.ndarray, chunk: int = 256) -> dict:
    """Smallest surface distance [m] per kind from the simulated centres Q (K, N, 2).

    Used only for kinds MuJoCo never reported within its gap; ``None`` where a kind has no pair.
    """
    out = {"agent_agent": None, "agent_obstacle": None}
    n = scn.n_agents
    if n >= 2:
        i, j = np.triu_indices(n, 1)
        rsum = scn.radii[i] + scn.radii[j]
        out["agent_agent"] = float(min(
            (np.linalg.norm(Q[k:k + chunk, i] - Q[k:k + chunk, j], axis=-1) - rsum).min()
            for k in range(0, len(Q), chunk)))
    if scn.n_obstacles:
        rsum = scn.radii[:, None] + scn.obstacle_radii
        out["agent_obstacle"] = float(min(
            (np.linalg.norm(Q[k:k + chunk, :, None] - scn.obstacle_centers, axis=-1) - rsum).min()
            for k in range(0, len(Q), chunk)))
    return out


def _account(world: World, times: np.ndarray, steps: np.ndarray, geoms: np.ndarray,
             dists: np.ndarray) -> dict:
    """Contact events, contact steps and clearances from the per-step contact records.

    ``steps`` (R,) step index, ``geoms`` (R, 2) geom ids, ``dists`` (R,) MuJoCo's distance.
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

    # events: runs of consecutive steps within TOUCH_TOL of touching, per pair
    close = dists <= TOUCH_TOL
    key, steps, pair_kind, touching = key[close], steps[close], pair_kind[close], touching[close]
    new_run = np.ones(len(key), bool)
    new_run[1:] = (key[1:] != key[:-1]) | (steps[1:] != steps[:-1] + 1)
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
        run_key = key[new_run]
        run_kind = pair_kind[new_run]
        for r in np.flatnonzero(any_touch):
            a, b = divmod(int(run_key[r]), ngeom)
            pairs.append({"geoms": [world.geom_name(a), world.geom_name(b)],
                          "kind": PAIR_KINDS[int(run_kind[r])],
                          "start_s": float(times[first_touch[r]]),
                          "end_s": float(times[last_touch[r]])})
        pairs.sort(key=lambda e: (e["start_s"], e["geoms"]))
    return {"contacts": len(pairs), "contact_steps": contact_steps, "pairs": pairs,
            "min_clearance": clearance}
