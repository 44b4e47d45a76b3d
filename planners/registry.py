"""Planners by name: ``plan(name, scenario, seed) -> PlanOutcome``.

Each entry imports its planner lazily, so a slow or heavy planner costs nothing until used.
A planner returns positions (N, H, 2), or ``None`` when it found nothing it would vouch for.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from pdmsim.errors import InputError
from pdmsim.scenario import Scenario

ALL_METHODS = ("pdm", "dm", "gdm", "pp", "scp", "straight")
TIME_LIMIT_S = 60.0  # per plan: a planner that needs longer reports failure


@dataclass
class PlanOutcome:
    trajectories: np.ndarray | None  # (N, H, 2), or None when the planner failed
    info: dict = field(default_factory=dict)


def _straight(scn: Scenario, seed: int, time_limit: float = TIME_LIMIT_S) -> PlanOutcome:
    return PlanOutcome(scn.straight_line(), {})


def _scp(scn: Scenario, seed: int, time_limit: float = TIME_LIMIT_S,
         qp_solver: str = "proxqp") -> PlanOutcome:
    from planners.projection import project

    res = project(scn, scn.straight_line(), method="scp", seed=seed, time_limit=time_limit,
                  qp_solver=qp_solver)
    return PlanOutcome(res.positions, {"certificate": res.certificate.to_dict()})


def _pp(scn: Scenario, seed: int, time_limit: float = TIME_LIMIT_S) -> PlanOutcome:
    from planners.classical.prioritized import plan_prioritized

    res = plan_prioritized(scn, seed=seed, time_limit=time_limit)
    return PlanOutcome(res.trajectories if res.solved else None, dict(res.stats))


DIFFUSION_METHODS = ("pdm", "dm", "gdm")


def _diffusion(name: str) -> Callable[..., PlanOutcome]:
    """The sampler ``name`` (``planners.diffusion.sample``); ``options`` are the fields of its
    ``SamplerOptions`` (checkpoint, projection, samples, levels, steps_per_level, step_size,
    projected_levels, sigma_max, device, ...)."""
    def run(scn: Scenario, seed: int, **options) -> PlanOutcome:
        from planners.diffusion.sample import SamplerOptions, plan_diffusion

        try:
            opt = SamplerOptions(**options)
        except TypeError as err:
            raise InputError(f"--method {name}: {err}") from None
        return plan_diffusion(name, scn, seed=seed, options=opt)
    return run


_PLANNERS: dict[str, Callable[..., PlanOutcome]] = {
    "straight": _straight,
    "scp": _scp,
    "pp": _pp,
    "pdm": _diffusion("pdm"),
    "dm": _diffusion("dm"),
    "gdm": _diffusion("gdm"),
}


def available(name: str) -> bool:
    """Whether ``name`` can run in this checkout (its module imports; for the diffusion
    samplers, the shipped checkpoint is present too)."""
    modules = {"scp": "planners.projection", "pp": "planners.classical.prioritized", "straight": None,
               **{m: "planners.diffusion.sample" for m in DIFFUSION_METHODS}}
    if name not in modules:
        return False
    if modules[name] is None:
        return True
    import importlib

    try:
        importlib.import_module(modules[name])
    except ImportError:
        return False
    if name in DIFFUSION_METHODS:  # the samplers need the shipped checkpoint
        from planners.diffusion.checkpoint import DEFAULT_CHECKPOINT

        return DEFAULT_CHECKPOINT.is_file()
    return True


def plan(name: str, scn: Scenario, seed: int = 0, **options) -> PlanOutcome:
    """Run planner ``name``; ``info`` gains ``seed`` and ``time_s``.

    ``options`` (given only where set): ``time_limit`` [s] for every planner (default
    ``TIME_LIMIT_S``; for pdm, dm and gdm it bounds each projection of the loop),
    ``qp_solver`` ("proxqp" or "clarabel") for ``scp`` only, and the diffusion samplers'
    settings (``_diffusion``) for pdm, dm and gdm only.
    """
    if name not in _PLANNERS:
        raise InputError(f"--method: unknown method {name!r}; choose from {', '.join(ALL_METHODS)}")
    if "qp_solver" in options and name != "scp":
        raise InputError(f"--qp-solver: only for --method scp, not {name}")
    sampler = sorted(set(options) - {"time_limit", "qp_solver"})
    if sampler and name not in DIFFUSION_METHODS:
        raise InputError(f"--method {name}: takes no sampler options ({', '.join(sampler)}); "
                         f"they are for {', '.join(DIFFUSION_METHODS)}")
    t0 = time.perf_counter()
    out = _PLANNERS[name](scn, seed, **options)
    out.info = {"seed": seed, "time_s": round(time.perf_counter() - t0, 4), **out.info}
    return out
