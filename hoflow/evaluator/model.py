"""The text-motion evaluator network (T2M-style, Guo et al. 2022, for hand-object motion).

* **Motion encoder**: features (B, T, 137) (:mod:`hoflow.evaluator.features`), standardised
  with the training split's per-column mean / std, -> a 1-D conv stem (stride 2) -> residual
  dilated conv blocks (LayerNorm, GELU) -> masked mean and max over valid frames -> MLP ->
  ``embed_dim``, L2-normalised.
* **Text encoder**: the frozen sentence encoder's embedding (``text_encoder``: 'minilm',
  384-d; 'hash' in tests) -> MLP -> ``embed_dim``, L2-normalised.
* **Action head**: a linear layer on the motion embedding -> logits over the intent
  vocabulary (stored with the checkpoint).

Embeddings are unit vectors, so Euclidean distances between them lie in [0, 2].
"""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn

from hoflow.errors import InputError
from hoflow.evaluator.config import EvaluatorConfig

__all__ = ["TextMotionEvaluator"]


class _Block(nn.Module):
    """x + conv(GELU(conv(LN(x)))), dilated, length-preserving; x (B, C, T)."""

    def __init__(self, ch: int, kernel: int, dilation: int, dropout: float):
        super().__init__()
        pad = dilation * (kernel - 1) // 2
        self.norm = nn.LayerNorm(ch)
        self.c1 = nn.Conv1d(ch, ch, kernel, padding=pad, dilation=dilation)
        self.c2 = nn.Conv1d(ch, ch, kernel, padding=pad, dilation=dilation)
        self.drop = nn.Dropout(dropout)

    def forward(self, x: Tensor) -> Tensor:
        h = self.norm(x.transpose(1, 2)).transpose(1, 2)
        return x + self.drop(self.c2(nn.functional.gelu(self.c1(h))))


class TextMotionEvaluator(nn.Module):
    """Motion encoder + text projection + action head (see the module docstring).

    Args:
        cfg: the :class:`EvaluatorConfig`.
        num_intents: size of the intent vocabulary (0: no action head).
        feature_mean, feature_std: (D,) standardisation of the features (training split).
    """

    def __init__(self, cfg: EvaluatorConfig, num_intents: int, feature_mean=None,
                 feature_std=None):
        super().__init__()
        self.cfg = cfg
        d, h = cfg.feature_dim, cfg.hidden
        mean = torch.zeros(d) if feature_mean is None else torch.as_tensor(feature_mean).float()
        std = torch.ones(d) if feature_std is None else torch.as_tensor(feature_std).float()
        self.register_buffer("feature_mean", mean.reshape(d), persistent=False)
        self.register_buffer("feature_std", std.reshape(d), persistent=False)
        self.stem = nn.Sequential(nn.Conv1d(d, h, cfg.kernel, padding=cfg.kernel // 2),
                                  nn.GELU(), nn.Conv1d(h, h, 3, stride=2, padding=1))
        self.blocks = nn.ModuleList(_Block(h, cfg.kernel, 2 ** i, cfg.dropout)
                                    for i in range(cfg.layers))
        self.motion_out = nn.Sequential(nn.LayerNorm(2 * h), nn.Linear(2 * h, h), nn.GELU(),
                                        nn.Linear(h, cfg.embed_dim))
        self.text_out = nn.Sequential(nn.Linear(cfg.text_dim, cfg.text_hidden), nn.GELU(),
                                      nn.Linear(cfg.text_hidden, cfg.embed_dim))
        self.action = nn.Linear(cfg.embed_dim, num_intents) if num_intents else None
        self.log_inv_temp = nn.Parameter(torch.tensor(math.log(1.0 / cfg.temperature)))

    def encode_motion(self, features: Tensor, lengths: Tensor) -> Tensor:
        """features (B, T, D) raw (unstandardised), lengths (B,) valid frames -> (B, E) unit
        embeddings."""
        x = (features - self.feature_mean) / self.feature_std
        h = self.stem(x.transpose(1, 2))                       # (B, H, ceil(T/2))
        for blk in self.blocks:
            h = blk(h)
        t = h.shape[-1]
        valid = torch.arange(t, device=h.device)[None] < ((lengths + 1) // 2).clamp(1, t)[:, None]
        m = valid[:, None].to(h.dtype)
        mean = (h * m).sum(-1) / m.sum(-1)
        mx = h.masked_fill(~valid[:, None], float("-inf")).amax(-1)
        return nn.functional.normalize(self.motion_out(torch.cat([mean, mx], 1)), dim=-1)

    def encode_text(self, e_text: Tensor) -> Tensor:
        """Frozen-encoder embeddings (B, text_dim) -> (B, E) unit embeddings."""
        return nn.functional.normalize(self.text_out(e_text), dim=-1)

    def classify(self, motion_emb: Tensor) -> Tensor:
        """(B, E) motion embeddings -> (B, num_intents) logits."""
        if self.action is None:
            raise InputError("evaluator", "action head", "an evaluator trained with intents",
                             got="none")
        return self.action(motion_emb)

    def inv_temperature(self) -> Tensor:
        """1 / temperature, clamped to [1, 100]."""
        return self.log_inv_temp.exp().clamp(1.0, 100.0)
