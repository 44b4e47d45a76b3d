"""Where each obstacle token's surface is, seen from the agents' waypoints (the network's
nearest-obstacle input features).

``obstacle_offsets(x, obstacles)`` takes waypoints x (B, N, H, 2) and tokens (B, M, TOKEN_DIM)
(``conditioning.TOKEN_FIELDS``; unit coordinates) and returns, per waypoint and obstacle,

- ``direction`` (B, N, H, M, 2): unit vector from the obstacle towards the waypoint;
- ``gap``       (B, N, H, M):    distance from the waypoint to the obstacle's surface
  (negative inside), the agent's radius not yet subtracted.

A cylinder (box and moving flags 0) is the disc (cx, cy, rho): direction = (x - c) / |x - c|,
gap = |x - c| - rho, the features of a network that saw discs only. A box is its rotated
rectangle (signed distance; outside, the direction is from the nearest boundary point; inside,
from the centre). A moving cylinder's centre at waypoint h is (cx, cy) plus its displacement
interpolated linearly at the time fraction h / (H - 1) between the token's samples.
"""
from __future__ import annotations

import torch
import torch.nn.functional as Fn

from .conditioning import MOVING_SAMPLES, TOKEN_DIM

_BOX, _HW, _HH, _C2, _S2, _MOVING, _D0 = 3, 4, 5, 6, 7, 8, 9


def mover_centres(obstacles: torch.Tensor, h: int) -> torch.Tensor:
    """(B, M, H, 2) every token's centre at the H waypoint times (a static one's is constant)."""
    b, m, _ = obstacles.shape
    s = MOVING_SAMPLES
    d = obstacles[..., _D0:_D0 + 2 * s].reshape(b, m, s, 2)
    u = torch.linspace(0.0, s - 1, h, dtype=obstacles.dtype, device=obstacles.device)
    i0 = torch.clamp(torch.floor(u).long(), max=s - 2)
    w = (u - i0.to(u.dtype))[None, None, :, None]
    disp = d[:, :, i0] * (1 - w) + d[:, :, i0 + 1] * w
    return obstacles[..., None, :2] + disp


def obstacle_offsets(x: torch.Tensor, obstacles: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(direction (B, N, H, M, 2), gap (B, N, H, M)) of the module docstring; tokens with
    fewer than TOKEN_DIM fields (discs (cx, cy, rho) only) are read as cylinders."""
    if obstacles.shape[-1] < TOKEN_DIM:
        obstacles = Fn.pad(obstacles, (0, TOKEN_DIM - obstacles.shape[-1]))
    h = x.shape[2]
    centre = mover_centres(obstacles, h).permute(0, 2, 1, 3)  # (B, H, M, 2)
    rel = x[:, :, :, None, :] - centre[:, None]  # (B, N, H, M, 2)
    dist = rel.norm(dim=-1).clamp_min(1e-6)
    direction = rel / dist[..., None]
    tok = obstacles[:, None, None]  # (B, 1, 1, M, F)
    gap = dist - tok[..., 2]
    is_box = tok[..., _BOX] > 0.5
    if bool(is_box.any()):
        a = 0.5 * torch.atan2(tok[..., _S2], tok[..., _C2])
        ca, sa = torch.cos(a), torch.sin(a)
        lx = ca * rel[..., 0] + sa * rel[..., 1]
        ly = -sa * rel[..., 0] + ca * rel[..., 1]
        hw, hh = tok[..., _HW], tok[..., _HH]
        qx, qy = lx.abs() - hw, ly.abs() - hh
        out = torch.stack([qx.clamp_min(0), qy.clamp_min(0)], -1).norm(dim=-1)
        sdf = out + torch.maximum(qx, qy).clamp_max(0)
        dlx = lx - torch.maximum(torch.minimum(lx, hw), -hw)
        dly = ly - torch.maximum(torch.minimum(ly, hh), -hh)
        dn = torch.sqrt(dlx**2 + dly**2).clamp_min(1e-6)
        gx, gy = (ca * dlx - sa * dly) / dn, (sa * dlx + ca * dly) / dn
        box_dir = torch.where((out > 0)[..., None], torch.stack([gx, gy], -1), direction)
        gap = torch.where(is_box, sdf, gap)
        direction = torch.where(is_box[..., None], box_dir, direction)
    return direction, gap
