"""The ``Scenario`` type (format ``pdmsim.scenario/1``): load, save, validate.

Units are metres and seconds. Arrays, N agents and M obstacles:

- ``workspace``  (2, 2)  ``[[xmin, ymin], [xmax, ymax]]``
- ``starts``, ``goals``  (N, 2)
- ``radii``, ``vmax``    (N,)    disc radius [m], maximum speed [m/s]
- ``amax``               (N,)    acceleration limit [m/s^2]; ``inf`` for an agent without one
                                 (the optional ``amax`` key: absent means unlimited, as in the paper)
- ``obstacle_centers``   (M, 2)
- ``obstacle_radii``     (M,)
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import InputError
from .fileio import read_json, write_json_atomic

FORMAT = "pdmsim.scenario/1"
TOL = 1e-6  # metres; the same tolerance as the constraint check

# Limits on every number, so that no later stage meets an overflow, an infinite size or an
# array that cannot fit in memory (each message names the limit it enforces).
MAX_ABS = 1e6            # |coordinate|, radius, vmax, dt [m, m/s, s]
MIN_DT = 1e-4            # s
MAX_HORIZON = 10_000     # waypoints
MAX_AGENTS = 1_000
MAX_OBSTACLES = 500       # the prioritized planner's roadmap takes about 3 s at 500 small cylinders
MAX_SCALE = 1e4          # workspace extent over the smallest radius, and over the smallest vmax*dt

_TOP_KEYS = {"format", "name", "family", "workspace", "horizon", "dt", "agents", "obstacles"}
_AGENT_KEYS = {"start", "goal", "radius", "vmax"}
_AGENT_OPTIONAL = {"amax"}
_OBSTACLE_KEYS = {"center", "radius"}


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

    def __post_init__(self):
        n = len(self.starts)
        a = np.full(n, np.inf) if self.amax is None else np.broadcast_to(
            np.asarray(self.amax, dtype=float), (n,)).copy()
        object.__setattr__(self, "amax", a)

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
            "obstacles": [
                {"center": c.tolist(), "radius": float(r)}
                for c, r in zip(self.obstacle_centers, self.obstacle_radii)
            ],
        }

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


def check_keys(obj, required: set, where: str, optional: set = frozenset()) -> None:
    """Refuse a non-object, an unknown key or a missing required key, naming ``where``."""
    if not isinstance(obj, dict):
        raise InputError(f"{where}: expected an object")
    unknown = sorted(set(obj) - required - optional)
    if unknown:
        raise InputError(f"{where}: unknown key {unknown[0]!r}")
    missing = sorted(required - set(obj))
    if missing:
        raise InputError(f"{where}: missing key {missing[0]!r}")


def _number(x, where: str) -> float:
    if isinstance(x, bool) or not isinstance(x, (int, float)):
        raise InputError(f"{where}: expected a number, got {type(x).__name__}")
    if isinstance(x, float) and not math.isfinite(x):
        raise InputError(f"{where}: non-finite number {x}")
    if not abs(x) <= MAX_ABS:  # before float(): an integer may be too large for one
        shown = f"{x:.4g}" if isinstance(x, float) else f"an integer of {x.bit_length()} bits"
        raise InputError(f"{where}: {shown} is outside the limit |x| <= {MAX_ABS:g}")
    return float(x)


def _positive(x, where: str) -> float:
    v = _number(x, where)
    if v <= 0:
        raise InputError(f"{where}: must be positive, got {v:g}")
    return v


def _point(x, where: str) -> np.ndarray:
    if not isinstance(x, (list, tuple)) or len(x) != 2:
        raise InputError(f"{where}: expected [x, y]")
    return np.array([_number(x[0], where), _number(x[1], where)])


def _parse(d, src: str) -> Scenario:
    check_keys(d, _TOP_KEYS, src)
    if d["format"] != FORMAT:
        raise InputError(f"{src}: format: expected {FORMAT!r}, got {d['format']!r}")
    for key in ("name", "family"):
        if not isinstance(d[key], str):
            raise InputError(f"{src}: {key}: expected a string")
    ws = d["workspace"]
    if not isinstance(ws, list) or len(ws) != 2:
        raise InputError(f"{src}: workspace: expected [[xmin, ymin], [xmax, ymax]]")
    workspace = np.stack([_point(ws[0], f"{src}: workspace"), _point(ws[1], f"{src}: workspace")])
    if np.any(workspace[1] <= workspace[0]):
        raise InputError(f"{src}: workspace: max corner must exceed min corner")
    h = d["horizon"]
    if isinstance(h, bool) or not isinstance(h, int):
        raise InputError(f"{src}: horizon: expected an integer")
    if not 2 <= h <= MAX_HORIZON:
        raise InputError(f"{src}: horizon: must be between 2 and {MAX_HORIZON}, got {h}")
    dt = _positive(d["dt"], f"{src}: dt")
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
        starts.append(_point(a["start"], f"{w}: start"))
        goals.append(_point(a["goal"], f"{w}: goal"))
        radii.append(_positive(a["radius"], f"{w}: radius"))
        vmax.append(_positive(a["vmax"], f"{w}: vmax"))
        amax.append(_positive(a["amax"], f"{w}: amax") if "amax" in a else math.inf)
    if not isinstance(d["obstacles"], list):
        raise InputError(f"{src}: obstacles: expected a list")
    if len(d["obstacles"]) > MAX_OBSTACLES:
        raise InputError(f"{src}: obstacles: {len(d['obstacles'])} obstacles, more than the limit {MAX_OBSTACLES}")
    centers, orad = [], []
    for k, o in enumerate(d["obstacles"]):
        w = f"{src}: obstacle {k}"
        check_keys(o, _OBSTACLE_KEYS, w)
        centers.append(_point(o["center"], f"{w}: center"))
        orad.append(_positive(o["radius"], f"{w}: radius"))

    scn = Scenario(
        name=d["name"], family=d["family"], workspace=workspace, horizon=h, dt=dt,
        starts=np.array(starts), goals=np.array(goals), radii=np.array(radii), vmax=np.array(vmax),
        obstacle_centers=np.array(centers).reshape(-1, 2), obstacle_radii=np.array(orad),
        amax=np.array(amax),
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
    for which, pts in (("start", s.starts), ("goal", s.goals)):
        for i, p in enumerate(pts):
            r = s.radii[i]
            if np.any(p - r < lo - TOL) or np.any(p + r > hi + TOL):
                raise InputError(f"{src}: agent {i}: {which} {p.tolist()} puts the disc outside the workspace")
            if s.n_obstacles:
                gap = np.linalg.norm(s.obstacle_centers - p, axis=1) - s.obstacle_radii - r
                k = int(np.argmin(gap))
                if gap[k] < -TOL:
                    raise InputError(f"{src}: agent {i}: {which} overlaps obstacle {k}")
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
