"""Seeded scenario generators for the paper's families (and a circle swap).

``generate(family, seed, n_agents, n_obstacles, name)`` returns a ``Scenario`` that is valid
by construction (``Scenario.from_dict(scn.to_dict())`` accepts it) and in which every agent,
alone, reaches its goal within its speed budget with slack: ``(H-1)*vmax*dt`` is at least
``SLACK_STRAIGHT`` times the straight start-goal distance and ``SLACK_PATH`` times the
shortest free path around the obstacles (``pdmsim.solvability``) for its disc inflated by the
margin the planners keep, its tracker's error bound (``tracking_margin``, as
``pdmsim.margins.tracking_margins`` gives it for the generated robot; about 2.6 mm at 0.5 m/s,
1 cm at 2 m/s). A start or goal closer than that margin to an obstacle or wall (it keeps only
``MARGIN``) is accepted when one first step from rest can leave it at its own clearance, as
the planners' margins ramp there (``pdmsim.margins``). Unsolvable draws are
resampled a bounded number of times, then ``InputError`` is raised. Everything is drawn
from ``np.random.default_rng(seed)``, so a (family, seed, counts) triple is one instance.

Setting (CTRM-like): workspace the unit square [m], H = 64 waypoints, dt = 0.1 s, agent
radius 0.025 m, vmax 0.5 m/s (a 3.15 m budget), and in every family amax = AMAX_PER_VMAX x
vmax (full speed from rest in 0.25 s: 2 m/s^2 at 0.5 m/s, a realistic robot of this size;
``docs/robot-limits.md``). The rest-to-rest profile adds vmax / amax = 0.25 s to a
crossing, well inside the slacks (``pdmsim.generator_setting``, shared with
``pdmsim.world_families``). Families:

- ``narrow-corridor``: a wall of cylinders across the workspace whose only opening is a
  corridor of length 0.25-0.45 m, just wide enough for two discs side by side
  (``corridor_width``). Agents come in pairs that swap ends of the corridor: each starts
  just outside one mouth, near the axis, so its straight line runs through the corridor
  (``CORRIDOR_MARGIN`` clear of its walls) and opposite-moving agents must pass each other
  inside it. Corridor
  centre, length and orientation vary with the seed. 2 agents (even, up to 8).
- ``obstacle-dense``: 20 cylinders of radius 0.04-0.08 m placed at random (they may overlap),
  4 agents with start-goal distance >= 0.5 m.
- ``agent-dense``: 16 agents (up to 256) with radius 0.02-0.03 m and vmax 0.45-0.55 m/s scaled
  by the side, 4 cylinders by default (0 above 32 agents; up to 100 on request, as in the
  suites SCALE128 and SCALE256: 6.25 cylinders per square metre). The workspace is a square of side
  ``max(1, sqrt(N/16))`` m so the agent density stays at 16 per square metre as N grows
  (what the projection benchmark scales); vmax is multiplied by the side so the time budget
  still covers a crossing. Start-goal distance >= 0.4 * side.
- ``warehouse``, ``rooms``, ``crossing``: boxes and moving cylinders (``pdmsim.world_families``).
- ``circle-swap``: N agents (default 8, up to 64) on a circle of radius >= 0.4 m swap to the
  antipode; small angular jitter; optional cylinders near the centre (default 0). The circle
  (and workspace) grows when N agents would not fit on it.
"""
from __future__ import annotations

import math
import numbers

import numpy as np

from .errors import InputError
from . import wide
from .scenario import Scenario
from .clearance import ClearanceGrid
from .solvability import CELL_FRACTION, FreeSpace, polyline_length, segments_free
from . import world_families
from .generator_setting import (AMAX_PER_VMAX, DT, HORIZON, MARGIN, RADIUS, SLACK_PATH, SLACK_STRAIGHT,
                                VMAX, tracking_margin)

FAMILIES = ("narrow-corridor", "obstacle-dense", "agent-dense", "circle-swap", *world_families.BUILDERS, "wide")
PREFIX = {"narrow-corridor": "nc", "obstacle-dense": "od", "agent-dense": "ad", "circle-swap": "cs",
          **world_families.PREFIX, "wide": "wd"}

CORRIDOR_MARGIN = 0.003  # m: what the corridor and its pairs' straight lines leave each disc on each side (>= tracking_margin(VMAX), a test holds it)
END_DEPTH = 0.35  # m: narrow-corridor starts lie at most this far beyond a mouth ...
END_SPREAD = 0.12  # m: ... and at most this far off the corridor's axis
MAX_ATTEMPTS = 40  # whole-instance redraws before giving up
PAIR_TRIES = 60  # start/goal redraws per agent within one attempt

# count limits: (default, min, max); None default = family-dependent
_AGENT_LIMITS = {"narrow-corridor": (2, 2, 8), "obstacle-dense": (4, 1, 16),
                 "agent-dense": (16, 1, 256), "circle-swap": (8, 2, 64), **world_families.AGENT_LIMITS,
                 "wide": (None, 2, 64)}
_OBSTACLE_LIMITS = {"obstacle-dense": (20, 0, 60), "agent-dense": (None, 0, 100),
                    "circle-swap": (0, 0, 10), **world_families.OBSTACLE_LIMITS, "wide": (None, 0, 40)}
_DRAWS_COUNTS = ("wide",)  # families whose builder draws the counts left unset (None)


def count_limits(family: str) -> tuple[tuple, tuple | None]:
    """(agents, obstacles) of ``family``, each (default, min, max); a default None is the
    family's own choice (agent-dense: 4 cylinders up to 32 agents, else none; wide: drawn);
    obstacles None: the family takes no count (narrow-corridor builds its own walls)."""
    return _AGENT_LIMITS[family], _OBSTACLE_LIMITS.get(family)


def generate(family: str, seed: int = 0, n_agents: int | None = None,
             n_obstacles: int | None = None, name: str | None = None) -> Scenario:
    """One seeded instance of ``family``; ``name`` defaults to f"{prefix}-{seed:04d}".

    Raises ``InputError`` for an unknown family, a bad seed or count (the message names
    the field), or when no solvable instance was found within ``MAX_ATTEMPTS`` draws.
    """
    if family not in FAMILIES:
        raise InputError(f"family: unknown {family!r}; expected one of {', '.join(FAMILIES)}")
    seed = _count(seed, "seed", 0, 2**63 - 1)
    default, lo, hi = _AGENT_LIMITS[family]
    n = default if n_agents is None else _count(n_agents, "n_agents", lo, hi)
    if family == "narrow-corridor":
        if n % 2:
            raise InputError(f"n_agents: narrow-corridor needs an even number (pairs swap), got {n}")
        if n_obstacles not in (None, 0):
            raise InputError("n_obstacles: narrow-corridor builds its own walls; leave it unset")
        m = 0
    else:
        default_m, lo_m, hi_m = _OBSTACLE_LIMITS[family]
        if default_m is None and family not in _DRAWS_COUNTS:
            # agent-dense: few cylinders, none once the crowd is large
            default_m = 4 if n <= 32 else 0
        m = default_m if n_obstacles is None else _count(n_obstacles, "n_obstacles", lo_m, hi_m)
    if name is not None and not isinstance(name, str):
        raise InputError("name: expected a string")
    rng = np.random.default_rng(seed)
    build = _BUILDERS[family]
    for _ in range(MAX_ATTEMPTS):
        parts = build(rng, n, m)
        if parts is not None:
            scn = Scenario(name=name or f"{PREFIX[family]}-{seed:04d}", family=family, **parts)
            return scn.validate(source=f"generate {family} seed {seed}")
    raise InputError(f"{family}: no solvable instance with n_agents={n}, n_obstacles={m} after "
                     f"{MAX_ATTEMPTS} draws (seed {seed}); use fewer agents or obstacles")


def first_step(vmax):
    """[m] the farthest a generated robot of top speed ``vmax`` [m/s] gets one step after rest
    (``pdmsim.margins.rest_reach`` at one step): min(amax dt^2, vmax dt)."""
    vmax = np.asarray(vmax, float)
    return np.minimum(AMAX_PER_VMAX * vmax * DT ** 2, vmax * DT)


def corridor_width(radius: float = RADIUS) -> float:
    """Corridor width [m]: two discs side by side plus ``CORRIDOR_MARGIN`` on each side of each."""
    return 4 * radius + max(0.5 * radius, 4 * CORRIDOR_MARGIN + 0.003)


def corridor_obstacles(workspace: np.ndarray, center: np.ndarray, angle: float, length: float,
                       width: float, wall_radius: float = 0.04,
                       wing_radius: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    """Cylinders (centers (M, 2), radii (M,)) of a corridor through a wall across the workspace.

    The corridor runs along direction ``angle`` [rad] through ``center``; its two side walls are
    rows of cylinders of ``wall_radius`` spaced one radius apart (overlapping, so their inner
    faces are ``width`` apart with shallow scallops and nothing slips between them). Two
    "wings" of overlapping cylinders run from the corridor's middle, perpendicular to it, to
    the workspace border (the last one touching it from inside), so the corridor is the only
    way from one side to the other. Every cylinder lies inside ``workspace``.
    """
    u = np.array([math.cos(angle), math.sin(angle)])
    nrm = np.array([-u[1], u[0]])
    n_wall = int(math.ceil(length / wall_radius)) + 1
    ax = np.linspace(-length / 2, length / 2, n_wall)[:, None]
    centers, radii = [], []
    for side in (-1.0, 1.0):
        centers.append(center + ax * u + side * (width / 2 + wall_radius) * nrm)
        radii.append(np.full(n_wall, wall_radius))
        p0 = center + side * (width / 2 + wing_radius) * nrm
        # The last cylinder touches the border from inside, sealing the wall.
        inner = workspace + np.array([[wing_radius], [-wing_radius]])
        run = _ray_exit(inner, p0, side * nrm)
        n_wing = int(math.ceil(run / (1.5 * wing_radius))) + 1
        centers.append(p0 + np.linspace(0.0, run, n_wing)[:, None] * side * nrm)
        radii.append(np.full(n_wing, wing_radius))
    return np.concatenate(centers), np.concatenate(radii)


# ---------------------------------------------------------------- families


def _narrow_corridor(rng, n, m):
    ws = _square(1.0)
    r, width = RADIUS, corridor_width(RADIUS)
    angle = rng.uniform(0.0, math.pi)
    center = np.array([0.5, 0.5]) + rng.uniform(-0.08, 0.08, 2)
    length = rng.uniform(0.25, 0.45)
    oc, orad = corridor_obstacles(ws, center, angle, length, width)
    u = np.array([math.cos(angle), math.sin(angle)])
    budget = _Budget(ws, oc, orad, np.array([r]), np.array([VMAX]))
    v = np.array([-u[1], u[0]])
    pts: list[np.ndarray] = []  # the goals are the partners' starts: one set of points

    def near_mouth(sign):
        # Outside one mouth, near the corridor's axis: partners swap *ends* of the corridor,
        # so their straight line runs through it (the swap, not the way, is the hard part).
        def accept(c):
            axial, lateral = (c - center) @ u * sign, (c - center) @ v
            return (axial >= length / 2 + 0.04) & (axial <= length / 2 + END_DEPTH) & \
                (np.abs(lateral) <= END_SPREAD)
        return accept

    for _ in range(n // 2):
        for _ in range(PAIR_TRIES):
            a = _sample_point(rng, ws, r, oc, orad, pts, r, accept=near_mouth(-1))
            if a is None:
                continue
            b = _sample_point(rng, ws, r, oc, orad, pts + [a], r, accept=near_mouth(+1))
            # the straight line runs through the corridor with the clearance the corridor is
            # built for (CORRIDOR_MARGIN, at least the planners' margin), then the budget check
            if (b is not None and segments_free(a, b, r + CORRIDOR_MARGIN, ws, oc, orad)[0]
                    and budget.ok(r, VMAX, a, b)):
                pts += [a, b]
                break
        else:
            return None
    starts = np.array(pts)
    goals = starts.reshape(-1, 2, 2)[:, ::-1].reshape(-1, 2)  # agent 2k: a_k -> b_k, 2k+1: back
    return _parts(ws, starts, goals, np.full(n, r), np.full(n, VMAX), oc, orad)


def _obstacle_dense(rng, n, m):
    ws = _square(1.0)
    orad = rng.uniform(0.04, 0.08, m)
    oc = rng.uniform(orad[:, None], 1.0 - orad[:, None], (m, 2))  # cylinders inside the walls
    return _random_agents(rng, ws, oc, orad, np.full(n, RADIUS), np.full(n, VMAX), min_dist=0.5)


def _agent_dense(rng, n, m):
    side = max(1.0, math.sqrt(n / 16.0))
    ws = _square(side)
    oc = rng.uniform(0.15 * side, 0.85 * side, (m, 2))
    orad = rng.uniform(0.04, 0.08, m)
    radii = rng.uniform(0.02, 0.03, n)
    vmax = rng.uniform(0.45, 0.55, n) * side
    return _random_agents(rng, ws, oc, orad, radii, vmax, min_dist=0.4 * side)


def _circle_swap(rng, n, m):
    r = RADIUS
    # Arc spacing of at least 2r + 3 margins keeps neighbours apart under +-10 % jitter.
    R = max(0.4, n * (2 * r + 3 * MARGIN) / (2 * math.pi))
    side = max(1.0, 2 * (R + 0.1))
    ws = _square(side)
    mid = np.full(2, side / 2)
    step = 2 * math.pi / n
    theta = rng.uniform(0, step) + step * np.arange(n) + rng.uniform(-0.1, 0.1, n) * step
    starts = mid + R * np.stack([np.cos(theta), np.sin(theta)], axis=1)
    goals = 2 * mid - starts
    vmax = np.full(n, VMAX * side)
    rho = rng.uniform(0.04, 0.08, m)
    rad = 0.5 * R * np.sqrt(rng.uniform(0, 1, m))  # uniform over the inner half-disc
    phi = rng.uniform(0, 2 * math.pi, m)
    oc = mid + rad[:, None] * np.stack([np.cos(phi), np.sin(phi)], axis=1)
    budget = _Budget(ws, oc, rho, np.full(n, r), vmax)
    for i in range(n):
        if not _clear(np.stack([starts[i], goals[i]]), r, oc, rho, ws).all():
            return None
        if not budget.ok(r, vmax[i], starts[i], goals[i]):
            return None
    return _parts(ws, starts, goals, np.full(n, r), vmax, oc, rho)


_BUILDERS = {"narrow-corridor": _narrow_corridor, "obstacle-dense": _obstacle_dense,
             "agent-dense": _agent_dense, "circle-swap": _circle_swap, **world_families.BUILDERS,
             "wide": lambda rng, n, m: wide.build(rng, n, m, _random_agents)}


# ---------------------------------------------------------------- helpers


def _random_agents(rng, ws, oc, orad, radii, vmax, min_dist):
    """Draw start/goal pairs one agent at a time; None if some agent cannot be placed."""
    starts, goals = [], []
    budget = _Budget(ws, oc, orad, radii, vmax)
    for i, r in enumerate(radii):
        for _ in range(PAIR_TRIES):
            s = _sample_point(rng, ws, r, oc, orad, starts, radii[:len(starts)])
            if s is None:
                continue
            g = _sample_point(rng, ws, r, oc, orad, goals, radii[:len(goals)],
                              accept=lambda c: np.linalg.norm(c - s, axis=-1) >= min_dist)
            if g is not None and budget.ok(r, vmax[i], s, g):
                starts.append(s)
                goals.append(g)
                break
        else:
            return None
    return _parts(ws, np.array(starts), np.array(goals), radii, vmax, oc, orad)


def _sample_point(rng, ws, r, oc, orad, taken, taken_r, accept=None, batch=64, rounds=8):
    """A uniform point where a disc of radius r keeps MARGIN from walls, obstacles, ``taken``."""
    lo, hi = ws[0] + r + MARGIN, ws[1] - r - MARGIN
    taken = np.asarray(taken, float).reshape(-1, 2)
    taken_r = np.broadcast_to(np.asarray(taken_r, float), (len(taken),))
    for _ in range(rounds):
        c = rng.uniform(lo, hi, (batch, 2))
        ok = _clear(c, r, oc, orad, ws)
        if len(taken):
            ok &= np.all(np.linalg.norm(c[:, None] - taken, axis=-1) >= r + taken_r + MARGIN, axis=1)
        if accept is not None:
            ok &= accept(c)
        idx = np.flatnonzero(ok)
        if idx.size:
            return c[idx[0]]
    return None


def _clear(c, r, oc, orad, ws):
    """(K,) bool: discs at c (K, 2) keep MARGIN from the obstacles and the workspace walls."""
    ok = np.all((c >= ws[0] + r + MARGIN) & (c <= ws[1] - r - MARGIN), axis=1)
    if len(orad):
        ok &= np.all(np.linalg.norm(c[:, None] - oc, axis=-1) >= r + orad + MARGIN, axis=1)
    return ok


class _Budget:
    """The budget check of one draw's agents among its static obstacles (workspace ws (2, 2),
    cylinders oc (M, 2), orad (M,)): does an agent's reach ``(H-1) vmax dt`` [m] cover the
    straight line SLACK_STRAIGHT times and the free path SLACK_PATH times?

    The path is searched for the disc inflated by the agent's ``tracking_margin`` (the planners'
    margin), leaving and entering an endpoint closer than that by one first step from rest at
    the endpoint's own clearance (``FreeSpace.path(capped=...)``), so the instance stays
    solvable for planners that keep those margins. Every agent's search shares one clearance
    grid (``pdmsim.clearance``), built on the first search that needs one, with cells a third of
    the smallest inflated radius of the draw's agents (radii (N,), vmax (N,)).
    """

    def __init__(self, ws, oc, orad, radii, vmax):
        self.ws, self.oc, self.orad = ws, np.asarray(oc, float).reshape(-1, 2), np.asarray(orad, float).reshape(-1)
        self.cell = CELL_FRACTION * float(np.min(np.asarray(radii, float) + tracking_margin(vmax)))
        self._grid = None

    def ok(self, r: float, vmax: float, s, g) -> bool:
        """Whether an agent of radius ``r`` [m] and top speed ``vmax`` [m/s] from s to g (2,) [m] passes."""
        reach = (HORIZON - 1) * vmax * DT
        if SLACK_STRAIGHT * np.linalg.norm(g - s) > reach:
            return False
        rad = r + float(tracking_margin(vmax))
        if segments_free(s, g, rad, self.ws, self.oc, self.orad)[0]:
            path = np.stack([s, g])  # what the search returns at once: no grid needed
        else:
            if self._grid is None:
                self._grid = ClearanceGrid(self.ws, self.oc, self.orad, self.cell)
            path = FreeSpace.on(self._grid, rad).path(s, g, limit=1.15 * reach / SLACK_PATH,
                                                      capped=(r, float(first_step(vmax))))
        return path is not None and SLACK_PATH * polyline_length(path) <= reach


def _ray_exit(ws, p, d):
    """Distance along unit direction d from p (inside ws) to the workspace border."""
    t = np.inf
    for k in (0, 1):
        if d[k] > 1e-12:
            t = min(t, (ws[1, k] - p[k]) / d[k])
        elif d[k] < -1e-12:
            t = min(t, (ws[0, k] - p[k]) / d[k])
    return float(t)


def _square(side):
    return np.array([[0.0, 0.0], [side, side]])


def _parts(ws, starts, goals, radii, vmax, oc, orad):
    vmax = np.asarray(vmax, float)
    return dict(workspace=ws, horizon=HORIZON, dt=DT, starts=np.asarray(starts, float),
                goals=np.asarray(goals, float), radii=np.asarray(radii, float),
                vmax=vmax, obstacle_centers=np.asarray(oc, float).reshape(-1, 2),
                obstacle_radii=np.asarray(orad, float).reshape(-1), amax=AMAX_PER_VMAX * vmax)


def _count(x, field: str, lo: int, hi: int) -> int:
    if isinstance(x, bool) or not isinstance(x, numbers.Integral):
        raise InputError(f"{field}: expected an integer, got {x!r}")
    if not lo <= int(x) <= hi:
        raise InputError(f"{field}: must be between {lo} and {hi}, got {int(x)}")
    return int(x)
