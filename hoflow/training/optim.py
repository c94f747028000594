"""AdamW with linear warm-up then cosine decay, and an exponential moving average of weights."""

from __future__ import annotations

import math

import torch
from torch import nn


def warmup_cosine(step: int, *, base_lr: float, min_lr: float, warmup: int, total: int) -> float:
    """Learning rate at ``step``: linear 0→base over ``warmup`` steps, cosine base→min after.

    >>> warmup_cosine(0, base_lr=1.0, min_lr=0.0, warmup=10, total=110)
    0.1
    >>> warmup_cosine(110, base_lr=1.0, min_lr=0.1, warmup=10, total=110)
    0.1
    """
    if warmup > 0 and step < warmup:
        return base_lr * (step + 1) / warmup
    span = max(1, total - warmup)
    t = min(1.0, (step - warmup) / span)
    return min_lr + 0.5 * (base_lr - min_lr) * (1.0 + math.cos(math.pi * t))


def make_adamw(model: nn.Module, lr: float, weight_decay: float = 0.0,
               betas: tuple[float, float] = (0.9, 0.99)) -> torch.optim.AdamW:
    """AdamW with no weight decay on biases, norms and embeddings (1-d parameters)."""
    decay, no_decay = [], []
    for p in model.parameters():
        if p.requires_grad:
            (decay if p.ndim >= 2 else no_decay).append(p)
    groups = [{"params": decay, "weight_decay": weight_decay},
              {"params": no_decay, "weight_decay": 0.0}]
    return torch.optim.AdamW(groups, lr=lr, betas=betas)


class EMA:
    """Shadow copy ``θ_ema ← d·θ_ema + (1−d)·θ`` of a model's floating-point state.

    ``decay`` warms up as ``min(decay, (1+n)/(10+n))`` (the usual bias fix for short runs,
    as in timm / MAR) so a few hundred CPU steps already give a useful average.
    """

    def __init__(self, model: nn.Module, decay: float = 0.9999, warmup: bool = True):
        self.decay, self.warmup, self.num_updates = decay, warmup, 0
        self.shadow = {k: v.detach().clone() for k, v in model.state_dict().items()}

    def current_decay(self) -> float:
        """The decay used by the next update (warmed up if enabled)."""
        if not self.warmup:
            return self.decay
        n = self.num_updates
        return min(self.decay, (1 + n) / (10 + n))

    @torch.no_grad()
    def update(self, model: nn.Module) -> None:
        """Blend the model's current weights into the shadow copy."""
        d = self.current_decay()
        for k, v in model.state_dict().items():
            s = self.shadow[k]
            if v.dtype.is_floating_point:
                s.mul_(d).add_(v.detach(), alpha=1.0 - d)
            else:
                s.copy_(v)
        self.num_updates += 1

    def state_dict(self) -> dict:
        """Decay, update count and shadow tensors (checkpointable)."""
        return {"decay": self.decay, "num_updates": self.num_updates, "shadow": self.shadow}

    def load_state_dict(self, state: dict) -> None:
        """Inverse of :meth:`state_dict`."""
        self.decay = float(state["decay"])
        self.num_updates = int(state["num_updates"])
        for k, v in state["shadow"].items():
            self.shadow[k].copy_(v)

    def copy_to(self, model: nn.Module) -> None:
        """Load the EMA weights into ``model``."""
        model.load_state_dict(self.shadow)
