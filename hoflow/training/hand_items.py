"""Training items of Inter-VAE: one (sequence, hand) pair each, always as a RIGHT hand.

The paper mirrors left hands into right hands (LatentHOI's protocol) so one right-hand VAE
serves both: a left-hand item is reflected across x = 0 — hand parameters
(:func:`hoflow.hands.mirror.mirror_hand_params`), object pose (``M T M``) and the canonical
object points (``M p``) — and handed to the model in the ``right_*`` fields. Its object id
is made distinct (``2·id + 1``) so the per-object grouping cache never mixes a mirrored
object with the original.
"""

from __future__ import annotations

import numpy as np
import torch

from hoflow.data.torch_dataset import StoreDataset
from hoflow.hands.mirror import mirror_hand_params, mirror_points, mirror_rotation_matrix

SIDES = ("right", "left")
HAND_FIELDS = ("global_orient", "hand_pose", "transl", "betas")


class HandItems:
    """Indexable over (store index, side) pairs; ``__getitems__`` returns right-hand batches.

    Batch keys: object_rot (B,F,3,3), object_transl (B,F,3), object_points (B,P,3),
    right_global_orient (B,F,3), right_hand_pose (B,F,45), right_transl (B,F,3),
    right_betas (B,10), object_id (B,), valid_mask (B,F), side (B,) 0 = right / 1 = left,
    store_index (B,).
    """

    def __init__(self, store, split: str = "train", sides: tuple[str, ...] = SIDES):
        probe = StoreDataset(store, split, fields=["length"])
        sp = probe.split
        hands = [s for s in sides if f"{s}_global_orient" in sp.fields]
        fields = ["object_rot", "object_transl", "object_points", "object_id", "valid_mask"]
        fields += [f"{s}_{k}" for s in hands for k in HAND_FIELDS]
        self.data = StoreDataset(store, split, fields=fields)
        present = sp.batch(np.arange(len(sp)), [f"{s}_present" for s in hands])
        items = []
        for si, s in enumerate(hands):
            idx = np.nonzero(present[f"{s}_present"])[0]
            items.append(np.stack([idx, np.full_like(idx, SIDES.index(s))], 1))
        self.items = np.concatenate(items) if items else np.zeros((0, 2), np.int64)
        order = np.lexsort((self.items[:, 1], self.items[:, 0]))
        self.items = self.items[order]

    def __len__(self) -> int:
        return len(self.items)

    def __getitems__(self, indices) -> dict[str, torch.Tensor]:
        sel = self.items[np.asarray(indices, dtype=np.int64)]
        raw = self.data.batch(sel[:, 0].tolist())
        left = torch.from_numpy(sel[:, 1] == 1)
        out = {k: raw[k] for k in ("object_rot", "object_transl", "object_points", "valid_mask")}
        out["object_id"] = raw["object_id"].long() * 2 + left.long()
        out["side"] = left.long()
        out["store_index"] = torch.from_numpy(sel[:, 0])
        for k in HAND_FIELDS:
            out[f"right_{k}"] = raw[f"right_{k}"].clone() if "right_" + k in raw else None
        if left.any():
            go, hp, tr = mirror_hand_params(raw["left_global_orient"][left],
                                            raw["left_hand_pose"][left], raw["left_transl"][left])
            for k, v in (("global_orient", go), ("hand_pose", hp), ("transl", tr),
                         ("betas", raw["left_betas"][left])):
                if out[f"right_{k}"] is None:
                    out[f"right_{k}"] = torch.zeros_like(raw[f"left_{k}"])
                out[f"right_{k}"][left] = v
            m = left[:, None]
            out["object_rot"] = torch.where(m[..., None, None],
                                            mirror_rotation_matrix(out["object_rot"]),
                                            out["object_rot"])
            out["object_transl"] = torch.where(m[..., None], mirror_points(out["object_transl"]),
                                               out["object_transl"])
            out["object_points"] = torch.where(m[..., None], mirror_points(out["object_points"]),
                                               out["object_points"])
        return out
