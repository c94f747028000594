"""Inter-VAE: interaction-aware temporal VAE with an object branch and a hand branch.

Shapes: B sequences, N frames (N % 4 == 0), L = N/4 latent steps, Z = ``cfg.latent_dim``.

    batch --features.py--> 57-d point descriptors (as affine maps of the canonical points),
                           object (B,N,9), hand (B,N,246)
    points --PointNet++ (grouping once per object)--> f_s (B,N,D=768)
    object branch: [f_s, object] -> 2 MLP layers -> 256 -> TemporalEncoder -> mu_o, logvar_o
    hand branch:   [f_s, hand]   -> 2 MLP layers -> 256 -> TemporalEncoder -> mu_h, logvar_h
    z = mu + exp(logvar/2) * eps
    object decoder: z_o -> (B,N,9);  hand decoder: [z_h, stopgrad(z_o)] -> (B,N,99)

The hand decoder predicts its translation relative to the object's, so the decoded hand is
placed by the decoded object motion (world transl = transl_rel + decoded t_o,
:func:`hoflow.models.features.params_from_targets`): our reading of the paper's "the hand
decoder predicts the hand motion conditioned on the generated latents and the decoded
object motion".

One right hand per sequence: the paper mirrors left-hand data into right-hand data and the VAE
encodes one right hand at a time (the flow stage duplicates / mirrors latents per hand), so a
left hand must be mirrored to a right one by the data layer before it reaches this model.

Batch format (a dict of tensors, the store's field names)::

    object_pose (B,N,4,4)  or  object_rot (B,N,3,3) + object_transl (B,N,3)   world-from-object
    object_points (B,P,3)  canonical points, object frame (metres)
    right_global_orient (B,N,3), right_hand_pose (B,N,45), right_transl (B,N,3), right_betas (B,10)
    object_id (B,) int, optional: key of the per-object grouping cache
    valid_mask (B,N) bool, optional (else from length (B,), else all frames valid)

The HandModel is deliberately NOT a registered submodule: its buffers (possibly the licensed
MANO data) must not end up in checkpoints; it is moved to the input's device on use.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor, nn
from torch.nn import functional as Fn

from hoflow.config import VAEConfig
from hoflow.errors import InputError
from hoflow.hands.base import HandModel
from hoflow.models.features import (HAND_DIM, HAND_TARGET_DIM, OBJECT_DIM, InteractionFeatures,
                                    compute_features)
from hoflow.models.pointnet2 import PointNet2Encoder
from hoflow.rotations import make_rigid

DOWNSAMPLE_STAGES = 2   # two stride-2 stages: latent length N/4
# Translations enter and leave the network in decimetres (x10): O(1) values next to the 6D
# entries, so default initialisations and Adam step sizes suit both. Losses stay in metres.
TRANSL_SCALE = 10.0


def _translation_mask(width: int, slices: list[tuple[int, int]]) -> Tensor:
    scale = torch.ones(width)
    for a, b in slices:
        scale[a:b] = TRANSL_SCALE
    return scale


# descriptor channels that are translations: object t (6:9); hand transl_rel + root-relative
# object translation (96:102) and the per-joint translations (102 + 9 i + 6 : 102 + 9 i + 9)
_OBJECT_IN_SCALE = _translation_mask(OBJECT_DIM, [(6, 9)])
_HAND_IN_SCALE = _translation_mask(HAND_DIM, [(96, 102)] + [(108 + 9 * i, 111 + 9 * i)
                                                            for i in range(16)])
_HAND_OUT_SCALE = _translation_mask(HAND_TARGET_DIM, [(96, 99)])

# =============================================================================================
# Temporal blocks
# =============================================================================================


class ResBlock1D(nn.Module):
    """x + Conv1x1(ReLU(DilatedConv3(ReLU(x)))), length-preserving. (B,H,T) -> (B,H,T)."""

    def __init__(self, width: int, dilation: int):
        super().__init__()
        self.conv = nn.Conv1d(width, width, 3, padding=dilation, dilation=dilation)
        self.proj = nn.Conv1d(width, width, 1)

    def forward(self, x: Tensor) -> Tensor:
        """(B,H,T) -> (B,H,T)."""
        return x + self.proj(torch.relu(self.conv(torch.relu(x))))


def _res_stack(width: int, depth: int, growth: int, reverse: bool) -> nn.Sequential:
    # Dilations 1, g, g^2, ...: a receptive field that grows geometrically with depth. The
    # encoder goes wide-to-narrow, the decoder narrow-to-wide (as in T2M-GPT / MoMask).
    dil = [growth ** i for i in range(depth)]
    return nn.Sequential(*[ResBlock1D(width, d) for d in (dil[::-1] if reverse else dil)])


class TemporalEncoder(nn.Module):
    """(B,N,D + d) per-frame features -> mu, logvar (B,Z,N/4)."""

    def __init__(self, in_dim: int, cfg: VAEConfig):
        super().__init__()
        H, b = cfg.hidden_dim, cfg.branch_dim
        self.in_mlp = nn.Sequential(nn.Linear(in_dim, b), nn.ReLU(), nn.Linear(b, b))
        self.conv_in = nn.Conv1d(b, H, 3, padding=1)
        self.stages = nn.ModuleList([
            nn.Sequential(nn.Conv1d(H, H, 4, stride=2, padding=1),
                          _res_stack(H, cfg.res_depth, cfg.dilation_growth, reverse=True))
            for _ in range(DOWNSAMPLE_STAGES)])
        self.to_mu = nn.Conv1d(H, cfg.latent_dim, 1)
        self.to_logvar = nn.Conv1d(H, cfg.latent_dim, 1)

    def forward(self, x: Tensor) -> tuple[Tensor, Tensor]:
        """(B,N,in_dim) -> mu, logvar, each (B,Z,N/4)."""
        h = torch.relu(self.conv_in(self.in_mlp(x).transpose(1, 2)))
        for stage in self.stages:
            h = stage(h)
        h = torch.relu(h)
        return self.to_mu(h), self.to_logvar(h)


class TemporalDecoder(nn.Module):
    """(B,Z_in,N/4) latents -> (B,N,out_dim), with linear upsampling and residual blocks."""

    def __init__(self, in_dim: int, out_dim: int, cfg: VAEConfig):
        super().__init__()
        H = cfg.hidden_dim
        self.conv_in = nn.Conv1d(in_dim, H, 3, padding=1)
        self.stages = nn.ModuleList([nn.ModuleDict({
            "res": _res_stack(H, cfg.res_depth, cfg.dilation_growth, reverse=False),
            "conv": nn.Conv1d(H, H, 3, padding=1)}) for _ in range(DOWNSAMPLE_STAGES)])
        self.conv_mid = nn.Conv1d(H, H, 3, padding=1)
        self.conv_out = nn.Conv1d(H, out_dim, 3, padding=1)

    def forward(self, z: Tensor) -> Tensor:
        """(B,Z_in,N/4) -> (B,N,out_dim)."""
        h = torch.relu(self.conv_in(z))
        for stage in self.stages:
            h = stage["res"](h)
            h = Fn.interpolate(h, scale_factor=2, mode="linear", align_corners=False)
            h = stage["conv"](h)
        h = torch.relu(self.conv_mid(torch.relu(h)))
        return self.conv_out(h).transpose(1, 2)


def _kaiming_init(module: nn.Module, heads: tuple[nn.Module, ...]) -> None:
    """He-normal weights (fan-in, ReLU gain), zero biases, zero residual projections, so the
    signal keeps its scale through the stacks and every ResBlock starts as the identity
    (the Fixup / DiT zero-init idea). See ``VAEConfig.init`` for the measurement behind it.
    The output ``heads`` keep PyTorch's smaller default init: with He gain there the first
    decoded poses are far off (L1 2.4 instead of 0.4) and the early steps are wasted."""
    skip = {id(p) for h in heads for p in h.parameters()}
    for m in module.modules():
        if isinstance(m, (nn.Linear, nn.Conv1d)) and id(m.weight) not in skip:
            nn.init.kaiming_normal_(m.weight, nonlinearity="relu")
            nn.init.zeros_(m.bias)
    for m in module.modules():
        if isinstance(m, ResBlock1D):
            nn.init.zeros_(m.proj.weight)


def _encoder_flops(in_dim: int, cfg: VAEConfig, frames: int) -> int:
    H, b, Z, d = cfg.hidden_dim, cfg.branch_dim, cfg.latent_dim, cfg.res_depth
    macs = frames * (in_dim * b + b * b) + frames * b * H * 3
    for s in range(1, DOWNSAMPLE_STAGES + 1):
        length = frames // 2 ** s
        macs += length * H * H * 4 + d * length * (H * H * 3 + H * H)
    return 2 * (macs + 2 * (frames // 4) * H * Z)


def _decoder_flops(in_dim: int, out_dim: int, cfg: VAEConfig, frames: int) -> int:
    H, d = cfg.hidden_dim, cfg.res_depth
    length = frames // 4
    macs = length * in_dim * H * 3
    for _ in range(DOWNSAMPLE_STAGES):
        macs += d * length * (H * H * 3 + H * H)
        length *= 2
        macs += length * H * H * 3
    macs += frames * H * H * 3 + frames * H * out_dim * 3
    return 2 * macs


# =============================================================================================
# The model
# =============================================================================================


@dataclass
class VAEOutput:
    """Everything a loss or an encoder pass needs. Latents are (B, N/4, Z)."""

    object: Tensor            # (B,N,9) decoded object trajectory (scene frame)
    hand: Tensor              # (B,N,99) decoded 16 x 6D + transl_rel
    mu_o: Tensor
    logvar_o: Tensor
    mu_h: Tensor
    logvar_h: Tensor
    z_o: Tensor
    z_h: Tensor
    features: InteractionFeatures   # inputs and targets (object target = features.object)
    valid: Tensor             # (B,N) bool
    betas: Tensor | None      # (B,10)


class InterVAE(nn.Module):
    """Inter-VAE (see the module docstring). ``hand_model``: a right-hand :class:`HandModel`."""

    def __init__(self, cfg: VAEConfig, hand_model: HandModel):
        super().__init__()
        self.cfg = cfg.validate()
        object.__setattr__(self, "hand_model", hand_model)   # unregistered on purpose
        D = cfg.frame_dim
        self.spatial = PointNet2Encoder(cfg.pointnet)
        self.object_encoder = TemporalEncoder(D + OBJECT_DIM, cfg)
        self.hand_encoder = TemporalEncoder(D + HAND_DIM, cfg)
        self.object_decoder = TemporalDecoder(cfg.latent_dim, OBJECT_DIM, cfg)
        self.hand_decoder = TemporalDecoder(2 * cfg.latent_dim, HAND_TARGET_DIM, cfg)
        if cfg.init == "kaiming":
            for enc in (self.object_encoder, self.hand_encoder):
                _kaiming_init(enc, (enc.to_mu, enc.to_logvar))
            for dec in (self.object_decoder, self.hand_decoder):
                _kaiming_init(dec, (dec.conv_out,))

    # ----------------------------------------------------------------------------- inputs
    def hand_on(self, device: torch.device) -> HandModel:
        """The hand model, moved to ``device`` if it is elsewhere."""
        buf = next(iter(self.hand_model.buffers()), None)
        if buf is not None and buf.device != device:
            self.hand_model.to(device)
        return self.hand_model

    def prepare(self, batch: dict) -> tuple[InteractionFeatures, Tensor, Tensor | None]:
        """batch dict -> (features, valid (B,N) bool, betas (B,10) or None)."""
        pose = _object_pose(batch)
        B, N = pose.shape[:2]
        if N % 4:
            raise InputError("InterVAE batch", "frames", "a multiple of 4", got=N)
        need = {"object_points": (B, None, 3), "right_global_orient": (B, N, 3),
                "right_hand_pose": (B, N, 45), "right_transl": (B, N, 3)}
        for key, shape in need.items():
            t = batch.get(key)
            if t is None or t.dim() != len(shape) or any(
                    s is not None and s != g for s, g in zip(shape, t.shape)):
                raise InputError("InterVAE batch", key, f"a tensor of shape {shape}",
                                 got=None if t is None else tuple(t.shape))
        betas = batch.get("right_betas")
        hand = self.hand_on(pose.device)
        # Kinematics and rotations in full precision even under bf16 autocast: a bf16 joint
        # transform is off by millimetres.
        with torch.no_grad(), torch.autocast(pose.device.type, enabled=False):
            feats = compute_features(hand, pose, batch["object_points"],
                                     batch["right_global_orient"], batch["right_hand_pose"],
                                     batch["right_transl"], betas, self.cfg.object_relative)
        return feats, _valid_mask(batch, B, N, pose.device), betas

    # ------------------------------------------------------------------- encode / decode
    def _encode_features(self, feats: InteractionFeatures, canonical: Tensor,
                         object_ids: Tensor | None, per_frame_grouping: bool = False):
        f_s = self.spatial(canonical, feats.point_maps, feats.point_offsets, object_ids,
                           per_frame_grouping)
        obj_in = feats.object * _OBJECT_IN_SCALE.to(f_s)
        hand_in = feats.hand * _HAND_IN_SCALE.to(f_s)
        mu_o, lv_o = self.object_encoder(torch.cat([f_s, obj_in], dim=-1))
        mu_h, lv_h = self.hand_encoder(torch.cat([f_s, hand_in], dim=-1))
        return tuple(t.transpose(1, 2) for t in (mu_o, lv_o, mu_h, lv_h))

    def encode(self, batch: dict, per_frame_grouping: bool = False
               ) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """batch -> (mu_o, logvar_o, mu_h, logvar_h), each (B, N/4, Z)."""
        feats, _, _ = self.prepare(batch)
        return self._encode_features(feats, batch["object_points"], batch.get("object_id"),
                                     per_frame_grouping)

    def decode(self, z_o: Tensor, z_h: Tensor) -> dict[str, Tensor]:
        """z_o, z_h (B, N/4, Z) -> dict(object (B,N,9), hand (B,N,99)), scene frame.

        The hand decoder sees ``z_o`` detached: hand losses do not move the object branch."""
        obj = self.object_decoder(z_o.transpose(1, 2)) / _OBJECT_IN_SCALE.to(z_o)
        hand = self.hand_decoder(torch.cat([z_h, z_o.detach()], dim=-1).transpose(1, 2))
        return {"object": obj, "hand": hand / _HAND_OUT_SCALE.to(z_h)}

    @staticmethod
    def reparameterize(mu: Tensor, logvar: Tensor, generator: torch.Generator | None = None
                       ) -> Tensor:
        """z = mu + exp(logvar / 2) * eps, eps ~ N(0, I) drawn from ``generator``."""
        eps = torch.randn(mu.shape, generator=generator, device=mu.device, dtype=mu.dtype)
        return mu + torch.exp(0.5 * logvar) * eps

    def forward(self, batch: dict, sample: bool | None = None,
                generator: torch.Generator | None = None,
                per_frame_grouping: bool = False) -> VAEOutput:
        """Encode, sample (default: only in training mode; else z = mu), decode."""
        feats, valid, betas = self.prepare(batch)
        mu_o, lv_o, mu_h, lv_h = self._encode_features(
            feats, batch["object_points"], batch.get("object_id"), per_frame_grouping)
        sample = self.training if sample is None else sample
        z_o = self.reparameterize(mu_o, lv_o, generator) if sample else mu_o
        z_h = self.reparameterize(mu_h, lv_h, generator) if sample else mu_h
        dec = self.decode(z_o, z_h)
        return VAEOutput(dec["object"], dec["hand"], mu_o, lv_o, mu_h, lv_h, z_o, z_h, feats,
                         valid, betas)

    # ------------------------------------------------------------------------- accounting
    def num_params(self) -> int:
        """Trainable parameter count (the hand model has none and is not registered)."""
        return sum(p.numel() for p in self.parameters())

    def flops_per_sequence(self, frames: int = 160) -> int:
        """Forward FLOPs (2 per multiply-add) of encode + decode for one sequence of
        ``frames`` frames, counted from the Linear / Conv1d shapes (norms, activations,
        gathers and the hand model are not counted). Training costs about 3x this."""
        if frames % 4:
            raise InputError("flops_per_sequence", "frames", "a multiple of 4", got=frames)
        cfg, D, Z = self.cfg, self.cfg.frame_dim, self.cfg.latent_dim
        spatial = frames * self.spatial.flops_per_frame(cfg.num_points)
        enc = (_encoder_flops(D + OBJECT_DIM, cfg, frames)
               + _encoder_flops(D + HAND_DIM, cfg, frames))
        dec = (_decoder_flops(Z, OBJECT_DIM, cfg, frames)
               + _decoder_flops(2 * Z, HAND_TARGET_DIM, cfg, frames))
        return int(spatial + enc + dec)


def _object_pose(batch: dict) -> Tensor:
    if "object_pose" in batch:
        pose = batch["object_pose"]
    elif "object_rot" in batch and "object_transl" in batch:
        pose = make_rigid(batch["object_rot"], batch["object_transl"])
    else:
        raise InputError("InterVAE batch", "object_pose",
                         "object_pose (B,N,4,4) or object_rot (B,N,3,3) + object_transl (B,N,3)")
    if pose.dim() != 4 or pose.shape[-2:] != (4, 4):
        raise InputError("InterVAE batch", "object_pose", "shape (B,N,4,4)", got=tuple(pose.shape))
    return pose


def _valid_mask(batch: dict, B: int, N: int, device: torch.device) -> Tensor:
    if batch.get("valid_mask") is not None:
        return batch["valid_mask"].to(device=device, dtype=torch.bool)
    if batch.get("length") is not None:
        return torch.arange(N, device=device)[None] < batch["length"].to(device)[:, None]
    return torch.ones(B, N, dtype=torch.bool, device=device)
