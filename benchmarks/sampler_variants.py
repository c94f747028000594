"""Sampler variants that exist to be measured against the production sampler
(:class:`hoflow.sampling.FastSampler`), not to be used: the benchmarks time them and the
tests compare them with it.

**LeverSampler** — the production path with each speed lever switchable on its own:

* ``fused=False``: the model's own ``head.velocity`` instead of the fused head;
* ``cfg_batched=False``: two separate backbone and head passes for CFG (cond, then uncond);
* ``host_sync=True``: one device->host read per head evaluation (what an adaptive solver's
  step-size control does);
* ``backbone_precision``: the MAR backbone's autocast dtype apart from the head's (fp32
  backbone + all-bf16 head: token error 0.00277 on the paper preset; the head's rounding
  dominates);
* ``compile=True``: ``torch.compile`` of the velocity function (falls back to eager, with
  :attr:`LeverSampler.compile_error` set, if compilation fails); :attr:`compile_seconds`
  reports the first-call cost separately;
* ``prepack`` / ``fused_head``: oneDNN prepacking off, or another sampler's fused head reused.

With every switch at its default it runs exactly what ``FastSampler`` runs (a test checks
the tokens are bit-identical).

**reference_sample_tokens** — a straightforward reference sampler written to the paper's
description as MARDM implements it (``neu-vi/MARDM:models/MARDM.py`` ``generate``; see
``shared/reference/anchors.md`` §1b):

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
import time
from typing import Iterator

import torch
from torch import Tensor, nn

from hoflow.errors import InputError
from hoflow.sampling.fused_head import PRECISIONS, FusedHeadVelocity
from hoflow.sampling.ode import integrate
from hoflow.sampling.sampler import SampleOutput, sample_tokens

# =============================================================================================
# Lever switches: views of the model handed to sample_tokens
# =============================================================================================


class _HeadView:
    """``.velocity`` as sample_tokens calls it, with the lever switches applied."""

    def __init__(self, velocity, cfg_batched: bool, host_sync: bool):
        self._velocity, self.cfg_batched, self.host_sync = velocity, cfg_batched, host_sync
        self.evals = 0

    def velocity(self, x: Tensor, tau: Tensor, cond: Tensor) -> Tensor:
        self.evals += 1
        if self.cfg_batched:
            v = self._velocity(x, tau, cond)
        else:   # cond / uncond rows (sample_tokens stacks them as halves) in two calls
            n = x.shape[0] // 2
            v = torch.cat([self._velocity(x[:n], tau[:n], cond[:n]),
                           self._velocity(x[n:], tau[n:], cond[n:])])
        if self.host_sync:
            float(v.abs().amax())           # an adaptive solver's error norm read on the host
        return v


class _MarView(nn.Module):
    """The MAR backbone, optionally run as two half-batch passes (CFG lever off) and
    optionally under its own precision (a PRECISIONS key; None = the sampler's autocast)."""

    def __init__(self, mar: nn.Module, batched: bool, precision: str | None = None):
        super().__init__()
        self.mar, self.batched, self.precision = mar, batched, precision

    def forward(self, tokens: Tensor, masked: Tensor, c: Tensor) -> Tensor:
        if self.precision is None:
            return self._forward(tokens, masked, c)
        dtype = PRECISIONS[self.precision]
        if dtype is None:   # fp32 backbone: inputs may come from the autocast region
            tokens, c = tokens.float(), c.float()
        with torch.autocast(tokens.device.type, dtype=dtype or torch.float32,
                            enabled=dtype is not None):
            return self._forward(tokens, masked, c)

    def _forward(self, tokens: Tensor, masked: Tensor, c: Tensor) -> Tensor:
        if self.batched or tokens.shape[0] % 2:
            return self.mar(tokens, masked, c)
        n = tokens.shape[0] // 2
        return torch.cat([self.mar(tokens[:n], masked[:n], c[:n]),
                          self.mar(tokens[n:], masked[n:], c[n:])])


class _ModelView:
    """Duck-typed FlowModel for sample_tokens: cfg, cond, mar, head.velocity, parameters()."""

    def __init__(self, model: nn.Module, head: _HeadView, mar: nn.Module):
        self.cfg, self.cond, self.mar, self.head, self._model = model.cfg, model.cond, mar, \
            head, model

    def parameters(self) -> Iterator[nn.Parameter]:
        return self._model.parameters()


# =============================================================================================
# The lever sampler
# =============================================================================================


class LeverSampler:
    """:class:`hoflow.sampling.FastSampler` with every lever switchable (module docstring).

    Args:
        model: a FlowModel in fp32 (eval mode is set here).
        precision: 'fp32' | 'bf16' | 'fp16' (autocast dtype; the ODE state stays fp32).
        fused: use :class:`FusedHeadVelocity` (else the model's own ``head.velocity``).
        compile / compile_mode: ``torch.compile`` the velocity function (mode e.g.
            'reduce-overhead' = CUDA graphs on GPU).
        cfg_batched / host_sync: lever switches, see the module docstring.
        prepack: oneDNN-prepacked head weights (default: on CPU without compile).
        fused_head: reuse another sampler's :class:`FusedHeadVelocity` (same model and
            precision) instead of building a new weight copy.
        backbone_precision: the MAR backbone's autocast dtype if it should differ from the
            head's ('fp32' | 'bf16' | 'fp16'; default: ``precision``).
    """

    def __init__(self, model: nn.Module, *, precision: str = "bf16", fused: bool = True,
                 compile: bool = False, compile_mode: str | None = None,
                 cfg_batched: bool = True, host_sync: bool = False,
                 fused_head: FusedHeadVelocity | None = None, prepack: bool | None = None,
                 backbone_precision: str | None = None):
        for name, value in (("--precision", precision),
                            ("--backbone-precision", backbone_precision or precision)):
            if value not in PRECISIONS:
                raise InputError(name, None, f"one of {sorted(PRECISIONS)}", got=repr(value))
        self.model = model.eval()
        self.precision, self.dtype = precision, PRECISIONS[precision]
        self.device = next(model.parameters()).device
        if fused:
            if prepack is None:
                prepack = self.device.type == "cpu" and not compile
            vel = fused_head or FusedHeadVelocity(model.head, self.dtype, prepack=prepack,
                                                  cache=not compile)
            self.fused_head = vel
        else:
            vel, self.fused_head = model.head.velocity, None
        self.compile_error: str | None = None
        self.compile_seconds: float | None = None
        self._compiled = compile
        self._eager = vel
        if compile:
            try:
                vel = torch.compile(vel, mode=compile_mode, dynamic=None)
            except Exception as e:   # noqa: BLE001 - report and fall back to eager
                self.compile_error = f"{type(e).__name__}: {e}"
                self._compiled = False
        self.head = _HeadView(vel, cfg_batched, host_sync)
        self.backbone_precision = backbone_precision or precision
        own = None if self.backbone_precision == precision else self.backbone_precision
        self.view = _ModelView(model, self.head, _MarView(model.mar, cfg_batched, own))

    def _autocast(self):
        return torch.autocast(self.device.type, dtype=self.dtype or torch.float32,
                              enabled=self.dtype is not None)

    @torch.no_grad()
    def sample(self, e_text: Tensor, e_bps: Tensor, **kwargs) -> SampleOutput:
        """Same keyword arguments as :func:`~hoflow.sampling.sample_tokens`."""
        with self._autocast():
            if self._compiled and self.compile_seconds is None:
                t0 = time.perf_counter()
                try:
                    out = sample_tokens(self.view, e_text, e_bps, **kwargs)
                except Exception as e:   # noqa: BLE001 - inductor missing a compiler, etc.
                    self.compile_error = f"{type(e).__name__}: {str(e).splitlines()[0][:200]}"
                    self._compiled = False
                    self.head._velocity = self._eager
                    out = sample_tokens(self.view, e_text, e_bps, **kwargs)
                if self.device.type == "cuda":
                    torch.cuda.synchronize(self.device)
                self.compile_seconds = time.perf_counter() - t0
            else:
                out = sample_tokens(self.view, e_text, e_bps, **kwargs)
        return SampleOutput(out.tokens.float(), out.head_rows, out.backbone_passes,
                            out.iterations)


# =============================================================================================
# MARDM-style reference
# =============================================================================================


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
