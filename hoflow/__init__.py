"""hoflow: text- and mesh-conditioned 3D hand-object interaction motion generation.

An implementation of HO-Flow (an interaction-aware temporal VAE plus a masked autoregressive
transformer with a flow-matching head). See README.md.
"""

from hoflow.version import __version__

__all__ = ["__version__", "Pipeline"]


def __getattr__(name: str):
    # Lazy, so `import hoflow` (and `hoflow --help`) does not import torch.
    if name == "Pipeline":
        from hoflow.pipeline import Pipeline
        return Pipeline
    raise AttributeError(name)
