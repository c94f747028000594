"""Flow-stage config (condition, MAR transformer, flow head) with size presets.

``tiny`` is for tests (seconds on a CPU), ``small`` trains on a CPU in about an hour and is the
bundled model, ``paper`` has the paper's sizes (appendix "Auto-regressive flow matching":
1 AdaLN block, hidden 1024, 16 heads, MLP 4096, dropout 0.2; head 16 blocks x 1792; d = 1024)
with our additions (``cond_norm``, the presence head), ``paper-exact`` the same without them.

Variants (the paper's Table abl_fm, same code paths):

* ``mar``      R4, the full model: masked autoregressive iterative unmasking.
* ``parallel`` R3: every token masked in training, all tokens predicted in one step.
* ``pose``     R1: no VAE; tokens are raw per-frame pose targets (4 frames per token).
* ``latenthoi`` R2: LatentHOI's representation; per frame a per-frame pose VAE's latent of
  the finger pose + the explicit global hand and object motion (4 frames per token;
  :mod:`hoflow.models.latenthoi`).

``autoregressive`` is the table's "Auto-reg." column, separate from the representation:
``False`` trains with every token masked and samples in one iteration (the paper's R1-R3 are
all non-autoregressive; ``parallel`` is the latent representation with it off), ``True`` is
masked autoregressive iterative unmasking (R4, R5, and hoflow's default for every variant).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Callable

from hoflow.config.strict import check_positive, from_dict, replace_nested, to_dict
from hoflow.errors import InputError

TEXT_DIMS = {"minilm": 384, "clip": 512, "hash": 64}
VARIANTS = ("mar", "parallel", "pose", "latenthoi")
COND_NORMS = ("none", "layernorm")
# The ODE solvers of :mod:`hoflow.sampling.ode` by name: the config checks a name without
# importing the sampler (sampling sits above config); tests/test_config.py asserts they agree.
SOLVER_NAMES = ("euler", "midpoint", "heun", "dopri5")


@dataclass
class FlowConfig:
    """Flow-stage sizes and training / sampling settings (see the module docstring)."""

    name: str = "small"
    variant: str = "mar"              # 'mar' | 'parallel' | 'pose' | 'latenthoi'
    token_dim: int = 128              # 4 x 32 latents, or 4 frames x pose dims for 'pose'
    num_tokens: int = 40              # L = N / 4 (160 frames)
    # condition c = W_text e_text + W_bps e_bps
    text_encoder: str = "minilm"      # 'minilm' | 'clip' | 'hash' (offline test encoder)
    text_dim: int = 384
    bps_dim: int = 4096
    cond_drop: float = 0.2            # text dropped for classifier-free guidance
    # 'layernorm': c = LN(W_text e_text) + LN(W_bps e_bps), so neither branch drowns the other
    # (a raw 4096-d BPS code projects to ~15x the text branch's norm, and the model learned to
    # ignore the text). 'none' is the paper's Eq. cond_embed and what checkpoints written
    # before this field existed use; the presets choose 'layernorm'.
    cond_norm: str = "none"
    # which hands a sample has: a head on c predicts [right, left] presence logits (BCE on the
    # store's {side}_present flags, weight presence_weight next to the flow loss); used only
    # when the training data mixes hand sets (train_flow turns it off otherwise, so right-only
    # runs and checkpoints written before this field existed are unchanged); presets: on
    presence_head: bool = False
    presence_weight: float = 0.1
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
    # False: every token masked in training, one sampling iteration (Table abl_fm's
    # "Auto-reg." column; always False for variant 'parallel', see :attr:`is_parallel`)
    autoregressive: bool = True
    # sampling defaults
    iterations: int = 18
    cfg: float = 1.5
    solver: str = "heun"
    ode_steps: int = 8

    @property
    def is_parallel(self) -> bool:
        """True when training masks every token and sampling predicts all at once."""
        return self.variant == "parallel" or not self.autoregressive

    def to_dict(self) -> dict:
        """Plain JSON-able dict (stored in checkpoints)."""
        return to_dict(self)

    @classmethod
    def from_dict(cls, d: dict, source: str = "checkpoint config") -> "FlowConfig":
        """Inverse of :meth:`to_dict`: missing keys take defaults; unknown keys and wrong
        types are an :class:`~hoflow.errors.InputError` (as for the VAE's config)."""
        return from_dict(cls, d, source).validate(source)

    def validate(self, source: str = "FlowConfig") -> "FlowConfig":
        """Check ranges and cross-field consistency; returns ``self`` or raises InputError."""
        check_positive(self, source, ("token_dim", "num_tokens", "text_dim", "bps_dim",
                                      "hidden", "heads", "mlp", "head_width", "time_embed",
                                      "iterations", "ode_steps"))
        check_positive(self, source, ("depth", "head_depth"), minimum=0)
        for name in ("cond_drop", "dropout", "p_mask_token", "p_noise", "min_mask_ratio"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise InputError(source, name, "a probability in [0, 1]", got=getattr(self, name))
        if self.p_mask_token + self.p_noise > 1.0:
            raise InputError(source, "p_mask_token + p_noise", "at most 1",
                             got=self.p_mask_token + self.p_noise)
        if self.variant not in VARIANTS:
            raise InputError(source, "variant", " or ".join(map(repr, VARIANTS)),
                             got=repr(self.variant))
        if self.text_encoder not in TEXT_DIMS:
            raise InputError(source, "text_encoder", " or ".join(map(repr, TEXT_DIMS)),
                             got=repr(self.text_encoder))
        if self.text_dim != TEXT_DIMS[self.text_encoder]:
            raise InputError(source, "text_dim", f"{TEXT_DIMS[self.text_encoder]} (the size "
                             f"of the {self.text_encoder!r} text encoder)", got=self.text_dim)
        if self.hidden % self.heads:
            raise InputError(source, "hidden", f"a multiple of heads={self.heads}",
                             got=self.hidden)
        if self.solver not in SOLVER_NAMES:
            raise InputError(source, "solver", f"one of {', '.join(SOLVER_NAMES)}",
                             got=repr(self.solver))
        if self.cfg < 0:
            raise InputError(source, "cfg", "a guidance weight >= 0", got=self.cfg)
        if not (self.presence_weight >= 0 and self.presence_weight < float("inf")):
            raise InputError(source, "presence_weight", "a finite weight >= 0",
                             got=self.presence_weight)
        if self.cond_norm not in COND_NORMS:
            raise InputError(source, "cond_norm", " or ".join(map(repr, COND_NORMS)),
                             got=repr(self.cond_norm))
        return self


def _flow_tiny() -> FlowConfig:
    # For tests: a training step in milliseconds on a CPU, with the offline hash text encoder.
    return FlowConfig(name="tiny", text_encoder="hash", text_dim=64, bps_dim=4096, hidden=64,
                      depth=1, heads=4, mlp=128, dropout=0.0, head_depth=2, head_width=64,
                      time_embed=32, num_tokens=8, iterations=4, ode_steps=4,
                      cond_norm="layernorm", presence_head=True)


def _flow_small() -> FlowConfig:
    # The bundled model: trains on a CPU in about an hour (the class defaults).
    return FlowConfig(name="small", cond_norm="layernorm", presence_head=True)


def _flow_paper() -> FlowConfig:
    # The paper's sizes (CLIP text encoder, hidden 1024, head 16 x 1792).
    return FlowConfig(name="paper", text_encoder="clip", text_dim=512, hidden=1024, depth=1,
                      heads=16, mlp=4096, dropout=0.2, head_depth=16, head_width=1792,
                      time_embed=256, cond_norm="layernorm", presence_head=True)


def _flow_paper_exact() -> FlowConfig:
    # 'paper' without our additions (line numbers: shared/paper/hoflow-paper.tex): CLIP 512-d
    # text and 4096-d BPS summed after linear projections, c = W_text e_text + W_bps e_bps
    # (Eq. cond_embed, l. 222-226; so cond_norm 'none'), d = 1024 (l. 226, 516), one
    # transformer layer with 16 heads (l. 289), MLP 4096 and dropout 0.2 (l. 516), a head of 16
    # residual AdaLN blocks of width 1792 (l. 521), BERT-style 80 / 10 / 10 corruption under a
    # cosine mask schedule (l. 242), text dropped 20 % of the time (l. 247), 18 steps at
    # guidance 1.5 (l. 292); no hand-presence head (the paper's tokens always hold both
    # hands, l. 205-210). The paper gives no time-embedding width or ODE solver: SiT's 256 and
    # our heun x 8 are kept.
    return dataclasses.replace(_flow_paper(), name="paper-exact", cond_norm="none",
                               presence_head=False)


FLOW_PRESETS: dict[str, Callable[[], FlowConfig]] = {
    "tiny": _flow_tiny, "small": _flow_small, "paper": _flow_paper,
    "paper-exact": _flow_paper_exact,
}


def get_flow_config(name: str, *, source: str = "--set", **overrides) -> FlowConfig:
    """A preset by name with type-checked field overrides (``text_dim`` follows
    ``text_encoder``); ``source`` names the overrides' origin in error messages."""
    if name not in FLOW_PRESETS:
        raise InputError("--preset", None, f"one of {sorted(FLOW_PRESETS)}", got=repr(name))
    cfg = FLOW_PRESETS[name]()
    if overrides:
        cfg = replace_nested(cfg, overrides, source)
    if "text_encoder" in overrides and "text_dim" not in overrides \
            and cfg.text_encoder in TEXT_DIMS:
        cfg = dataclasses.replace(cfg, text_dim=TEXT_DIMS[cfg.text_encoder])
    if cfg.variant == "parallel":
        if overrides.get("autoregressive") is True:
            raise InputError(source, "autoregressive", "false (or unset) for variant "
                             "'parallel', which is the non-autoregressive R3", got=True)
        cfg = dataclasses.replace(cfg, autoregressive=False)
    if cfg.is_parallel and "iterations" not in overrides:
        cfg = dataclasses.replace(cfg, iterations=1)  # R1-R3: all tokens at once
    return cfg.validate(source)
