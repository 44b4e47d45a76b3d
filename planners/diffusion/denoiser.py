"""The denoiser D(x; sigma): EDM preconditioning (Karras et al. 2022) around ``ScoreNet``.

Noise model (variance exploding, unit coordinates): x = x0 + sigma * n, n ~ N(0, I). The score
of the noised data is (D(x; sigma) - x) / sigma^2, what annealed Langevin dynamics follows.

The network models the deviation from each agent's straight start-goal line, y = x - line,
whose spread ``sigma_data`` is measured on the training data:

    D(x; sigma) = line + c_skip * y + c_out * F(c_in * y, c_noise, x, cond)
    c_skip = sd^2 / (sigma^2 + sd^2), c_out = sigma sd / sqrt(sigma^2 + sd^2),
    c_in = 1 / sqrt(sigma^2 + sd^2),  c_noise = ln(sigma) / 4.

D returns absolute unit positions with the endpoints pinned to start and goal (the data always
have them there), and the straight line for padded agents.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
from torch import nn

from pdmsim.errors import InputError

from .conditioning import Conditioning
from .score_net import NetConfig, ScoreNet


@dataclass(frozen=True)
class ModelConfig:
    """Everything needed to rebuild a ``Denoiser``; stored in checkpoints."""

    horizon: int = 64
    sigma_data: float = 0.1  # unit coordinates
    sigma_min: float = 0.002
    sigma_max: float = 2.0
    net: NetConfig = NetConfig()

    def to_dict(self) -> dict:
        d = asdict(self)
        d["net"] = self.net.to_dict()
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "ModelConfig":
        d = dict(d)
        d["net"] = NetConfig.from_dict(d["net"])
        return cls(**d)


class Denoiser(nn.Module):
    def __init__(self, config: ModelConfig = ModelConfig()):
        super().__init__()
        if config.horizon % 4 or config.horizon < 4:
            raise InputError(f"horizon: the U-Net needs a multiple of 4, got {config.horizon}")
        self.config = config
        self.net = ScoreNet(config.net)

    @property
    def horizon(self) -> int:
        return self.config.horizon

    @property
    def sigma_data(self) -> float:
        return self.config.sigma_data

    @property
    def sigma_min(self) -> float:
        return self.config.sigma_min

    @property
    def sigma_max(self) -> float:
        return self.config.sigma_max

    def forward(self, x: torch.Tensor, sigma, cond: Conditioning) -> torch.Tensor:
        """x (B, N, H, 2) unit coordinates, sigma (B,) or a scalar -> D (B, N, H, 2)."""
        b, n, h, _ = x.shape
        if h != self.horizon:
            raise InputError(f"denoiser: trained for horizon {self.horizon}, got {h}; "
                             "resample with conditioning.resample_time")
        sigma = torch.as_tensor(sigma, dtype=x.dtype, device=x.device).reshape(-1).expand(b)
        sd = self.sigma_data
        s = sigma[:, None, None, None]
        c_skip = sd**2 / (s**2 + sd**2)
        c_out = s * sd / (s**2 + sd**2).sqrt()
        c_in = 1 / (s**2 + sd**2).sqrt()
        line = cond.straight_line(h)
        y = x - line
        f = self.net(c_in * y, sigma.log() / 4, x, cond)
        d = line + c_skip * y + c_out * f
        d = torch.cat([cond.starts[:, :, None], d[:, :, 1:-1], cond.goals[:, :, None]], dim=2)
        return torch.where(cond.agent_mask[:, :, None, None], d, line)

    def score(self, x: torch.Tensor, sigma, cond: Conditioning) -> torch.Tensor:
        """(D(x; sigma) - x) / sigma^2, the score of the sigma-noised data [1/unit]."""
        s = torch.as_tensor(sigma, dtype=x.dtype, device=x.device).reshape(-1, 1, 1, 1)
        return (self(x, sigma, cond) - x) / s**2

    def loss(self, x0: torch.Tensor, sigma: torch.Tensor, noise: torch.Tensor,
             cond: Conditioning) -> torch.Tensor:
        """EDM's weighted denoising loss, a scalar: mean over real agents' interior waypoints of
        lambda(sigma) |D(x0 + sigma n; sigma) - x0|^2 with lambda = (sigma^2 + sd^2) / (sigma sd)^2
        (so that every noise level contributes O(1))."""
        s = sigma[:, None, None, None]
        d = self(x0 + s * noise, sigma, cond)
        sd = self.sigma_data
        w = (s**2 + sd**2) / (s * sd) ** 2
        err = (w * (d - x0) ** 2).sum(-1)[:, :, 1:-1]  # endpoints are pinned, no signal there
        mask = cond.agent_mask[:, :, None].to(err.dtype).expand_as(err)
        return (err * mask).sum() / mask.sum().clamp_min(1.0)


class ZeroScore(nn.Module):
    """D(x; sigma) = x: a denoiser whose score is zero, so a sampling loop with it is noise,
    pinning and projections only — the negative control for what the trained network adds.
    Takes the horizon and noise range of the model ``like``."""

    def __init__(self, like: Denoiser):
        super().__init__()
        self.horizon, self.sigma_min, self.sigma_max = like.horizon, like.sigma_min, like.sigma_max

    def forward(self, x: torch.Tensor, sigma, cond: Conditioning) -> torch.Tensor:
        return x
