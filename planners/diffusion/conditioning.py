"""What the score network is conditioned on, as a batch of torch tensors in unit coordinates.

``Conditioning`` (B batch, N agents, M obstacles; unit coordinates of ``frame.Frame``):

- ``starts``, ``goals``  (B, N, 2)
- ``radii``, ``steps``   (B, N)     disc radius and step limit vmax*dt, both / scale
- ``agent_mask``         (B, N)     bool, True for a real agent (False: padding)
- ``obstacles``          (B, M, TOKEN_DIM) one token per obstacle (layout below); M may be 0
- ``obstacle_mask``      (B, M)     bool, True for a real obstacle

Padded entries hold finite values (zeros) so that no NaN reaches the network.

Obstacle token layout (``TOKEN_FIELDS``; unit coordinates, a field unused by a kind is 0):

- 0-2 ``cx, cy, rho``: centre and radius of the disc that bounds the obstacle (a cylinder's
  own; a moving one's where it starts); the nearest-obstacle input channels measure a
  cylinder's disc, a box's rectangle and a mover where it is (``token_geometry``);
- 3-7 ``box, hw, hh, cos2a, sin2a``: a box (flag 1) of half-width hw and half-height hh about
  the centre, rotated by a (doubled, as a rectangle is the same at a + pi);
- 8 ``moving``: flag of a moving cylinder, and 9-52 its displacement from (cx, cy) at
  ``MOVING_SAMPLES`` equally spaced times over the plan's horizon (dx0, dy0, dx1, dy1, ...;
  the first time is the plan's start and the last its end, so dx0 = dy0 = 0 and (cx, cy) is
  where it starts).

Token order is the static cylinders, then the boxes, then the moving cylinders
(``obstacle_tokens``); a box's rho is its half-diagonal.

Cylinders fill 0-2 only, so a network whose token weights for fields 3-52 are zero computes
what a network that saw (cx, cy, rho) alone did (``score_net.widen_token_weights``). A
checkpoint trained on boxes or movers fixes this layout: from then on fields may only be
appended (a checkpoint reads its first ``token_dim`` fields).
"""
from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np
import torch

from pdmsim.scenario import Scenario

from .frame import Frame, frame_of

MOVING_SAMPLES = 22  # every third waypoint of a 64-waypoint plan
TOKEN_FIELDS = ("cx", "cy", "rho", "box", "hw", "hh", "cos2a", "sin2a", "moving") + tuple(
    f"d{axis}{k}" for k in range(MOVING_SAMPLES) for axis in "xy")
TOKEN_DIM = len(TOKEN_FIELDS)


@dataclass
class Conditioning:
    starts: torch.Tensor
    goals: torch.Tensor
    radii: torch.Tensor
    steps: torch.Tensor
    agent_mask: torch.Tensor
    obstacles: torch.Tensor
    obstacle_mask: torch.Tensor

    def to(self, device) -> "Conditioning":
        return Conditioning(**{f.name: getattr(self, f.name).to(device) for f in fields(self)})

    def repeat(self, b: int) -> "Conditioning":
        """Tile a batch of one to a batch of ``b`` (e.g. several samples of one scenario)."""
        return Conditioning(**{f.name: getattr(self, f.name).expand(b, *getattr(self, f.name).shape[1:]).contiguous()
                               for f in fields(self)})

    @property
    def batch(self) -> int:
        return self.starts.shape[0]

    def straight_line(self, horizon: int) -> torch.Tensor:
        """(B, N, H, 2) constant-speed straight lines from start to goal."""
        s = torch.linspace(0.0, 1.0, horizon, dtype=self.starts.dtype, device=self.starts.device)
        s = s[None, None, :, None]
        return self.starts[:, :, None, :] * (1 - s) + self.goals[:, :, None, :] * s


def obstacle_tokens(frame: Frame, obstacle_centers, obstacle_radii, boxes=(), mover_radii=(),
                    mover_paths=(), duration: float = 0.0) -> np.ndarray:
    """(M_all, TOKEN_DIM) tokens in unit coordinates: the static cylinders (M, 2), (M,), then
    the boxes (B, 5) ``[cx, cy, w, h, angle]``, then the moving cylinders (radii (V,), paths V
    arrays (K, 3) ``[t, x, y]``), all in metres and seconds. A mover's displacements are
    sampled at ``MOVING_SAMPLES`` times ``k * duration / (MOVING_SAMPLES - 1)`` [s] (duration:
    the plan's (H - 1) * dt)."""
    from pdmsim.geometry import mover_positions

    m = len(obstacle_radii)
    boxes = np.asarray(boxes, float).reshape(-1, 5)
    mover_radii = np.asarray(mover_radii, float).reshape(-1)
    nb, nv = len(boxes), len(mover_radii)
    tok = np.zeros((m + nb + nv, TOKEN_DIM))
    if m:
        tok[:m, :2] = frame.to_unit(np.asarray(obstacle_centers, float).reshape(m, 2))
        tok[:m, 2] = frame.length_to_unit(np.asarray(obstacle_radii, float))
    if nb:
        b = tok[m:m + nb]
        b[:, :2] = frame.to_unit(boxes[:, :2])
        b[:, 2] = frame.length_to_unit(0.5 * np.hypot(boxes[:, 2], boxes[:, 3]))
        b[:, 3] = 1.0
        b[:, 4:6] = frame.length_to_unit(0.5 * boxes[:, 2:4])
        b[:, 6], b[:, 7] = np.cos(2 * boxes[:, 4]), np.sin(2 * boxes[:, 4])
    if nv:
        v = tok[m + nb:]
        t = np.linspace(0.0, float(duration), MOVING_SAMPLES)
        pos = frame.to_unit(mover_positions(mover_paths, t))  # (S, V, 2)
        v[:, :2] = pos[0]
        v[:, 2] = frame.length_to_unit(mover_radii)
        v[:, 8] = 1.0
        v[:, 9:] = (pos - pos[:1]).transpose(1, 0, 2).reshape(nv, 2 * MOVING_SAMPLES)
    return tok


def conditioning_from_arrays(frame: Frame, starts, goals, radii, vmax, dt, obstacle_centers,
                             obstacle_radii, boxes=(), mover_radii=(), mover_paths=(),
                             duration: float = 0.0) -> Conditioning:
    """A batch-1 ``Conditioning`` from one instance's arrays in metres (N,2),(N,2),(N,),(N,),
    dt [s], (M,2), (M,), and the boxes and moving cylinders of ``obstacle_tokens``."""
    f32 = lambda a: torch.as_tensor(np.asarray(a, np.float64), dtype=torch.float32)[None]  # noqa: E731
    n = len(starts)
    obs = obstacle_tokens(frame, obstacle_centers, obstacle_radii, boxes, mover_radii, mover_paths, duration)
    return Conditioning(
        starts=f32(frame.to_unit(np.asarray(starts, float))),
        goals=f32(frame.to_unit(np.asarray(goals, float))),
        radii=f32(frame.length_to_unit(np.asarray(radii, float))),
        steps=f32(frame.length_to_unit(np.asarray(vmax, float) * dt)),
        agent_mask=torch.ones(1, n, dtype=torch.bool),
        obstacles=f32(obs),
        obstacle_mask=torch.ones(1, len(obs), dtype=torch.bool))


def conditioning_from_scenario(scn: Scenario, batch: int = 1, device="cpu") -> tuple[Conditioning, Frame]:
    """The scenario's conditioning tiled to ``batch``, and its frame (to map samples back)."""
    frame = frame_of(scn)
    cond = conditioning_from_arrays(frame, scn.starts, scn.goals, scn.radii, scn.vmax, scn.dt,
                                    scn.obstacle_centers, scn.obstacle_radii, scn.boxes,
                                    scn.mover_radii, scn.mover_paths, (scn.horizon - 1) * scn.dt)
    return cond.repeat(batch).to(device), frame


def collate(conds: list[Conditioning]) -> Conditioning:
    """Stack batch-1 conditionings of different N and M into one batch, padded and masked."""
    n = max(c.starts.shape[1] for c in conds)
    m = max(c.obstacles.shape[1] for c in conds)

    def pad(t: torch.Tensor, size: int) -> torch.Tensor:
        shape = list(t.shape)
        extra = size - shape[1]
        if extra == 0:
            return t
        shape[1] = extra
        return torch.cat([t, torch.zeros(shape, dtype=t.dtype)], dim=1)

    out = {}
    for f in fields(Conditioning):
        size = m if f.name.startswith("obstacle") else n
        out[f.name] = torch.cat([pad(getattr(c, f.name), size) for c in conds], dim=0)
    return Conditioning(**out)


def resample_time(x, h_new: int):
    """Resample trajectories x (..., H, 2) to (..., h_new, 2), piecewise linear in time.

    Both endpoints are kept exactly. Used when a scenario's horizon differs from the model's
    training horizon: sample at the model's horizon, resample to the scenario's (or back).
    Accepts numpy arrays and torch tensors.
    """
    h = x.shape[-2]
    if h_new == h:
        return x
    t = np.linspace(0.0, h - 1, h_new)
    i0 = np.minimum(np.floor(t).astype(np.int64), h - 2)
    w = t - i0
    if isinstance(x, np.ndarray):
        w = w[:, None]
        return x[..., i0, :] * (1 - w) + x[..., i0 + 1, :] * w
    i0t = torch.as_tensor(i0, device=x.device)
    wt = torch.as_tensor(w, dtype=x.dtype, device=x.device)[:, None]
    return x[..., i0t, :] * (1 - wt) + x[..., i0t + 1, :] * wt
