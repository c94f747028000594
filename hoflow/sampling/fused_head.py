"""The flow head's velocity with all AdaLN modulations in one matmul, optionally in bf16 / fp16:
what :class:`hoflow.sampling.sampler.FastSampler` evaluates in place of ``FlowHead.velocity``.

* **Fused modulations.** The 16 per-block AdaLN modulations of the head depend only on
  ``y = t_emb + cond_proj(h)``, not on the residual stream, so all of them (and the final
  layer's) come from ONE matmul with the stacked weights (1 kernel instead of depth + 1; the
  same FLOPs). The time embedding is computed for one row and broadcast, because the
  fixed-step solvers pass the same τ to every row; ``cond_proj(h)`` is computed once per
  iteration (not per ODE evaluation) and the time MLP once per τ of the grid (CPU).
* **Low precision** (``weight_dtype=torch.bfloat16``, under the sampler's autocast): the
  head's weights are pre-cast once to bf16 copies, so no per-call weight cast is paid; the
  token-sized input / output projections and the condition / time layers stay fp32
  (:data:`FP32_LAYERS`, < 2 % of the weights). Measured on the paper preset (T = 18, Heun 4,
  random weights): token error against a fine-step solution 0.00299 with an all-bf16 head,
  0.00249 with these layers in fp32 (fp32 everywhere: 0.00198).
* **Prepacking** (CPU default): the weights are reordered once into oneDNN's blocked layout,
  so a linear over a few rows does not re-block the weight on every call.

Tolerance (tests/sampling/test_fast_sampler.py): the fp32 fused head equals ``FlowHead.velocity`` to
1e-5; bf16 sampling is within 5 % relative token RMS of fp32 on the tiny preset.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn
from torch.nn import functional as F

from hoflow.models.flow.head import FlowHead, modulate, timestep_embedding

PRECISIONS = {"fp32": None, "bf16": torch.bfloat16, "fp16": torch.float16}
# Head layers kept in fp32 under bf16 / fp16: the token-sized input and output projections
# (the velocity itself would otherwise carry bf16's 2^-8 relative rounding into every ODE
# step), the once-per-iteration condition projection and the cached time MLP. Together
# < 2 % of the head's weights; the depth x (modulation + MLP) matmuls stay low precision.
FP32_LAYERS = ("in", "out", "cond", "t0", "t2")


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
        """Whether the weights are oneDNN-prepacked (False: plain ``F.linear``)."""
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

    def forward(self, x: Tensor, tau: Tensor, cond: Tensor,
                extra: Tensor | None = None) -> Tensor:
        """x (N, D) fp32 at flow time tau (N,), cond (N, C) -> velocity (N, D) fp32;
        ``extra`` (N or 1, W): added to y, as in ``FlowHead.velocity``."""
        # every _linear casts its input to the layer's stored dtype (FP32_LAYERS: fp32)
        y = self._time_features(tau) + self._cond_features(cond)
        if extra is not None:
            y = y + extra.float()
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


class FusedFewStep(nn.Module):
    """The few-step head's jumps (:class:`hoflow.models.flow.few_step.FewStepHead`) with the
    teacher-shaped network evaluated by :class:`FusedHeadVelocity` (fused modulations,
    optional bf16, prepacked weights) and the step embedding computed once per step size.

    ``forward(x0 (N, D), cond (N, C), steps) -> x1 (N, D)``; rebuild after weight changes."""

    def __init__(self, student, weight_dtype: torch.dtype | None = None, prepack: bool = False):
        super().__init__()
        self.student = student
        self.velocity = FusedHeadVelocity(student.net, weight_dtype, prepack=prepack)
        self._steps: dict[float, Tensor] = {}

    def _step_features(self, d: Tensor) -> Tensor:
        key = float(d[0])
        if key not in self._steps:
            with torch.autocast(d.device.type, enabled=False):
                self._steps[key] = self.student.step_embedding(d[:1].float()).float()
        return self._steps[key]

    def forward(self, x0: Tensor, cond: Tensor, steps: int) -> Tensor:
        """Noise x0 (N, D) -> x1 (N, D) in ``steps`` jumps given cond (N, C)."""
        from hoflow.models.flow.few_step import jump

        return jump(lambda x, t, d: self.velocity(x, t, cond, extra=self._step_features(d)),
                    x0, steps)
