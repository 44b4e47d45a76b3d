"""The score network: a temporal 1-D U-Net shared by the agents, mixing agents by attention.

``ScoreNet.forward(y, c_noise, x, cond) -> F`` with

- ``y``       (B, N, H, 2)  the network's input, the scaled deviation c_in * (x - line)
- ``c_noise`` (B,)          the noise level's embedding input, ln(sigma) / 4
- ``x``       (B, N, H, 2)  the noisy positions themselves, unit coordinates (for geometry)
- ``cond``    ``Conditioning`` (starts, goals, radii, steps, masks, obstacles)
- ``F``       (B, N, H, 2)  the raw output that ``denoiser.Denoiser`` preconditions.

Every agent's trajectory goes through the same convolutions (agents are a batch dimension);
agents meet only in (a) self-attention across agents at each time step, with padded agents
masked out, and (b) the nearest-neighbour input features below, which are computed from the
set of other agents. There is no positional encoding over agents, so permuting the agents
permutes the output (up to float rounding). Obstacles enter as a set of tokens
(``conditioning.TOKEN_FIELDS``: a bounding disc (cx, cy, rho), box and moving-cylinder fields)
by cross-attention (plus a learned null token, so M = 0 works) and through nearest-obstacle
input features; any N >= 1 and any M >= 0 are accepted. H must be a multiple of 4.

Input channels per agent and time step (``N_INPUT``): y (2), the straight-line position (2),
start and goal (4), radius and step limit (2, x10 to be O(1)), the time fraction (1), the K_OBS
nearest obstacles as (direction dx, dy, clearance) (3 K_OBS; clearance to a box's rectangle and
to a moving cylinder where it is at that waypoint's time: ``token_geometry``) and the K_AGT
nearest other agents likewise (3 K_AGT), clearance = centre distance - both radii, clamped to
[-1, 1] unit.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, replace

import numpy as np
import torch
import torch.nn.functional as Fn
from torch import nn

from .agent_neighbours import candidates
from .conditioning import TOKEN_DIM, Conditioning
from .token_geometry import obstacle_offsets

K_OBS = 4
K_AGT = 2
N_INPUT = 11 + 3 * K_OBS + 3 * K_AGT
_FAR = 1.0  # clearance reported for missing neighbours, and the clamp [unit]
NEIGHBOUR_AGENTS = 128  # from this many agents on (CPU), the nearest-agent features come from a KD-tree
FLEET_AGENTS = 128  # from this many agents on, the fleet-size paths: the attention across agents as
# one fused kernel (here), guidance's near pairs only (``guidance``), PDM's fleet schedule (``sample``)


@dataclass(frozen=True)
class NetConfig:
    """Sizes of ``ScoreNet``; stored in checkpoints (``asdict``) to rebuild the network."""

    channels: tuple = (64, 96, 128)  # per U-Net level; H, H/2, H/4
    emb: int = 128  # noise-embedding width
    heads: int = 4
    groups: int = 8  # GroupNorm groups
    token_dim: int = TOKEN_DIM  # obstacle token fields read (checkpoints before the layout: 3)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["channels"] = list(self.channels)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "NetConfig":
        d = dict(d)
        d["channels"] = tuple(d["channels"])
        d.setdefault("token_dim", 3)  # written before the token layout: (cx, cy, rho) only
        return cls(**d)


class FourierEmbedding(nn.Module):
    """c_noise (B,) -> (B, emb): fixed random Fourier features, then an MLP."""

    def __init__(self, emb: int):
        super().__init__()
        self.register_buffer("freqs", torch.randn(emb // 2, generator=torch.Generator().manual_seed(0)) * 4.0)
        self.mlp = nn.Sequential(nn.Linear(emb, emb), nn.SiLU(), nn.Linear(emb, emb))

    def forward(self, c: torch.Tensor) -> torch.Tensor:
        a = 2 * math.pi * c[:, None] * self.freqs[None]
        return self.mlp(torch.cat([a.cos(), a.sin()], dim=1))


class ResBlock(nn.Module):
    """Two k=3 convolutions over time with GroupNorm, FiLM from the noise embedding, residual."""

    def __init__(self, cin: int, cout: int, emb: int, groups: int):
        super().__init__()
        self.norm1 = nn.GroupNorm(groups, cin)
        self.conv1 = nn.Conv1d(cin, cout, 3, padding=1)
        self.film = nn.Linear(emb, 2 * cout)
        self.norm2 = nn.GroupNorm(groups, cout)
        self.conv2 = nn.Conv1d(cout, cout, 3, padding=1)
        self.skip = nn.Conv1d(cin, cout, 1) if cin != cout else nn.Identity()

    def forward(self, h: torch.Tensor, e: torch.Tensor) -> torch.Tensor:
        # h (B*N, C, T); e (B*N, emb)
        z = self.conv1(Fn.silu(self.norm1(h)))
        scale, shift = self.film(e)[:, :, None].chunk(2, dim=1)
        z = self.norm2(z) * (1 + scale) + shift
        z = self.conv2(Fn.silu(z))
        return z + self.skip(h)


class AgentAttention(nn.Module):
    """Self-attention across the agents of one instance, separately at every time step."""

    def __init__(self, c: int, heads: int):
        super().__init__()
        self.norm = nn.LayerNorm(c)
        self.attn = nn.MultiheadAttention(c, heads, batch_first=True)

    def forward(self, h: torch.Tensor, b: int, n: int, agent_mask: torch.Tensor) -> torch.Tensor:
        _, c, t = h.shape
        z = h.reshape(b, n, c, t).permute(0, 3, 1, 2).reshape(b * t, n, c)
        q = self.norm(z)
        pad = (~agent_mask)[:, None, :].expand(b, t, n).reshape(b * t, n)
        if n >= FLEET_AGENTS:
            out = self._fused(q, pad)
        else:
            out, _ = self.attn(q, q, q, key_padding_mask=pad, need_weights=False)
        z = z + out
        return z.reshape(b, t, n, c).permute(0, 2, 3, 1).reshape(b * n, c, t)

    def _fused(self, q: torch.Tensor, pad: torch.Tensor) -> torch.Tensor:
        """``self.attn(q, q, q, key_padding_mask=pad)`` by ``scaled_dot_product_attention``:
        the same weights and arithmetic up to float rounding (the masked softmax of
        ``nn.MultiheadAttention``'s fast path costs several times the fused kernel at a fleet's
        N x N). q (S, N, C), pad (S, N) True where the key is a padded agent -> (S, N, C)."""
        a = self.attn
        s, n, c = q.shape
        hd = c // a.num_heads
        heads = Fn.linear(q, a.in_proj_weight, a.in_proj_bias).reshape(s, n, 3, a.num_heads, hd)
        qh, kh, vh = heads.permute(2, 0, 3, 1, 4).unbind(0)  # (S, heads, N, hd) each
        keep = None if not pad.any() else ~pad[:, None, None, :]  # True: the key takes part
        o = Fn.scaled_dot_product_attention(qh, kh, vh, attn_mask=keep)
        return a.out_proj(o.transpose(1, 2).reshape(s, n, c))


class ObstacleAttention(nn.Module):
    """Cross-attention from every agent-time feature to the obstacle tokens (+ a null token)."""

    def __init__(self, c: int, heads: int):
        super().__init__()
        self.norm = nn.LayerNorm(c)
        self.attn = nn.MultiheadAttention(c, heads, batch_first=True)

    def forward(self, h: torch.Tensor, b: int, n: int, tokens: torch.Tensor,
                token_pad: torch.Tensor) -> torch.Tensor:
        _, c, t = h.shape
        z = h.reshape(b, n, c, t).permute(0, 1, 3, 2).reshape(b, n * t, c)
        out, _ = self.attn(self.norm(z), tokens, tokens, key_padding_mask=token_pad, need_weights=False)
        z = z + out
        return z.reshape(b, n, t, c).permute(0, 1, 3, 2).reshape(b * n, c, t)


def _nearest(diff: torch.Tensor, clear: torch.Tensor, k: int) -> torch.Tensor:
    """The k smallest clearances: diff (..., K, 2), clear (..., K) -> (..., 3k) (dx, dy, clearance).

    ``diff`` points from the neighbour to the agent, normalised; missing entries must carry a
    clearance of +inf and are reported as (0, 0, _FAR)."""
    kk = min(k, clear.shape[-1])
    out = clear.new_zeros(*clear.shape[:-1], k, 3)
    out[..., 2] = _FAR
    if kk > 0:
        val, idx = torch.topk(clear, kk, dim=-1, largest=False)
        d = torch.gather(diff, -2, idx[..., None].expand(*idx.shape, 2))
        real = torch.isfinite(val)
        out[..., :kk, :2] = torch.where(real[..., None], d, torch.zeros_like(d))
        out[..., :kk, 2] = torch.where(real, val.clamp(-_FAR, _FAR), torch.full_like(val, _FAR))
    return out.flatten(-2)


def geometry_features(x: torch.Tensor, cond: Conditioning) -> torch.Tensor:
    """(B, N, H, 3 K_OBS + 3 K_AGT) nearest-obstacle and nearest-agent features of positions x."""
    inf = torch.tensor(float("inf"), dtype=x.dtype, device=x.device)
    r = cond.radii[:, :, None]  # (B, N, 1)
    # obstacles: (B, N, H, M)
    dir_o, gap_o = obstacle_offsets(x, cond.obstacles)  # boxes and moving cylinders as they are
    clear_o = gap_o - r[..., None]
    clear_o = torch.where(cond.obstacle_mask[:, None, None, :], clear_o, inf)
    f_obs = _nearest(dir_o, clear_o, K_OBS)
    f_agt = _agent_features(x, cond)
    return torch.cat([f_obs, f_agt], dim=-1)


def _agent_features(x: torch.Tensor, cond: Conditioning) -> torch.Tensor:
    """(B, N, H, 3 K_AGT): the K_AGT other agents of smallest clearance at each waypoint.

    All pairs at every waypoint (B, H, N, N); on the CPU from NEIGHBOUR_AGENTS agents on, the
    same features from each agent's nearest candidates (``agent_neighbours.candidates``, which
    proves they hold the K_AGT of smallest clearance, else all pairs)."""
    b, n, h, _ = x.shape
    inf = torch.tensor(float("inf"), dtype=x.dtype, device=x.device)
    xt = x.transpose(1, 2)  # (B, H, N, 2)
    cand = None
    if n >= NEIGHBOUR_AGENTS and x.device.type == "cpu":
        cand = candidates(xt.detach().double().numpy(), cond.radii.detach().double().numpy(),
                          cond.agent_mask.numpy(), K_AGT)
    if cand is not None:
        kq = cand.shape[-1]
        idx = torch.from_numpy(np.maximum(cand, 0))  # (B, H, N, kq); -1 entries masked below
        xj = torch.gather(xt, 2, idx.reshape(b, h, n * kq, 1).expand(b, h, n * kq, 2)).reshape(b, h, n, kq, 2)
        d_a = xt[:, :, :, None, :] - xj
        dist_a = d_a.norm(dim=-1).clamp_min(1e-6)
        r_j = torch.gather(cond.radii, 1, idx.reshape(b, -1)).reshape(b, h, n, kq)
        clear_a = dist_a - cond.radii[:, None, :, None] - r_j
        clear_a = torch.where(torch.from_numpy(cand >= 0), clear_a, inf)
    else:  # other agents at the same time step: (B, H, N, N)
        d_a = xt[:, :, :, None, :] - xt[:, :, None, :, :]
        dist_a = d_a.norm(dim=-1).clamp_min(1e-6)
        clear_a = dist_a - cond.radii[:, None, :, None] - cond.radii[:, None, None, :]
        valid = cond.agent_mask[:, None, None, :] & ~torch.eye(n, dtype=torch.bool, device=x.device)
        clear_a = torch.where(valid, clear_a, inf)
    return _nearest(d_a / dist_a[..., None], clear_a, K_AGT).transpose(1, 2)


class ScoreNet(nn.Module):
    def __init__(self, config: NetConfig = NetConfig()):
        super().__init__()
        self.config = config
        c0, c1, c2 = config.channels
        e, g, nh = config.emb, config.groups, config.heads
        self.embed = FourierEmbedding(e)
        if not 3 <= config.token_dim <= TOKEN_DIM:
            raise ValueError(f"token_dim: must be 3-{TOKEN_DIM}, got {config.token_dim}")
        self.obstacle_mlp = nn.Sequential(nn.Linear(config.token_dim, c2), nn.SiLU(), nn.Linear(c2, c2))
        self.null_token = nn.Parameter(torch.zeros(1, 1, c2))
        self.obstacle_proj1 = nn.Linear(c2, c1)
        self.inp = nn.Conv1d(N_INPUT, c0, 3, padding=1)
        self.down0 = ResBlock(c0, c0, e, g)
        self.pool0 = nn.Conv1d(c0, c1, 3, stride=2, padding=1)
        self.down1 = ResBlock(c1, c1, e, g)
        self.pool1 = nn.Conv1d(c1, c2, 3, stride=2, padding=1)
        self.mid1 = ResBlock(c2, c2, e, g)
        self.mid_agents = AgentAttention(c2, nh)
        self.mid_obstacles = ObstacleAttention(c2, nh)
        self.mid2 = ResBlock(c2, c2, e, g)
        self.unpool1 = nn.ConvTranspose1d(c2, c1, 4, stride=2, padding=1)
        self.up1 = ResBlock(2 * c1, c1, e, g)
        self.up1_agents = AgentAttention(c1, nh)
        self.up1_obstacles = ObstacleAttention(c1, nh)
        self.unpool0 = nn.ConvTranspose1d(c1, c0, 4, stride=2, padding=1)
        self.up0 = ResBlock(2 * c0, c0, e, g)
        self.out_norm = nn.GroupNorm(g, c0)
        self.out = nn.Conv1d(c0, 2, 3, padding=1)
        nn.init.zeros_(self.out.weight)
        nn.init.zeros_(self.out.bias)

    def forward(self, y: torch.Tensor, c_noise: torch.Tensor, x: torch.Tensor,
                cond: Conditioning) -> torch.Tensor:
        b, n, h, _ = y.shape
        line = cond.straight_line(h)
        s = torch.linspace(0.0, 1.0, h, dtype=y.dtype, device=y.device)[None, None, :, None].expand(b, n, h, 1)
        per_agent = torch.cat([cond.starts, cond.goals, 10 * cond.radii[..., None],
                               10 * cond.steps[..., None]], dim=-1)  # (B, N, 6)
        feats = torch.cat([y, line, per_agent[:, :, None, :].expand(b, n, h, 6), s,
                           geometry_features(x, cond)], dim=-1)
        z = feats.reshape(b * n, h, N_INPUT).transpose(1, 2)
        e = self.embed(c_noise)[:, None, :].expand(b, n, -1).reshape(b * n, -1)
        fields = cond.obstacles[..., :self.config.token_dim]
        if fields.shape[-1] < self.config.token_dim:
            fields = Fn.pad(fields, (0, self.config.token_dim - fields.shape[-1]))
        tok = torch.cat([self.null_token.expand(b, 1, -1), self.obstacle_mlp(fields)], dim=1)
        tok_pad = torch.cat([torch.zeros(b, 1, dtype=torch.bool, device=y.device), ~cond.obstacle_mask], dim=1)
        tok1 = self.obstacle_proj1(tok)
        mask = cond.agent_mask

        h0 = self.down0(self.inp(z), e)
        h1 = self.down1(self.pool0(h0), e)
        m = self.mid1(self.pool1(h1), e)
        m = self.mid_obstacles(self.mid_agents(m, b, n, mask), b, n, tok, tok_pad)
        m = self.mid2(m, e)
        u = self.up1(torch.cat([self.unpool1(m), h1], dim=1), e)
        u = self.up1_obstacles(self.up1_agents(u, b, n, mask), b, n, tok1, tok_pad)
        u = self.up0(torch.cat([self.unpool0(u), h0], dim=1), e)
        out = self.out(Fn.silu(self.out_norm(u)))
        return out.transpose(1, 2).reshape(b, n, h, 2)


TOKEN_WEIGHT = "net.obstacle_mlp.0.weight"  # the weight that reads the obstacle token fields


def widen_token_weights(config: NetConfig, state_dict: dict) -> tuple[NetConfig, dict]:
    """(config, weights) of a network that reads every ``TOKEN_DIM`` token field, from one
    that read the first ``config.token_dim``: the new input columns of the token MLP are zero,
    so the widened network's output equals the original's on every input."""
    if config.token_dim >= TOKEN_DIM:
        return config, state_dict
    sd = dict(state_dict)
    w = sd[TOKEN_WEIGHT]
    sd[TOKEN_WEIGHT] = torch.cat([w, w.new_zeros(w.shape[0], TOKEN_DIM - w.shape[1])], dim=1)
    return replace(config, token_dim=TOKEN_DIM), sd
