"""Annealed Langevin dynamics (the paper's Algorithm 1) with pluggable per-step functions.

For noise levels sigma_1 > ... > sigma_L (unit coordinates) and M steps per level:

    alpha_i = step_size * sigma_i^2
    x <- x + alpha_i * score(x, sigma_i) + sqrt(2 alpha_i) z,   z ~ N(0, I)
    x <- f(x) for each per-step function f (``steps``: pinning, guidance, projection)

with score(x, sigma) = (D(x; sigma) - x) / sigma^2 from the denoiser D. This is the step size
of annealed Langevin dynamics (Song and Ermon 2019, alpha_i = eps sigma_i^2 / sigma_L^2, so
step_size = eps / sigma_L^2); a step contracts the noise around D by (1 - step_size) and
adds sqrt(2 step_size) sigma_i of fresh noise, so step_size < 1 keeps the chain at the
level's noise. After the last level the sample is denoised once, x <- D(x; sigma_L), and
the per-step functions run once more with level -1 (the final projection of PDM).

The loop knows nothing of the model or the constraints (the shape of diffusers' schedulers):
``denoise(x, sigma) -> D`` is any callable, and the random numbers come from one
``torch.Generator``, so a seed fixes the run on a given device.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np
import torch

StepFn = Callable[[torch.Tensor, int, float], torch.Tensor]


@dataclass(frozen=True)
class Schedule:
    """Noise levels sigmas (L,), decreasing, unit coordinates; M steps per level."""

    sigmas: tuple
    steps_per_level: int
    step_size: float

    def __post_init__(self):
        s = np.asarray(self.sigmas, float)
        if s.ndim != 1 or not len(s) or np.any(s <= 0) or np.any(np.diff(s) >= 0):
            raise ValueError(f"sigmas: expected positive, strictly decreasing levels, got {self.sigmas}")
        if self.steps_per_level < 1:
            raise ValueError(f"steps_per_level: expected >= 1, got {self.steps_per_level}")
        if not 0 < self.step_size < 2:
            raise ValueError(f"step_size: expected in (0, 2), got {self.step_size}")

    @property
    def n_levels(self) -> int:
        return len(self.sigmas)

    @property
    def n_steps(self) -> int:
        """Langevin steps (network calls but the final denoising)."""
        return self.n_levels * self.steps_per_level


def noise_levels(sigma_max: float, sigma_min: float, n_levels: int) -> tuple:
    """``n_levels`` levels geometric from sigma_max down to sigma_min (one level: sigma_min)."""
    if n_levels < 1:
        raise ValueError(f"n_levels: expected >= 1, got {n_levels}")
    if not 0 < sigma_min <= sigma_max:
        raise ValueError(f"noise levels: expected 0 < sigma_min <= sigma_max, got {sigma_min}, {sigma_max}")
    if n_levels == 1:
        return (float(sigma_min),)
    return tuple(float(s) for s in np.geomspace(sigma_max, sigma_min, n_levels))


@dataclass
class Trace:
    """What one run of the loop did: network calls and their time [s]."""

    network_calls: int = 0
    network_time_s: float = 0.0


def annealed_langevin(denoise: Callable[[torch.Tensor, float], torch.Tensor], x: torch.Tensor,
                      schedule: Schedule, generator: torch.Generator,
                      step_fns: Sequence[StepFn] = ()) -> tuple[torch.Tensor, Trace]:
    """Run the loop from x (B, N, H, 2) (unit coordinates); returns (x, Trace).

    ``denoise(x, sigma)`` returns D(x; sigma) of x's shape; it is called under no_grad.
    """
    trace = Trace()

    def D(y, sigma):
        t0 = time.perf_counter()
        with torch.no_grad():
            d = denoise(y, sigma)
        trace.network_calls += 1
        trace.network_time_s += time.perf_counter() - t0
        return d

    for level, sigma in enumerate(schedule.sigmas):
        alpha = schedule.step_size * sigma**2
        for _ in range(schedule.steps_per_level):
            z = torch.randn(x.shape, generator=generator, device=x.device, dtype=x.dtype)
            x = x + alpha * (D(x, sigma) - x) / sigma**2 + math.sqrt(2 * alpha) * z
            for f in step_fns:
                x = f(x, level, sigma)
    x = D(x, schedule.sigmas[-1])
    for f in step_fns:
        x = f(x, -1, schedule.sigmas[-1])
    return x, trace
