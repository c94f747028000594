"""R1 of the paper's Table abl_fm: generation directly in pose space (no VAE).

A pose token packs 4 consecutive frames of the decoders' own target representation — object
6D rotation + translation (9) and hand 16 joint 6D rotations + translation relative to the
object (99) — for the right hand and the mirrored left hand: 4 x 2 x 108 = 864 numbers, in the
same scene frame as Inter-VAE (object frame-0 translation at the origin). Same MAR + flow
head, same training loop, same sampler; only the tokens differ (``FlowConfig.variant='pose'``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from tqdm.auto import tqdm

from hoflow.data.store import Store
from hoflow.hands.mirror import mirror_hand_params
from hoflow.models.features import hand_target, object_descriptor, params_from_targets
from hoflow.rotations import make_rigid
from hoflow.training.hand_items import HandItems

POSE_FIELD = "pose_tokens"
FRAME_DIM = 9 + 99          # object target + hand target
FRAMES_PER_TOKEN = 4


def pose_targets(batch: dict) -> torch.Tensor:
    """A right-hand batch (HandItems format) -> (B, N, 108) scene-frame pose targets."""
    pose = make_rigid(batch["object_rot"], batch["object_transl"])
    shift = pose[:, :1, :3, 3]                                         # frame-0 translation
    pose = pose.clone()
    pose[..., :3, 3] -= shift
    transl_rel = batch["right_transl"] - shift - pose[..., :3, 3]
    return torch.cat([object_descriptor(pose), hand_target(batch["right_global_orient"],
                      batch["right_hand_pose"], transl_rel)], dim=-1)


@torch.no_grad()
def encode_pose_store(data: str | Path, splits: list[str] | None = None, batch_size: int = 64,
                      force: bool = False, progress: bool = True) -> dict[str, tuple]:
    """Write ``pose_tokens`` (num_seqs, N/4, 864) per split (missing hand: duplicated)."""
    store = Store(data)
    F = store.frames
    L = F // FRAMES_PER_TOKEN
    written = {}
    for split in splits or store.splits:
        items = HandItems(store, split)
        n = len(store.split(split))
        per = {s: np.zeros((n, F, FRAME_DIM), np.float32) for s in (0, 1)}
        have = {s: np.zeros(n, bool) for s in (0, 1)}
        for lo in tqdm(range(0, len(items), batch_size), disable=not progress,
                       desc=f"pose tokens {split}"):
            b = items.__getitems__(list(range(lo, min(len(items), lo + batch_size))))
            t = pose_targets(b).numpy()
            idx, side = b["store_index"].numpy(), b["side"].numpy()
            for s in (0, 1):
                per[s][idx[side == s]] = t[side == s]
                have[s][idx[side == s]] = True
        right = np.where(have[0][:, None, None], per[0], per[1])
        left = np.where(have[1][:, None, None], per[1], right)
        frames = np.concatenate([right, left], axis=-1)                 # (n, F, 216)
        tokens = frames.reshape(n, L, FRAMES_PER_TOKEN * 2 * FRAME_DIM)
        store.add_array(split, POSE_FIELD, tokens, force=force)
        written[split] = tokens.shape
    return written


def decode_pose_tokens(tokens: torch.Tensor, hands: tuple[str, ...] = ("right",)) -> dict:
    """(B, L, 864) -> the same dict as :func:`hoflow.sampling.decode.decode_tokens`."""
    B, L, _ = tokens.shape
    fr = tokens.float().reshape(B, L * FRAMES_PER_TOKEN, 2, FRAME_DIM)
    right = params_from_targets(fr[:, :, 0, :9], fr[:, :, 0, 9:])
    out: dict = {"object_pose": right["object_pose"]}
    if "right" in hands:
        out["right"] = {k: right[k] for k in ("global_orient", "hand_pose", "transl")}
    if "left" in hands:
        left = params_from_targets(fr[:, :, 1, :9], fr[:, :, 1, 9:])
        go, hp, rel = mirror_hand_params(left["global_orient"], left["hand_pose"],
                                         left["transl_rel"])
        out["left"] = {"global_orient": go, "hand_pose": hp,
                       "transl": rel + right["object_pose"][..., :3, 3]}
    return out
