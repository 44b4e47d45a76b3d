"""The diffusion planners: scenario -> ``PlanOutcome`` for PDM, DM and GDM.

All three run the same loop (``langevin.annealed_langevin``) with the same model, noise
levels and random numbers; they differ only in the per-step functions (``steps``):

- ``dm``:  start and goal imposed, nothing else (the paper's SDM);
- ``gdm``: DM plus descent on the differentiable constraint penalty (``guidance``);
- ``pdm``: DM plus the projection after every Langevin step of the projected levels and after
  the final denoising (Algorithm 1 with ``projected_levels=None``: every level).

``samples`` K joint samples run as one batch; the shortest that the referee passes
(``pdmsim.constraints.check`` with every radius grown by the tracker's margin, continuous
time included) is returned. PDM returns nothing where none passes (the plan failed); DM and
GDM return the shortest passing sample, else the first one, as it is, so their violations
are measured, not hidden. The model runs at its training horizon; a scenario with another
horizon is resampled in time (``conditioning.resample_time``), and ``info`` says so.

Fleet size (``score_net.FLEET_AGENTS`` agents and more): one repair of a fleet's plan (its
local try, re-routing, a prioritized start) costs more than the rest of the loop, and the
projection of a noisy intermediate sample several times that of a denoised one per Newton
step. PDM then projects the steps of at most ``fleet_levels`` levels (the last ones, where
the sample is nearly denoised), the loop's projections before the final one are local (no
repair; a warm step within ``local_outer`` outer iterations), and the final one is the
repair unless an earlier projection certified (then it is a local step too); a projection
that does not certify keeps the sample's last certified plan (``steps.Projection.fleet``),
so one repair's work is not repeated; ``info["fleet"]`` says so. Work, not time, sets these
budgets.
"""
from __future__ import annotations

import functools
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
import torch

from pdmsim.errors import InputError
from pdmsim.margins import check_with_margins
from pdmsim.scenario import Scenario
from planners.outcome import PlanOutcome
from planners.projection.api import FALLBACK_STARTS, METHODS as PROJECTION_METHODS
from planners.stop import before

from .checkpoint import resolve_device
from .conditioning import conditioning_from_scenario, resample_time
from .guidance import Penalty
from .langevin import Schedule, annealed_langevin, noise_levels
from .score_net import FLEET_AGENTS
from .settle import Settle
from .steps import Guidance, PinEndpoints, Projection, TimeLimitReached

METHODS = ("pdm", "dm", "gdm")
DEVICES = ("auto", "cpu", "cuda")


@dataclass(frozen=True)
class SamplerOptions:
    """The sampler's settings; defaults are the ones docs/diffusion-sampling.md measures.

    levels: noise levels, geometric from ``sigma_max`` (None: the checkpoint's) to the
    checkpoint's sigma_min. projected_levels: PDM projects the steps of the last this many
    levels (None: every level, Algorithm 1) and always the final denoised sample.
    step_size: alpha_i / sigma_i^2 (``langevin``). guidance_weight, guidance_steps: GDM's
    descent on the penalty after each Langevin step (guidance_final_steps after the final
    denoising), guidance_buffer its over-ask (``guidance.Penalty.of``). time_limit: seconds,
    the hard stop of the whole call, the model's loading included (``plan_diffusion``: the
    loop stops at its first descent step or projection past it, or before a network call that
    would end past it if it took as long as the last one; PDM's plan is then the last
    projection's result, DM's and GDM's none; ``timed_out``). local_outer: the outer-iteration
    budget of PDM's first projection from the model's sample before the repair's non-local
    starts (``steps.Projection``). fleet_levels: from ``FLEET_AGENTS`` agents on PDM projects
    the steps of at most this many levels, and the loop's projections before the final one
    are local, each within ``local_outer`` outer iterations (module docstring, "Fleet size").
    """

    checkpoint: str | None = None  # None: planners.diffusion.checkpoint.DEFAULT_CHECKPOINT
    projection: str = "newton"
    samples: int = 1
    levels: int = 20
    steps_per_level: int = 2
    step_size: float = 0.9
    projected_levels: int | None = 8
    sigma_max: float | None = None
    device: str = "auto"  # auto: CUDA when torch sees a GPU, else the CPU
    guidance_weight: float = 0.2
    guidance_steps: int = 2
    guidance_final_steps: int = 20  # GDM: descent steps after the final denoising
    guidance_buffer: float = 0.1  # GDM: share by which the penalty over-asks (guidance.Penalty.of)
    time_limit: float = 30.0
    threads: int | None = 1  # torch CPU threads while sampling (None: leave torch's setting)
    local_steps: bool = False  # PDM: the loop's projections use local starts only (steps.Projection)
    pdm_guidance: float = 0.0  # PDM: GDM's guidance weight on the levels before the projected ones (0: none)
    local_outer: int | None = 20  # PDM: outer iterations of the first projection's local try (None: the method's)
    fleet_levels: int | None = 1  # PDM from FLEET_AGENTS agents on: at most this many projected levels (None: no cap)

    def validated(self) -> "SamplerOptions":
        """Self, or an ``InputError`` naming the option."""
        if self.projection not in PROJECTION_METHODS:
            raise InputError(f"--projection: unknown method {self.projection!r}; "
                             f"expected one of {', '.join(PROJECTION_METHODS)}")
        for name in ("samples", "levels", "steps_per_level", "guidance_steps", "guidance_final_steps"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < (0 if name.startswith("guidance") else 1):
                raise InputError(f"--{name.replace('_', '-')}: expected a positive integer, got {v!r}")
        if self.projected_levels is not None and not (isinstance(self.projected_levels, int)
                                                      and 0 <= self.projected_levels):
            raise InputError(f"--projected-levels: expected an integer >= 0, got {self.projected_levels!r}")
        if not (0 < self.step_size < 1):
            raise InputError(f"--step-size: expected a number in (0, 1), got {self.step_size!r}")
        if self.sigma_max is not None and not self.sigma_max > 0:
            raise InputError(f"--sigma-max: expected a positive number, got {self.sigma_max!r}")
        if self.device not in DEVICES:
            raise InputError(f"--device: expected auto, cpu or cuda, got {self.device!r}")
        if self.device == "cuda" and not torch.cuda.is_available():
            raise InputError("--device cuda: no CUDA device is available to torch here; use --device cpu")
        if self.threads is not None and not (isinstance(self.threads, int) and self.threads >= 1):
            raise InputError(f"--threads: expected a positive integer, got {self.threads!r}")
        if not 0 <= self.pdm_guidance <= 0.25:
            raise InputError(f"pdm_guidance: expected a weight in [0, 0.25], got {self.pdm_guidance!r}")
        if self.fleet_levels is not None and not (isinstance(self.fleet_levels, int) and self.fleet_levels >= 0):
            raise InputError(f"fleet_levels: expected an integer >= 0, got {self.fleet_levels!r}")
        if self.local_outer is not None and not (isinstance(self.local_outer, int) and self.local_outer >= 1):
            raise InputError(f"local_outer: expected a positive integer, got {self.local_outer!r}")
        if not self.time_limit > 0:
            raise InputError(f"time_limit: expected a positive number of seconds, got {self.time_limit!r}")
        return replace(self, device=resolve_device(self.device)) if self.device == "auto" else self



@functools.lru_cache(maxsize=4)
def _model(path: str, device: str):
    from .checkpoint import load_checkpoint

    return load_checkpoint(path, device=device)


def load_model(checkpoint: str | None, device: str = "cpu"):
    """(Denoiser, meta, path) of ``checkpoint`` (None: the shipped one), cached per process."""
    from .checkpoint import DEFAULT_CHECKPOINT

    path = str(Path(checkpoint if checkpoint is not None else DEFAULT_CHECKPOINT))
    model, meta = _model(path, device)
    return model, meta, path


def plan_diffusion(method: str, scn: Scenario, seed: int = 0, options: SamplerOptions = SamplerOptions(),
                   model=None, deadline: float | None = None):
    """Plan ``scn`` with ``method`` (pdm, dm or gdm); returns ``planners.outcome.PlanOutcome``.

    ``model``: a Denoiser to use instead of loading ``options.checkpoint`` (tests, benchmarks).
    ``deadline``: the hard stop, a ``time.perf_counter()`` value (None: ``options.time_limit``
    seconds from now). The loop stops early enough to leave, before it, the referee's checks
    of the samples that follow it (``after_loop_checks``, ``planners.stop``).
    """
    if method not in METHODS:
        raise InputError(f"--method: {method!r} is not a diffusion method ({', '.join(METHODS)})")
    opt = options.validated()
    if deadline is None:
        deadline = time.perf_counter() + opt.time_limit
    threads = torch.get_num_threads()
    if opt.threads is not None:
        # torch's intra-op threads compete with the projection and other work for the cores;
        # one thread is the fast setting for these small networks (docs/diffusion-sampling.md).
        torch.set_num_threads(opt.threads)
    try:
        return _plan(method, scn, seed, opt, model, deadline)
    finally:
        torch.set_num_threads(threads)


def after_loop_checks(samples: int) -> int:
    """Referee checks that may run after the loop's stop: the repair's judging of its result
    once its stages stop (one), then one ``check_with_margins`` per sample."""
    return samples + 1


def _cut(info: dict, why: str) -> PlanOutcome:
    """No plan: the stop came ``why``."""
    return PlanOutcome(None, {**info, "timed_out": True, "reason": f"time limit reached {why}"})


def _plan(method: str, scn: Scenario, seed: int, opt: SamplerOptions, model, deadline: float):
    info = {"sampler": {k: v for k, v in asdict(opt).items() if k != "checkpoint"}}
    if time.perf_counter() >= deadline:
        return _cut(info, "before sampling began")
    if model is None:
        model, meta, path = load_model(opt.checkpoint, opt.device)
        info["checkpoint"] = path
    stop = before(deadline, scn, after_loop_checks(opt.samples))  # the loop's own stop
    if time.perf_counter() >= stop:
        return _cut(info, "before sampling began")
    model = model.to(opt.device)
    K, H = opt.samples, model.horizon
    cond, frame = conditioning_from_scenario(scn, batch=K, device=opt.device)
    if scn.horizon != H:
        info["resampled"] = {"model_horizon": H, "scenario_horizon": scn.horizon,
                             "note": "sampled at the model's horizon, resampled in time (piecewise linear)"}
    sigma_max = opt.sigma_max if opt.sigma_max is not None else model.sigma_max
    sched = Schedule(noise_levels(sigma_max, model.sigma_min, opt.levels), opt.steps_per_level, opt.step_size)
    gen = torch.Generator(device=opt.device).manual_seed(int(seed))
    line = cond.straight_line(H)
    x = line + sched.sigmas[0] * torch.randn(line.shape, generator=gen, device=opt.device, dtype=line.dtype)

    def penalty() -> Penalty:  # GDM's penalty, on plans at the model's horizon
        return Penalty.of(scn, frame, device=opt.device, buffer=opt.guidance_buffer, horizon=H)

    steps = [PinEndpoints(cond), Settle(cond)]  # Settle: dwells at the endpoints at rest (settle.py)
    guide = proj = None
    if method == "gdm":
        guide = Guidance(penalty(), opt.guidance_weight, opt.guidance_steps,
                         final_steps=opt.guidance_final_steps, deadline=stop)
        steps.append(guide)
    if method == "pdm":
        n_proj = sched.n_levels if opt.projected_levels is None else min(opt.projected_levels, sched.n_levels)
        fleet = scn.n_agents >= FLEET_AGENTS
        if fleet:
            asked, n_proj = n_proj, n_proj if opt.fleet_levels is None else min(n_proj, opt.fleet_levels)
            info["fleet"] = {"projected_levels": n_proj, "asked": asked, "local_steps": True,
                             "note": f"from {FLEET_AGENTS} agents on the loop projects at most fleet_levels "
                                     "levels, its warm steps locally within local_outer, the final one a repair "
                                     "unless an earlier one certified; a step that does not certify keeps the "
                                     "last certified plan"}
        proj = Projection(scn, frame, method=opt.projection, from_level=sched.n_levels - n_proj,
                          local=opt.local_steps or fleet, local_outer=opt.local_outer, deadline=stop,
                          step_outer=opt.local_outer if fleet else None, fleet=fleet)
        if opt.pdm_guidance > 0 and proj.from_level > 0:
            guide = Guidance(penalty(), opt.pdm_guidance, opt.guidance_steps, until_level=proj.from_level,
                             deadline=stop)
            steps.append(guide)
        steps.append(proj)

    net = {"calls": 0, "time_s": 0.0, "last_s": 0.0}

    def denoise(y, sigma):
        t0 = time.perf_counter()
        # the hard stop, checked before each network call as before each projection: a call
        # that would end past it, if it took as long as the last one, is not begun
        if t0 + net["last_s"] >= stop:
            raise TimeLimitReached
        out = model(y, torch.tensor(sigma, dtype=y.dtype, device=y.device), cond)
        net["last_s"] = time.perf_counter() - t0
        net["calls"] += 1
        net["time_s"] += net["last_s"]
        return out

    try:
        x, _ = annealed_langevin(denoise, x, sched, gen, steps)
    except TimeLimitReached:  # past the stop: PDM's plan is the last projection's result, DM's none
        info["timed_out"] = True
        if proj is not None:
            proj.timed_out = True
    info.update(network_calls=net["calls"], network_time_s=round(net["time_s"], 4))
    if proj is not None and proj.result is None:
        return PlanOutcome(None, {**info, "timed_out": True, "reason": f"time limit ({opt.time_limit:g} s) "
                                  "reached before the first projection", "first_start": None})
    if proj is None and info.get("timed_out"):
        return _cut(info, f"in the sampling loop, after {net['calls']} of {sched.n_levels * sched.steps_per_level + 1} "
                          "network calls (no finished sample)")

    if proj is not None:
        P = np.asarray(proj.result.in_metres(scn), float)
        certs = proj.result.certificate
        info.update(projection_calls=proj.calls, projection_time_s=round(proj.time_s, 4),
                    projection_starts=dict(proj.starts))
        if "fleet" in info and proj.kept_steps is not None:
            info["fleet"]["kept_steps"] = proj.kept_steps.tolist()  # calls that kept a certified plan
    else:
        P = resample_time(frame.to_metres(x.detach().cpu().double().numpy()), scn.horizon)
        P[:, :, 0], P[:, :, -1] = scn.starts, scn.goals
        certs = [None] * K
    if guide is not None:
        info["guidance_time_s"] = round(guide.time_s, 4)

    finite = np.isfinite(P).all(axis=(1, 2, 3))
    if not finite.any():  # a diverged sample is no plan (and the referee cannot judge NaN)
        return PlanOutcome(None, {**info, "reason": "every sample has non-finite positions"})
    reports = [check_with_margins(scn, P[k]) if finite[k] else None for k in range(K)]
    ok = [k for k in range(K) if finite[k] and reports[k].feasible and (certs[k] is None or certs[k].feasible)]
    info["feasible_samples"] = len(ok)
    if ok:
        best = min(ok, key=lambda k: reports[k].path_length)
    elif method == "pdm":
        nearest = int(min(np.flatnonzero(finite), key=lambda k: reports[k].max_violation))
        info.update(reason=f"no sample passed the referee with the tracker's margins (best max violation "
                           f"{reports[nearest].max_violation:.3g} m)", chosen_sample=nearest)
        _pdm_info(info, proj, certs, nearest)
        return PlanOutcome(None, info)
    else:
        best = int(np.flatnonzero(finite)[0])
    info.update(chosen_sample=best, violation_rate_with_margins=round(reports[best].violation_rate, 6))
    if proj is not None:
        _pdm_info(info, proj, certs, best)
    return PlanOutcome(P[best], info)


def _pdm_info(info: dict, proj: Projection, certs: list, k: int) -> None:
    """The chosen sample's projection record: its final certificate and its provenance."""
    cert = certs[k]
    info.update(certificate=cert.to_dict(), first_start=proj.first_start[k], final_start=cert.start,
                fallback_steps=int(proj.fallback_steps[k]), infeasible_steps=int(proj.infeasible_steps[k]),
                fallback=bool(proj.fallback_steps[k] > 0), timed_out=bool(proj.timed_out))
    if proj.first_start[k] not in (None, "sample"):
        info["note"] = (f"the plan's chain of projections began at a {proj.first_start[k]} start, a non-local "
                        "repair, not at the projection of the model's sample")
