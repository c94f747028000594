"""The masked autoregressive (MAR) transformer with AdaLN conditioning, and ``FlowModel``,
which joins condition embedding + MAR + flow head.

Architecture (paper §Auto-regressive Flow Matching and appendix): tokens z_t ∈ R^128 are
projected to the hidden size, sinusoidal positions are added, transformer blocks are modulated
by the condition c through AdaLN (zero-initialised modulation, DiT's adaLN-Zero), a learnable
[MASK] embedding stands in for masked positions. Output: context features H (B, L, hidden).

With ``FlowConfig.presence_head`` the model also says which hands a sample has:
:meth:`FlowModel.hand_presence` maps the condition c of the *real* text (never dropped) to
(B, 2) logits for [right, left], trained with BCE on the store's presence flags next to the
flow loss (weight ``presence_weight``). The sampler is unchanged: an absent hand's token slot
is trained to the neutral code (0 after standardisation, :class:`hoflow.training.flow.
FlowItems`) and simply not decoded.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from hoflow.config import FlowConfig
from hoflow.models.flow.conditioning import ConditionEmbedding
from hoflow.models.flow.head import FlowHead, modulate
from hoflow.models.flow.masking import bert_corrupt, sample_train_mask


def sinusoidal_positions(length: int, dim: int) -> Tensor:
    """(length, dim) fixed sine/cosine position table (Vaswani et al.)."""
    pos = torch.arange(length, dtype=torch.float32)[:, None]
    div = torch.exp(torch.arange(0, dim, 2, dtype=torch.float32) * (-math.log(10000.0) / dim))
    pe = torch.zeros(length, dim)
    pe[:, 0::2] = torch.sin(pos * div)
    pe[:, 1::2] = torch.cos(pos * div[: dim // 2])
    return pe


class AdaLNBlock(nn.Module):
    """Pre-norm transformer block; shift/scale/gate for attention and MLP come from c."""

    def __init__(self, hidden: int, heads: int, mlp: int, dropout: float):
        super().__init__()
        self.norm1 = nn.LayerNorm(hidden, elementwise_affine=False, eps=1e-6)
        self.attn = nn.MultiheadAttention(hidden, heads, dropout=dropout, batch_first=True)
        self.norm2 = nn.LayerNorm(hidden, elementwise_affine=False, eps=1e-6)
        self.mlp = nn.Sequential(nn.Linear(hidden, mlp), nn.GELU(approximate="tanh"),
                                 nn.Dropout(dropout), nn.Linear(mlp, hidden), nn.Dropout(dropout))
        self.ada = nn.Sequential(nn.SiLU(), nn.Linear(hidden, 6 * hidden))
        nn.init.zeros_(self.ada[1].weight)
        nn.init.zeros_(self.ada[1].bias)

    def forward(self, x: Tensor, c: Tensor) -> Tensor:
        """x (B, L, hidden), c (B, hidden) -> (B, L, hidden)."""
        sa, ca, ga, sm, cm, gm = self.ada(c)[:, None].chunk(6, dim=-1)
        h = modulate(self.norm1(x), sa, ca)
        x = x + ga * self.attn(h, h, h, need_weights=False)[0]
        return x + gm * self.mlp(modulate(self.norm2(x), sm, cm))


class MARTransformer(nn.Module):
    """tokens (B, L, D) + known mask + condition c (B, hidden) -> context H (B, L, hidden)."""

    def __init__(self, cfg: FlowConfig):
        super().__init__()
        self.in_proj = nn.Linear(cfg.token_dim, cfg.hidden)
        self.mask_token = nn.Parameter(torch.zeros(cfg.hidden))
        nn.init.normal_(self.mask_token, std=0.02)
        self.register_buffer("pos", sinusoidal_positions(cfg.num_tokens, cfg.hidden),
                             persistent=False)
        self.blocks = nn.ModuleList(AdaLNBlock(cfg.hidden, cfg.heads, cfg.mlp, cfg.dropout)
                                    for _ in range(cfg.depth))
        self.norm = nn.LayerNorm(cfg.hidden, elementwise_affine=False, eps=1e-6)
        self.final_ada = nn.Sequential(nn.SiLU(), nn.Linear(cfg.hidden, 2 * cfg.hidden))
        nn.init.zeros_(self.final_ada[1].weight)
        nn.init.zeros_(self.final_ada[1].bias)

    def forward(self, tokens: Tensor, masked: Tensor, c: Tensor) -> Tensor:
        """tokens (B,L,D); masked (B,L) bool, True = replaced by [MASK]; c (B,hidden)."""
        x = self.in_proj(tokens)
        x = torch.where(masked[..., None], self.mask_token.to(x.dtype), x)
        x = x + self.pos[: x.shape[1]].to(x.dtype)
        for blk in self.blocks:
            x = blk(x, c)
        shift, scale = self.final_ada(c)[:, None].chunk(2, dim=-1)
        return modulate(self.norm(x), shift, scale)


class PresenceHead(nn.Module):
    """Condition c (B, hidden) -> (B, 2) hand-presence logits [right, left] (a 2-layer MLP)."""

    def __init__(self, hidden: int):
        super().__init__()
        self.net = nn.Sequential(nn.LayerNorm(hidden), nn.Linear(hidden, hidden), nn.SiLU(),
                                 nn.Linear(hidden, 2))

    def forward(self, c: Tensor) -> Tensor:
        """c (B, hidden) -> (B, 2) logits."""
        return self.net(c)

    @torch.no_grad()
    def set_prior(self, rates) -> None:
        """Start from the data's presence rates (2,) in [0, 1]: the output bias becomes
        logit(rate) (clipped to [0.02, 0.98]), so an untrained head predicts each side's
        base rate instead of a coin flip."""
        p = torch.as_tensor(rates, dtype=torch.float32).clamp(0.02, 0.98)
        self.net[-1].bias.copy_(torch.log(p / (1 - p)))


class FlowModel(nn.Module):
    """Condition embedding + MAR transformer + per-token flow head.

    ``context(tokens, masked, e_text, e_bps, drop_text) -> H`` and ``head.velocity`` are all the
    sampler needs; ``loss(batch)`` implements the paper's masked training objective.
    """

    def __init__(self, cfg: FlowConfig):
        super().__init__()
        self.cfg = cfg
        self.cond = ConditionEmbedding(cfg.text_dim, cfg.bps_dim, cfg.hidden, cfg.cond_norm)
        self.mar = MARTransformer(cfg)
        self.head = FlowHead(cfg.token_dim, cfg.hidden, cfg.head_width, cfg.head_depth,
                             cfg.time_embed)
        # built last: a model without it draws the same initial weights as before it existed
        self.presence = PresenceHead(cfg.hidden) if cfg.presence_head else None

    def context(self, tokens: Tensor, masked: Tensor, e_text: Tensor, e_bps: Tensor,
                drop_text: Tensor | None = None) -> Tensor:
        """Context features H (B, L, hidden) of partially masked tokens under condition c."""
        return self.mar(tokens, masked, self.cond(e_text, e_bps, drop_text))

    def hand_presence(self, e_text: Tensor, e_bps: Tensor) -> Tensor:
        """(B, 2) logits that the [right, left] hand is in the motion for this text and object
        (e_text (B, text_dim), e_bps (B, bps_dim) metres; the real text, never the null one).
        Only for a model built with ``presence_head``."""
        if self.presence is None:
            raise ValueError("this flow model has no presence head (FlowConfig.presence_head "
                             "is off: its hands are fixed, GeneratorCheckpoint.hands)")
        return self.presence(self.cond(e_text, e_bps))

    def forward(self, batch: dict) -> tuple[Tensor, dict]:
        """Training loss. batch: tokens (B,L,D), e_text (B,text_dim), e_bps (B,bps_dim).

        Masked set M from the cosine schedule (all positions when ``cfg.is_parallel``),
        BERT-style corruption, text dropped with probability ``cond_drop``, flow-matching loss
        on the masked positions only. With a presence head and ``batch["presence"]`` (B, 2)
        {0, 1} flags [right, left]: plus ``presence_weight`` x BCE of :meth:`hand_presence`
        (logged as ``presence_bce``).
        """
        cfg = self.cfg
        tokens = batch["tokens"]
        B, L, D = tokens.shape
        dev = tokens.device
        masked = sample_train_mask(B, L, device=dev, parallel=cfg.is_parallel,
                                   min_ratio=cfg.min_mask_ratio)
        cor = bert_corrupt(tokens, masked, p_mask=cfg.p_mask_token, p_noise=cfg.p_noise)
        drop = (torch.rand(B) < cfg.cond_drop).to(dev)
        H = self.context(cor.tokens, cor.use_mask, batch["e_text"], batch["e_bps"], drop)
        loss = self.head.loss(tokens[masked], H[masked])
        logs = {"mask_ratio": masked.float().mean().detach()}
        if self.presence is not None and batch.get("presence") is not None:
            logits = self.hand_presence(batch["e_text"], batch["e_bps"])
            bce = F.binary_cross_entropy_with_logits(logits, batch["presence"].to(logits.dtype))
            loss = loss + cfg.presence_weight * bce
            logs["presence_bce"] = bce.detach()
        return loss, logs

    def num_params(self) -> int:
        """Number of parameters (condition + MAR + head)."""
        return sum(p.numel() for p in self.parameters())

    def flops(self, iterations: int = 18, nfe: int = 16, cfg: bool = True) -> dict[str, int]:
        """FLOPs of one sequence (L tokens) with finalised-only head evaluation (counted from
        the layer shapes): backbone once per iteration, head once per token per NFE."""
        L, h = self.cfg.num_tokens, self.cfg.hidden
        lin = sum(m.in_features * m.out_features for m in self.mar.modules()
                  if isinstance(m, nn.Linear)) + 4 * h * h * self.cfg.depth  # attn in/out proj
        attn = 2 * L * h * self.cfg.depth
        rows = 2 if cfg else 1
        backbone = 2 * (L * (lin + attn)) * iterations * rows
        head = self.head.flops_per_eval() * L * nfe * rows
        return {"backbone": backbone, "head": head, "total": backbone + head}
