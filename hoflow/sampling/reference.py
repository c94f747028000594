"""A straightforward reference sampler written to the paper's description as MARDM implements
it (``neu-vi/MARDM:models/MARDM.py`` ``generate``; see ``shared/reference/anchors.md`` §1b).
It exists to be measured against :func:`hoflow.sampling.sample_tokens`, not to be used:

* schedule ``n_i = max(1, round(L cos(π/2 · i/(T−1))))`` masked before iteration i (its first
  iteration re-masks every token, so that work is wasted);
* two separate backbone passes per iteration (conditional, then text-dropped unconditional);
* the flow head on EVERY masked token at every iteration, all but the finalised ones thrown
  away (re-masked) afterwards;
* fp32; fresh noise for every head call unless ``noise`` is given (then each position always
  starts from its own noise, which makes outputs comparable with the fast sampler);
* ODE: torchdiffeq dopri5 with SiT's tolerances when installed, else Euler with 50 steps.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from hoflow.sampling.ode import integrate
from hoflow.sampling.sampler import SampleOutput


def mardm_counts(length: int, iterations: int) -> list[int]:
    """Masked counts before each iteration, then 0: MARDM's ``round(cos(π/2 i/(T−1)) L)``."""
    if iterations == 1:
        return [length, 0]
    c = [max(1, round(math.cos(0.5 * math.pi * i / (iterations - 1)) * length))
         for i in range(iterations)]
    return c + [0]


def default_reference_solver() -> tuple[str, int]:
    """('dopri5', 0) when torchdiffeq is installed (SiT's default), else ('euler', 50)."""
    try:
        import torchdiffeq  # noqa: F401
        return "dopri5", 0
    except ImportError:
        return "euler", 50


@torch.no_grad()
def reference_sample_tokens(model, e_text: Tensor, e_bps: Tensor, *, iterations: int = 18,
                            cfg: float = 1.5, solver: str | None = None,
                            steps: int | None = None, generator: torch.Generator | None = None,
                            noise: Tensor | None = None, orders: Tensor | None = None
                            ) -> SampleOutput:
    """MARDM-style sampling; same inputs and output type as ``sample_tokens``."""
    if solver is None:
        solver, steps = default_reference_solver()
    c = model.cfg
    B, L, D = e_text.shape[0], c.num_tokens, c.token_dim
    dev = e_text.device
    if orders is None:
        orders = torch.argsort(torch.rand(B, L, generator=generator), dim=1)
    orders = orders.to(dev)
    ranks = torch.empty_like(orders)
    ranks.scatter_(1, orders, torch.arange(L, device=dev).expand(B, L))
    tokens = torch.zeros(B, L, D, device=dev)
    drop = torch.ones(B, dtype=torch.bool, device=dev)
    counts = mardm_counts(L, iterations)
    head_rows = passes = 0
    for it in range(len(counts) - 1):
        n_cur, n_next = counts[it], counts[it + 1]
        masked = ranks < n_cur
        h_c = model.context(tokens, masked, e_text, e_bps)                  # pass 1
        h_u = model.context(tokens, masked, e_text, e_bps, drop)            # pass 2
        passes += 2
        idx = masked.nonzero(as_tuple=False)                                # host sync
        hc, hu = h_c[idx[:, 0], idx[:, 1]], h_u[idx[:, 0], idx[:, 1]]
        if noise is not None:
            x0 = noise.to(dev)[idx[:, 0], idx[:, 1]]
        else:
            x0 = torch.randn(len(idx), D, generator=generator).to(dev)
        hh = torch.cat([hc, hu])

        def vel(x: Tensor, tau: Tensor) -> Tensor:
            v = model.head.velocity(torch.cat([x, x]), torch.cat([tau, tau]), hh)
            vc, vu = v.chunk(2)
            return vu + cfg * (vc - vu)
        res = integrate(vel, x0, steps=steps or 50, solver=solver)
        head_rows += res.nfe * 2 * len(idx)
        pred = torch.zeros(B, L, D, device=dev)
        pred[idx[:, 0], idx[:, 1]] = res.x
        keep = (ranks >= n_next) & masked                                    # finalised now
        tokens = torch.where(keep[..., None], pred, tokens)
    return SampleOutput(tokens, head_rows, passes, len(counts) - 1)
