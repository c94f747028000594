"""Config of the per-frame hand-pose VAE behind R2 of the paper's Table abl_fm (LatentHOI's
representation), with size presets and the training stage's optimisation defaults.

R2 (LatentHOI, Li et al. 2025) encodes every frame on its own: a small VAE maps one frame's
LOCAL hand pose (the 15 finger joints, ``hand_pose`` (45) axis-angle, as the data store holds
it; a left hand mirrored into a right one) to a per-frame latent, while the global hand motion
(wrist orientation and translation) and the object motion stay in explicit pose space
(:mod:`hoflow.models.pose_vae`, :mod:`hoflow.training.latenthoi_tokens`).

Torch-free (``hoflow train pose-vae --help`` reads it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

from hoflow.config.strict import apply_overrides, check_positive, from_dict, to_dict
from hoflow.errors import InputError

__all__ = ["PoseVAEConfig", "POSE_VAE_PRESETS", "get_pose_vae_config", "POSE_VAE_TRAIN_DEFAULTS",
           "HAND_POSE_DIM"]

HAND_POSE_DIM = 45   # 15 finger joints x axis-angle (radians), MANO's hand_pose

# the training stage's optimisation defaults (a small MLP: short runs, a high learning rate)
POSE_VAE_TRAIN_DEFAULTS = dict(max_steps=2000, batch_size=32, lr=1e-3, min_lr=1e-5,
                               warmup_steps=50, ema_decay=0.999, ckpt_every=500, log_every=20)


@dataclass
class PoseVAEConfig:
    """Sizes and loss weights of the per-frame hand-pose VAE.

    Loss per valid frame: ``mean((x̂ - x)²) + beta · KL(q(z|x) ‖ N(0, I))`` with x the
    45 finger-pose numbers (radians) and the KL summed over the latent's dimensions."""

    name: str = "small"
    input_dim: int = HAND_POSE_DIM   # fixed: one frame's finger pose
    latent_dim: int = 16             # per hand and frame (LatentHOI-style: 8-16)
    hidden: int = 256                # MLP width
    depth: int = 2                   # hidden layers of the encoder and of the decoder
    beta: float = 1e-4               # KL weight (as Inter-VAE's)

    def to_dict(self) -> dict:
        """Plain JSON-able dict (stored in checkpoints)."""
        return to_dict(self)

    @classmethod
    def from_dict(cls, d: dict, source: str = "checkpoint config") -> "PoseVAEConfig":
        """Inverse of :meth:`to_dict` (strict: an unknown key or a wrong type is an
        :class:`~hoflow.errors.InputError` naming it), validated."""
        return from_dict(cls, d, source).validate(source)

    def validate(self, source: str = "PoseVAEConfig") -> "PoseVAEConfig":
        """Check ranges; returns ``self`` or raises InputError."""
        check_positive(self, source, ("latent_dim", "hidden", "depth"))
        if self.input_dim != HAND_POSE_DIM:
            raise InputError(source, "input_dim", f"{HAND_POSE_DIM} (one frame's finger pose)",
                             got=self.input_dim)
        if not (isinstance(self.beta, (int, float)) and math.isfinite(self.beta)
                and self.beta >= 0):
            raise InputError(source, "beta", "a finite KL weight >= 0", got=self.beta)
        return self


def _tiny() -> PoseVAEConfig:
    # for tests: a step in about a millisecond on a CPU
    return PoseVAEConfig(name="tiny", latent_dim=8, hidden=64, depth=1)


def _small() -> PoseVAEConfig:
    return PoseVAEConfig(name="small")


POSE_VAE_PRESETS: dict[str, Callable[[], PoseVAEConfig]] = {"tiny": _tiny, "small": _small}


def get_pose_vae_config(name: str, overrides: dict | None = None,
                        source: str = "--set") -> PoseVAEConfig:
    """A preset by name with type-checked ``--set`` overrides, validated."""
    if name not in POSE_VAE_PRESETS:
        raise InputError("--preset", None, f"one of {sorted(POSE_VAE_PRESETS)}", got=repr(name))
    return apply_overrides(POSE_VAE_PRESETS[name](), overrides, source).validate(source)
