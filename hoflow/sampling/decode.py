"""Tokens -> motion: split each token, run the frozen decoders, mirror the left hand back.

Token layout [z_o^r ‖ z_h^r ‖ z_o^l ‖ z_h^l]. The object decoder reconstructs the object
trajectory from z_o^r; the hand decoder predicts the right hand from [z_h^r, z_o^r]. The left
hand is decoded as a mirrored right hand from its own slots and reflected back across x = 0
(paper Algorithm 1, "Mirror the decoded right-hand motion for left-hand cases"); its
translation is re-anchored on the right slot's object trajectory so both hands hold the
same object. Everything is in the VAE's scene frame (``object_relative='full'``: the object's
frame-0 pose is the identity; 'translation': its frame-0 translation at the origin, world axes
kept). Reflecting across x = 0 of that frame is right in both: a mirrored sequence's scene
frame is the mirror image of the original's.
"""

from __future__ import annotations

import torch
from torch import Tensor

from hoflow.hands.mirror import mirror_hand_params
from hoflow.models.features import params_from_targets


@torch.no_grad()
def decode_tokens(vae, tokens: Tensor, hands: tuple[str, ...] = ("right",)) -> dict:
    """tokens (B, L, 4Z) -> {"object_pose": (B,N,4,4), side: {global_orient, hand_pose,
    transl}} with N = 4L frames (metres, radians, MANO convention of the VAE's hand)."""
    Z = vae.cfg.latent_dim
    z_or, z_hr, z_ol, z_hl = tokens.float().split(Z, dim=-1)
    dec = vae.decode(z_or, z_hr)
    right = params_from_targets(dec["object"], dec["hand"])
    out: dict = {"object_pose": right["object_pose"]}
    if "right" in hands:
        out["right"] = {k: right[k] for k in ("global_orient", "hand_pose", "transl")}
    if "left" in hands:
        dl = vae.decode(z_ol, z_hl)
        left = params_from_targets(dl["object"], dl["hand"])
        go, hp, rel = mirror_hand_params(left["global_orient"], left["hand_pose"],
                                         left["transl_rel"])
        out["left"] = {"global_orient": go, "hand_pose": hp,
                       "transl": rel + right["object_pose"][..., :3, 3]}
    return out
