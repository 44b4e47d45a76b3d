"""Per-step functions of the sampling loop (``langevin.annealed_langevin``).

Each is a callable ``f(x, level, sigma) -> x`` applied after every Langevin step, on the batch
x (B, N, H, 2) in unit coordinates (``frame.Frame``) at the model's horizon H; ``level`` is
the noise level's index (0 = the noisiest), -1 for the step after the final denoising, and
``sigma`` its noise level (unit coordinates). The loop knows nothing of what they do:

- ``PinEndpoints``: start and goal imposed (inpainting, as Diffuser and MPD condition); DM.
- ``Guidance``: descent on the differentiable constraint penalty (``guidance.Penalty``); GDM.
- ``Projection``: P_Omega (``planners.projection.project``), warm-started from the previous
  step's result, repaired where it does not certify (``planners.repair``); PDM. It records
  its time and where each sample's plan came from (``first_start``, ``fallback_steps``).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import torch

from pdmsim.scenario import Scenario
from planners.projection import project
from planners.projection.api import FALLBACK_STARTS, ProjectionResult
from planners.repair import RepairPolicy, repair

from .conditioning import Conditioning, resample_time
from .frame import Frame, frame_of
from .guidance import Penalty

# The first projection's local try ends once its worst violation has not halved over 5
# outer iterations (an iteration count, so the same on any machine): a try that stalls in a
# cylinder cluster hands over to the repair's re-routed starts early instead of spending
# its whole outer budget (``SamplerOptions.local_outer``)
LOCAL_STALL = (5, 0.5)
# Where a repair certifies nothing, the loop goes on from the least violated projection (the
# next step's iterate and warm start, with its solver state), never from a plan no projection
# ran from (the sample as given): that would leave the step unprojected and drop the state
LOOP_REPAIR = RepairPolicy(judge_unprojected=False)


class TimeLimitReached(Exception):
    """Raised by a step (``Projection``, ``Guidance``) or the sampler's network call at the
    first one past its deadline: the loop stops there."""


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
    unprojected levels; None: every level and the final step). ``deadline`` (a
    ``time.perf_counter()`` value): the hard stop, checked before each descent step (past it
    ``TimeLimitReached``).
    """

    penalty: Penalty
    weight: float = 0.1
    n_steps: int = 1
    final_steps: int | None = None  # after the final denoising (level -1); None: n_steps
    from_sigma: float | None = None
    until_level: int | None = None
    deadline: float = float("inf")
    time_s: float = 0.0

    def __call__(self, x: torch.Tensor, level: int, sigma: float) -> torch.Tensor:
        if self.from_sigma is not None and level >= 0 and sigma > self.from_sigma:
            return x
        if self.until_level is not None and not 0 <= level < self.until_level:
            return x
        t0 = time.perf_counter()
        n = self.final_steps if level < 0 and self.final_steps is not None else self.n_steps
        for _ in range(n):
            if time.perf_counter() >= self.deadline:
                self.time_s += time.perf_counter() - t0
                raise TimeLimitReached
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

    The samples go to the projection in the unit frame they are drawn in (``frame``, the one
    the projection solves in: ``project(..., units="unit")``), resampled to the scenario's
    horizon where it differs from the model's (``conditioning.resample_time``) and back. The first call is a
    repair (``planners.repair``): the local projection of the sample within ``local_outer``
    outer iterations, then re-routed and prioritized starts where it does not certify. Each
    later call is a projection warm-started from the previous result (with ``real_time`` the
    one-linearisation re-projection of ``newton``/``hybrid``), repaired where it does not
    certify unless ``local`` (then only the final call, level -1, whose result is the plan, is
    repaired; ``step_outer`` bounds such a local step's outer iterations). ``result`` holds the last ProjectionResult, in the scenario's horizon and the
    unit frame (``result.in_metres(scn)``: the plan in metres, as the referee judged it).

    ``fleet`` (a fleet's loop, where one repair costs more than the rest of the loop): a
    sample whose projection does not certify keeps the last result that did (its positions,
    certificate and start), so the loop goes on from a certified plan and the final repair
    is not repeated once a plan certified: the final call is then a local warm step like the
    others (``kept_steps`` counts the calls whose result was such a kept plan).

    Provenance per sample: ``origin`` is where its chain of warm starts began (``sample``: the
    model's own sample, ``rerouted`` or ``prioritized``: a repair's start; a warm step
    inherits it), ``first_start`` the origin at the first call whose result certified,
    ``fallback_steps`` the calls whose result came from a non-local start.
    ``deadline`` (a ``time.perf_counter()`` value) is the hard stop of the whole loop: the
    first step past it raises ``TimeLimitReached`` (the sampler stops there, ``timed_out``)
    and ``result`` keeps the last projection.
    """

    scn: Scenario
    frame: Frame
    method: str = "hybrid"
    from_level: int = 0
    real_time: bool = True
    local: bool = True
    local_outer: int | None = None  # outer iterations of the first call's local try (None: the method's)
    step_outer: int | None = None  # outer iterations of a local warm step (None: the method's)
    fleet: bool = False  # keep the last certified result of each sample (see above)
    deadline: float = float("inf")
    result: object = None
    calls: int = 0
    time_s: float = 0.0
    timed_out: bool = False
    fallback_steps: np.ndarray | None = None  # (B,) steps whose start was a non-local fallback
    infeasible_steps: np.ndarray | None = None  # (B,) steps whose result the referee rejected
    origin: list = field(default_factory=list)  # (B,) where each sample's warm-start chain began
    first_start: list = field(default_factory=list)  # (B,) origin at the first certified call (None: none yet)
    starts: dict = field(default_factory=dict)  # start kind -> count, over all samples and steps
    kept: list = field(default_factory=list)  # (B,) fleet: the last certified (positions, Certificate, state) or None
    kept_steps: np.ndarray | None = None  # (B,) fleet: calls whose result was the kept certified plan

    def __post_init__(self):
        own = frame_of(self.scn)
        if not (np.array_equal(self.frame.center, own.center) and self.frame.scale == own.scale):
            raise ValueError("Projection: the samples' frame must be the scenario's (pdmsim.frame.frame_of)")

    def __call__(self, x: torch.Tensor, level: int, sigma: float) -> torch.Tensor:
        if time.perf_counter() >= self.deadline:
            self.timed_out = True
            raise TimeLimitReached
        if 0 <= level < self.from_level:
            return x
        t0 = time.perf_counter()
        h_model = x.shape[2]
        # the sample stays in the unit frame: the projection solves in it (``units="unit"``)
        X = resample_time(x.detach().cpu().double().numpy(), self.scn.horizon)
        warm = self.result
        common = dict(method=self.method, deadline=self.deadline, units="unit")
        if warm is None:
            # the model's sample always gets its own local try, however many of its agents sit
            # in cylinder clusters: certifying the sample itself is the method (the repair's
            # crowded rule is for inputs such as the straight line)
            policy = RepairPolicy(local_outer=self.local_outer, clustered_outer=self.local_outer,
                                  local_stall=LOCAL_STALL, crowded_share=None, judge_unprojected=False)
            res = repair(self.scn, X, policy=policy, **common)
        else:
            rt = self.real_time and self.method in ("newton", "hybrid")
            certified = self.fleet and len(self.kept) == len(X) and all(k is not None for k in self.kept)
            if (self.local and level >= 0) or certified:
                res = project(self.scn, X, warm=warm, real_time=rt, max_outer=self.step_outer, **common)
            else:
                res = repair(self.scn, X, warm=warm, real_time=rt, policy=LOOP_REPAIR, **common)
        if self.fleet:
            res = self._keep_certified(res)
        self.result = res
        self._record(res)
        Y = resample_time(res.positions, h_model)
        self.time_s += time.perf_counter() - t0
        return torch.as_tensor(Y, dtype=x.dtype, device=x.device)

    def _keep_certified(self, res: ProjectionResult) -> ProjectionResult:
        """``res`` with each uncertified sample replaced by its last certified result, if any."""
        B = len(res.certificates)
        if not self.kept:
            self.kept, self.kept_steps = [None] * B, np.zeros(B, int)
        P, certs, states = res.positions.copy(), list(res.certificates), list(res.states)
        for k, cert in enumerate(certs):
            if cert.feasible:
                self.kept[k] = (P[k].copy(), cert, states[k])
            elif self.kept[k] is not None:
                P[k], certs[k], states[k] = self.kept[k]
                self.kept_steps[k] += 1
        return ProjectionResult(P, certs, all(c.feasible for c in certs), states, res.units)

    def _record(self, res) -> None:
        certs = res.certificates
        if self.fallback_steps is None:
            B = len(certs)
            self.fallback_steps, self.infeasible_steps = np.zeros(B, int), np.zeros(B, int)
            self.origin, self.first_start = ["sample"] * B, [None] * B
        for k, cert in enumerate(certs):
            self.starts[cert.start] = self.starts.get(cert.start, 0) + 1
            if cert.start in FALLBACK_STARTS:
                self.fallback_steps[k] += 1
                self.origin[k] = cert.start  # a new chain; input and warm starts continue the old one
            self.infeasible_steps[k] += not cert.feasible
            self.timed_out |= cert.timed_out
            if cert.feasible and self.first_start[k] is None:
                self.first_start[k] = self.origin[k]
        self.calls += 1
