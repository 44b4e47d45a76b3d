"""Plans that come to rest: the sampler's residual noise removed where an agent dwells at an
endpoint.

The final denoising D(x; sigma_min) leaves the noise it cannot resolve, about sigma_min, in
every waypoint. Where an agent moves, that is a negligible wobble; where it dwells at its
start or goal, it is all there is of the motion: the agent hovers millimetres from the
endpoint and dithers back and forth until the pinned last waypoint steps it in. ``Settle``
is a per-step function of the sampling loop (``langevin``; level -1 only, after the final
denoising and before any final projection) that puts each agent's dwell exactly on its
endpoint: the longest run of leading waypoints within ``eps`` of the start and of trailing
waypoints within ``eps`` of the goal, with

    eps_i = min(radius_i, REST_STEP_SHARE * vmax_i dt)

(unit coordinates, like everything in the loop). An agent moving at more than
``REST_STEP_SHARE`` of its top speed crosses the eps-ball in one step, so only dwelling and
creeping waypoints move, each by at most eps; a projection after it restores feasibility
where the shift touched a constraint.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch

from .conditioning import Conditioning

REST_STEP_SHARE = 0.2


def settle(x: torch.Tensor, cond: Conditioning, eps: torch.Tensor | None = None) -> torch.Tensor:
    """x (B, N, H, 2) with each agent's dwell at its start and goal put on the endpoint.

    ``eps`` (B, N): the dwell radius (default: ``min(radius, REST_STEP_SHARE * step)``)."""
    if eps is None:
        eps = torch.minimum(cond.radii, REST_STEP_SHARE * cond.steps)
    e = eps[:, :, None]
    near_start = (x - cond.starts[:, :, None]).norm(dim=-1) <= e  # (B, N, H)
    near_goal = (x - cond.goals[:, :, None]).norm(dim=-1) <= e
    # a leading run: every waypoint up to h is near the start (cumulative product over time)
    lead = torch.cumprod(near_start.to(x.dtype), dim=2).bool()
    tail = torch.flip(torch.cumprod(torch.flip(near_goal, (2,)).to(x.dtype), dim=2), (2,)).bool()
    out = torch.where(lead[..., None], cond.starts[:, :, None].expand_as(x), x)
    out = torch.where(tail[..., None] & ~lead[..., None], cond.goals[:, :, None].expand_as(x), out)
    return out


@dataclass
class Settle:
    """The loop's step function: ``settle`` after the final denoising (level -1) only."""

    cond: Conditioning

    def __call__(self, x: torch.Tensor, level: int, sigma: float) -> torch.Tensor:
        return settle(x, self.cond) if level < 0 else x

