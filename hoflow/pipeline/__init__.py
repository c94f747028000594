"""Text + mesh -> hand-object motion: :class:`Pipeline` (loading and generation, ``core``)."""

from hoflow.pipeline.core import BUNDLED, GenerationStats, Pipeline, bundled_checkpoint

__all__ = ["BUNDLED", "GenerationStats", "Pipeline", "bundled_checkpoint"]
