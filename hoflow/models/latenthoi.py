"""R2 of the paper's Table abl_fm: LatentHOI's representation as tokens <-> motion.

LatentHOI (Li et al. 2025) encodes every frame on its own: a VAE embeds the local hand pose
(the finger joints) into a latent, the global hand motion and the object motion stay in
explicit pose space. Here, per hand and frame f (in the scene frame R1 uses: the VAE's,
:func:`hoflow.models.codec.pose_targets`):

* ``z_f`` (Z): the per-frame hand-pose VAE's latent (z = μ) of the 45 finger-pose numbers
  (:class:`hoflow.models.pose_vae.PoseVAE`);
* ``g_f`` (:data:`GLOBAL_DIM` = 18): the explicit global motion — object 6D rotation +
  translation (9, the object target), wrist 6D orientation (6, joint 0 of the hand target)
  and hand translation relative to the object's (3, ``transl_rel``).

A token holds :data:`~hoflow.models.codec.FRAMES_PER_TOKEN` = 4 frames and both hands, as the
latent tokens do, right slot first:
``[z_0..z_3 ‖ g_0..g_3]_right ‖ [z_0..z_3 ‖ g_0..g_3]_left`` (D = 2 x 4 x (Z + 18); the left hand mirrored into a right one, a missing hand duplicating the
other's slot: :func:`hoflow.models.codec.join_hands`). The first half of the channels is the
right slot, so :func:`hoflow.models.codec.hand_slots` of latent tokens applies unchanged.

Decoding turns each frame back into R1's pose target (object 9 ‖ 16 joint 6D + transl_rel 99),
the finger joints from the pose VAE's decoder, and runs the pose codec
(:func:`hoflow.models.codec.decode_pose_tokens`): both hands, mirroring and per-sample
presence exactly as R1. The explicit part is recovered exactly (to float rounding and the
6D Gram-Schmidt step).
"""

from __future__ import annotations

from typing import Callable

import torch
from torch import Tensor

from hoflow.hands.base import NUM_JOINTS
from hoflow.models.codec import FRAME_DIM, FRAMES_PER_TOKEN, decode_pose_tokens
from hoflow.models.features import HAND_TRANSL_REL, OBJECT_DIM
from hoflow.rotations import axis_angle_to_matrix, matrix_to_rot6d

__all__ = ["GLOBAL_DIM", "token_dim", "global_from_targets", "slot_tokens", "split_slot",
           "pose_frames", "decode_latenthoi_tokens"]

GLOBAL_DIM = OBJECT_DIM + 6 + 3          # 18 per hand and frame: object 9 | wrist 6D | transl_rel
_WRIST = slice(OBJECT_DIM, OBJECT_DIM + 6)
_TRANSL = slice(OBJECT_DIM + 6, GLOBAL_DIM)


def token_dim(latent_dim: int) -> int:
    """Channels of an R2 token for a pose VAE of ``latent_dim`` (per hand and frame)."""
    return 2 * FRAMES_PER_TOKEN * (latent_dim + GLOBAL_DIM)


def global_from_targets(targets: Tensor) -> Tensor:
    """(..., 108) R1 pose targets [object 9 ‖ hand 99] -> (..., 18) explicit global motion
    [object 9 ‖ wrist 6D ‖ transl_rel 3] (the finger joints' 90 numbers dropped)."""
    hand = targets[..., OBJECT_DIM:]
    return torch.cat([targets[..., :OBJECT_DIM], hand[..., :6], hand[..., HAND_TRANSL_REL]], -1)


def slot_tokens(z: Tensor, glob: Tensor) -> Tensor:
    """One hand's per-frame codes -> its token slot.

    Args: z (n, N, Z) finger latents; glob (n, N, 18) :func:`global_from_targets`; N a
    multiple of 4. Returns (n, N/4, 4 (Z + 18)): per token ``[z_0..z_3 ‖ g_0..g_3]``."""
    n, N, Z = z.shape
    if N % FRAMES_PER_TOKEN or glob.shape != (n, N, GLOBAL_DIM):
        raise ValueError(f"slot_tokens: z (n, N, Z) and glob (n, N, {GLOBAL_DIM}) with N a "
                         f"multiple of {FRAMES_PER_TOKEN}, got {tuple(z.shape)} and "
                         f"{tuple(glob.shape)}")
    L = N // FRAMES_PER_TOKEN
    return torch.cat([z.reshape(n, L, FRAMES_PER_TOKEN * Z),
                      glob.reshape(n, L, FRAMES_PER_TOKEN * GLOBAL_DIM)], dim=-1)


def split_slot(slot: Tensor, latent_dim: int) -> tuple[Tensor, Tensor]:
    """Inverse of :func:`slot_tokens`: (B, L, 4 (Z + 18)) -> z (B, 4L, Z), glob (B, 4L, 18)."""
    B, L, S = slot.shape
    if S != FRAMES_PER_TOKEN * (latent_dim + GLOBAL_DIM):
        raise ValueError(f"split_slot: {FRAMES_PER_TOKEN * (latent_dim + GLOBAL_DIM)} channels "
                         f"for latent_dim={latent_dim}, got {S}")
    cut = FRAMES_PER_TOKEN * latent_dim
    return (slot[..., :cut].reshape(B, L * FRAMES_PER_TOKEN, latent_dim),
            slot[..., cut:].reshape(B, L * FRAMES_PER_TOKEN, GLOBAL_DIM))


def _frame_targets(z: Tensor, glob: Tensor, decode_hand_pose: Callable[[Tensor], Tensor]
                   ) -> Tensor:
    """(B, N, Z), (B, N, 18) -> (B, N, 108) R1 pose targets (fingers from the decoder)."""
    hp = decode_hand_pose(z)                                              # (B, N, 45) rad
    B, N = hp.shape[:2]
    fingers = matrix_to_rot6d(axis_angle_to_matrix(hp.reshape(B, N, NUM_JOINTS - 1, 3)))
    return torch.cat([glob[..., :OBJECT_DIM], glob[..., _WRIST],
                      fingers.reshape(B, N, 6 * (NUM_JOINTS - 1)), glob[..., _TRANSL]], dim=-1)


def pose_frames(tokens: Tensor, latent_dim: int,
                decode_hand_pose: Callable[[Tensor], Tensor]) -> Tensor:
    """R2 tokens (B, L, :func:`token_dim`) -> (B, 4L, 2, 108) per-frame [right, left] R1 pose
    targets; ``decode_hand_pose`` maps latents (B, N, Z) to finger poses (B, N, 45)."""
    B, L, D = tokens.shape
    if D != token_dim(latent_dim):
        raise ValueError(f"R2 tokens of a latent_dim={latent_dim} pose VAE have "
                         f"{token_dim(latent_dim)} channels, got {D}")
    tokens = tokens.float()
    slots = tokens.split(D // 2, dim=-1)
    frames = [_frame_targets(*split_slot(s, latent_dim), decode_hand_pose) for s in slots]
    return torch.stack(frames, dim=2)


def decode_latenthoi_tokens(tokens: Tensor, latent_dim: int,
                            decode_hand_pose: Callable[[Tensor], Tensor],
                            hands: tuple[str, ...] = ("right",),
                            presence: Tensor | None = None) -> dict:
    """R2 tokens (B, L, D) -> decoded motion (the dict of :mod:`hoflow.models.codec`, N = 4L
    frames) of ``hands`` in every sample or per-sample ``presence`` (B, 2) bool."""
    fr = pose_frames(tokens, latent_dim, decode_hand_pose)               # (B, N, 2, 108)
    B, N = fr.shape[:2]
    pose_tokens = fr.reshape(B, N // FRAMES_PER_TOKEN, FRAMES_PER_TOKEN * 2 * FRAME_DIM)
    return decode_pose_tokens(pose_tokens, hands, presence)
