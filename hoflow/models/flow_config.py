"""Typed config of the flow stage (condition, MAR transformer, flow head) with size presets.

``tiny`` is for tests (seconds on a CPU), ``small`` trains on a CPU in about an hour and is the
bundled model, ``paper`` has the paper's sizes (appendix "Auto-regressive flow matching":
1 AdaLN block, hidden 1024, 16 heads, MLP 4096, dropout 0.2; head 16 blocks x 1792; d = 1024).

Variants (the paper's Table abl_fm, same code paths):

* ``mar``      R4, the full model: masked autoregressive iterative unmasking.
* ``parallel`` R3: every token masked in training, all tokens predicted in one step.
* ``pose``     R1: no VAE; tokens are raw per-frame pose targets (4 frames per token).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

TEXT_DIMS = {"minilm": 384, "clip": 512, "hash": 64}


@dataclass
class FlowConfig:
    """Flow-stage sizes and training / sampling settings (see the module docstring)."""

    name: str = "small"
    variant: str = "mar"              # 'mar' | 'parallel' | 'pose'
    token_dim: int = 128              # 4 x 32 latents, or 4 frames x pose dims for 'pose'
    num_tokens: int = 40              # L = N / 4 (160 frames)
    # condition c = W_text e_text + W_bps e_bps
    text_encoder: str = "minilm"      # 'minilm' | 'clip' | 'hash' (offline test encoder)
    text_dim: int = 384
    bps_dim: int = 4096
    cond_drop: float = 0.2            # text dropped for classifier-free guidance
    # MAR transformer
    hidden: int = 256
    depth: int = 1
    heads: int = 4
    mlp: int = 1024
    dropout: float = 0.1
    # flow head (SiT-style residual AdaLN MLP)
    head_depth: int = 4
    head_width: int = 512
    time_embed: int = 256
    # BERT-style corruption of masked positions
    p_mask_token: float = 0.8
    p_noise: float = 0.1              # remainder (0.1) left unchanged
    min_mask_ratio: float = 0.0       # cosine schedule lower bound (MaskGIT)
    # sampling defaults
    iterations: int = 18
    cfg: float = 1.5
    solver: str = "heun"
    ode_steps: int = 8

    def to_dict(self) -> dict:
        """Plain JSON-able dict (stored in checkpoints)."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "FlowConfig":
        """Inverse of :meth:`to_dict`; unknown keys are ignored, missing ones take defaults."""
        names = {f.name for f in dataclasses.fields(cls)}
        return cls(**{k: v for k, v in d.items() if k in names})


FLOW_PRESETS: dict[str, FlowConfig] = {
    "tiny": FlowConfig(name="tiny", text_encoder="hash", text_dim=64, bps_dim=4096, hidden=64,
                       depth=1, heads=4, mlp=128, dropout=0.0, head_depth=2, head_width=64,
                       time_embed=32, num_tokens=8, iterations=4, ode_steps=4),
    "small": FlowConfig(name="small"),
    "paper": FlowConfig(name="paper", text_encoder="clip", text_dim=512, hidden=1024, depth=1,
                        heads=16, mlp=4096, dropout=0.2, head_depth=16, head_width=1792,
                        time_embed=256),
}


def get_flow_config(name: str, **overrides) -> FlowConfig:
    """A preset by name with field overrides (``text_dim`` follows ``text_encoder``)."""
    from hoflow.errors import InputError

    if name not in FLOW_PRESETS:
        raise InputError("--preset", None, f"one of {sorted(FLOW_PRESETS)}", got=repr(name))
    cfg = dataclasses.replace(FLOW_PRESETS[name], **overrides)
    if "text_encoder" in overrides and "text_dim" not in overrides:
        cfg.text_dim = TEXT_DIMS[cfg.text_encoder]
    if cfg.variant not in ("mar", "parallel", "pose"):
        raise InputError("--variant", None, "'mar', 'parallel' or 'pose'", got=repr(cfg.variant))
    if cfg.variant == "parallel" and "iterations" not in overrides:
        cfg.iterations = 1   # R3: every token predicted at once, no autoregression
    return cfg
