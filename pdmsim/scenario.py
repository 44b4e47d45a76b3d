"""The ``Scenario`` type (format ``pdmsim.scenario/1``): load, save, validate.

Units are metres and seconds. Arrays, N agents and M obstacles:

- ``workspace``  (2, 2)  ``[[xmin, ymin], [xmax, ymax]]``
- ``starts``, ``goals``  (N, 2)
- ``radii``, ``vmax``    (N,)    disc radius [m], maximum speed [m/s]
- ``amax``               (N,)    acceleration limit [m/s^2]; ``inf`` for an agent without one
                                 (the optional ``amax`` key: absent means unlimited, as in the paper)
- ``obstacle_centers``   (M, 2)  the static cylinders
- ``obstacle_radii``     (M,)
- ``boxes``              (B, 5)  solid rotated rectangles ``[cx, cy, w, h, angle]`` [m, rad]
- ``mover_radii``        (Mm,)   moving cylinders: radius, and ``mover_paths`` Mm arrays
                                 (K, 3) of ``[t, x, y]`` (``pdmsim.geometry``)
- ``cylinder_ids``, ``box_ids``, ``mover_ids``: each obstacle's index in the file's
  ``obstacles`` list, the number every message and the MuJoCo world use (``obstacle_ids``)

``n_obstacles`` counts the static cylinders only (what ``obstacle_centers`` holds);
``n_all_obstacles`` counts every kind. A planner that handles only cylinders calls
``require_obstacle_kinds`` first.

In the file an obstacle without ``shape`` (or with ``"shape": "cylinder"``) is a cylinder,
moving when it has a ``path``: its ``center`` is where it starts, and must equal the path's
first point (times are >= 0, so it rests there from t = 0 until the first time).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import InputError
from .fileio import read_json, write_json_atomic
from .geometry import mover_positions
from .obstacle_kinds import endpoint_gaps, require_obstacle_kinds  # noqa: F401 (part of this API)
from .scenario_fields import (MAX_ABS, MAX_NAME, MAX_PATH_POINTS, TOL, check_keys, check_text,  # noqa: F401
                              number, obstacle, point, positive)

FORMAT = "pdmsim.scenario/1"

# Limits on every number, so that no later stage meets an overflow, an infinite size or an
# array that cannot fit in memory (each message names the limit it enforces; the limits on
# one value, MAX_ABS, MAX_NAME and MAX_PATH_POINTS, are in ``scenario_fields``).
MIN_DT = 1e-4            # s
MAX_HORIZON = 10_000     # waypoints
MAX_AGENTS = 1_000
MAX_OBSTACLES = 500       # the prioritized planner's roadmap takes about 3 s at 500 small cylinders
MAX_SCALE = 1e4          # workspace extent over the smallest radius, and over the smallest vmax*dt

_TOP_KEYS = {"format", "name", "family", "workspace", "horizon", "dt", "agents", "obstacles"}
_AGENT_KEYS = {"start", "goal", "radius", "vmax"}
_AGENT_OPTIONAL = {"amax"}


@dataclass(frozen=True, eq=False)
class Scenario:
    name: str
    family: str
    workspace: np.ndarray
    horizon: int
    dt: float
    starts: np.ndarray
    goals: np.ndarray
    radii: np.ndarray
    vmax: np.ndarray
    obstacle_centers: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    obstacle_radii: np.ndarray = field(default_factory=lambda: np.zeros((0,)))
    amax: np.ndarray | None = None  # (N,); None: no agent has a limit (all inf)
    boxes: np.ndarray = field(default_factory=lambda: np.zeros((0, 5)))
    mover_radii: np.ndarray = field(default_factory=lambda: np.zeros((0,)))
    mover_paths: tuple = ()
    cylinder_ids: np.ndarray | None = None  # (M,); None: 0 .. M-1, then the boxes, then the movers
    box_ids: np.ndarray | None = None
    mover_ids: np.ndarray | None = None

    def __post_init__(self):
        n = len(self.starts)
        a = np.full(n, np.inf) if self.amax is None else np.broadcast_to(
            np.asarray(self.amax, dtype=float), (n,)).copy()
        object.__setattr__(self, "amax", a)
        object.__setattr__(self, "boxes", np.asarray(self.boxes, dtype=float).reshape(-1, 5))
        object.__setattr__(self, "mover_radii", np.asarray(self.mover_radii, dtype=float).reshape(-1))
        object.__setattr__(self, "mover_paths", tuple(np.asarray(p, dtype=float).reshape(-1, 3)
                                                      for p in self.mover_paths))
        if len(self.mover_paths) != len(self.mover_radii):
            raise ValueError("mover_paths and mover_radii differ in length")
        counts = (len(self.obstacle_radii), len(self.boxes), len(self.mover_radii))
        start = np.cumsum((0,) + counts)
        cylinders_only = counts[1] == counts[2] == 0  # numbering is 0 .. M-1 (a copy may change M)
        for k, name in enumerate(("cylinder_ids", "box_ids", "mover_ids")):
            v = getattr(self, name)
            v = (np.arange(start[k], start[k + 1]) if v is None or cylinders_only
                 else np.asarray(v, dtype=np.int64).reshape(-1))
            object.__setattr__(self, name, v)
        ids = np.concatenate([self.cylinder_ids, self.box_ids, self.mover_ids])
        if not np.array_equal(np.sort(ids), np.arange(start[-1])):
            raise ValueError("cylinder_ids, box_ids and mover_ids must number the obstacles 0 .. M-1 once each")

    @property
    def n_boxes(self) -> int:
        return len(self.boxes)

    @property
    def n_movers(self) -> int:
        return len(self.mover_radii)

    @property
    def n_all_obstacles(self) -> int:
        """Every obstacle: static cylinders, boxes and moving cylinders."""
        return self.n_obstacles + self.n_boxes + self.n_movers

    @property
    def obstacle_ids(self) -> np.ndarray:
        """(M_all,) the file's obstacle index of cylinders, then boxes, then movers (the order
        the referee and the MuJoCo world enumerate them in)."""
        return np.concatenate([self.cylinder_ids, self.box_ids, self.mover_ids])

    def mover_centers(self, t) -> np.ndarray:
        """(T, Mm, 2) the moving cylinders' centres at times t (T,) [s] from the plan's start."""
        return mover_positions(self.mover_paths, t)

    @property
    def has_amax(self) -> np.ndarray:
        """(N,) bool: the agents that carry an acceleration limit."""
        return np.isfinite(self.amax)

    @property
    def accel_limits(self) -> np.ndarray:
        """(N,) the largest second difference |x(h+1) - 2 x(h) + x(h-1)| = amax * dt^2 [m]
        (inf for agents without amax)."""
        return self.amax * self.dt ** 2

    @property
    def n_agents(self) -> int:
        return len(self.starts)

    @property
    def n_obstacles(self) -> int:
        return len(self.obstacle_radii)

    @property
    def step_limits(self) -> np.ndarray:
        """(N,) the largest distance each agent may move between waypoints [m]."""
        return self.vmax * self.dt

    def straight_line(self) -> np.ndarray:
        """(N, H, 2) constant-speed straight lines from start to goal."""
        s = np.linspace(0.0, 1.0, self.horizon)[None, :, None]
        return self.starts[:, None, :] * (1 - s) + self.goals[:, None, :] * s

    def to_dict(self) -> dict:
        return {
            "format": FORMAT,
            "name": self.name,
            "family": self.family,
            "workspace": self.workspace.tolist(),
            "horizon": int(self.horizon),
            "dt": float(self.dt),
            "agents": [
                {"start": s.tolist(), "goal": g.tolist(), "radius": float(r), "vmax": float(v),
                 **({"amax": float(a)} if math.isfinite(a) else {})}
                for s, g, r, v, a in zip(self.starts, self.goals, self.radii, self.vmax, self.amax)
            ],
            "obstacles": self._obstacles_json(),
        }

    def _obstacles_json(self) -> list:
        """The ``obstacles`` list, each at its index (``obstacle_ids``)."""
        out = [None] * self.n_all_obstacles
        for k, c, r in zip(self.cylinder_ids, self.obstacle_centers, self.obstacle_radii):
            out[k] = {"center": c.tolist(), "radius": float(r)}
        for k, b in zip(self.box_ids, self.boxes):
            out[k] = {"shape": "box", "center": b[:2].tolist(), "size": b[2:4].tolist(), "angle": float(b[4])}
        for k, r, p in zip(self.mover_ids, self.mover_radii, self.mover_paths):
            out[k] = {"center": p[0, 1:].tolist(), "radius": float(r), "path": p.tolist()}
        return out

    @classmethod
    def from_dict(cls, d, source: str = "scenario") -> "Scenario":
        """Build and validate; raises ``InputError`` naming ``source`` and the field or agent."""
        return _parse(d, source)

    def validate(self, source: str = "scenario") -> "Scenario":
        """Re-run every check of ``from_dict`` (for scenarios built in code)."""
        _parse(self.to_dict(), source)
        return self


def load_scenario(path: str | Path) -> Scenario:
    return Scenario.from_dict(read_json(path), source=str(path))


def save_scenario(scenario: Scenario, path: str | Path) -> None:
    write_json_atomic(path, scenario.to_dict())


# ---------------------------------------------------------------- validation


def _parse(d, src: str) -> Scenario:
    check_keys(d, _TOP_KEYS, src)
    if d["format"] != FORMAT:
        raise InputError(f"{src}: format: expected {FORMAT!r}, got {d['format']!r}")
    for key in ("name", "family"):
        check_text(d[key], f"{src}: {key}")
    ws = d["workspace"]
    if not isinstance(ws, list) or len(ws) != 2:
        raise InputError(f"{src}: workspace: expected [[xmin, ymin], [xmax, ymax]]")
    workspace = np.stack([point(ws[0], f"{src}: workspace"), point(ws[1], f"{src}: workspace")])
    if np.any(workspace[1] <= workspace[0]):
        raise InputError(f"{src}: workspace: max corner must exceed min corner")
    h = d["horizon"]
    if isinstance(h, bool) or not isinstance(h, int):
        raise InputError(f"{src}: horizon: expected an integer")
    if not 2 <= h <= MAX_HORIZON:
        raise InputError(f"{src}: horizon: must be between 2 and {MAX_HORIZON}, got {h}")
    dt = positive(d["dt"], f"{src}: dt")
    if dt < MIN_DT:
        raise InputError(f"{src}: dt: must be at least {MIN_DT:g} s, got {dt:g}")

    if not isinstance(d["agents"], list) or not d["agents"]:
        raise InputError(f"{src}: agents: expected a non-empty list")
    if len(d["agents"]) > MAX_AGENTS:
        raise InputError(f"{src}: agents: {len(d['agents'])} agents, more than the limit {MAX_AGENTS}")
    starts, goals, radii, vmax, amax = [], [], [], [], []
    for i, a in enumerate(d["agents"]):
        w = f"{src}: agent {i}"
        check_keys(a, _AGENT_KEYS, w, _AGENT_OPTIONAL)
        starts.append(point(a["start"], f"{w}: start"))
        goals.append(point(a["goal"], f"{w}: goal"))
        radii.append(positive(a["radius"], f"{w}: radius"))
        vmax.append(positive(a["vmax"], f"{w}: vmax"))
        amax.append(positive(a["amax"], f"{w}: amax") if "amax" in a else math.inf)
    if not isinstance(d["obstacles"], list):
        raise InputError(f"{src}: obstacles: expected a list")
    if len(d["obstacles"]) > MAX_OBSTACLES:
        raise InputError(f"{src}: obstacles: {len(d['obstacles'])} obstacles, more than the limit {MAX_OBSTACLES}")
    obs = {"cylinder": ([], []), "box": ([], []), "mover": ([], [], [])}  # ids, data (, paths)
    for k, o in enumerate(d["obstacles"]):
        kind, data = obstacle(o, f"{src}: obstacle {k}")
        obs[kind][0].append(k)
        if kind == "mover":
            obs[kind][1].append(data[0])
            obs[kind][2].append(data[1])
        else:
            obs[kind][1].append(data)
    cyl = np.array(obs["cylinder"][1]).reshape(-1, 3)

    scn = Scenario(
        name=d["name"], family=d["family"], workspace=workspace, horizon=h, dt=dt,
        starts=np.array(starts), goals=np.array(goals), radii=np.array(radii), vmax=np.array(vmax),
        obstacle_centers=cyl[:, :2], obstacle_radii=cyl[:, 2], amax=np.array(amax),
        boxes=np.array(obs["box"][1]).reshape(-1, 5), mover_radii=np.array(obs["mover"][1]),
        mover_paths=tuple(obs["mover"][2]), cylinder_ids=np.array(obs["cylinder"][0], dtype=np.int64),
        box_ids=np.array(obs["box"][0], dtype=np.int64), mover_ids=np.array(obs["mover"][0], dtype=np.int64),
    )
    _check_geometry(scn, src)
    return scn

def _check_scale(s: Scenario, src: str) -> None:
    """Refuse sizes whose ratio to the workspace no grid, roadmap or camera can resolve."""
    extent = float(np.max(s.workspace[1] - s.workspace[0]))
    for what, small in (("radius", s.radii.min()), ("vmax*dt", (s.vmax * s.dt).min())):
        if extent > MAX_SCALE * small:
            raise InputError(f"{src}: workspace: extent {extent:.4g} m is more than {MAX_SCALE:g} times "
                             f"the smallest agent {what} ({small:.4g} m)")


def _check_geometry(s: Scenario, src: str) -> None:
    _check_scale(s, src)
    lo, hi = s.workspace
    T = (s.horizon - 1) * s.dt
    for which, pts, t in (("start", s.starts, 0.0), ("goal", s.goals, T)):
        gaps, ids = endpoint_gaps(s, pts, t) if s.n_all_obstacles else (None, None)
        for i, p in enumerate(pts):
            r = s.radii[i]
            if np.any(p - r < lo - TOL) or np.any(p + r > hi + TOL):
                raise InputError(f"{src}: agent {i}: {which} {p.tolist()} puts the disc outside the workspace")
            if gaps is not None:
                deepest = int(np.argmin(gaps[i]))
                if gaps[i, deepest] < -TOL:
                    k = int(ids[deepest])
                    when = f" at t = {t:g} s" if s.n_movers and k in set(s.mover_ids.tolist()) else ""
                    raise InputError(f"{src}: agent {i}: {which} overlaps obstacle {k}{when}")
        d = np.linalg.norm(pts[:, None] - pts[None], axis=-1) - (s.radii[:, None] + s.radii[None])
        iu, ju = np.triu_indices(len(pts), 1)
        bad = np.flatnonzero(d[iu, ju] < -TOL)
        if bad.size:
            raise InputError(f"{src}: agent {iu[bad[0]]}: {which} overlaps the {which} of agent {ju[bad[0]]}")
    reach = (s.horizon - 1) * s.vmax * s.dt
    dist = np.linalg.norm(s.goals - s.starts, axis=1)
    far = np.flatnonzero(dist > reach + TOL)
    if far.size:
        i = int(far[0])
        raise InputError(f"{src}: agent {i}: goal is {dist[i]:.4g} m from start, more than (H-1)*vmax*dt = {reach[i]:.4g} m")
    T = (s.horizon - 1) * s.dt
    need = rest_to_rest_time(np.maximum(dist - TOL, 0.0), s.vmax, s.amax)
    slow = np.flatnonzero(need > T * (1 + 1e-9))
    if slow.size:
        i = int(slow[0])
        raise InputError(f"{src}: agent {i}: amax: the goal is {dist[i]:.4g} m away, which takes at least "
                         f"{need[i]:.4g} s from rest to rest at vmax {s.vmax[i]:g} and amax {s.amax[i]:g}, "
                         f"more than (H-1)*dt = {T:.4g} s")


def rest_to_rest_time(dist, vmax, amax) -> np.ndarray:
    """(N,) the least time [s] to move ``dist`` [m] in a straight line from rest to rest with
    |v| <= vmax and |a| <= amax (bang-bang: a triangular profile when dist <= vmax^2 / amax,
    else trapezoidal). amax = inf gives dist / vmax.

    Validation refuses a goal for which this exceeds (H-1) dt. It is a necessary condition for
    a robot with these limits (no path is shorter than the straight line) and, ignoring
    obstacles and other agents, a sufficient one for a plan that keeps the discrete
    constraints: averaging this profile over each interval gives waypoints whose steps keep
    vmax dt and whose second differences keep amax dt^2, at rest before the start and after
    the goal.
    """
    d = np.asarray(dist, dtype=float)
    v = np.asarray(vmax, dtype=float)
    a = np.asarray(amax, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        tri = 2.0 * np.sqrt(d / a)
        trap = d / v + v / a
        out = np.where(d * a <= v * v, tri, trap)
    return np.where(np.isfinite(a), out, d / v)
