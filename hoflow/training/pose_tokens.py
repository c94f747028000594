"""R1 of the paper's Table abl_fm: generation directly in pose space (no VAE).

A pose token packs 4 consecutive frames of the decoders' own target representation — object
6D rotation + translation (9) and hand 16 joint 6D rotations + translation relative to the
object (99) — for the right hand and the mirrored left hand: 4 x 2 x 108 = 864 numbers, in the
same scene frame as Inter-VAE (object frame-0 translation at the origin). Same MAR + flow
head, same training loop, same sampler; only the tokens differ (``FlowConfig.variant='pose'``).
The token layout and its decoding are the pose codec of :mod:`hoflow.models.codec`; this
module writes the tokens of a store.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from tqdm.auto import tqdm

from hoflow.data.store import Store
from hoflow.models.codec import FRAME_DIM, join_hands, pose_targets, pose_tokens_from_frames
from hoflow.training.hand_items import HandItems

POSE_FIELD = "pose_tokens"


@torch.no_grad()
def encode_pose_store(data: str | Path, splits: list[str] | None = None, batch_size: int = 64,
                      force: bool = False, progress: bool = True) -> dict[str, tuple]:
    """Write ``pose_tokens`` (num_seqs, N/4, 864) per split (missing hand: duplicated)."""
    store = Store(data)
    F = store.frames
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
        frames = join_hands(per[0], per[1], have[0], have[1])            # (n, F, 216)
        tokens = pose_tokens_from_frames(frames)
        store.add_array(split, POSE_FIELD, tokens, force=force)
        written[split] = tokens.shape
    return written
