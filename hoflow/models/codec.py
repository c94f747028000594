"""Tokens <-> motion: the one place that knows how a token sequence encodes hand-object motion.

Two codecs share one token grid (a token = :data:`FRAMES_PER_TOKEN` = 4 frames) and one
convention for the two hands: the right hand is coded as is, the left hand as a mirrored right
hand (reflected across x = 0 of the scene frame, :mod:`hoflow.hands.mirror`), and a sequence
without one of the hands repeats the other's code (the paper's single-hand pre-training
duplicates right into left). Decoding mirrors the left hand back and re-anchors its
translation on the RIGHT slot's object trajectory, so both hands hold the same object.

* **latent** (Inter-VAE, the paper's model): token = ``[z_o^r ‖ z_h^r ‖ z_o^l ‖ z_h^l]``
  (4 Z numbers, z = μ of the VAE's encoders). :func:`encode_latents` encodes one right-hand
  batch (a left hand arrives mirrored), :func:`join_hands` packs both hands' codes into
  tokens, :func:`decode_tokens` runs the frozen decoders.
* **pose** (R1 of the paper's Table abl_fm, no VAE): token = 4 frames x [right ‖ left] x
  :data:`FRAME_DIM` (object target 9 + hand target 99), i.e. 864 numbers:
  :func:`pose_targets`, :func:`pose_tokens_from_frames`, :func:`decode_pose_tokens`.

Everything is in the VAE's scene frame (``object_relative='full'``: the object's frame-0 pose
is the identity; 'translation': its frame-0 translation at the origin, world axes kept; the
pose codec always uses 'translation'). Reflecting across x = 0 of that frame is right in both:
a mirrored sequence's scene frame is the mirror image of the original's. Decoded motion is a
dict ``{"object_pose": (B,N,4,4), side: {global_orient (B,N,3), hand_pose (B,N,45),
transl (B,N,3)}}`` with N = 4 L frames (metres, radians, MANO convention of the hand model).
"""

from __future__ import annotations

from typing import Callable

import numpy as np
import torch
from torch import Tensor

from hoflow.hands.mirror import mirror_hand_params
from hoflow.models.features import (HAND_TARGET_DIM, OBJECT_DIM, hand_target, object_descriptor,
                                    params_from_targets)
from hoflow.models.vae.temporal import FRAMES_PER_LATENT
from hoflow.rotations import make_rigid

__all__ = ["FRAMES_PER_TOKEN", "FRAME_DIM", "encode_latents", "join_hands", "decode_tokens",
           "pose_targets", "pose_tokens_from_frames", "decode_pose_tokens", "decode_motion"]

# Pose tokens use the latent grid, so a pose model and a latent model of one store have the
# same number of tokens.
FRAMES_PER_TOKEN = FRAMES_PER_LATENT                  # 4
FRAME_DIM = OBJECT_DIM + HAND_TARGET_DIM             # 108 per hand and frame (pose codec)
MOTION_KEYS = ("global_orient", "hand_pose", "transl")


# =============================================================================================
# Shared: both hands from decoded targets
# =============================================================================================


def _motion(right: dict[str, Tensor], left: Callable[[], dict[str, Tensor]],
            hands: tuple[str, ...]) -> dict:
    """Decoded motion from the right slot's :func:`params_from_targets` output and a thunk
    giving the left slot's (only called when the left hand is wanted)."""
    out: dict = {"object_pose": right["object_pose"]}
    if "right" in hands:
        out["right"] = {k: right[k] for k in MOTION_KEYS}
    if "left" in hands:
        lft = left()
        go, hp, rel = mirror_hand_params(lft["global_orient"], lft["hand_pose"],
                                         lft["transl_rel"])
        out["left"] = {"global_orient": go, "hand_pose": hp,
                       "transl": rel + right["object_pose"][..., :3, 3]}
    return out


def join_hands(right: np.ndarray, left: np.ndarray, has_right: np.ndarray,
               has_left: np.ndarray) -> np.ndarray:
    """Per-hand codes of n sequences -> ``[right ‖ left]`` along the last axis.

    Args: right, left (n, T, C) codes (rows of a missing hand are ignored); has_right,
    has_left (n,) bool. A missing hand takes the other hand's code (right falls back to left,
    left to the resulting right). Returns (n, T, 2C), same dtype.
    """
    r = np.where(has_right[:, None, None], right, left)
    lft = np.where(has_left[:, None, None], left, r)
    return np.concatenate([r, lft], axis=-1)


# =============================================================================================
# Latent codec (Inter-VAE)
# =============================================================================================


@torch.no_grad()
def encode_latents(vae, batch: dict) -> Tensor:
    """One right-hand batch (a left hand mirrored to a right one, as
    :class:`hoflow.training.hand_items.HandItems` gives it; the InterVAE batch format) ->
    (B, N/4, 2 Z) ``[z_o ‖ z_h]`` with z = μ."""
    mu_o, _, mu_h, _ = vae.encode(batch)
    return torch.cat([mu_o, mu_h], dim=-1)


@torch.no_grad()
def decode_tokens(vae, tokens: Tensor, hands: tuple[str, ...] = ("right",)) -> dict:
    """Latent tokens (B, L, 4 Z) -> decoded motion of ``hands`` (module docstring), N = 4 L.

    The object decoder reconstructs the object trajectory from z_o^r; the hand decoder the
    right hand from [z_h^r, z_o^r]; the left hand is decoded from its own slots as a
    mirrored right hand and reflected back (paper Algorithm 1)."""
    Z = vae.cfg.latent_dim
    z_or, z_hr, z_ol, z_hl = tokens.float().split(Z, dim=-1)
    dec = vae.decode(z_or, z_hr)
    right = params_from_targets(dec["object"], dec["hand"])

    def left() -> dict[str, Tensor]:
        dl = vae.decode(z_ol, z_hl)
        return params_from_targets(dl["object"], dl["hand"])
    return _motion(right, left, hands)


# =============================================================================================
# Pose codec (R1: no VAE)
# =============================================================================================


def pose_targets(batch: dict) -> Tensor:
    """A right-hand batch (HandItems format) -> (B, N, 108) scene-frame pose targets
    ([object target 9 ‖ hand target 99], frame-0 object translation at the origin)."""
    pose = make_rigid(batch["object_rot"], batch["object_transl"])
    shift = pose[:, :1, :3, 3]                                         # frame-0 translation
    pose = pose.clone()
    pose[..., :3, 3] -= shift
    transl_rel = batch["right_transl"] - shift - pose[..., :3, 3]
    return torch.cat([object_descriptor(pose), hand_target(batch["right_global_orient"],
                      batch["right_hand_pose"], transl_rel)], dim=-1)


def pose_tokens_from_frames(frames: np.ndarray) -> np.ndarray:
    """(n, N, 2 x 108) per-frame [right ‖ left] targets (:func:`join_hands` of two
    :func:`pose_targets`) -> (n, N/4, 864) pose tokens."""
    n, N, _ = frames.shape
    return frames.reshape(n, N // FRAMES_PER_TOKEN, FRAMES_PER_TOKEN * 2 * FRAME_DIM)


def decode_pose_tokens(tokens: Tensor, hands: tuple[str, ...] = ("right",)) -> dict:
    """Pose tokens (B, L, 864) -> decoded motion of ``hands`` (as :func:`decode_tokens`)."""
    B, L, _ = tokens.shape
    fr = tokens.float().reshape(B, L * FRAMES_PER_TOKEN, 2, FRAME_DIM)
    right = params_from_targets(fr[:, :, 0, :OBJECT_DIM], fr[:, :, 0, OBJECT_DIM:])
    return _motion(right, lambda: params_from_targets(fr[:, :, 1, :OBJECT_DIM],
                                                      fr[:, :, 1, OBJECT_DIM:]), hands)


def decode_motion(tokens: Tensor, vae=None, hands: tuple[str, ...] = ("right",)) -> dict:
    """Either codec by what the generator has: latent tokens through ``vae``, or pose tokens
    when ``vae`` is None (an R1 checkpoint)."""
    if vae is None:
        return decode_pose_tokens(tokens, hands)
    return decode_tokens(vae, tokens, hands)
