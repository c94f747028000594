"""The evaluator's checkpoint: an ``evaluator`` kind of :class:`hoflow.checkpoints.RunCheckpoint`.

Layout of ``config`` (JSON-able, ``weights_only``-loadable like every hoflow checkpoint)::

    evaluator      EvaluatorConfig dict (architecture, text encoder name, frame step)
    intents        [str]: the action head's vocabulary, in logit order
    feature_mean   [D floats], feature_std [D floats]: standardisation of the features
    hand           "builtin": the hand model the keypoint features were computed with
    data           the store it was trained on (provenance)

A training run's ``last.pt`` (:mod:`hoflow.training.evaluator`) is one (model, EMA, optimizer,
RNG states); :meth:`EvaluatorCheckpoint.save` writes the inference-only form (EMA weights,
optionally float16, plus ``extra["card"]``: a few lines on what it is and its held-out scores).
``"synthetic"`` / ``"bundled"`` name the one shipped in ``hoflow/assets/checkpoints``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import torch

from hoflow.checkpoints import RunCheckpoint
from hoflow.errors import InputError
from hoflow.evaluator.model import EvaluatorConfig, TextMotionEvaluator

__all__ = ["KIND", "BUNDLED_EVALUATORS", "EvaluatorCheckpoint", "resolve_evaluator"]

KIND = "evaluator"
BUNDLED_EVALUATORS = {"synthetic": "evaluator-synth.pt", "bundled": "evaluator-synth.pt"}


def resolve_evaluator(name_or_path: str | Path) -> Path:
    """A bundled evaluator's name ('synthetic' | 'bundled') or a file path -> the path."""
    if str(name_or_path) in BUNDLED_EVALUATORS:
        return Path(str(resources.files("hoflow") / "assets" / "checkpoints" /
                        BUNDLED_EVALUATORS[str(name_or_path)]))
    return Path(name_or_path).expanduser()


@dataclass
class EvaluatorCheckpoint:
    """Everything needed to rebuild the evaluator (see the module docstring)."""

    config: EvaluatorConfig
    intents: list[str]
    feature_mean: list[float]
    feature_std: list[float]
    weights: dict | None = None
    hand: str = "builtin"
    data: str | None = None
    step: int | None = None
    card: dict = field(default_factory=dict)
    path: Path | None = None

    def config_dict(self) -> dict:
        """The ``config`` entry of the checkpoint."""
        return {"evaluator": self.config.to_dict(), "intents": list(self.intents),
                "feature_mean": [float(x) for x in self.feature_mean],
                "feature_std": [float(x) for x in self.feature_std], "hand": self.hand,
                "data": self.data}

    def build(self, device: str | torch.device = "cpu") -> TextMotionEvaluator:
        """The network with these weights (if any), in eval mode on ``device``."""
        model = TextMotionEvaluator(self.config, len(self.intents), self.feature_mean,
                                    self.feature_std)
        if self.weights is not None:
            model.load_state_dict({k: v.float() if v.is_floating_point() else v
                                   for k, v in self.weights.items()})
        return model.to(device).eval()

    def save(self, path: str | Path, half: bool = False) -> Path:
        """Write the inference-only checkpoint (``half``: float16 weights)."""
        w = {k: (v.half() if half and v.is_floating_point() else v)
             for k, v in (self.weights or {}).items()}
        return RunCheckpoint(kind=KIND, config=self.config_dict(), model=w, step=self.step,
                             extra={"card": dict(self.card)}).save(path)

    @classmethod
    def from_run(cls, run: RunCheckpoint, use_ema: bool = True) -> "EvaluatorCheckpoint":
        """The evaluator in an ``evaluator`` checkpoint already read."""
        conf = run.config
        src = run.source
        if run.kind != KIND:
            raise InputError(src, "kind", f"a {KIND!r} checkpoint (hoflow train evaluator)",
                             got=repr(run.kind))
        for key in ("evaluator", "intents", "feature_mean", "feature_std"):
            if not isinstance(conf, dict) or key not in conf:
                raise InputError(src, f"config.{key}", "the evaluator's config", got="none")
        cfg = EvaluatorConfig.from_dict(conf["evaluator"], f"{src} config.evaluator")
        if len(conf["feature_mean"]) != cfg.feature_dim or len(conf["feature_std"]) != \
                cfg.feature_dim:
            raise InputError(src, "config.feature_mean", f"{cfg.feature_dim} values",
                             got=len(conf["feature_mean"]))
        return cls(cfg, list(conf["intents"]), list(conf["feature_mean"]),
                   list(conf["feature_std"]), run.weights(use_ema), conf.get("hand", "builtin"),
                   conf.get("data"), run.step, dict(run.extra.get("card") or {}), run.path)

    @classmethod
    def from_file(cls, path: str | Path, use_ema: bool = True) -> "EvaluatorCheckpoint":
        """Read an evaluator checkpoint (a path, or 'synthetic' / 'bundled')."""
        p = resolve_evaluator(path)
        if not p.is_file():
            what = ("the bundled evaluator (hoflow/assets/checkpoints/evaluator-synth.pt)"
                    if str(path) in BUNDLED_EVALUATORS else "an evaluator checkpoint file")
            raise InputError(str(path), None, f"{what} (hoflow train evaluator --out DIR "
                             "writes DIR/last.pt)", got="no such file")
        return cls.from_run(RunCheckpoint.from_file(p, map_location="cpu"), use_ema)
