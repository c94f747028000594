"""Reveal schedule and priority orders of the iterative unmasking sampler."""

from __future__ import annotations

import math

import torch
from torch import Tensor


def mask_counts(length: int, iterations: int) -> list[int]:
    """Masked-token counts before each iteration and after the last: [L, n_1, ..., 0].

    MaskGIT/MAR cosine schedule: after iteration s (0-based) ``floor(L cos(π/2 (s+1)/T))``
    stay masked, clamped so that every iteration reveals at least one token (MARDM's schedule
    re-masks all L tokens after its first iteration, wasting it) and the last reveals the rest.
    With T > L the sampler finishes after L iterations (one token each).
    """
    if length < 1 or iterations < 1:
        raise ValueError("length and iterations must be >= 1")
    counts = [length]
    for s in range(iterations):
        cur = counts[-1]
        nxt = 0 if s == iterations - 1 else math.floor(length * math.cos(
            0.5 * math.pi * (s + 1) / iterations))
        nxt = max(0, min(nxt, cur - 1))
        counts.append(nxt)
        if nxt == 0:
            break
    return counts


def random_orders(batch: int, length: int, generator: torch.Generator | None = None) -> Tensor:
    """(B, L) int64: one random priority order per sample, fixed across iterations."""
    return torch.argsort(torch.rand(batch, length, generator=generator), dim=1)


def guidance_weights(counts: list[int], cfg: float, schedule: str = "constant") -> list[float]:
    """CFG weight per iteration: constant (MARDM, the paper) or linear (MAR after Muse):
    ``1 + (cfg − 1)(L − n_masked)/L`` using the count still masked before the step."""
    L = counts[0]
    if schedule == "constant":
        return [cfg] * (len(counts) - 1)
    if schedule == "linear":
        return [1 + (cfg - 1) * (L - n) / L for n in counts[:-1]]
    raise ValueError(f"unknown cfg schedule {schedule!r}")
