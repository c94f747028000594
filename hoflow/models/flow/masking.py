"""Masked-modelling corruption for flow training (paper §Auto-regressive Flow Matching).

* Mask ratio from the cosine schedule (MaskGIT, Chang et al. 2022): r ~ U(0,1),
  ratio = cos(π/2 · r), at least one position masked.
* BERT-style corruption of the masked positions (Devlin et al. 2019): 80 % the learnable
  [MASK] embedding, 10 % Gaussian noise in token space, 10 % left unchanged. The loss is taken
  on all masked positions, whatever their corruption.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor


def cosine_mask_ratio(r: Tensor) -> Tensor:
    """r ∈ [0,1) -> mask ratio cos(π r / 2) ∈ (0, 1]."""
    return torch.cos(0.5 * math.pi * r)


def sample_train_mask(batch: int, length: int, *, generator: torch.Generator | None = None,
                      device: torch.device | str = "cpu", parallel: bool = False,
                      min_ratio: float = 0.0) -> Tensor:
    """(B, L) bool: True = position in the masked set M. ``parallel`` masks everything (R3)."""
    if parallel:
        return torch.ones(batch, length, dtype=torch.bool, device=device)
    r = torch.rand(batch, generator=generator)
    ratio = cosine_mask_ratio(r).clamp_min(min_ratio)
    count = torch.ceil(ratio * length).clamp(1, length).long()           # (B,)
    scores = torch.rand(batch, length, generator=generator)
    rank = scores.argsort(dim=1).argsort(dim=1)                           # random ranks
    return (rank < count[:, None]).to(device)


@dataclass
class Corruption:
    """Result of :func:`bert_corrupt`."""

    tokens: Tensor      # (B, L, D) input tokens (noise substituted where chosen)
    use_mask: Tensor    # (B, L) bool: replaced by the [MASK] embedding
    noised: Tensor      # (B, L) bool: replaced by Gaussian noise
    kept: Tensor        # (B, L) bool: masked but left unchanged


def bert_corrupt(tokens: Tensor, masked: Tensor, *, p_mask: float = 0.8, p_noise: float = 0.1,
                 generator: torch.Generator | None = None) -> Corruption:
    """Corrupt the masked positions of ``tokens`` (B, L, D); see the module docstring."""
    u = torch.rand(masked.shape, generator=generator).to(masked.device)
    use_mask = masked & (u < p_mask)
    noised = masked & (u >= p_mask) & (u < p_mask + p_noise)
    kept = masked & ~use_mask & ~noised
    noise = torch.randn(tokens.shape, generator=generator).to(tokens.device, tokens.dtype)
    out = torch.where(noised[..., None], noise, tokens)
    return Corruption(out, use_mask, noised, kept)
