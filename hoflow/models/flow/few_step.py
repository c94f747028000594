"""The few-step flow head: a student that jumps along the guided flow of the trained head in
1, 2 or 4 steps instead of integrating it with ~8-16 velocity evaluations (issue 19).

The student predicts the **average velocity** over a step (MeanFlow, Geng et al. 2025; the
step-size input of shortcut models, Frans et al. 2024)::

    u_φ(x_τ, τ, d | h) ≈ (x_{τ+d} − x_τ) / d,    x_{τ+d} = x_τ + d · u_φ

where x_τ follows the teacher's **guided** ODE dx/dτ = v_u + w (v_c − v_u) (classifier-free
guidance at the distilled weight w, so sampling needs the conditional context h only: guidance
distillation, Meng et al. 2023). It is trained by direct regression on the teacher's own ODE
solutions at the grid points (knowledge distillation of iterative samplers, Luhman & Luhman
2021), see :mod:`hoflow.training.distill`.

Architecture: the teacher's :class:`~hoflow.models.flow.head.FlowHead` (weights copied at the
start, so at d → 0 it *is* the teacher's conditional velocity) plus a step-size embedding
``step_mlp(emb(d))`` added to the AdaLN input y, zero-initialised. Same cost per evaluation
as the teacher's head.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from hoflow.models.flow.head import FlowHead, timestep_embedding


class FewStepHead(nn.Module):
    """Average-velocity student (module docstring). token_dim D, condition dim C (the MAR
    hidden size), width W, depth and time-embedding width as the teacher head's."""

    def __init__(self, token_dim: int, cond_dim: int, width: int, depth: int,
                 time_embed: int = 256):
        super().__init__()
        self.net = FlowHead(token_dim, cond_dim, width, depth, time_embed)
        self.step_mlp = nn.Sequential(nn.Linear(time_embed, width), nn.SiLU(),
                                      nn.Linear(width, width))
        nn.init.zeros_(self.step_mlp[2].weight)   # starts as the teacher's velocity
        nn.init.zeros_(self.step_mlp[2].bias)

    @classmethod
    def from_teacher(cls, head: FlowHead) -> "FewStepHead":
        """A student with the shapes of ``head`` and a copy of its weights."""
        cond_dim = head.cond_proj.in_features
        s = cls(head.token_dim, cond_dim, head.in_proj.out_features, len(head.blocks),
                head.time_embed)
        s.net.load_state_dict(head.state_dict())
        return s.to(next(head.parameters()).device)

    def step_embedding(self, d: Tensor) -> Tensor:
        """Step sizes d (N,) in (0, 1] -> (N, W) embedding added to the head's y."""
        return self.step_mlp(timestep_embedding(d, self.net.time_embed))

    def average_velocity(self, x: Tensor, tau: Tensor, d: Tensor, cond: Tensor) -> Tensor:
        """x (N, D) at flow time tau (N,), step d (N,), cond (N, C) -> u (N, D)."""
        return self.net.velocity(x, tau, cond, extra=self.step_embedding(d).to(x.dtype))

    def sample(self, x0: Tensor, cond: Tensor, steps: int = 1) -> Tensor:
        """Noise x0 (N, D) -> data-side x1 (N, D) in ``steps`` uniform steps."""
        return jump(lambda x, t, d: self.average_velocity(x, t, d, cond), x0, steps)

    def flops_per_eval(self) -> int:
        """Multiply-adds x 2 of one evaluation of one row (the step MLP runs once per step
        size, not per row, and is left out)."""
        return self.net.flops_per_eval()


def jump(u, x0: Tensor, steps: int) -> Tensor:
    """``steps`` uniform jumps x ← x + d · u(x, τ, d) from τ = 0 to 1 (d = 1 / steps);
    ``u(x (N, D), tau (N,), d (N,)) -> (N, D)``."""
    n, d = x0.shape[0], 1.0 / steps
    x = x0
    for k in range(steps):
        tau = torch.full((n,), k * d, device=x0.device, dtype=x0.dtype)
        x = x + d * u(x, tau, torch.full_like(tau, d))
    return x
