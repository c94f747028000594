"""R1 of the paper's Table abl_fm: generation directly in pose space (no VAE).

A pose token packs 4 consecutive frames of the decoders' own target representation — object
6D rotation + translation (9) and hand 16 joint 6D rotations + translation relative to the
object (99) — for the right hand and the mirrored left hand: 4 x 2 x 108 = 864 numbers. Same
MAR + flow head, same training loop, same sampler; only the tokens differ
(``FlowConfig.variant='pose'``). The token layout and its decoding are the pose codec of
:mod:`hoflow.models.codec`; this module writes the tokens of a store.

**Scene frame.** The tokens live in the same scene frame as Inter-VAE's, made by the VAE's
own code (:func:`hoflow.models.features.scene_targets`): by default the frame of the VAE
config in force, ``VAEConfig().object_relative`` = 'full' (the object's frame-0 pose is the
identity), or that of a given VAE config (``vae_config=``, e.g. the checkpoint an R4 row
uses), or ``frame='translation'`` (frame-0 object translation removed, world axes kept: the
only frame of hoflow before this option). So R1 and R4 rows compare the same frame. The
'full' frame moves the MANO root about the hand's rest wrist J0, so it needs the hand model
the data is used with (``hand``, as ``hoflow train vae --hand``).

The frame, the hand model and the VAE config they came from are recorded next to the tokens
(``<store>/splits/<split>/extra/pose_tokens.json``, :func:`pose_token_info`) and a flow run
trained on them stores that record in its checkpoint (``extra["pose_tokens"]``).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch
from tqdm.auto import tqdm

from hoflow.config import VAEConfig
from hoflow.data.store import Store
from hoflow.errors import InputError
from hoflow.hands import load_hand
from hoflow.models.codec import FRAME_DIM, join_hands, pose_targets, pose_tokens_from_frames
from hoflow.models.features import rest_wrist_of
from hoflow.training.hand_items import HandItems
from hoflow.utils.io import atomic_write_text

POSE_FIELD = "pose_tokens"
FRAMES = ("full", "translation")


def _info_path(store: Store, split: str) -> Path:
    return store.path / "splits" / split / "extra" / f"{POSE_FIELD}.json"


def pose_token_info(data: str | Path | Store, split: str = "train") -> dict:
    """The record written with a split's pose tokens: ``{"frame", "hand", "source"}``.

    Pose tokens written before the record existed were always in the 'translation' frame:
    such a split reads as ``{"frame": "translation", "hand": None, "source": "legacy"}``."""
    store = data if isinstance(data, Store) else Store(data)
    f = _info_path(store, split)
    if not f.is_file():
        return {"frame": "translation", "hand": None, "source": "legacy"}
    return json.loads(f.read_text(encoding="utf-8"))


def resolve_frame(frame: str | None, vae_config: VAEConfig | None) -> tuple[str, str]:
    """(frame, where it came from): ``frame`` if given, else ``vae_config``'s
    ``object_relative``, else the VAEConfig default. An InputError for an unknown frame."""
    if frame is None:
        cfg = vae_config or VAEConfig()
        return cfg.object_relative, ("vae config " + repr(cfg.name) if vae_config is not None
                                     else "VAEConfig default")
    if frame not in FRAMES:
        raise InputError("--frame", None, " or ".join(map(repr, FRAMES)), got=repr(frame))
    if vae_config is not None and vae_config.object_relative != frame:
        raise InputError("--frame", None, f"the VAE's own frame {vae_config.object_relative!r} "
                         "(or no --frame)", got=repr(frame))
    return frame, "given"


def per_hand_arrays(store: Store, split: str, fn, shape: tuple[int, ...], hand_model,
                    batch_size: int, progress: bool, desc: str) -> np.ndarray:
    """(num_seqs, shape[0], 2 * shape[1]) float32: ``fn(batch, j0)`` ((B, *shape) per hand
    item of :class:`HandItems`; ``j0`` the rest wrist of ``hand_model`` in the 'full' frame,
    else None) for the right and left slots of each sequence, joined by
    :func:`~hoflow.models.codec.join_hands` (a missing hand: the other's slot duplicated)."""
    items = HandItems(store, split)
    n = len(store.split(split))
    per = {s: np.zeros((n, *shape), np.float32) for s in (0, 1)}
    have = {s: np.zeros(n, bool) for s in (0, 1)}
    for lo in tqdm(range(0, len(items), batch_size), disable=not progress, desc=desc):
        b = items.__getitems__(list(range(lo, min(len(items), lo + batch_size))))
        j0 = None if hand_model is None else rest_wrist_of(
            hand_model, b["right_betas"], len(b["side"]), b["right_transl"])
        t = fn(b, j0).numpy()
        idx, side = b["store_index"].numpy(), b["side"].numpy()
        for s in (0, 1):
            per[s][idx[side == s]] = t[side == s]
            have[s][idx[side == s]] = True
    return join_hands(per[0], per[1], have[0], have[1])


@torch.no_grad()
def encode_pose_store(data: str | Path, splits: list[str] | None = None, batch_size: int = 64,
                      force: bool = False, progress: bool = True, *, frame: str | None = None,
                      vae_config: VAEConfig | None = None, hand: str = "builtin",
                      mano_dir: str | None = None) -> dict[str, tuple]:
    """Write ``pose_tokens`` (num_seqs, N/4, 864) per split (missing hand: duplicated), in the
    scene frame of :func:`resolve_frame` (module docstring), and their record."""
    frame, source = resolve_frame(frame, vae_config)
    store = Store(data)
    F = store.frames
    hand_model = load_hand(hand, side="right", mano_dir=mano_dir) if frame == "full" else None
    written = {}
    for split in splits or store.splits:
        frames = per_hand_arrays(store, split, lambda b, j0: pose_targets(b, frame, j0),
                                 (F, FRAME_DIM), hand_model, batch_size, progress,
                                 f"pose tokens {split}")                 # (n, F, 216)
        tokens = pose_tokens_from_frames(frames)
        store.add_array(split, POSE_FIELD, tokens, force=force)
        atomic_write_text(_info_path(store, split), json.dumps(
            {"frame": frame, "hand": hand, "source": source}, indent=1))
        written[split] = tokens.shape
    return written
