"""Differentiable constraint penalties for guided sampling (GDM), in unit coordinates.

The penalty of a batch of plans x (B, N, H, 2) (unit coordinates, ``frame.Frame``) is a sum
of squared hinges, each the amount by which one constraint of ``pdmsim.constraints`` fails,
with every agent radius grown by its margin at each waypoint (``pdmsim.margins``: the
tracker's by default, as the projection keeps):

- agent pairs:     max(0, r_i + M_i,h + r_j + M_j,h - |x_i,h - x_j,h|)^2
- agent-obstacle:  max(0, r_i + M_i,h + rho_k - |x_i,h - o_k|)^2
- between waypoints (the referee's continuous-time check): the same hinges on the smallest
  distance over each step h -> h+1, where agents move linearly (pairs: the closest approach
  of their relative motion; obstacles: the distance from the centre to the step's segment),
  with the smaller of the two waypoints' margins
- speed:           max(0, |x_i,h - x_i,h-1| - vmax_i dt)^2
- acceleration:    max(0, |x_i,h+1 - 2 x_i,h + x_i,h-1| - amax_i dt^2)^2 (agents with amax;
  at rest before the start and after the goal, as ``pdmsim.constraints`` counts it)
- workspace:       max(0, the disc's overhang past a wall)^2

Guidance (Motion Planning Diffusion's cost guidance) descends this penalty's gradient during
sampling; nothing here projects or certifies.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from pdmsim.margins import resolve_margins
from pdmsim.scenario import Scenario

from .frame import Frame, frame_of

# A second difference (coefficients 1, -2, 1) has 4 times the curvature of a first difference
# (1, -1) along a trajectory (largest eigenvalues 16 and 4). Weighted by 1/16, the acceleration
# term adds a quarter of the speed term's stiffness where both are violated, so the descent
# step that was stable without it stays stable (1/4 diverged on agent-dense maps at GDM's
# default weight, where speed, acceleration and separations are violated at once).
WEIGHTS = {"acceleration": 0.0625}
TERMS = ("agent_agent", "agent_obstacle", "agent_agent_between", "agent_obstacle_between", "speed",
         "acceleration", "workspace")


@dataclass(frozen=True)
class Penalty:
    """One scenario's constraint data as tensors, unit coordinates (lengths / frame.scale)."""

    clear: torch.Tensor  # (N, H) radius + margin at each waypoint of the plans penalised
    step: torch.Tensor  # (N,) vmax * dt
    accel: torch.Tensor  # (N,) amax * dt^2 (a large number for agents without amax)
    centers: torch.Tensor  # (M, 2)
    orad: torch.Tensor  # (M,)
    lo: torch.Tensor  # (2,) workspace corner
    hi: torch.Tensor  # (2,)

    @classmethod
    def of(cls, scn: Scenario, frame: Frame | None = None, margin=None, device="cpu",
           dtype=torch.float32, buffer: float = 0.0, horizon: int | None = None) -> "Penalty":
        """``margin``: as for ``pdmsim.margins.resolve_margins`` (None: the tracker's bound).
        ``buffer``: a share by which the penalty asks for more than the constraints (radii
        grown by it, step limits shrunk by it): a squared hinge's pull vanishes at its
        boundary, so descent on the exact penalty stops just short of feasibility.
        ``horizon``: the waypoints of the plans penalised (None: the scenario's); the margins
        are resampled to it in time (``conditioning.resample_time``)."""
        from .conditioning import resample_time

        f = frame or frame_of(scn)
        t = lambda a: torch.as_tensor(np.asarray(a, float), dtype=dtype, device=device)  # noqa: E731
        ws = np.asarray(scn.workspace, float)
        clear = scn.radii[:, None] + resolve_margins(scn, margin)  # (N, H_scenario) [m]
        clear = resample_time(clear[..., None], horizon or scn.horizon)[..., 0]
        accel = np.where(scn.has_amax, scn.accel_limits, 1e6 * scn.step_limits)
        return cls(clear=t(f.length_to_unit(clear * (1 + buffer))),
                   step=t(f.length_to_unit(scn.step_limits * (1 - buffer))),
                   accel=t(f.length_to_unit(accel * (1 - buffer))),
                   centers=t(f.to_unit(scn.obstacle_centers).reshape(-1, 2)),
                   orad=t(f.length_to_unit(scn.obstacle_radii)),
                   lo=t(f.to_unit(ws[0])), hi=t(f.to_unit(ws[1])))

    def terms(self, x: torch.Tensor) -> dict[str, torch.Tensor]:
        """Each term's penalty (B,) for plans x (B, N, H, 2), unit coordinates."""
        B, N = x.shape[:2]
        out = {}
        seg = torch.minimum(self.clear[:, :-1], self.clear[:, 1:])  # (N, H-1) within a step
        if N > 1:
            i, j = torch.triu_indices(N, N, 1, device=x.device)
            d = (x[:, i] - x[:, j]).square().sum(-1).clamp_min(1e-12).sqrt()  # (B, P, H)
            gap = (self.clear[i] + self.clear[j])[None] - d
            out["agent_agent"] = gap.clamp_min(0).square().sum((1, 2))
            rel = x[:, i] - x[:, j]  # (B, P, H, 2): relative motion, linear within a step
            d = _closest_approach(rel[:, :, :-1], rel[:, :, 1:])  # (B, P, H-1)
            gap = (seg[i] + seg[j])[None] - d
            out["agent_agent_between"] = gap.clamp_min(0).square().sum((1, 2))
        else:
            out["agent_agent"] = out["agent_agent_between"] = x.new_zeros(B)
        if len(self.orad):
            d = (x[:, :, :, None] - self.centers).square().sum(-1).clamp_min(1e-12).sqrt()  # (B, N, H, M)
            gap = (self.clear[:, :, None] + self.orad)[None] - d
            out["agent_obstacle"] = gap.clamp_min(0).square().sum((1, 2, 3))
            rel = x[:, :, :, None] - self.centers  # (B, N, H, M, 2)
            d = _closest_approach(rel[:, :, :-1], rel[:, :, 1:])  # (B, N, H-1, M)
            gap = (seg[:, :, None] + self.orad)[None] - d
            out["agent_obstacle_between"] = gap.clamp_min(0).square().sum((1, 2, 3))
        else:
            out["agent_obstacle"] = out["agent_obstacle_between"] = x.new_zeros(B)
        v = (x[:, :, 1:] - x[:, :, :-1]).square().sum(-1).clamp_min(1e-12).sqrt()  # (B, N, H-1)
        out["speed"] = (v - self.step[None, :, None]).clamp_min(0).square().sum((1, 2))
        xp = torch.cat([x[:, :, :1], x, x[:, :, -1:]], dim=2)  # at rest before and after, as check
        a = (xp[:, :, 2:] - 2 * xp[:, :, 1:-1] + xp[:, :, :-2]).square().sum(-1).clamp_min(1e-12).sqrt()
        out["acceleration"] = (a - self.accel[None, :, None]).clamp_min(0).square().sum((1, 2))
        r = self.clear[None, :, :, None]
        over = torch.maximum(self.lo + r - x, x - (self.hi - r))
        out["workspace"] = over.clamp_min(0).square().sum((1, 2, 3))
        return out

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        """The total penalty (B,) of plans x (B, N, H, 2), unit coordinates: the terms summed
        with ``WEIGHTS``."""
        return sum(WEIGHTS.get(k, 1.0) * v for k, v in self.terms(x).items())

    def gradient(self, x: torch.Tensor) -> torch.Tensor:
        """d penalty / d x, the shape of x; x itself is not changed."""
        with torch.enable_grad():
            y = x.detach().requires_grad_(True)
            (g,) = torch.autograd.grad(self(y).sum(), y)
        return g


def _closest_approach(p: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
    """Smallest |p + t (q - p)| over t in [0, 1]: p, q (..., 2) -> (...,), differentiable
    (the distance of a linear relative motion, or of a segment from the origin)."""
    d = q - p
    t = (-(p * d).sum(-1) / d.square().sum(-1).clamp_min(1e-12)).clamp(0.0, 1.0)
    return (p + t[..., None] * d).square().sum(-1).clamp_min(1e-12).sqrt()
