"""Speed levers on top of :func:`hoflow.sampling.sample_tokens` (same algorithm, same output
type, same arguments), each switchable on its own so the benchmarks can measure them:

* ``precision="bf16"``: backbone and head under ``torch.autocast`` to bfloat16 (AMX on recent
  Xeons, tensor cores on GPUs); the ODE state, the CFG mix and the tokens stay fp32. The
  head's weights are pre-cast once to bf16 copies, so no per-call weight cast is paid;
  the token-sized input / output projections and the condition / time layers stay fp32
  (:data:`FP32_LAYERS`, < 2 % of the weights). Measured on the paper preset (T = 18, Heun 4,
  random weights): token error against a fine-step solution 0.00299 with an all-bf16 head,
  0.00249 with these layers in fp32 (fp32 everywhere: 0.00198). ``backbone_precision``
  sets the MAR backbone's dtype apart (fp32 backbone + all-bf16 head: 0.00277; the head's
  rounding dominates).
* ``fused=True``: the 16 per-block AdaLN modulations of the head depend only on
  ``y = t_emb + cond_proj(h)``, not on the residual stream, so all of them (and the final
  layer's) come from ONE matmul with the stacked weights (1 kernel instead of depth + 1; the
  same FLOPs). The time embedding is computed for one row and broadcast, because the
  fixed-step solvers pass the same τ to every row; ``cond_proj(h)`` is computed once per
  iteration (not per ODE evaluation) and the time MLP once per τ of the grid (CPU).
* ``prepack`` (CPU default): the fused head's weights are reordered once into oneDNN's
  blocked layout, so a linear over a few rows does not re-block the weight on every call.
* ``compile=True``: ``torch.compile`` of the (fused) velocity function after construction;
  :attr:`FastSampler.compile_seconds` reports the first-call cost separately.
* ``cfg_batched=False`` / ``host_sync=True`` exist only to measure those levers by turning them
  OFF: two separate backbone and head passes for CFG, and one device->host read per head
  evaluation (what an adaptive solver's step-size control does).

The fast path keeps everything else of ``sample_tokens``: head only on finalised tokens, one
noise draw per position up front, no host synchronisation inside the loop.

    sampler = FastSampler(model, precision="bf16")
    out = sampler.sample(e_text, e_bps, iterations=18, cfg=1.5, solver="heun", steps=4)

Tolerance (tests/test_fast_sampler.py): fp32 fused == ``sample_tokens`` to 1e-4 relative RMS;
bf16 to 5 % relative token RMS on the tiny preset.
"""

from __future__ import annotations

import time
from typing import Iterator

import torch
from torch import Tensor, nn
from torch.nn import functional as F

from hoflow.errors import InputError
from hoflow.models.flow_head import FlowHead, modulate, timestep_embedding
from hoflow.sampling.sampler import SampleOutput, sample_tokens

PRECISIONS = {"fp32": None, "bf16": torch.bfloat16, "fp16": torch.float16}
# Head layers kept in fp32 under bf16 / fp16: the token-sized input and output projections
# (the velocity itself would otherwise carry bf16's 2^-8 relative rounding into every ODE
# step), the once-per-iteration condition projection and the cached time MLP. Together
# < 2 % of the head's weights; the depth x (modulation + MLP) matmuls stay low precision.
FP32_LAYERS = ("in", "out", "cond", "t0", "t2")


# =============================================================================================
# Fused head
# =============================================================================================


class FusedHeadVelocity(nn.Module):
    """The same function as ``FlowHead.velocity`` with all AdaLN modulations in one matmul.

    Holds a snapshot of the head's weights (stacked modulation weights are a copy; the other
    layers are shared with ``head``), optionally cast to ``weight_dtype``. Rebuild it after
    the head's weights change.
    """

    def __init__(self, head: FlowHead, weight_dtype: torch.dtype | None = None,
                 uniform_tau: bool = True, prepack: bool = False, cache: bool = True):
        super().__init__()
        # cache: reuse cond_proj / time-MLP results (eager only: not under torch.compile)
        self.cache = cache
        self._cond_key: Tensor | None = None
        self._cond_val: Tensor | None = None
        self._cond_version = -1
        self._time_cache: dict = {}
        self.head, self.uniform_tau = head, uniform_tau
        self.width = head.in_proj.out_features
        adas = [blk.ada[1] for blk in head.blocks] + [head.final_ada[1]]
        w = torch.cat([a.weight.detach() for a in adas], 0)          # (depth*3W + 2W, W)
        b = torch.cat([a.bias.detach() for a in adas], 0)
        self.dtype = weight_dtype
        self.register_buffer("mod_w", self._stored(w, "mod"))
        self.register_buffer("mod_b", self._stored(b, "mod"))
        # weight copies of the remaining linears in their compute dtype (autocast would cast
        # them on every call otherwise)
        names = {"in": head.in_proj, "t0": head.time_mlp[0], "t2": head.time_mlp[2],
                 "cond": head.cond_proj, "out": head.out}
        for i, blk in enumerate(head.blocks):
            names[f"m{i}a"], names[f"m{i}b"] = blk.mlp[0], blk.mlp[2]
        for k, m in names.items():
            self.register_buffer(f"w_{k}", self._stored(m.weight.detach(), k))
            self.register_buffer(f"b_{k}", self._stored(m.bias.detach(), k))
        # oneDNN-prepacked weights (CPU): at a few rows per call a plain linear re-reads and
        # re-blocks the weight every call; a prepacked one is ~3x faster (not buffers: opaque
        # mkldnn tensors, rebuilt on this object only)
        self._packed: dict[str, Tensor] = {}
        if prepack:
            try:
                for k in list(names) + ["mod"]:
                    w = self.mod_w if k == "mod" else getattr(self, f"w_{k}")
                    self._packed[k] = torch.ops.mkldnn._reorder_linear_weight(w, 4)
            except Exception:   # noqa: BLE001 - no oneDNN build / op: plain linears
                self._packed = {}

    def _stored(self, t: Tensor, key: str) -> Tensor:
        """A weight of layer ``key`` in the dtype it is kept in (FP32_LAYERS stay fp32)."""
        return t if self.dtype is None or key in FP32_LAYERS else t.to(self.dtype)

    def _cond_features(self, cond: Tensor) -> Tensor:
        """cond_proj(cond); cached while the SAME tensor object comes back (the sampler passes
        one context tensor to every ODE evaluation of an iteration)."""
        if self.cache and self._cond_key is cond and self._cond_version == cond._version:
            return self._cond_val
        val = self._linear(cond, "cond")
        if self.cache:     # the version counter catches in-place changes of the same tensor
            self._cond_key, self._cond_val, self._cond_version = cond, val, cond._version
        return val

    def _time_features(self, tau: Tensor) -> Tensor:
        """time_mlp(embedding(τ)): one row for a uniform τ, cached per τ value on CPU (the
        fixed-step grid repeats every iteration; a host read is free there, not on GPUs)."""
        t = tau[:1] if self.uniform_tau else tau       # fixed-step solvers: one τ for all rows
        key = None
        if self.cache and self.uniform_tau and tau.device.type == "cpu":
            key = float(t[0])
            if key in self._time_cache:
                return self._time_cache[key]
        temb = timestep_embedding(t, self.head.time_embed)
        val = self._linear(F.silu(self._linear(temb, "t0")), "t2")
        if key is not None:
            self._time_cache[key] = val
        return val

    @property
    def prepacked(self) -> bool:
        return bool(self._packed)

    def _linear(self, x: Tensor, key: str) -> Tensor:
        """Layer ``key`` on ``x`` cast to the layer's stored dtype."""
        bias = self.mod_b if key == "mod" else getattr(self, f"b_{key}")
        x = x.to(bias.dtype)
        if self.dtype is not None and bias.dtype == torch.float32:
            with torch.autocast(x.device.type, enabled=False):   # autocast would cast to bf16
                return self._linear_raw(x, key, bias)
        return self._linear_raw(x, key, bias)

    def _linear_raw(self, x: Tensor, key: str, bias: Tensor) -> Tensor:
        if self._packed:
            return torch.ops.mkldnn._linear_pointwise(x.contiguous(), self._packed[key], bias,
                                                     "none", [], "")
        w = self.mod_w if key == "mod" else getattr(self, f"w_{key}")
        return F.linear(x, w, bias)

    def forward(self, x: Tensor, tau: Tensor, cond: Tensor) -> Tensor:
        """x (N, D) fp32 at flow time tau (N,), cond (N, C) -> velocity (N, D) fp32."""
        # every _linear casts its input to the layer's stored dtype (FP32_LAYERS: fp32)
        y = self._time_features(tau) + self._cond_features(cond)
        mods = self._linear(F.silu(y), "mod")                          # (N, depth*3W + 2W)
        W = self.width
        # the residual stream and the norms stay fp32; only the matmuls run low precision
        # (a bf16 residual stream roughly doubles the token error at 16 blocks)
        h = self._linear(x, "in").float()
        for i, blk in enumerate(self.head.blocks):
            shift, scale, gate = mods[:, 3 * W * i: 3 * W * (i + 1)].chunk(3, dim=-1)
            u = modulate(F.layer_norm(h, (W,), eps=blk.norm.eps), shift, scale)
            h = h + gate * self._linear(F.silu(self._linear(u, f"m{i}a")), f"m{i}b")
        shift, scale = mods[:, 3 * W * len(self.head.blocks):].chunk(2, dim=-1)
        u = modulate(F.layer_norm(h, (W,), eps=self.head.final_norm.eps), shift, scale)
        return self._linear(u, "out").to(x.dtype)


# =============================================================================================
# Model view handed to sample_tokens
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
# The sampler
# =============================================================================================


class FastSampler:
    """Reusable fast sampling path for one :class:`~hoflow.models.mar.FlowModel`.

    Args:
        model: a FlowModel in fp32 (eval mode is set here).
        precision: 'fp32' | 'bf16' | 'fp16' (autocast dtype; the ODE state stays fp32).
        fused: use :class:`FusedHeadVelocity` (else the model's own ``head.velocity``).
        compile: ``torch.compile`` the velocity function (falls back to eager, with
            :attr:`compile_error` set, if compilation fails).
        compile_mode: passed to torch.compile (e.g. 'reduce-overhead' = CUDA graphs on GPU).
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


@torch.no_grad()
def fast_sample_tokens(model, e_text: Tensor, e_bps: Tensor, *, precision: str = "bf16",
                       fused: bool = True, **kwargs) -> SampleOutput:
    """One-shot :class:`FastSampler` call (builds the fused weight copy each time; keep a
    FastSampler to sample repeatedly). Other keyword arguments as ``sample_tokens``."""
    return FastSampler(model, precision=precision, fused=fused).sample(e_text, e_bps, **kwargs)
