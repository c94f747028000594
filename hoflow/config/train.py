"""Optimisation settings of a training run (:class:`TrainConfig`), the one home of their defaults.

``hoflow train vae|flow`` takes its option defaults from here (``TrainConfig.for_stage``), and
so do :func:`hoflow.training.vae.train_vae` / :func:`hoflow.training.flow.train_flow` when no
config is given: a default changes in one place. The two stages differ only in the settings of
:data:`STAGE_DEFAULTS`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from hoflow.config.strict import from_dict, to_dict
from hoflow.errors import InputError


@dataclass
class TrainConfig:
    """Optimisation settings (the model's own config travels separately in ``model_config``).

    The defaults are those of ``hoflow train vae``; :meth:`for_stage` applies a stage's own."""

    max_steps: int = 10000
    batch_size: int = 32            # global batch, split evenly across ranks
    lr: float = 2e-4                # peak learning rate (the flow's: STAGE_DEFAULTS)
    min_lr: float = 2e-5            # final learning rate of the cosine decay
    warmup_steps: int = 500         # linear warm-up
    weight_decay: float = 0.0
    grad_clip: float = 1.0          # 0 disables
    ema_decay: float = 0.9999
    ema_warmup: bool = True         # decay ramps up; useful for short CPU runs
    bf16: bool = False              # autocast matmuls to bfloat16 (AMX on CPU, tensor cores)
    log_every: int = 10
    ckpt_every: int = 500
    keep_every: int = 0             # also keep step_NNNNNNN.pt every N steps (0: last.pt only)
    seed: int = 0
    device: str = "auto"
    find_unused_parameters: bool = False

    @classmethod
    def for_stage(cls, stage: str, **changes) -> "TrainConfig":
        """The defaults of training stage ``stage`` ('vae' | 'flow'), with ``changes``."""
        if stage not in STAGE_DEFAULTS:
            raise InputError("stage", None, " or ".join(map(repr, STAGE_DEFAULTS)),
                             got=repr(stage))
        return cls(**{**STAGE_DEFAULTS[stage], **changes})

    def to_dict(self) -> dict:
        """Plain dict (stored in checkpoints and config.json)."""
        return to_dict(self)

    @classmethod
    def from_dict(cls, data: dict, source: str = "train config") -> "TrainConfig":
        """Inverse of :meth:`to_dict` (missing keys take defaults; unknown keys and wrongly
        typed values are an :class:`InputError` naming the key), validated."""
        return from_dict(cls, data, source).validate()

    def validate(self) -> "TrainConfig":
        """Check every setting (named by its ``hoflow train`` option); returns ``self``.

        Raises :class:`InputError` for a value that would otherwise fail deep inside the
        loop (``--batch-size 0``, ``--ckpt-every 0``), poison it silently (``--lr nan``) or
        do nothing while reporting success (``--max-steps 0``)."""
        def need(name: str, ok: bool, expected: str) -> None:
            if not ok:
                raise InputError(OPTION_NAMES.get(name, name), None, expected,
                                 got=getattr(self, name))

        def integer(name: str, lo: int, hi: int | None = None) -> None:
            v = getattr(self, name)
            good = isinstance(v, int) and not isinstance(v, bool) and v >= lo and (
                hi is None or v <= hi)
            need(name, good, f"an integer >= {lo}" if hi is None else
                 f"an integer in [{lo}, {hi}]")

        def number(name: str, lo: float, hi: float | None = None, what: str = "") -> None:
            v = getattr(self, name)
            good = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(
                v) and v >= lo and (hi is None or v <= hi)
            need(name, good, what or (f"a finite number >= {lo:g}" if hi is None else
                                      f"a finite number in [{lo:g}, {hi:g}]"))

        integer("max_steps", 1)
        integer("batch_size", 1)
        number("lr", 0, what="a finite learning rate > 0")
        need("lr", self.lr > 0, "a finite learning rate > 0")
        number("min_lr", 0, self.lr, what=f"a finite learning rate in [0, --lr={self.lr:g}]")
        integer("warmup_steps", 0)
        number("weight_decay", 0)
        number("grad_clip", 0, what="a finite norm >= 0 (0 disables clipping)")
        number("ema_decay", 0, 1)
        integer("log_every", 1)
        integer("ckpt_every", 1)
        integer("keep_every", 0)
        integer("seed", 0, 2**32 - 1)
        need("bf16", isinstance(self.bf16, bool), "true or false")
        from hoflow.utils.device import resolve_device  # torch, only when validating

        resolve_device(self.device)  # an InputError for an unknown or missing device
        return self


# How each stage's defaults differ from the class defaults (the VAE's). The flow model trains
# with half the VAE's learning rate.
STAGE_DEFAULTS: dict[str, dict] = {
    "vae": {},
    "flow": {"lr": 1e-4, "min_lr": 1e-5},
}

# The ``hoflow train`` option of each field (error messages name what the user typed; the
# CLI builds its options from this table). Fields absent here have no option.
OPTION_NAMES = {"max_steps": "--max-steps", "batch_size": "--batch-size", "lr": "--lr",
                "min_lr": "--min-lr", "warmup_steps": "--warmup", "ema_decay": "--ema",
                "grad_clip": "--grad-clip", "bf16": "--bf16", "device": "--device",
                "seed": "--seed", "ckpt_every": "--ckpt-every", "keep_every": "--keep-every",
                "log_every": "--log-every"}
