"""The evaluator's settings, torch-free (``hoflow train evaluator --help`` reads them):
:class:`EvaluatorConfig` (architecture and loss), its presets and the training stage's
optimisation defaults (:data:`TRAIN_DEFAULTS`, fields of :class:`hoflow.config.TrainConfig`).
"""

from __future__ import annotations

from dataclasses import dataclass

from hoflow.config.strict import apply_overrides, from_dict, to_dict
from hoflow.errors import InputError
from hoflow.evaluator.features import FEATURE_DIM

__all__ = ["EvaluatorConfig", "EVALUATOR_PRESETS", "get_evaluator_config", "TRAIN_DEFAULTS"]

# the training stage's optimisation defaults (a small model on a small store: short, fast)
TRAIN_DEFAULTS = dict(max_steps=3000, batch_size=64, lr=1e-3, min_lr=1e-5, warmup_steps=100,
                      ema_decay=0.999, ckpt_every=500, log_every=20)


@dataclass
class EvaluatorConfig:
    """Architecture and loss settings of the evaluator."""

    feature_dim: int = FEATURE_DIM
    frame_step: int = 2             # features keep frames 0, s, 2s, ... of a sequence
    hidden: int = 128               # conv width
    layers: int = 3                 # residual conv blocks (dilations 1, 2, 4, ...)
    kernel: int = 3
    embed_dim: int = 256
    text_encoder: str = "minilm"    # the frozen sentence encoder
    text_dim: int = 384             # its embedding size (set from the encoder)
    text_hidden: int = 256
    dropout: float = 0.1
    temperature: float = 0.07       # initial InfoNCE temperature (learned, clamped >= 0.01)
    w_action: float = 1.0           # weight of the action cross-entropy
    augment_yaw: bool = True        # random turn about the scene's z axis while training

    def to_dict(self) -> dict:
        """Plain dict (stored in the checkpoint)."""
        return to_dict(self)

    @classmethod
    def from_dict(cls, data: dict, source: str = "evaluator config") -> "EvaluatorConfig":
        """Strict inverse of :meth:`to_dict` (unknown keys are an InputError)."""
        return from_dict(cls, data, source).validate(source)

    def validate(self, source: str = "evaluator config") -> "EvaluatorConfig":
        """Range checks; returns ``self``."""
        for name in ("feature_dim", "frame_step", "hidden", "layers", "kernel", "embed_dim",
                     "text_dim", "text_hidden"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise InputError(source, name, "an integer >= 1", got=v)
        if not 0 <= self.dropout < 1:
            raise InputError(source, "dropout", "a number in [0, 1)", got=self.dropout)
        if not self.temperature > 0 or not self.w_action >= 0:
            raise InputError(source, "temperature/w_action", "temperature > 0, w_action >= 0",
                             got=(self.temperature, self.w_action))
        return self


EVALUATOR_PRESETS: dict[str, dict] = {
    "tiny": dict(hidden=16, layers=1, embed_dim=16, text_encoder="hash", text_dim=64,
                 text_hidden=16, dropout=0.0),
    "small": {},
}


def get_evaluator_config(preset: str = "small", **overrides) -> EvaluatorConfig:
    """The config of ``preset`` ('tiny' for tests, 'small' the bundled one) with overrides."""
    if preset not in EVALUATOR_PRESETS:
        raise InputError("--preset", None, f"one of {sorted(EVALUATOR_PRESETS)}",
                         got=repr(preset))
    return apply_overrides(EvaluatorConfig(**EVALUATOR_PRESETS[preset]), overrides)
