"""Per-step functions of the sampling loop (``langevin.annealed_langevin``).

Each is a callable ``f(x, level, sigma) -> x`` applied after every Langevin step, on the batch
x (B, N, H, 2) in unit coordinates (``frame.Frame``) at the model's horizon H; ``level`` is
the noise level's index (0 = the noisiest), -1 for the step after the final denoising, and
``sigma`` its noise level (unit coordinates). The loop knows nothing of what they do:

- ``PinEndpoints``: start and goal imposed (inpainting, as Diffuser and MPD condition); DM.
- ``Guidance``: descent on the differentiable constraint penalty (``guidance.Penalty``); GDM.
- ``Projection``: P_Omega (``planners.projection.project``), warm-started from the previous
  step's result; PDM. It counts its time and the steps whose result came from a non-local
  fallback start (``planners.projection.api.FALLBACK_STARTS``).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import torch

from pdmsim.scenario import Scenario
from planners.projection import project
from planners.projection.api import FALLBACK_STARTS

from .conditioning import Conditioning, resample_time
from .frame import Frame
from .guidance import Penalty


@dataclass
class PinEndpoints:
    """x[:, :, 0] = start, x[:, :, -1] = goal (unit coordinates, from ``cond``)."""

    cond: Conditioning

    def __call__(self, x: torch.Tensor, level: int, sigma: float) -> torch.Tensor:
        x = x.clone()
        x[:, :, 0] = self.cond.starts
        x[:, :, -1] = self.cond.goals
        return x


@dataclass
class Guidance:
    """``n_steps`` steps x <- x - weight * grad penalty(x), endpoints kept.

    weight 0.25 would remove a lone agent-pair overlap in one step (both agents move, each
    by 2 * weight * overlap); it is also about where plain gradient steps stop being stable
    (a waypoint sits in two speed terms and several pair terms: curvature up to ~8), and 0.3
    diverged on circle swaps of 16. Below it, the guidance trades the penalty against the
    model's pull. ``from_sigma``: guide only at noise levels at or below it (None: every level).
    ``until_level``: guide only the levels before it and not after the final denoising (PDM's
    unprojected levels; None: every level and the final step).
    """

    penalty: Penalty
    weight: float = 0.1
    n_steps: int = 1
    final_steps: int | None = None  # after the final denoising (level -1); None: n_steps
    from_sigma: float | None = None
    until_level: int | None = None
    time_s: float = 0.0

    def __call__(self, x: torch.Tensor, level: int, sigma: float) -> torch.Tensor:
        if self.from_sigma is not None and level >= 0 and sigma > self.from_sigma:
            return x
        if self.until_level is not None and not 0 <= level < self.until_level:
            return x
        t0 = time.perf_counter()
        n = self.final_steps if level < 0 and self.final_steps is not None else self.n_steps
        for _ in range(n):
            g = self.penalty.gradient(x)
            g[:, :, 0] = 0
            g[:, :, -1] = 0
            x = x - self.weight * g
        self.time_s += time.perf_counter() - t0
        return x


@dataclass
class Projection:
    """P_Omega on each sample of the batch, from level ``from_level`` on (0: every level, as in
    Algorithm 1; the step after the final denoising, level -1, is always projected).

    The samples are mapped to metres and, where the scenario's horizon differs from the
    model's, resampled to it (``conditioning.resample_time``) and back. The first call is a
    cold projection; each later one is warm-started from the previous result (``warm``; with
    ``real_time`` the one-linearisation re-projection of the ``newton``/``hybrid`` methods).
    ``result`` holds the last ProjectionResult, in the scenario's horizon and metres.

    ``local``: the projections inside the loop (level >= 0) use local starts only (no
    re-routed or prioritized start): an intermediate iterate need not be feasible, only
    moved towards the feasible set, and the next steps start from it. The final projection
    (level -1), whose result is the plan, may use every start; a fallback there is counted.
    """

    scn: Scenario
    frame: Frame
    method: str = "hybrid"
    from_level: int = 0
    real_time: bool = True
    local: bool = True
    time_limit: float = 60.0
    first_local: float = 0.0  # s: the first (cold) call tries local starts only this long first (0: off)
    result: object = None
    calls: int = 0
    time_s: float = 0.0
    fallback_steps: np.ndarray | None = None  # (B,) steps whose start was a non-local fallback
    infeasible_steps: np.ndarray | None = None  # (B,) steps whose result the referee rejected
    starts: dict = field(default_factory=dict)  # start kind -> count, over all samples and steps

    def __call__(self, x: torch.Tensor, level: int, sigma: float) -> torch.Tensor:
        if 0 <= level < self.from_level:
            return x
        t0 = time.perf_counter()
        h_model = x.shape[2]
        X = resample_time(self.frame.to_metres(x.detach().cpu().double().numpy()), self.scn.horizon)
        warm = self.result
        rt = self.real_time and warm is not None and self.method in ("newton", "hybrid")
        local = {"reroute": False, "prioritized": False} if self.local and level >= 0 else {}
        res = None
        if warm is None and self.first_local > 0:  # the sample's own start before any re-routing
            res = project(self.scn, X, method=self.method, time_limit=self.first_local,
                          reroute=False, prioritized=False)
            if not all(c.feasible for c in res.certificate):
                res = None
        if res is None:
            res = project(self.scn, X, method=self.method, warm=warm, real_time=rt, time_limit=self.time_limit, **local)
        self.result = res
        B = len(X)
        if self.fallback_steps is None:
            self.fallback_steps, self.infeasible_steps = np.zeros(B, int), np.zeros(B, int)
        for k, cert in enumerate(res.certificate):
            start = cert.extra.get("start", "input")
            self.starts[start] = self.starts.get(start, 0) + 1
            self.fallback_steps[k] += start in FALLBACK_STARTS
            self.infeasible_steps[k] += not cert.feasible
        self.calls += 1
        Y = self.frame.to_unit(resample_time(res.positions, h_model))
        self.time_s += time.perf_counter() - t0
        return torch.as_tensor(Y, dtype=x.dtype, device=x.device)
