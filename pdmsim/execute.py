"""Execute a plan in MuJoCo with the tracker and account for every contact.

``simulate(scn, trajectories) -> Execution``. The run starts half the widest tracker window
before the plan's t = 0 (``Tracker.start_time``, when the first blended reference starts to
move), lasts the plan's (H-1) dt and then ``SETTLE_S`` holding the goals. All times reported
are on the plan's clock (waypoint h at h dt).

The tracker's law is F = B + kp (p_ref - q) - kd v + correction, clipped. MuJoCo computes the
state feedback itself for the run (the actuators' bias -kp q - kd v, their forcerange the
clip), so per step the Python loop does only: ctrl = C[k] = B[k] + kp p_ref[k] (precomputed
for the whole run), a test that every error is within the tracker's linear range
(``Tracker.pd_range``; the correction is added only where one is not), ``mj_step``, a copy
of the agents' actuator forces, a copy of the agent positions and, if MuJoCo reported any
contact, a copy of the contact geoms and distances. Everything else (events, clearances,
tracking error) is computed afterwards from those records, vectorised.

Definitions (``Execution.to_json``, ``simulate --json`` in docs/formats.md):

- A geom pair *touches* at a step when MuJoCo's contact distance is below ``-TOUCH_TOL``
  (1e-6 m, the project's tolerance; a disc resting exactly on a wall reads 0, not contact).
  A contact *event* starts when a pair touches and ends only once the pair has stayed
  separated by more than ``SEPARATION_M`` (0.1 mm) for ``SEPARATION_S`` (10 ms, 5 steps at
  2 ms) in a row: hysteresis, so that a graze or a robot pressed against a wall, whose
  distance flickers around zero from step to step, is one touch, and the count does not grow
  as the timestep shrinks. ``pairs``: one entry per event, ``start_s`` the first step it
  touched, ``end_s`` the last, ``pos`` [x, y] the contact point at ``start_s`` (midway through
  the overlap, on the line of centres; from the simulated centres: what the renderer marks).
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
  of their goal at the end; ``goal_times_s`` (N,) when each arrived for good (from then on
  within the tolerance), ``null`` for one that did not.
- ``tracking_errors`` (N,) each agent's largest |p - p_lin|, against ``tracking_bounds`` (N,):
  ``controllers.tracker.tracking_error_bound`` for its vmax and amax, the bound the planners
  keep as margin (``pdmsim.margins``). An agent beyond it *lost its plan*.
- ``max_force`` (N,) the largest per-axis motor force each agent used [N] (MuJoCo's
  ``actuator_force``, recorded every step), against ``force_limit`` (N,) (the actuators'
  forcerange; ``max_force_ratio`` the largest share).
- ``verdict``: ``ok`` and one line per cause that makes ``pdmsim simulate`` exit 1 (contact,
  a missed goal, a lost plan); ``Execution.causes``.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import mujoco
import numpy as np

from controllers.tracker import Tracker, tracking_error_bound
from .errors import InputError
from .contacts import PAIR_KINDS, SEPARATION_M, SEPARATION_S, TOUCH_TOL, account_contacts, far_clearance  # noqa: F401
from .scenario import Scenario
from .world import (CLEARANCE_MARGIN, World,
                    build_world)

SETTLE_S = 0.5           # s holding the goal after the plan ends
GOAL_TOL_RADII = 0.25    # goal tolerance in agent radii ...
GOAL_TOL_MIN = 0.005     # ... but never below 5 mm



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
    goal_times: list = field(default_factory=list)               # (N,) s or None
    tracking_errors: np.ndarray = field(default_factory=lambda: np.zeros(0))  # (N,) m
    tracking_bounds: np.ndarray = field(default_factory=lambda: np.zeros(0))  # (N,) m
    max_force: np.ndarray = field(default_factory=lambda: np.zeros(0))        # (N,) N per axis
    force_limit: np.ndarray = field(default_factory=lambda: np.zeros(0))      # (N,) N per axis
    frame_times: np.ndarray | None = None      # (F,)  plan clock
    frames_qpos: np.ndarray | None = None      # (F, nq)
    frame_xy: np.ndarray | None = None         # (F, N, 2)
    frame_movers: np.ndarray | None = None     # (F, Mm, 2) moving cylinders (Scenario.mover_ids order)
    world: World | None = field(default=None, repr=False)

    @property
    def ok(self) -> bool:
        """No contact, every goal reached, every agent within its tracking bound
        (``pdmsim simulate`` exits 0 exactly then)."""
        return not self.causes

    @property
    def lost(self) -> np.ndarray:
        """(N,) bool: agents whose tracking error exceeded their bound."""
        return self.tracking_errors > self.tracking_bounds

    @property
    def causes(self) -> list[str]:
        """One line per reason the run fails: contact, missed goals, lost plans (empty: ok)."""
        out = []
        if self.contacts:
            first = self.pairs[0]
            out.append(f"contact: {self.contacts} event{'s' * (self.contacts > 1)}, the first "
                       f"{first['geoms'][0]}-{first['geoms'][1]} at {first['start_s']:.3f} s")
        missed = [i for i, t in enumerate(self.goal_times) if t is None]
        if missed:
            out.append(f"missed goal: agent{'s' * (len(missed) > 1)} {_some(missed)} not within the "
                       f"goal tolerance at the end")
        lost = np.flatnonzero(self.lost)
        if len(lost):
            worst = int(lost[np.argmax(self.tracking_errors[lost] / self.tracking_bounds[lost])])
            out.append(f"lost plan: agent{'s' * (len(lost) > 1)} {_some(lost.tolist())} beyond the tracking "
                       f"bound; agent {worst} {1e3 * self.tracking_errors[worst]:.3g} mm > "
                       f"{1e3 * self.tracking_bounds[worst]:.3g} mm")
        return out

    @property
    def max_force_ratio(self) -> float:
        return float((self.max_force / self.force_limit).max(initial=0.0))

    def to_json(self) -> dict:
        """The ``simulate --json`` object of docs/formats.md (plus n_agents, wall time and two extras)."""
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
            "goal_times_s": [None if t is None else float(t) for t in self.goal_times],
            "tracking_errors": [float(x) for x in self.tracking_errors],
            "tracking_bounds": [float(x) for x in self.tracking_bounds],
            "max_force": [float(x) for x in self.max_force],
            "force_limit": [float(x) for x in self.force_limit],
            "max_force_ratio": self.max_force_ratio,
            "verdict": {"ok": self.ok, "causes": self.causes},
        }


def _planar_norm(D: np.ndarray) -> np.ndarray:
    """(...) lengths of the vectors D (..., 2): ``np.linalg.norm(D, axis=-1)`` to the last bit
    (the same sum of two squares), without its strided reduction."""
    x, y = D[..., 0], D[..., 1]
    return np.sqrt(x * x + y * y)


def _some(idx: list, k: int = 8) -> str:
    """'0, 3, 5' or '0, 3, ... (12 in all)'."""
    head = ", ".join(str(int(i)) for i in idx[:k])
    return head if len(idx) <= k else f"{head}, ... ({len(idx)} in all)"


def simulate(scn: Scenario, trajectories: np.ndarray, *, record_every: int | None = None,
             tracker_kwargs: dict | None = None, world: World | None = None,
             settle_s: float = SETTLE_S) -> Execution:
    """Run ``trajectories`` (N, H, 2) in ``scn``'s world with the tracker.

    ``record_every``: keep every k-th step's state as a frame (for the renderer).
    ``tracker_kwargs``: passed to :class:`controllers.tracker.Tracker` (kp, kd, blend_s,
    feedforward, fmax); mass and sim_dt come from the world. The actuators' forcerange clamps
    the force to the tighter of it and ``fmax``: build the world with ``build_world(scn, fmax=...)`` to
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
    tracker = Tracker(traj, scn.dt, world.mass, sim_dt=h, amax=scn.amax, **kw)

    t0 = tracker.start_time           # the reference is at rest at the start until here
    steps = int(math.ceil((tracker.duration - t0 + settle_s) / h - 1e-9))
    times = t0 + h * np.arange(steps)  # state k (before step k) is at times[k]
    p_ref = np.empty((steps, n, 2))    # the reference at ``times``
    C = np.empty((steps, n, 2))        # ctrl of the linear part: B + kp p_ref
    for k0, k1, p, v, a in tracker.schedule_blocks(t0, steps):
        p_ref[k0:k1] = p
        C[k0:k1] = tracker.feed_from(p, v, a) + tracker.kp * p
    pd_range = float(tracker.pd_range.min())
    correction = tracker.correction
    flim = np.minimum(tracker.fmax[:, 0], world.force_limit)  # the tighter of the two clips

    act = world.actuator.ravel()
    saved = (m.actuator_biasprm[act, :3].copy(), m.actuator_forcerange[act].copy())
    m.actuator_biasprm[act, 1] = -np.repeat(tracker.kp[:, 0], 2)
    m.actuator_biasprm[act, 2] = -np.repeat(tracker.kd[:, 0], 2)
    m.actuator_forcerange[act] = np.repeat(np.stack([-flim, flim], 1), 2, axis=0)
    d = mujoco.MjData(m)
    d.qpos[:] = world.initial_qpos()
    movers = scn.mover_centers(times) if scn.n_movers else None  # (K, Mm, 2) at each step's state
    mocap_xy = world.mover_mocap
    q, v, u = d.qpos.reshape(n, 2), d.qvel.reshape(n, 2), d.ctrl.reshape(n, 2)
    applied = d.actuator_force.reshape(n, 2)  # the force of the last step, after forcerange
    e, mag = np.empty((n, 2)), np.empty((n, 2))
    e_flat = e.reshape(-1)             # a view: e's 2N entries
    pd_range2 = pd_range * pd_range * (1 - 1e-6)  # below the square: rounding never skips a step
    Fa = np.empty((steps, n, 2))
    Q = np.empty((steps, n, 2))
    rec_step, rec_geom, rec_dist = [], [], []
    step = mujoco.mj_step
    loop0 = time.perf_counter()
    try:
        for k in range(steps):
            Q[k] = q
            np.subtract(p_ref[k], q, out=e)
            # beyond the linear range: the law's correction. The sum of all e_i^2 bounds every
            # e_i^2, so the cheap first test passes every step that may need it, and no other
            # in free motion
            if np.dot(e_flat, e_flat) > pd_range2 and np.abs(e, out=mag).max() > pd_range:
                u[:] = C[k] + correction(e)
            else:
                u[:] = C[k]
            if movers is not None:            # the moving cylinders where their paths put them
                d.mocap_pos[mocap_xy, :2] = movers[k]
            step(m, d)                        # its collision pass sees the state at times[k]
            Fa[k] = applied
            if d.ncon:
                c = d.contact
                rec_step.append((k, d.ncon))
                rec_geom.append(c.geom.copy())
                rec_dist.append(c.dist.copy())
    finally:
        m.actuator_biasprm[act, :3], m.actuator_forcerange[act] = saved
    final = q.copy()
    loop_wall = time.perf_counter() - loop0

    steps_arr = (np.repeat([k for k, _ in rec_step], [c for _, c in rec_step]).astype(np.int64)
                 if rec_step else np.zeros(0, np.int64))
    geoms = np.concatenate(rec_geom) if rec_geom else np.zeros((0, 2), np.int64)
    dists = np.concatenate(rec_dist) if rec_dist else np.zeros(0)
    acc = account_contacts(world, times, steps_arr, geoms, dists, Q, movers)
    missing = [k for k, v in acc["min_clearance"].items() if v is None]
    if missing:
        acc["min_clearance"].update(far_clearance(scn, Q, missing, times=times))

    p_lin = tracker.polyline(times)
    err = _planar_norm(Q - p_lin)    # (K, N)
    used = np.abs(Fa).max(axis=(0, 2))
    tol = goal_tolerance(scn.radii)
    away = _planar_norm(Q - scn.goals) > tol          # (K, N)
    away_final = _planar_norm(final - scn.goals) > tol
    last_away = np.where(away.any(axis=0), steps - 1 - np.argmax(away[::-1], axis=0), -1)
    goal_times = [None if away_final[i] else float(times[last_away[i] + 1] if last_away[i] + 1 < steps
                                                   else steps * h + t0) for i in range(n)]
    ex = Execution(
        n_agents=n,
        contacts=acc["contacts"],
        contact_steps=acc["contact_steps"],
        pairs=acc["pairs"],
        min_clearance=acc["min_clearance"],
        max_tracking_error=float(err.max()),
        max_servo_error=float(_planar_norm(Q - p_ref).max()),
        goals_reached=int(np.sum(~away_final)),
        sim_time_s=float(steps * h),
        wall_time_s=0.0,
        loop_wall_time_s=loop_wall,
        final_xy=final,
        world=world,
        goal_times=goal_times,
        tracking_errors=err.max(axis=0),
        tracking_bounds=np.broadcast_to(tracking_error_bound(scn.vmax, scn.dt, amax=scn.amax), (n,)).copy(),
        max_force=used,
        force_limit=flim,
    )
    if record_every is not None:
        sel = np.arange(0, steps, int(record_every))
        ex.frame_times = times[sel]
        ex.frame_xy = Q[sel]
        ex.frames_qpos = Q[sel].reshape(len(sel), -1).copy()  # nq == 2N, (N, 2) blocks
        if movers is not None:
            ex.frame_movers = movers[sel].copy()
    ex.wall_time_s = time.perf_counter() - wall0
    return ex
