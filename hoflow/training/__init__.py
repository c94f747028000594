"""Training infrastructure shared by the Inter-VAE and the flow model.

* :mod:`.loop` — one ``Trainer`` for one CPU, one GPU, or many under ``torchrun`` (DDP)
* :mod:`.rng` — per-rank RNG states for an exact resume (the checkpoint files themselves:
  :mod:`hoflow.checkpoints`)
* :mod:`.optim` — AdamW with linear warm-up + cosine decay, and the EMA of weights
* :mod:`.distributed` — process-group set-up and a step-indexed global batch sampler
* :mod:`.runs` — run-folder checks before anything loads (resume / --force rules) and seeding
"""

from hoflow.config import TrainConfig
from hoflow.training.loop import Trainer

__all__ = ["TrainConfig", "Trainer"]
