"""Iterative unmasking sampler for the MAR + flow-head model.

* :mod:`.sampler` — ``sample_tokens`` (CFG in one batch, head only on finalised tokens) and
  :class:`FastSampler`, the path the pipeline runs (``sample_tokens`` + the fused head)
* :mod:`.fused_head` — the head's velocity with one modulation matmul, bf16 / prepacked; and
  the few-step head's fused jumps (:class:`~hoflow.sampling.fused_head.FusedFewStep`)
* :mod:`.schedule` — cosine reveal schedule and per-sample priority orders
* :mod:`.ode` — fixed-step Euler / midpoint / Heun and optional torchdiffeq dopri5

Tokens become motion through :mod:`hoflow.models.codec`.
"""

from hoflow.sampling.ode import integrate
from hoflow.sampling.sampler import FastSampler, SampleOutput, sample_tokens
from hoflow.sampling.schedule import mask_counts, random_orders

__all__ = ["integrate", "FastSampler", "SampleOutput", "sample_tokens", "mask_counts",
           "random_orders"]
