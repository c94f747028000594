"""Tokens <-> motion: the one place that knows how a token sequence encodes hand-object motion.

Two codecs share one token grid (a token = :data:`FRAMES_PER_TOKEN` = 4 frames) and one
convention for the two hands: the right hand is coded as is, the left hand as a mirrored right
hand (reflected across x = 0 of the scene frame, :mod:`hoflow.hands.mirror`), and a sequence
without one of the hands repeats the other's code (the paper's single-hand pre-training
duplicates right into left). Decoding mirrors the left hand back and re-anchors its
translation on the RIGHT slot's object trajectory, so both hands hold the same object.

Which hands to decode: a tuple ``hands`` for every sample (a model of fixed hands, e.g.
``("right",)`` for right-only data: exactly the decoding of earlier versions), or a per-sample
``presence`` (B, 2) bool [right, left] (a model that predicts its hands, trained on mixed
data, where an absent hand's slot holds the neutral code). With per-sample presence the object
trajectory comes from the RIGHT slot when the right hand is present, else from the LEFT slot
mirrored back (``M T M``); a left hand re-anchors on whichever trajectory is used. A hands
tuple without "right" decodes the same way (presence (False, True)): the object then comes
from the left slot, which holds the left hand's own (mirrored) object code.

* **latent** (Inter-VAE, the paper's model): token = ``[z_o^r ‖ z_h^r ‖ z_o^l ‖ z_h^l]``
  (4 Z numbers, z = μ of the VAE's encoders). :func:`encode_latents` encodes one right-hand
  batch (a left hand arrives mirrored), :func:`join_hands` packs both hands' codes into
  tokens, :func:`decode_tokens` runs the frozen decoders.
* **pose** (R1 of the paper's Table abl_fm, no VAE): token = 4 frames x [right ‖ left] x
  :data:`FRAME_DIM` (object target 9 + hand target 99), i.e. 864 numbers:
  :func:`pose_targets`, :func:`pose_tokens_from_frames`, :func:`decode_pose_tokens`.
* **latenthoi** (R2, LatentHOI's representation): per frame a pose-VAE latent of the finger
  pose + explicit global motion; :mod:`hoflow.models.latenthoi` (decoded through R1's pose
  codec).

Everything is in the VAE's scene frame (``object_relative='full'``: the object's frame-0 pose
is the identity; 'translation': its frame-0 translation at the origin, world axes kept; the
pose codec takes the frame as ``pose_targets(frame=)``, the VAE's by default in
:func:`hoflow.training.pose_tokens.encode_pose_store`). Reflecting across x = 0 of that frame is right in both:
a mirrored sequence's scene frame is the mirror image of the original's. Decoded motion is a
dict ``{"object_pose": (B,N,4,4), side: {global_orient (B,N,3), hand_pose (B,N,45),
transl (B,N,3)}}`` with N = 4 L frames (metres, radians, MANO convention of the hand model);
decoded with ``presence`` it also holds ``"presence"`` (B, 2) bool, and a side's entry (there
when any sample has that hand) is meaningful only in the rows where the side is present.
"""

from __future__ import annotations

from typing import Callable

import numpy as np
import torch
from torch import Tensor

from hoflow.hands.mirror import mirror_hand_params, mirror_object_pose
from hoflow.models.features import (HAND_TARGET_DIM, OBJECT_DIM, params_from_targets,
                                    scene_targets)
from hoflow.models.vae.temporal import FRAMES_PER_LATENT
from hoflow.rotations import make_rigid

__all__ = ["FRAMES_PER_TOKEN", "FRAME_DIM", "SIDES", "encode_latents", "join_hands",
           "hand_slots", "decode_tokens", "pose_targets", "pose_tokens_from_frames",
           "decode_pose_tokens", "decode_motion"]

# Pose tokens use the latent grid, so a pose model and a latent model of one store have the
# same number of tokens.
FRAMES_PER_TOKEN = FRAMES_PER_LATENT                  # 4
FRAME_DIM = OBJECT_DIM + HAND_TARGET_DIM             # 108 per hand and frame (pose codec)
MOTION_KEYS = ("global_orient", "hand_pose", "transl")
SIDES = ("right", "left")                            # the order of the slots and presence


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


def _motion_presence(right: Callable[[], dict[str, Tensor]],
                     left: Callable[[], dict[str, Tensor]], presence: Tensor) -> dict:
    """Decoded motion with a per-sample hand set (module docstring); ``right`` / ``left``
    are thunks giving each slot's :func:`params_from_targets` output (each called at most
    once, only when some sample needs that slot)."""
    presence = torch.as_tensor(presence, dtype=torch.bool)
    if presence.ndim != 2 or presence.shape[1] != 2:
        raise ValueError(f"presence: expected (B, 2) bool [right, left], got "
                         f"{tuple(presence.shape)}")
    has_r, has_l = presence[:, 0], presence[:, 1]
    rt = right() if bool(has_r.any()) else None
    lt = left() if bool(has_l.any() or (~has_r).any()) else None
    if lt is not None:
        obj_l = mirror_object_pose(lt["object_pose"])        # the left slot is mirrored
    if rt is None:
        obj = obj_l
    elif lt is None:
        obj = rt["object_pose"]
    else:
        obj = torch.where(has_r.to(obj_l.device)[:, None, None, None], rt["object_pose"],
                          obj_l)
    out: dict = {"object_pose": obj, "presence": presence}
    if rt is not None:
        out["right"] = {k: rt[k] for k in MOTION_KEYS}
    if bool(has_l.any()):
        go, hp, rel = mirror_hand_params(lt["global_orient"], lt["hand_pose"], lt["transl_rel"])
        out["left"] = {"global_orient": go, "hand_pose": hp, "transl": rel + obj[..., :3, 3]}
    return out


def _decode(right: dict[str, Tensor] | Callable, left: Callable, hands, presence, B: int
            ) -> dict:
    """The one dispatch of both codecs: a fixed ``hands`` tuple with the right hand (today's
    path, bit for bit), else per-sample ``presence`` (a tuple without "right" = presence
    (False, True) in every row)."""
    if presence is None and "right" in hands:
        return _motion(right() if callable(right) else right, left, hands)
    if presence is None:
        presence = torch.tensor([[False, "left" in hands]]).expand(B, 2)
    return _motion_presence(right if callable(right) else (lambda: right), left, presence)


def hand_slots(token_dim: int, pose: bool = False) -> np.ndarray:
    """(2, D) bool: which token channels belong to the [right, left] slot.

    Latent tokens ``[z_o^r ‖ z_h^r ‖ z_o^l ‖ z_h^l]``: the first half is the right slot;
    pose tokens: 4 frames x [right ‖ left] x :data:`FRAME_DIM`, interleaved per frame."""
    if pose:
        if token_dim != FRAMES_PER_TOKEN * 2 * FRAME_DIM:
            raise ValueError(f"pose tokens have {FRAMES_PER_TOKEN * 2 * FRAME_DIM} channels, "
                             f"got {token_dim}")
        side = np.broadcast_to(np.arange(2)[None, :, None], (FRAMES_PER_TOKEN, 2, FRAME_DIM))
        side = side.reshape(-1)
    else:
        if token_dim % 2:
            raise ValueError(f"latent tokens have an even channel count, got {token_dim}")
        side = np.repeat(np.arange(2), token_dim // 2)
    return np.stack([side == 0, side == 1])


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
def decode_tokens(vae, tokens: Tensor, hands: tuple[str, ...] = ("right",),
                  presence: Tensor | None = None) -> dict:
    """Latent tokens (B, L, 4 Z) -> decoded motion (module docstring), N = 4 L, of ``hands``
    in every sample, or of each sample's own hand set ``presence`` (B, 2) bool [right, left].

    The object decoder reconstructs the object trajectory from z_o^r (from z_o^l, mirrored
    back, for a sample without the right hand); the hand decoder the right hand from
    [z_h^r, z_o^r]; the left hand is decoded from its own slots as a mirrored right hand and
    reflected back (paper Algorithm 1)."""
    Z = vae.cfg.latent_dim
    z_or, z_hr, z_ol, z_hl = tokens.float().split(Z, dim=-1)

    def right() -> dict[str, Tensor]:
        dec = vae.decode(z_or, z_hr)
        return params_from_targets(dec["object"], dec["hand"])

    def left() -> dict[str, Tensor]:
        dl = vae.decode(z_ol, z_hl)
        return params_from_targets(dl["object"], dl["hand"])
    return _decode(right, left, hands, presence, tokens.shape[0])


# =============================================================================================
# Pose codec (R1: no VAE)
# =============================================================================================


def pose_targets(batch: dict, frame: str = "translation",
                 rest_wrist: Tensor | None = None) -> Tensor:
    """A right-hand batch (HandItems format) -> (B, N, 108) scene-frame pose targets
    ([object target 9 ‖ hand target 99]) in the VAE's scene frame ``frame``
    (``VAEConfig.object_relative``: 'translation' = frame-0 object translation at the origin,
    'full' = frame-0 object pose the identity, which needs ``rest_wrist`` (B,3), the hand
    model's J0 for the batch's betas: :func:`hoflow.models.features.rest_wrist_of`). The
    frame code is Inter-VAE's own (:func:`hoflow.models.features.scene_targets`)."""
    obj, hand = scene_targets(make_rigid(batch["object_rot"], batch["object_transl"]),
                              batch["right_global_orient"], batch["right_hand_pose"],
                              batch["right_transl"], frame, rest_wrist)
    return torch.cat([obj, hand], dim=-1)


def pose_tokens_from_frames(frames: np.ndarray) -> np.ndarray:
    """(n, N, 2 x 108) per-frame [right ‖ left] targets (:func:`join_hands` of two
    :func:`pose_targets`) -> (n, N/4, 864) pose tokens."""
    n, N, _ = frames.shape
    return frames.reshape(n, N // FRAMES_PER_TOKEN, FRAMES_PER_TOKEN * 2 * FRAME_DIM)


def decode_pose_tokens(tokens: Tensor, hands: tuple[str, ...] = ("right",),
                       presence: Tensor | None = None) -> dict:
    """Pose tokens (B, L, 864) -> decoded motion of ``hands`` or per-sample ``presence`` (as
    :func:`decode_tokens`)."""
    B, L, _ = tokens.shape
    fr = tokens.float().reshape(B, L * FRAMES_PER_TOKEN, 2, FRAME_DIM)
    return _decode(lambda: params_from_targets(fr[:, :, 0, :OBJECT_DIM], fr[:, :, 0, OBJECT_DIM:]),
                   lambda: params_from_targets(fr[:, :, 1, :OBJECT_DIM], fr[:, :, 1, OBJECT_DIM:]),
                   hands, presence, B)


def decode_motion(tokens: Tensor, vae=None, hands: tuple[str, ...] = ("right",),
                  presence: Tensor | None = None) -> dict:
    """The codec of what the generator has: latent tokens through ``vae``, pose tokens when
    ``vae`` is None (an R1 checkpoint), R2 tokens when ``vae`` is the per-frame hand-pose VAE
    (:class:`hoflow.models.pose_vae.PoseVAE`, which decodes them itself: a duck-typed
    ``decode_motion``, so this module need not import it); ``hands`` / ``presence`` as
    :func:`decode_tokens`."""
    if vae is None:
        return decode_pose_tokens(tokens, hands, presence)
    if hasattr(vae, "decode_motion"):   # R2 (LatentHOI's representation)
        return vae.decode_motion(tokens, hands, presence)
    return decode_tokens(vae, tokens, hands, presence)
