"""Random-weight flow models, fixed inputs and FLOP counts for the sampling benchmarks
(:mod:`benchmarks.sampling`) and their tests. Speed does not depend on the weights, but the
velocity field must not be identically zero, nor oscillate in τ (see :func:`random_model`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import nn

from hoflow.config import get_flow_config
from hoflow.models.flow.mar import FlowModel


def random_model(preset: str, device: torch.device, seed: int = 0, **overrides) -> FlowModel:
    """A FlowModel with random weights for speed and solver-error measurements.

    * zero-initialised Linear layers (AdaLN modulations, the head's output) get small random
      values, so the velocity field is not identically zero;
    * the head's time-embedding weights on frequencies above ~10 rad per unit τ are damped
      (by (10/ω)²): DiT/SiT feed sin/cos(1000 τ ω_j) into the time MLP, and with random
      weights those fast components make the field oscillate in τ, so that no solver
      converges at its order — a trained flow's velocity is smooth in τ. Damping keeps the
      random field smooth in τ, which makes the solver-error comparison meaningful.
    """
    torch.manual_seed(seed)
    m = FlowModel(get_flow_config(preset, **overrides))
    g = torch.Generator().manual_seed(seed + 1)
    with torch.no_grad():
        for mod in m.modules():
            if isinstance(mod, nn.Linear) and not mod.weight.any():
                mod.weight.copy_(torch.randn(mod.weight.shape, generator=g)
                                 * (0.5 / mod.in_features ** 0.5))
                mod.bias.copy_(0.02 * torch.randn(mod.bias.shape, generator=g))
        half = m.head.time_embed // 2
        omega = 1000.0 * torch.exp(-math.log(10000.0) * torch.arange(half) / half)
        damp = torch.clamp(10.0 / omega, max=1.0) ** 2
        w = m.head.time_mlp[0].weight                    # (W, time_embed): [cos | sin] inputs
        w[:, :half] *= damp
        w[:, half:2 * half] *= damp
    return m.to(device).eval()


@dataclass
class Inputs:
    e_text: torch.Tensor
    e_bps: torch.Tensor
    noise: torch.Tensor      # (B, L, D) fixed noise per position
    orders: torch.Tensor     # (B, L) fixed priority orders


def make_inputs(model: FlowModel, batch: int, device: torch.device, seed: int = 0) -> Inputs:
    c = model.cfg
    g = torch.Generator().manual_seed(seed)
    return Inputs(torch.randn(batch, c.text_dim, generator=g).to(device),
                  torch.rand(batch, c.bps_dim, generator=g).mul(0.1).to(device),
                  torch.randn(batch, c.num_tokens, c.token_dim, generator=g),
                  torch.argsort(torch.rand(batch, c.num_tokens, generator=g), dim=1))


def backbone_pass_flops(model: FlowModel) -> int:
    """FLOPs of one MAR pass over ONE sequence, counted by torch's FlopCounterMode (matmuls and
    attention; the AdaLN modulation is computed once per sequence, not per token, which
    ``FlowModel.flops`` does not model)."""
    from torch.utils.flop_counter import FlopCounterMode

    c = model.cfg
    dev = next(model.parameters()).device
    with torch.no_grad(), FlopCounterMode(display=False) as fc:
        model.mar(torch.zeros(1, c.num_tokens, c.token_dim, device=dev),
                  torch.zeros(1, c.num_tokens, dtype=torch.bool, device=dev),
                  torch.zeros(1, c.hidden, device=dev))
    return int(fc.get_total_flops())


_PASS_FLOPS: dict[int, int] = {}


def seq_flops(model: FlowModel, head_rows: int, seq_passes: float, batch: int) -> float:
    """FLOPs per sequence: head rows x head.flops_per_eval() + backbone passes x one-pass
    FLOPs. ``seq_passes``: backbone passes over ONE sequence's rows (CFG: 2 per iteration)."""
    if id(model) not in _PASS_FLOPS:
        _PASS_FLOPS[id(model)] = backbone_pass_flops(model)
    return model.head.flops_per_eval() * head_rows / batch + _PASS_FLOPS[id(model)] * seq_passes
