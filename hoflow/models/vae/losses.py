"""Inter-VAE objective (paper eq. vae_loss): L1 reconstruction terms + beta * (KL_h + KL_o).

    L = w_pose L_pose + w_trans L_trans + w_mesh L_mesh + w_obj_rot L_obj-rot
        + w_obj_trans L_obj-trans + beta (KL_h + KL_o)
        + w_trans_l2 (L2_trans + L2_obj-trans)        (ours; 0 = the paper's objective)

Choices (the paper only says "l1 losses for all reconstruction terms", beta = 1e-4):

* Every L1 is a mean absolute error over the SUPERVISED frames and over the term's channels
  (6D entries for rotations, metres for translations and vertices). Which frames are
  supervised is ``VAELossConfig.pad_loss``: 'hold' (default, the paper) every frame, the
  padded tail included (the store pads by repeating the last frame, so the decoder learns to
  hold the last pose still, and generation, which decodes every frame, gets no drifting
  tail); 'mask' only the valid frames ``valid_mask`` (the behaviour before the option).
* ``L_mesh`` compares the HandModel mesh of the decoded parameters with the ground-truth
  mesh, both with translation ``transl_rel`` (hand minus object translation), on supervised
  frames (every ``mesh_frame_stride``-th one; all frames by default). Using the
  decoded object translation instead would let hand-mesh gradients reach the object branch,
  which the paper's stop-gradient on z_o is meant to prevent.
* ``L2_trans`` / ``L2_obj-trans``: mean squared error of the same translations in
  decimetres (x10, the unit the network sees them in), logged as ``trans_l2``. See
  :class:`hoflow.config.VAELossConfig` for why (translations stall at their median under L1).
* KL per latent element ``0.5 (mu^2 + sigma^2 - 1 - log sigma^2)``, averaged over latent
  elements whose 4-frame window holds at least one supervised frame (mean, not sum, as in
  MLD / MoMask, whose beta = 1e-4 assumes this normalisation).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, fields

import torch
from torch import Tensor

from hoflow.config import VAELossConfig
from hoflow.hands.base import HandModel
from hoflow.models.features import (HAND_ROT, HAND_TRANSL_REL, OBJECT_ROT, OBJECT_TRANSL,
                                    hand_from_target)
from hoflow.models.vae.model import VAEOutput

__all__ = ["VAELosses", "kl_to_standard_normal", "masked_l1", "masked_mse", "supervised_frames",
           "vae_losses"]

DM = 10.0   # metres -> decimetres for the squared translation terms


@dataclass
class VAELosses:
    """Each term (scalar tensors, unweighted) and the weighted ``total``."""

    total: Tensor
    pose: Tensor
    trans: Tensor
    mesh: Tensor
    obj_rot: Tensor
    obj_trans: Tensor
    trans_l2: Tensor
    kl_o: Tensor
    kl_h: Tensor

    def as_dict(self) -> dict[str, float]:
        """Plain floats for logging (one device sync)."""
        vals = torch.stack([getattr(self, f.name).detach().float() for f in fields(self)])
        return dict(zip([f.name for f in fields(self)], vals.cpu().tolist()))


def _valid_mean(err: Tensor, valid: Tensor) -> Tensor:
    """(B,N,...) per-element errors -> their mean over valid frames (0 if none is valid)."""
    err = err.flatten(2).mean(-1)                                  # (B,N)
    w = valid.to(err.dtype)
    return (err * w).sum() / w.sum().clamp_min(1.0)


def masked_l1(pred: Tensor, target: Tensor, valid: Tensor) -> Tensor:
    """Mean |pred - target| over valid frames and all channels.

    pred, target (B,N,...); valid (B,N) bool. Returns a scalar (0 if no frame is valid)."""
    return _valid_mean((pred - target).abs(), valid)


def masked_mse(pred: Tensor, target: Tensor, valid: Tensor) -> Tensor:
    """Mean (pred - target)^2 over valid frames and all channels (shapes as masked_l1)."""
    return _valid_mean((pred - target).square(), valid)


def kl_to_standard_normal(mu: Tensor, logvar: Tensor, valid_steps: Tensor | None = None) -> Tensor:
    """KL(N(mu, exp(logvar)) || N(0, I)) averaged per latent element.

    mu, logvar (B,L,Z); valid_steps (B,L) bool or None (all)."""
    kl = 0.5 * (mu.square() + logvar.exp() - 1.0 - logvar).mean(-1)   # (B,L)
    if valid_steps is None:
        return kl.mean()
    w = valid_steps.to(kl.dtype)
    return (kl * w).sum() / w.sum().clamp_min(1.0)


def latent_valid(valid: Tensor, stride: int = 4) -> Tensor:
    """(B,N) frame mask -> (B,N/stride) latent-step mask: any valid frame in the window."""
    B, N = valid.shape
    return valid.reshape(B, N // stride, stride).any(-1)


def supervised_frames(valid: Tensor, cfg: VAELossConfig) -> Tensor:
    """(B,N) valid-frame mask -> the (B,N) frames the loss supervises under ``cfg.pad_loss``:
    all of them for 'hold' (padded frames repeat the last one: a still hold), ``valid`` for
    'mask'."""
    return valid if cfg.pad_loss == "mask" else torch.ones_like(valid)


def hand_vertices(hand_model: HandModel, global_orient: Tensor, hand_pose: Tensor,
                  transl: Tensor, betas: Tensor | None) -> Tensor:
    """(M,3), (M,45), (M,3), (M,10) -> (M,V,3) vertices (metres)."""
    return hand_model(global_orient, hand_pose, transl, betas).vertices


def vae_losses(out: VAEOutput, hand_model: HandModel, cfg: VAELossConfig) -> VAELosses:
    """All Inter-VAE terms for a forward pass ``out`` of :class:`InterVAE`.

    Computed in float32 with autocast off (6D -> axis-angle and skinning are not bf16-safe);
    the decoder outputs are upcast, so gradients still flow into a bf16-autocast network."""
    with torch.autocast(out.hand.device.type, enabled=False):
        return _vae_losses(out, hand_model, cfg)


def _vae_losses(out: VAEOutput, hand_model: HandModel, cfg: VAELossConfig) -> VAELosses:
    out = dataclasses.replace(out, hand=out.hand.float(), object=out.object.float(),
                              mu_o=out.mu_o.float(), logvar_o=out.logvar_o.float(),
                              mu_h=out.mu_h.float(), logvar_h=out.logvar_h.float())
    valid, feats = supervised_frames(out.valid, cfg), out.features
    tgt_h = feats.hand_target
    hr, ht, orr, ot = HAND_ROT, HAND_TRANSL_REL, OBJECT_ROT, OBJECT_TRANSL
    pose = masked_l1(out.hand[..., hr], tgt_h[..., hr], valid)
    trans = masked_l1(out.hand[..., ht], tgt_h[..., ht], valid)
    obj_rot = masked_l1(out.object[..., orr], feats.object[..., orr], valid)
    obj_trans = masked_l1(out.object[..., ot], feats.object[..., ot], valid)
    if cfg.w_trans_l2 > 0:
        trans_l2 = (masked_mse(DM * out.hand[..., ht], DM * tgt_h[..., ht], valid)
                    + masked_mse(DM * out.object[..., ot], DM * feats.object[..., ot], valid))
    else:
        trans_l2 = out.hand.new_zeros(())

    B, N = valid.shape
    mesh_frames = valid.clone()
    if cfg.mesh_frame_stride > 1:
        mesh_frames[:, torch.arange(N, device=valid.device) % cfg.mesh_frame_stride != 0] = False
    if cfg.w_mesh > 0 and bool(mesh_frames.any()):
        sel = mesh_frames.reshape(-1)
        pred = hand_from_target(out.hand.reshape(B * N, -1)[sel])
        betas = None if out.betas is None else out.betas[:, None].expand(B, N, -1).reshape(
            B * N, -1)[sel]
        v_pred = hand_vertices(hand_model, pred["global_orient"], pred["hand_pose"],
                               pred["transl_rel"], betas)
        if feats.vertices_rel is not None:   # computed by the features pass already
            v_true = feats.vertices_rel.reshape(B * N, *feats.vertices_rel.shape[2:])[sel]
        else:
            with torch.no_grad():
                tgt = hand_from_target(tgt_h.reshape(B * N, -1)[sel])
                v_true = hand_vertices(hand_model, tgt["global_orient"], tgt["hand_pose"],
                                       tgt["transl_rel"], betas)
        mesh = (v_pred - v_true).abs().mean()
    else:
        mesh = out.hand.new_zeros(())

    steps = latent_valid(valid)
    kl_o = kl_to_standard_normal(out.mu_o, out.logvar_o, steps)
    kl_h = kl_to_standard_normal(out.mu_h, out.logvar_h, steps)
    total = (cfg.w_pose * pose + cfg.w_trans * trans + cfg.w_mesh * mesh
             + cfg.w_obj_rot * obj_rot + cfg.w_obj_trans * obj_trans
             + cfg.w_trans_l2 * trans_l2 + cfg.beta_kl * (kl_o + kl_h))
    return VAELosses(total, pose, trans, mesh, obj_rot, obj_trans, trans_l2, kl_o, kl_h)
