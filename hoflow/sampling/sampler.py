"""The sampler: ``sample_tokens`` (iterative unmasking with classifier-free guidance and a flow
head) and :class:`FastSampler`, the path :meth:`hoflow.pipeline.Pipeline.generate_many` runs:
``sample_tokens`` with the head's velocity replaced by the fused (optionally bf16)
:class:`~hoflow.sampling.fused_head.FusedHeadVelocity`, under autocast.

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

    sampler = FastSampler(model, precision="bf16")
    out = sampler.sample(e_text, e_bps, iterations=18, cfg=1.5, solver="heun", steps=4)

The switches that only exist to measure the speed levers (two-pass CFG, host syncs, a
separate backbone precision, ``torch.compile``) and the MARDM-style reference sampler live in
``benchmarks/sampler_variants.py``; tests compare this sampler against them.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor, nn

from hoflow.errors import InputError
from hoflow.sampling.fused_head import PRECISIONS, FusedFewStep, FusedHeadVelocity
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
                  progress=None, counts: list[int] | None = None,
                  velocity=None, guide=None, flow_map=None) -> SampleOutput:
    """Generate token sequences for B conditions.

    Args:
        model: a :class:`hoflow.models.flow.mar.FlowModel` (``context`` + ``head.velocity``).
        e_text: (B, text_dim) text embeddings; e_bps: (B, bps_dim) BPS codes (metres).
        iterations: unmasking iterations T; cfg: guidance weight (1 = conditional only).
        solver / steps: ODE solver of the head ('euler', 'midpoint', 'heun', 'dopri5').
        generator: CPU generator for noise and orders (seeded per call for reproducibility).
        noise: optional (B, L, D) initial noise per position; orders: optional (B, L).
        progress: optional ``callable(done_iterations, total)`` (e.g. a tqdm update).
        counts: optional schedule override, masked counts [L, ..., 0] (e.g. MARDM's, to
            compare with the reference sampler of ``benchmarks/sampler_variants.py``).
        velocity: optional ``callable(x (N, D), tau (N,), cond (N, C)) -> (N, D)`` used in
            place of ``model.head.velocity`` (the same function, computed faster).
        guide: optional sampling-time guidance ``callable(it, total, tokens (B, L, D),
            final (B, L) bool) -> (B, L, D)``, called after iteration ``it`` of ``total``
            with the tokens so far (finalised ones set, the rest 0) and which are final; the
            returned values replace the final tokens (the others are kept) and are what the
            following iterations see (e.g. :class:`hoflow.sampling.guidance.PenetrationGuide`).
            None (default): no call, the result bit-identical to sampling without the hook.
        flow_map: optional few-step head ``callable(x0 (N, D), cond (N, C), steps) -> x1``
            (:class:`hoflow.models.flow.few_step.FewStepHead` ``.sample`` or its fused
            :class:`~hoflow.sampling.fused_head.FusedFewStep`), distilled *with* guidance:
            the backbone then runs on the conditional rows only, ``cfg`` / ``solver`` are
            not used (the weight is the distilled one) and ``steps`` is the student's.
    """
    cfgm = model.cfg
    head_velocity = model.head.velocity if velocity is None else velocity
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
    use_cfg = flow_map is None and (cfg != 1.0 or cfg_schedule != "constant")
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
        if flow_map is not None:   # guidance distilled into the student: no ODE, no CFG rows
            x1 = flow_map(x0, h, steps).reshape(B, k, D)
            head_rows += steps * x0.shape[0]
        elif use_cfg:
            hu = H[B:].gather(1, gidx).reshape(B * k, -1)
            hh = torch.cat([h, hu])

            def vel(x: Tensor, tau: Tensor, hh=hh, w=w) -> Tensor:
                v = head_velocity(torch.cat([x, x]), torch.cat([tau, tau]), hh)
                vc, vu = v.chunk(2)
                return vu + w * (vc - vu)
        else:
            def vel(x: Tensor, tau: Tensor, h=h) -> Tensor:
                return head_velocity(x, tau, h)
        if flow_map is None:
            res = integrate(vel, x0, steps=steps, solver=solver)
            head_rows += res.nfe * x0.shape[0] * (2 if use_cfg else 1)
            x1 = res.x.reshape(B, k, D)
        # keep only the finalised ones (the last n_cur - n_next of the slice)
        fin = pos[:, k - (n_cur - n_next):]
        tokens.scatter_(1, fin[..., None].expand(-1, -1, D), x1[:, k - (n_cur - n_next):])
        if guide is not None:
            final = (ranks >= n_next)[..., None]
            tokens = torch.where(final, guide(it, len(counts) - 1, tokens, final[..., 0])
                                 .to(tokens.dtype), tokens)
        if progress is not None:
            progress(it + 1, len(counts) - 1)
    return SampleOutput(tokens, head_rows, len(counts) - 1, len(counts) - 1)


class FastSampler:
    """The production sampling path for one :class:`~hoflow.models.flow.mar.FlowModel`:
    :func:`sample_tokens` with the fused head, under autocast to ``precision``.

    Args:
        model: a FlowModel in fp32 (eval mode is set here).
        precision: 'fp32' | 'bf16' | 'fp16' (autocast dtype of the backbone and the head's
            large matmuls; the ODE state, the CFG mix and the tokens stay fp32).
        prepack: oneDNN-prepacked head weights (default: on CPU).
        few_step: optional distilled :class:`~hoflow.models.flow.few_step.FewStepHead`;
            ``sample(..., distilled=True)`` then runs it (fused) instead of the ODE head.

    Build it once per model and precision (it holds the fused head's weight copy) and call
    :meth:`sample` repeatedly; rebuild it after the model's weights change.
    """

    def __init__(self, model: nn.Module, *, precision: str = "bf16", prepack: bool | None = None,
                 few_step: nn.Module | None = None):
        if precision not in PRECISIONS:
            raise InputError("--precision", None, f"one of {sorted(PRECISIONS)}",
                             got=repr(precision))
        self.model = model.eval()
        self.precision, self.dtype = precision, PRECISIONS[precision]
        self.device = next(model.parameters()).device
        if prepack is None:
            prepack = self.device.type == "cpu"
        self.fused_head = FusedHeadVelocity(model.head, self.dtype, prepack=prepack)
        self.few_step = None
        if few_step is not None:
            self.few_step = FusedFewStep(few_step.eval(), self.dtype, prepack=prepack)

    def autocast(self):
        """The autocast region the sampler runs in (disabled for fp32)."""
        return torch.autocast(self.device.type, dtype=self.dtype or torch.float32,
                              enabled=self.dtype is not None)

    @torch.no_grad()
    def sample(self, e_text: Tensor, e_bps: Tensor, distilled: bool = False,
               **kwargs) -> SampleOutput:
        """Same keyword arguments as :func:`sample_tokens`; tokens come back in fp32.
        ``distilled``: the few-step head (``steps`` = its steps per iteration)."""
        if distilled and self.few_step is None:
            raise InputError("--solver", None, "a checkpoint with a few-step head "
                             "(`hoflow train distill`) for 'distilled'", got="none in it")
        if distilled:
            kwargs["flow_map"] = self.few_step
        with self.autocast():
            out = sample_tokens(self.model, e_text, e_bps, velocity=self.fused_head, **kwargs)
        return SampleOutput(out.tokens.float(), out.head_rows, out.backbone_passes,
                            out.iterations)
