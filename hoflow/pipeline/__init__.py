"""Text + mesh -> hand-object motion: :class:`Pipeline` (loading and generation, ``core``) and
a run written to a folder (``outputs``: motion files, metrics.json, viewer page)."""

__all__ = ["BUNDLED", "GenerationStats", "Pipeline", "bundled_checkpoint"]


def __getattr__(name: str):
    # Lazy, so `import hoflow.pipeline.outputs` (the CLI's output checks, before the model
    # loads) does not import torch.
    if name in __all__:
        from hoflow.pipeline import core
        return getattr(core, name)
    raise AttributeError(f"module 'hoflow.pipeline' has no attribute {name!r}")
