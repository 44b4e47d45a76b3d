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
- boxes, moving cylinders ("agent_box", "agent_mover"): the projection's own rows
  (``planners.projection.obstacles.ObstacleSet.rows``, one implementation of those
  distances), relinearised at the current plans: each row ``a . x >= lo`` of a segment near
  a box or a mover adds max(0, lo - a . x)^2. Its gradient holds each row fixed (-2 max(0,
  lo - a . x) a, the pull the projection's linearisation exerts; not the derivative of the
  normals' turning). The rows of a segment imply the referee's continuous-time constraint on
  it (each waypoint, and the closest approach between), so a plan with no box or mover
  penalty passes the referee on those rows.

From ``score_net.FLEET_AGENTS`` agents on, the pair terms sum over the pairs that come near
enough to violate anything (``Penalty._near``, from a KD-tree) instead of all of them: the
same terms and gradients up to the order of summation.

Guidance (Motion Planning Diffusion's cost guidance) descends this penalty's gradient during
sampling; nothing here projects or certifies.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from pdmsim.margins import resolve_margins
from pdmsim.scenario import Scenario

from .agent_neighbours import near_pairs, near_obstacles
from .frame import Frame, frame_of
from .score_net import FLEET_AGENTS

# A second difference (coefficients 1, -2, 1) has 4 times the curvature of a first difference
# (1, -1) along a trajectory (largest eigenvalues 16 and 4). Weighted by 1/16, the acceleration
# term adds a quarter of the speed term's stiffness where both are violated, so the descent
# step that was stable without it stays stable (1/4 diverged on agent-dense maps at GDM's
# default weight, where speed, acceleration and separations are violated at once).
WEIGHTS = {"acceleration": 0.0625}
TERMS = ("agent_agent", "agent_obstacle", "agent_agent_between", "agent_obstacle_between", "speed",
         "acceleration", "workspace", "agent_box", "agent_mover")
NEAR = 0.1  # unit: segments this close to a box or mover get rows (beyond, their hinges are 0)
NEAR_SHARE = 1 / 16  # fleet size: the near-pair search only while a pair's reach is this share of the extent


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
    worlds: "WorldRows | None" = None  # boxes and moving cylinders (None: the scenario has none)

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
        worlds = WorldRows.of(scn, f, f.length_to_unit(clear * (1 + buffer)), horizon or scn.horizon) \
            if scn.n_boxes or scn.n_movers else None
        return cls(worlds=worlds,clear=t(f.length_to_unit(clear * (1 + buffer))),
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
        near = self._near(x) if N >= FLEET_AGENTS else None  # None: all pairs
        if N > 1:
            i, j = torch.triu_indices(N, N, 1, device=x.device) if near is None else near[0]
            d = (x[:, i] - x[:, j]).square().sum(-1).clamp_min(1e-12).sqrt()  # (B, P, H)
            gap = (self.clear[i] + self.clear[j])[None] - d
            out["agent_agent"] = gap.clamp_min(0).square().sum((1, 2))
            rel = x[:, i] - x[:, j]  # (B, P, H, 2): relative motion, linear within a step
            d = _closest_approach(rel[:, :, :-1], rel[:, :, 1:])  # (B, P, H-1)
            gap = (seg[i] + seg[j])[None] - d
            out["agent_agent_between"] = gap.clamp_min(0).square().sum((1, 2))
        else:
            out["agent_agent"] = out["agent_agent_between"] = x.new_zeros(B)
        if len(self.orad) and near is not None:  # the near (agent, obstacle) pairs only: (B, P, H)
            a, k = near[1]
            rel = x[:, a] - self.centers[k][None, :, None]  # (B, P, H, 2)
            gap = (self.clear[a] + self.orad[k, None])[None] - rel.square().sum(-1).clamp_min(1e-12).sqrt()
            out["agent_obstacle"] = gap.clamp_min(0).square().sum((1, 2))
            gap = (seg[a] + self.orad[k, None])[None] - _closest_approach(rel[:, :, :-1], rel[:, :, 1:])
            out["agent_obstacle_between"] = gap.clamp_min(0).square().sum((1, 2))
        elif len(self.orad):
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
        for name, kind in (("agent_box", "box"), ("agent_mover", "mover")):
            out[name] = _RowPenalty.apply(x, self.worlds, kind) if self.worlds is not None else x.new_zeros(B)
        return out

    def _near(self, x: torch.Tensor) -> tuple:
        """((i, j), (agent, obstacle)) index tensors of the pairs of plans x (B, N, H, 2) whose
        hinges can be nonzero (None where the disc of that reach covers more than NEAR_SHARE
        of the plans' extent: then nearly every pair is near and all pairs are cheaper); every
        other pair's hinges are 0 at every waypoint and between.
        Within a step the relative motion of two agents moves at most s = 2 s_max (s_max the
        longest step of x), and the distance along a segment is at least the smaller endpoint
        distance less s / 2, so a pair farther than 2 c_max + s_max apart at every waypoint (an
        agent and an obstacle: c_max + rho_max + s_max / 2) violates nothing anywhere."""
        xs = x.detach().cpu().double().numpy()
        s_max = float(np.sqrt(np.square(np.diff(xs, axis=2)).sum(-1)).max(initial=0.0))
        c_max = float(self.clear.max())
        slack = 1.0 + 1e-6  # float32 distances against the tree's float64 ones
        within = (2 * c_max + s_max) * slack
        area = float(np.prod(np.ptp(xs.reshape(-1, 2), axis=0) + within))
        if np.pi * within**2 > NEAR_SHARE * area:  # most pairs are near (a noisy sample): all pairs
            return None
        ij = near_pairs(xs, within)
        rho = float(self.orad.max()) if len(self.orad) else 0.0
        ak = near_obstacles(xs, self.centers.detach().cpu().double().numpy(), (c_max + rho + s_max / 2) * slack)
        t = lambda a: torch.as_tensor(a, dtype=torch.long, device=x.device)  # noqa: E731
        return (t(ij[:, 0]), t(ij[:, 1])), (t(ak[:, 0]), t(ak[:, 1]))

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


class WorldRows:
    """The projection's box and mover rows of one scenario at the plans' horizon H, unit
    coordinates: ``penalty(Y, kind)`` -> (value, d value / d Y (N, H, 2)) for one plan Y
    (N, H, 2), kind "box" or "mover"."""

    def __init__(self, obstacles, clear: np.ndarray):
        self.obs = obstacles  # planners.projection.obstacles.ObstacleSet
        self.clear = np.asarray(clear, float)  # (N, H) required distance at each waypoint

    @classmethod
    def of(cls, scn: Scenario, frame: Frame, clear: np.ndarray, horizon: int) -> "WorldRows":
        """``clear`` (N, horizon) [unit]; a scenario of another horizon is retimed to it (the
        same duration, so the movers' times stay)."""
        from dataclasses import replace

        from planners.projection.obstacles import ObstacleSet

        if horizon != scn.horizon:
            scn = replace(scn, horizon=horizon, dt=scn.dt * (scn.horizon - 1) / (horizon - 1))
        return cls(ObstacleSet(scn, frame), clear)

    def penalty(self, Y: np.ndarray, kind: str) -> tuple[float, np.ndarray]:
        from planners.projection.problem import normals

        o = self.obs
        grad = np.zeros_like(Y)
        h, i, k = o.near(Y, self.clear, NEAR)
        sel = (k >= o.M) & (k < o.M + o.B) if kind == "box" else k >= o.M + o.B
        if not np.any(sel):
            return 0.0, grad
        _, h, i, _, a0, a1, lo = o.rows(Y, self.clear, h[sel], i[sel], k[sel], 0.0, normals)
        v = np.maximum(lo - np.einsum("kc,kc->k", a0, Y[i, h]) - np.einsum("kc,kc->k", a1, Y[i, h + 1]), 0.0)
        np.add.at(grad, (i, h), -2.0 * v[:, None] * a0)
        np.add.at(grad, (i, h + 1), -2.0 * v[:, None] * a1)
        return float(np.sum(v**2)), grad


class _RowPenalty(torch.autograd.Function):
    """(B,) the squared row hinges of ``WorldRows.penalty`` for plans x (B, N, H, 2)."""

    @staticmethod
    def forward(ctx, x, worlds: WorldRows, kind: str):
        Y = x.detach().cpu().double().numpy()
        vals, grads = zip(*(worlds.penalty(Y[b], kind) for b in range(len(Y))))
        ctx.save_for_backward(torch.as_tensor(np.stack(grads), dtype=x.dtype, device=x.device))
        return torch.as_tensor(vals, dtype=x.dtype, device=x.device)

    @staticmethod
    def backward(ctx, g):
        (grad,) = ctx.saved_tensors
        return g[:, None, None, None] * grad, None, None


def _closest_approach(p: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
    """Smallest |p + t (q - p)| over t in [0, 1]: p, q (..., 2) -> (...,), differentiable
    (the distance of a linear relative motion, or of a segment from the origin)."""
    d = q - p
    t = (-(p * d).sum(-1) / d.square().sum(-1).clamp_min(1e-12)).clamp(0.0, 1.0)
    return (p + t[..., None] * d).square().sum(-1).clamp_min(1e-12).sqrt()
