"""Inter-VAE's temporal encoder and decoder: 1-D convolutions over frames with dilated
residual blocks, downsampling N frames to N/4 latent steps (and back).

Shapes: B sequences, N frames (N % 4 == 0), H = ``cfg.hidden_dim``, Z = ``cfg.latent_dim``.

    TemporalEncoder: (B,N,in_dim) -> MLP -> conv -> 2 x [stride-2 conv, residual stack]
                     -> mu, logvar (B,Z,N/4)
    TemporalDecoder: (B,Z_in,N/4) -> conv -> 2 x [residual stack, linear x2 upsampling, conv]
                     -> (B,N,out_dim)
"""

from __future__ import annotations

import torch
from torch import Tensor, nn
from torch.nn import functional as Fn

from hoflow.config import VAEConfig

DOWNSAMPLE_STAGES = 2   # two stride-2 stages: latent length N/4
FRAMES_PER_LATENT = 2 ** DOWNSAMPLE_STAGES   # frames per latent step (= per flow token)

# =============================================================================================
# Temporal blocks
# =============================================================================================


class ResBlock1D(nn.Module):
    """x + Conv1x1(ReLU(DilatedConv3(ReLU(x)))), length-preserving. (B,H,T) -> (B,H,T)."""

    def __init__(self, width: int, dilation: int):
        super().__init__()
        self.conv = nn.Conv1d(width, width, 3, padding=dilation, dilation=dilation)
        self.proj = nn.Conv1d(width, width, 1)

    def forward(self, x: Tensor) -> Tensor:
        """(B,H,T) -> (B,H,T)."""
        return x + self.proj(torch.relu(self.conv(torch.relu(x))))


def _res_stack(width: int, depth: int, growth: int, reverse: bool) -> nn.Sequential:
    # Dilations 1, g, g^2, ...: a receptive field that grows geometrically with depth. The
    # encoder goes wide-to-narrow, the decoder narrow-to-wide (as in T2M-GPT / MoMask).
    dil = [growth ** i for i in range(depth)]
    return nn.Sequential(*[ResBlock1D(width, d) for d in (dil[::-1] if reverse else dil)])


class TemporalEncoder(nn.Module):
    """(B,N,D + d) per-frame features -> mu, logvar (B,Z,N/4)."""

    def __init__(self, in_dim: int, cfg: VAEConfig):
        super().__init__()
        H, b = cfg.hidden_dim, cfg.branch_dim
        self.in_mlp = nn.Sequential(nn.Linear(in_dim, b), nn.ReLU(), nn.Linear(b, b))
        self.conv_in = nn.Conv1d(b, H, 3, padding=1)
        self.stages = nn.ModuleList([
            nn.Sequential(nn.Conv1d(H, H, 4, stride=2, padding=1),
                          _res_stack(H, cfg.res_depth, cfg.dilation_growth, reverse=True))
            for _ in range(DOWNSAMPLE_STAGES)])
        self.to_mu = nn.Conv1d(H, cfg.latent_dim, 1)
        self.to_logvar = nn.Conv1d(H, cfg.latent_dim, 1)

    def forward(self, x: Tensor) -> tuple[Tensor, Tensor]:
        """(B,N,in_dim) -> mu, logvar, each (B,Z,N/4)."""
        h = torch.relu(self.conv_in(self.in_mlp(x).transpose(1, 2)))
        for stage in self.stages:
            h = stage(h)
        h = torch.relu(h)
        return self.to_mu(h), self.to_logvar(h)


class TemporalDecoder(nn.Module):
    """(B,Z_in,N/4) latents -> (B,N,out_dim), with linear upsampling and residual blocks."""

    def __init__(self, in_dim: int, out_dim: int, cfg: VAEConfig):
        super().__init__()
        H = cfg.hidden_dim
        self.conv_in = nn.Conv1d(in_dim, H, 3, padding=1)
        self.stages = nn.ModuleList([nn.ModuleDict({
            "res": _res_stack(H, cfg.res_depth, cfg.dilation_growth, reverse=False),
            "conv": nn.Conv1d(H, H, 3, padding=1)}) for _ in range(DOWNSAMPLE_STAGES)])
        self.conv_mid = nn.Conv1d(H, H, 3, padding=1)
        self.conv_out = nn.Conv1d(H, out_dim, 3, padding=1)

    def forward(self, z: Tensor) -> Tensor:
        """(B,Z_in,N/4) -> (B,N,out_dim)."""
        h = torch.relu(self.conv_in(z))
        for stage in self.stages:
            h = stage["res"](h)
            h = Fn.interpolate(h, scale_factor=2, mode="linear", align_corners=False)
            h = stage["conv"](h)
        h = torch.relu(self.conv_mid(torch.relu(h)))
        return self.conv_out(h).transpose(1, 2)


def kaiming_init(module: nn.Module, heads: tuple[nn.Module, ...]) -> None:
    """He-normal weights (fan-in, ReLU gain), zero biases, zero residual projections, so the
    signal keeps its scale through the stacks and every ResBlock starts as the identity
    (the Fixup / DiT zero-init idea). See ``VAEConfig.init`` for the measurement behind it.
    The output ``heads`` keep PyTorch's smaller default init: with He gain there the first
    decoded poses are far off (L1 2.4 instead of 0.4) and the early steps are wasted."""
    skip = {id(p) for h in heads for p in h.parameters()}
    for m in module.modules():
        if isinstance(m, (nn.Linear, nn.Conv1d)) and id(m.weight) not in skip:
            nn.init.kaiming_normal_(m.weight, nonlinearity="relu")
            nn.init.zeros_(m.bias)
    for m in module.modules():
        if isinstance(m, ResBlock1D):
            nn.init.zeros_(m.proj.weight)


def encoder_flops(in_dim: int, cfg: VAEConfig, frames: int) -> int:
    """Forward FLOPs (2 per multiply-add) of one TemporalEncoder over ``frames`` frames."""
    H, b, Z, d = cfg.hidden_dim, cfg.branch_dim, cfg.latent_dim, cfg.res_depth
    macs = frames * (in_dim * b + b * b) + frames * b * H * 3
    for s in range(1, DOWNSAMPLE_STAGES + 1):
        length = frames // 2 ** s
        macs += length * H * H * 4 + d * length * (H * H * 3 + H * H)
    return 2 * (macs + 2 * (frames // 4) * H * Z)


def decoder_flops(in_dim: int, out_dim: int, cfg: VAEConfig, frames: int) -> int:
    """Forward FLOPs (2 per multiply-add) of one TemporalDecoder producing ``frames`` frames."""
    H, d = cfg.hidden_dim, cfg.res_depth
    length = frames // 4
    macs = length * in_dim * H * 3
    for _ in range(DOWNSAMPLE_STAGES):
        macs += d * length * (H * H * 3 + H * H)
        length *= 2
        macs += length * H * H * 3
    macs += frames * H * H * 3 + frames * H * out_dim * 3
    return 2 * macs
