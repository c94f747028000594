"""The flow stage: a masked autoregressive transformer with a per-token flow-matching head.

* :mod:`.conditioning` — frozen text encoders (``get_text_encoder``) and the condition
  embedding ``c = W_text e_text + W_bps e_bps`` (:class:`ConditionEmbedding`)
* :mod:`.mar` — the MAR backbone and :class:`FlowModel` (condition + backbone + head)
* :mod:`.head` — :class:`FlowHead`, the SiT-style AdaLN MLP velocity ``v(x_τ, τ; h)``
* :mod:`.masking` — masked-modelling corruption for training (cosine ratio, BERT-style)
* :mod:`.few_step` — :class:`FewStepHead`, the distilled student that jumps along the guided
  flow in 1-4 steps (``hoflow train distill``)

Its sizes are :class:`hoflow.config.FlowConfig`; sampling lives in :mod:`hoflow.sampling`.
"""

from hoflow.models.flow.conditioning import ConditionEmbedding, get_text_encoder
from hoflow.models.flow.few_step import FewStepHead
from hoflow.models.flow.head import FlowHead
from hoflow.models.flow.mar import FlowModel

__all__ = ["FlowModel", "FlowHead", "FewStepHead", "ConditionEmbedding", "get_text_encoder"]
