"""Inter-VAE: interaction-aware temporal VAE with an object branch and a hand branch.

Shapes: B sequences, N frames (N % 4 == 0), L = N/4 latent steps, Z = ``cfg.latent_dim``.

    batch --features.py--> 57-d point descriptors (as affine maps of the canonical points),
                           object (B,N,9), hand (B,N,246)
    points --PointNet++ (grouping once per object)--> f_s (B,N,D=768)
    object branch: [f_s, object] -> 2 MLP layers -> 256 -> TemporalEncoder -> mu_o, logvar_o
    hand branch:   [f_s, hand]   -> 2 MLP layers -> 256 -> TemporalEncoder -> mu_h, logvar_h
    z = mu + exp(logvar/2) * eps
    object decoder: z_o -> (B,N,9);  hand decoder: [z_h, stopgrad(z_o)] -> (B,N,99)

Ablations of the paper's Table abl_vae (``VAEConfig``; defaults = the full model above):
``object_kinematics`` / ``hand_kinematics`` = False remove descriptor blocks (fed as zeros,
:func:`hoflow.models.features.encoder_inputs`); ``separate_latents`` = False replaces the two
encoders by one over [f_s, object, hand] giving one (B,N/4,2Z) code z = [z_o | z_h] that both
decoders read whole (no stop-gradient: there is no separate object code to protect).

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

import dataclasses
from dataclasses import dataclass

import torch
from torch import Tensor, nn

from hoflow.config import VAEConfig
from hoflow.errors import InputError
from hoflow.hands import load_hand
from hoflow.hands.base import HandModel
from hoflow.models.features import (HAND_DIM, HAND_TARGET_DIM, HAND_TARGET_TRANSL_CHANNELS,
                                    HAND_TRANSL_CHANNELS, OBJECT_DIM, OBJECT_TRANSL_CHANNELS,
                                    InteractionFeatures, compute_features, encoder_inputs)
from hoflow.models.vae.pointnet2 import PointNet2Encoder
from hoflow.models.vae.temporal import (FRAMES_PER_LATENT, TemporalDecoder, TemporalEncoder,
                                        decoder_flops, encoder_flops, kaiming_init)
from hoflow.rotations import make_rigid

# Translations enter and leave the network in decimetres (x10): O(1) values next to the 6D
# entries, so default initialisations and Adam step sizes suit both. Losses stay in metres.
TRANSL_SCALE = 10.0


def _translation_mask(width: int, channels: tuple[slice, ...]) -> Tensor:
    """(width,) ones, TRANSL_SCALE on the translation ``channels``."""
    scale = torch.ones(width)
    for sl in channels:
        scale[sl] = TRANSL_SCALE
    return scale


# the translation channels come from the descriptor layout of hoflow.models.features
_OBJECT_IN_SCALE = _translation_mask(OBJECT_DIM, OBJECT_TRANSL_CHANNELS)
_HAND_IN_SCALE = _translation_mask(HAND_DIM, HAND_TRANSL_CHANNELS)
_HAND_OUT_SCALE = _translation_mask(HAND_TARGET_DIM, HAND_TARGET_TRANSL_CHANNELS)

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
        if cfg.separate_latents:
            self.object_encoder = TemporalEncoder(D + OBJECT_DIM, cfg)
            self.hand_encoder = TemporalEncoder(D + HAND_DIM, cfg)
            self.object_decoder = TemporalDecoder(cfg.latent_dim, OBJECT_DIM, cfg)
            encoders = (self.object_encoder, self.hand_encoder)
        else:   # one code of 2Z per step (the same latent size as z_o and z_h together)
            self.shared_encoder = TemporalEncoder(D + OBJECT_DIM + HAND_DIM, _shared(cfg))
            self.object_decoder = TemporalDecoder(2 * cfg.latent_dim, OBJECT_DIM, cfg)
            encoders = (self.shared_encoder,)
        self.hand_decoder = TemporalDecoder(2 * cfg.latent_dim, HAND_TARGET_DIM, cfg)
        if cfg.init == "kaiming":
            for enc in encoders:
                kaiming_init(enc, (enc.to_mu, enc.to_logvar))
            for dec in (self.object_decoder, self.hand_decoder):
                kaiming_init(dec, (dec.conv_out,))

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
        if N % FRAMES_PER_LATENT:
            raise InputError("InterVAE batch", "frames", f"a multiple of {FRAMES_PER_LATENT}",
                             got=N)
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
        cfg = self.cfg
        maps, offsets, obj, hand = encoder_inputs(feats, cfg.object_kinematics,
                                                  cfg.hand_kinematics)
        f_s = self.spatial(canonical, maps, offsets, object_ids, per_frame_grouping)
        obj_in = obj * _OBJECT_IN_SCALE.to(f_s)
        hand_in = hand * _HAND_IN_SCALE.to(f_s)
        if not cfg.separate_latents:
            mu, lv = (t.transpose(1, 2) for t in self.shared_encoder(
                torch.cat([f_s, obj_in, hand_in], dim=-1)))
            Z = cfg.latent_dim
            return mu[..., :Z], lv[..., :Z], mu[..., Z:], lv[..., Z:]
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

        The hand decoder sees ``z_o`` detached: hand losses do not move the object branch.
        With ``separate_latents=False`` both decoders read the whole code [z_o | z_h]."""
        if not self.cfg.separate_latents:
            z = torch.cat([z_o, z_h], dim=-1).transpose(1, 2)
            return {"object": self.object_decoder(z) / _OBJECT_IN_SCALE.to(z_o),
                    "hand": self.hand_decoder(z) / _HAND_OUT_SCALE.to(z_h)}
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
        if frames % FRAMES_PER_LATENT:
            raise InputError("flops_per_sequence", "frames", f"a multiple of {FRAMES_PER_LATENT}",
                             got=frames)
        cfg, D, Z = self.cfg, self.cfg.frame_dim, self.cfg.latent_dim
        spatial = frames * self.spatial.flops_per_frame(cfg.num_points)
        if cfg.separate_latents:
            enc = (encoder_flops(D + OBJECT_DIM, cfg, frames)
                   + encoder_flops(D + HAND_DIM, cfg, frames))
            dec = decoder_flops(Z, OBJECT_DIM, cfg, frames)
        else:
            enc = encoder_flops(D + OBJECT_DIM + HAND_DIM, _shared(cfg), frames)
            dec = decoder_flops(2 * Z, OBJECT_DIM, cfg, frames)
        dec += decoder_flops(2 * Z, HAND_TARGET_DIM, cfg, frames)
        return int(spatial + enc + dec)


def _shared(cfg: VAEConfig) -> VAEConfig:
    """The config of the one encoder of ``separate_latents=False``: latents of 2 Z."""
    return dataclasses.replace(cfg, latent_dim=2 * cfg.latent_dim)


def build_vae(cfg: VAEConfig, hand: str = "builtin", mano_dir: str | None = None) -> InterVAE:
    """An untrained Inter-VAE with a right hand model of kind ``hand`` ('builtin' | 'mano';
    MANO needs ``mano_dir`` or ``HOFLOW_MANO_DIR``). Load trained weights with
    ``load_state_dict``; the hand model itself is never part of them."""
    return InterVAE(cfg, load_hand(hand, side="right", mano_dir=mano_dir))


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
