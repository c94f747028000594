"""The per-token flow-matching head: a SiT-style residual AdaLN MLP ``v_φ(x_τ, τ; h_t)``.

Interface after LTH14/mar's ``DiffLoss`` (model / per-token head split)::

    head.loss(target (N, D), cond (N, C), mask (N,) or None) -> scalar
    head.velocity(x (N, D), tau (N,), cond (N, C)) -> (N, D)

Path (paper Eq. fm_path, rectified flow): ``x_τ = τ x1 + (1 − τ) x0``, x0 ~ N(0, I), target
velocity ``x1 − x0``; τ = 0 is noise, τ = 1 is data. Sampling integrates this field with the
solvers of :mod:`hoflow.sampling.ode`.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn


def timestep_embedding(t: Tensor, dim: int, max_period: float = 10000.0) -> Tensor:
    """Sinusoidal embedding of flow time τ ∈ [0, 1] (scaled by 1000 as DiT/SiT do) -> (N, dim)."""
    half = dim // 2
    freqs = torch.exp(-math.log(max_period) * torch.arange(half, device=t.device,
                                                           dtype=torch.float32) / half)
    args = (t.float() * 1000.0)[:, None] * freqs[None]
    emb = torch.cat([torch.cos(args), torch.sin(args)], dim=-1)
    if dim % 2:
        emb = torch.cat([emb, torch.zeros_like(emb[:, :1])], dim=-1)
    return emb


def modulate(x: Tensor, shift: Tensor, scale: Tensor) -> Tensor:
    """AdaLN modulation ``x (1 + scale) + shift`` (DiT)."""
    return x * (1 + scale) + shift


class ResBlock(nn.Module):
    """LayerNorm → AdaLN shift/scale → Linear-SiLU-Linear → gated residual (adaLN-Zero)."""

    def __init__(self, width: int):
        super().__init__()
        self.norm = nn.LayerNorm(width, elementwise_affine=False, eps=1e-6)
        self.mlp = nn.Sequential(nn.Linear(width, width), nn.SiLU(), nn.Linear(width, width))
        self.ada = nn.Sequential(nn.SiLU(), nn.Linear(width, 3 * width))
        nn.init.zeros_(self.ada[1].weight)
        nn.init.zeros_(self.ada[1].bias)

    def forward(self, x: Tensor, y: Tensor) -> Tensor:
        """x (N, W) residual stream, y (N, W) time + condition embedding -> (N, W)."""
        shift, scale, gate = self.ada(y).chunk(3, dim=-1)
        return x + gate * self.mlp(modulate(self.norm(x), shift, scale))


class FlowHead(nn.Module):
    """SiT/MAR-style MLP head. token_dim D, condition dim C (the MAR hidden size), width W."""

    def __init__(self, token_dim: int, cond_dim: int, width: int, depth: int,
                 time_embed: int = 256):
        super().__init__()
        self.token_dim, self.time_embed = token_dim, time_embed
        self.in_proj = nn.Linear(token_dim, width)
        self.time_mlp = nn.Sequential(nn.Linear(time_embed, width), nn.SiLU(),
                                      nn.Linear(width, width))
        self.cond_proj = nn.Linear(cond_dim, width)
        self.blocks = nn.ModuleList(ResBlock(width) for _ in range(depth))
        self.final_norm = nn.LayerNorm(width, elementwise_affine=False, eps=1e-6)
        self.final_ada = nn.Sequential(nn.SiLU(), nn.Linear(width, 2 * width))
        self.out = nn.Linear(width, token_dim)
        for m in (self.final_ada[1], self.out):  # zero-init: the head starts as v = 0
            nn.init.zeros_(m.weight)
            nn.init.zeros_(m.bias)

    def velocity(self, x: Tensor, tau: Tensor, cond: Tensor,
                 extra: Tensor | None = None) -> Tensor:
        """x (N, D) at flow time tau (N,) given cond (N, C) -> predicted velocity (N, D).

        ``extra``: an optional (N, W) or (1, W) embedding added to the time + condition
        embedding y (the few-step head's step size, :mod:`hoflow.models.flow.few_step`)."""
        y = self.time_mlp(timestep_embedding(tau, self.time_embed).to(x.dtype)) + \
            self.cond_proj(cond)
        if extra is not None:
            y = y + extra
        h = self.in_proj(x)
        for blk in self.blocks:
            h = blk(h, y)
        shift, scale = self.final_ada(y).chunk(2, dim=-1)
        return self.out(modulate(self.final_norm(h), shift, scale))

    def forward(self, x: Tensor, tau: Tensor, cond: Tensor) -> Tensor:
        """Alias of :meth:`velocity`."""
        return self.velocity(x, tau, cond)

    def loss(self, target: Tensor, cond: Tensor, mask: Tensor | None = None,
             generator: torch.Generator | None = None) -> Tensor:
        """Flow-matching loss (paper Eq. ar_loss) on the rows where ``mask`` is True.

        target (N, D) = x1, cond (N, C); returns mean over masked rows of the per-row mean
        squared velocity error (a 1/D rescaling of the paper's squared norm).
        """
        x1 = target
        x0 = torch.randn(x1.shape, generator=generator, device=x1.device, dtype=x1.dtype)
        tau = torch.rand(x1.shape[0], generator=generator, device=x1.device, dtype=x1.dtype)
        x_tau = tau[:, None] * x1 + (1 - tau[:, None]) * x0
        err = (self.velocity(x_tau, tau, cond) - (x1 - x0)).float().pow(2).mean(-1)
        if mask is None:
            return err.mean()
        m = mask.float()
        return (err * m).sum() / m.sum().clamp_min(1.0)

    def flops_per_eval(self) -> int:
        """Multiply-adds x 2 of one velocity evaluation of one row (from the layer shapes)."""
        macs = sum(m.in_features * m.out_features for m in self.modules()
                   if isinstance(m, nn.Linear))
        return 2 * macs
