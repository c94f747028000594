"""``sample_tokens``: iterative unmasking with classifier-free guidance and a flow head.

Per sample: a random priority order fixed across iterations; the cosine schedule of
:func:`~hoflow.sampling.schedule.mask_counts` says how many tokens stay masked after each
iteration. At each iteration the MAR transformer runs once on [conditional ‖ unconditional]
rows (one batched pass for CFG), and the ODE head is evaluated **only on the tokens finalised
in that iteration**. MARDM (and so, evidently, HO-Flow) runs the head on every masked token
and then re-masks all but the finalised ones; a token's sample depends only on its own
context row and its own noise, so both give the same tokens (with the same noise per
position) at a fraction of the cost — ``finalised_only=False`` runs the wasteful variant and a
test shows they agree. The noise of every (sample, position) is drawn once up front, so the
result does not depend on which iteration a token is revealed in.

No host synchronisation inside the loop: which positions to finalise comes from slicing the
order tensor with Python integers known in advance.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from hoflow.sampling.ode import integrate
from hoflow.sampling.schedule import guidance_weights, mask_counts, random_orders


@dataclass
class SampleOutput:
    """Generated tokens and the work it took."""

    tokens: Tensor           # (B, L, D) generated tokens
    head_rows: int           # head evaluations counted in rows x NFE (CFG rows included)
    backbone_passes: int     # MAR forward passes (each over 2B rows with CFG)
    iterations: int          # iterations actually run (min(T, L))


@torch.no_grad()
def sample_tokens(model, e_text: Tensor, e_bps: Tensor, *, iterations: int = 18,
                  cfg: float = 1.5, solver: str = "heun", steps: int = 8,
                  generator: torch.Generator | None = None, noise: Tensor | None = None,
                  orders: Tensor | None = None, finalised_only: bool = True,
                  cfg_schedule: str = "constant", num_tokens: int | None = None,
                  progress=None, counts: list[int] | None = None) -> SampleOutput:
    """Generate token sequences for B conditions.

    Args:
        model: a :class:`hoflow.models.mar.FlowModel` (``context`` + ``head.velocity``).
        e_text: (B, text_dim) text embeddings; e_bps: (B, bps_dim) BPS codes (metres).
        iterations: unmasking iterations T; cfg: guidance weight (1 = conditional only).
        solver / steps: ODE solver of the head ('euler', 'midpoint', 'heun', 'dopri5').
        generator: CPU generator for noise and orders (seeded per call for reproducibility).
        noise: optional (B, L, D) initial noise per position; orders: optional (B, L).
        progress: optional ``callable(done_iterations, total)`` (e.g. a tqdm update).
        counts: optional schedule override, masked counts [L, ..., 0] (e.g. MARDM's, to
            compare with :mod:`hoflow.sampling.reference` on equal terms).
    """
    cfgm = model.cfg
    B = e_text.shape[0]
    L = num_tokens or cfgm.num_tokens
    D = cfgm.token_dim
    dev = e_text.device
    dtype = next(model.parameters()).dtype
    if noise is None:
        noise = torch.randn(B, L, D, generator=generator)
    if orders is None:
        orders = random_orders(B, L, generator)
    noise, orders = noise.to(dev, dtype), orders.to(dev)
    e_text, e_bps = e_text.to(dtype), e_bps.to(dtype)
    use_cfg = cfg != 1.0 or cfg_schedule != "constant"
    if use_cfg:
        e_text_in, e_bps_in = torch.cat([e_text, e_text]), torch.cat([e_bps, e_bps])
        drop = torch.cat([torch.zeros(B, dtype=torch.bool, device=dev),
                          torch.ones(B, dtype=torch.bool, device=dev)])
    else:
        e_text_in, e_bps_in, drop = e_text, e_bps, None
    # The constant part of the condition is computed once, not per iteration.
    c = model.cond(e_text_in, e_bps_in, drop)

    counts = mask_counts(L, iterations) if counts is None else list(counts)
    weights = guidance_weights(counts, cfg, cfg_schedule)
    tokens = torch.zeros(B, L, D, device=dev, dtype=dtype)
    ranks = torch.empty_like(orders)
    ranks.scatter_(1, orders, torch.arange(L, device=dev).expand(B, L))
    head_rows = 0
    for it in range(len(counts) - 1):
        n_cur, n_next = counts[it], counts[it + 1]
        if n_cur == n_next:       # a wasted iteration of another schedule: nothing finalised
            continue
        masked = ranks < n_cur                                         # (B, L)
        tok_in = torch.cat([tokens, tokens]) if use_cfg else tokens
        m_in = torch.cat([masked, masked]) if use_cfg else masked
        H = model.mar(tok_in, m_in, c)                                 # (rows, L, hidden)
        lo = n_next if finalised_only else 0
        pos = orders[:, lo:n_cur]                                      # (B, k) positions
        k = pos.shape[1]
        gidx = pos[..., None].expand(B, k, H.shape[-1])
        h = H[:B].gather(1, gidx).reshape(B * k, -1)
        x0 = noise.gather(1, pos[..., None].expand(B, k, D)).reshape(B * k, D)
        w = weights[it]
        if use_cfg:
            hu = H[B:].gather(1, gidx).reshape(B * k, -1)
            hh = torch.cat([h, hu])

            def vel(x: Tensor, tau: Tensor, hh=hh, w=w) -> Tensor:
                v = model.head.velocity(torch.cat([x, x]), torch.cat([tau, tau]), hh)
                vc, vu = v.chunk(2)
                return vu + w * (vc - vu)
        else:
            def vel(x: Tensor, tau: Tensor, h=h) -> Tensor:
                return model.head.velocity(x, tau, h)
        res = integrate(vel, x0, steps=steps, solver=solver)
        head_rows += res.nfe * x0.shape[0] * (2 if use_cfg else 1)
        x1 = res.x.reshape(B, k, D)
        # keep only the finalised ones (the last n_cur - n_next of the slice)
        fin = pos[:, k - (n_cur - n_next):]
        tokens.scatter_(1, fin[..., None].expand(-1, -1, D), x1[:, k - (n_cur - n_next):])
        if progress is not None:
            progress(it + 1, len(counts) - 1)
    return SampleOutput(tokens, head_rows, len(counts) - 1, len(counts) - 1)
