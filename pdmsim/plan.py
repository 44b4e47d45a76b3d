"""The ``Plan`` type (format ``pdmsim.plan/1``): N agents' waypoints, load, save, validate.

``trajectories`` has shape (N, H, 2): agent i's position [m] at time h*dt.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import InputError
from .fileio import read_json, write_json_atomic
from .scenario import MAX_ABS, MAX_AGENTS, MAX_HORIZON, Scenario, check_keys, check_text

FORMAT = "pdmsim.plan/1"
_REQUIRED = {"format", "scenario", "method", "dt", "trajectories"}


@dataclass(eq=False)
class Plan:
    scenario: str
    method: str
    dt: float
    trajectories: np.ndarray
    info: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        return {
            "format": FORMAT,
            "scenario": self.scenario,
            "method": self.method,
            "dt": float(self.dt),
            "trajectories": np.asarray(self.trajectories, dtype=float).tolist(),
            "info": _jsonable(self.info),
        }

    @classmethod
    def from_dict(cls, d, source: str = "plan", scenario: Scenario | None = None) -> "Plan":
        """Validate the format; with ``scenario``, also that N, H and dt match it."""
        check_keys(d, _REQUIRED, source, optional={"info"})
        if d["format"] != FORMAT:
            raise InputError(f"{source}: format: expected {FORMAT!r}, got {d['format']!r}")
        for key in ("scenario", "method"):
            check_text(d[key], f"{source}: {key}")
        dt = d["dt"]
        if isinstance(dt, bool) or not isinstance(dt, (int, float)) or not 0 < dt <= MAX_ABS:
            raise InputError(f"{source}: dt: expected a positive number up to {MAX_ABS:g}")
        info = d.get("info", {})
        if not isinstance(info, dict):
            raise InputError(f"{source}: info: expected an object")
        traj = _trajectories(d["trajectories"], source)
        plan = cls(d["scenario"], d["method"], float(dt), traj, info)
        if scenario is not None:
            plan.check_matches(scenario, source)
        return plan

    def check_matches(self, scenario: Scenario, source: str = "plan") -> None:
        n, h, _ = self.trajectories.shape
        if n != scenario.n_agents:
            raise InputError(f"{source}: trajectories: {n} agents, the scenario has {scenario.n_agents}")
        if h != scenario.horizon:
            raise InputError(f"{source}: trajectories: {h} waypoints, the scenario's horizon is {scenario.horizon}")
        if abs(self.dt - scenario.dt) > 1e-9 * max(1.0, scenario.dt):
            raise InputError(f"{source}: dt: {self.dt:g} differs from the scenario's {scenario.dt:g}")


def _trajectories(t, source: str) -> np.ndarray:
    if not isinstance(t, list) or not t:
        raise InputError(f"{source}: trajectories: expected a non-empty list of agents")
    if len(t) > MAX_AGENTS:
        raise InputError(f"{source}: trajectories: {len(t)} agents, more than the limit {MAX_AGENTS}")
    h0 = None
    for i, agent in enumerate(t):
        if not isinstance(agent, list) or not agent:
            raise InputError(f"{source}: agent {i}: trajectory must be a non-empty list of [x, y]")
        if h0 is None:
            h0 = len(agent)
            if h0 > MAX_HORIZON:
                raise InputError(f"{source}: agent {i}: {h0} waypoints, more than the limit {MAX_HORIZON}")
        elif len(agent) != h0:
            raise InputError(f"{source}: agent {i}: {len(agent)} waypoints, agent 0 has {h0}")
        for h, p in enumerate(agent):
            if (not isinstance(p, list) or len(p) != 2
                    or any(isinstance(v, bool) or not isinstance(v, (int, float)) for v in p)):
                raise InputError(f"{source}: agent {i}: waypoint {h}: expected [x, y] numbers")
            # abs() first: an integer too large for a float must not reach float()
            if not all(abs(v) <= MAX_ABS for v in p):
                raise InputError(f"{source}: agent {i}: waypoint {h}: a coordinate is non-finite "
                                 f"or outside the limit |x| <= {MAX_ABS:g}")
    return np.array(t, dtype=float)


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, (np.floating, float)):
        v = float(x)
        return v if math.isfinite(v) else None
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (np.bool_,)):
        return bool(x)
    return x


def load_plan(path: str | Path, scenario: Scenario | None = None) -> Plan:
    return Plan.from_dict(read_json(path), source=str(path), scenario=scenario)


def save_plan(plan: Plan, path: str | Path) -> None:
    write_json_atomic(path, plan.to_dict())
