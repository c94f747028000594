"""Evaluation metrics: per-frame interaction metrics (IV, ID, CR, penetrating) under two named
protocols ('exact', 'latenthoi'; see :mod:`hoflow.metrics.protocols`), sequence reductions
(IVU, Phy), diversity (SD), reconstruction errors, and motion-file evaluation.

>>> from hoflow.metrics import frame_metrics
>>> m = frame_metrics(hand_v, hand.sealed_faces(), obj_v, obj_f)   # metres in
>>> m.volume_cm3, m.depth_cm, m.contact_ratio, m.penetrating       # (N,) arrays
"""

from hoflow.metrics.contact import (FrameMetrics, ObjectEvaluator, frame_metrics,
                                    frame_metrics_posed)
from hoflow.metrics.protocols import PROTOCOLS, Protocol, get_protocol

__all__ = ["frame_metrics", "frame_metrics_posed", "FrameMetrics", "ObjectEvaluator",
           "PROTOCOLS", "Protocol", "get_protocol"]
