"""Iterative unmasking sampler for the MAR + flow-head model.

* :mod:`.schedule` — cosine reveal schedule and per-sample priority orders
* :mod:`.ode` — fixed-step Euler / midpoint / Heun and optional torchdiffeq dopri5
* :mod:`.sampler` — ``sample_tokens``: CFG in one batch, head only on finalised tokens
"""

from hoflow.sampling.ode import integrate
from hoflow.sampling.sampler import SampleOutput, sample_tokens
from hoflow.sampling.schedule import mask_counts, random_orders

__all__ = ["integrate", "SampleOutput", "sample_tokens", "mask_counts", "random_orders"]
