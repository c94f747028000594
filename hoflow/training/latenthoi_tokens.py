"""R2 of the paper's Table abl_fm: LatentHOI's representation, written into a store as tokens.

    hoflow encode --checkpoint runs/pose_vae/last.pt --data STORE      # a pose-vae checkpoint

Per (sequence, hand) and frame: the per-frame pose VAE's latent (z = μ) of the finger pose,
and the explicit global motion — object 6D + translation, wrist 6D, hand translation relative
to the object — in the scene frame R1's pose tokens use (:func:`hoflow.training.pose_tokens.
resolve_frame`: the VAE default 'full' unless ``frame=`` says otherwise; 'full' moves the
MANO root about the hand's rest wrist J0, from the pose VAE's hand model). The token layout
is :mod:`hoflow.models.latenthoi`'s; the field is ``latenthoi_tokens`` (num_seqs, N/4, D).

Next to the tokens, ``<store>/splits/<split>/extra/latenthoi_tokens.json`` records the frame,
the hand model, the latent size and the pose VAE (path and :func:`~hoflow.training.pose_vae.
pose_vae_fingerprint`); a flow run trained on them checks that its ``--vae`` is that pose VAE
(:func:`check_pose_vae`) and stores the record (``extra["latenthoi_tokens"]``).
"""

from __future__ import annotations

import json
from pathlib import Path

import torch

from hoflow.data.store import Store
from hoflow.errors import InputError
from hoflow.hands import load_hand
from hoflow.models.codec import pose_targets
from hoflow.models.latenthoi import global_from_targets, slot_tokens
from hoflow.models.pose_vae import PoseVAE
from hoflow.training.pose_tokens import per_hand_arrays, resolve_frame
from hoflow.training.pose_vae import load_pose_vae, pose_vae_fingerprint
from hoflow.utils.io import atomic_write_text

LATENTHOI_FIELD = "latenthoi_tokens"

__all__ = ["LATENTHOI_FIELD", "latenthoi_slots", "encode_latenthoi_store",
           "latenthoi_token_info", "check_pose_vae"]


def _info_path(store: Store, split: str) -> Path:
    return store.path / "splits" / split / "extra" / f"{LATENTHOI_FIELD}.json"


def latenthoi_token_info(data: str | Path | Store, split: str = "train") -> dict | None:
    """The record written with a split's R2 tokens (module docstring), or None."""
    store = data if isinstance(data, Store) else Store(data)
    f = _info_path(store, split)
    return json.loads(f.read_text(encoding="utf-8")) if f.is_file() else None


@torch.no_grad()
def latenthoi_slots(model: PoseVAE, batch: dict, frame: str,
                    rest_wrist: torch.Tensor | None = None) -> torch.Tensor:
    """One right-hand batch (:class:`HandItems` format) -> (B, N/4, 4 (Z + 18)) token slots:
    per frame the finger latent μ and the explicit global motion in scene frame ``frame``
    (``rest_wrist`` (B, 3) J0 for 'full', as :func:`hoflow.models.codec.pose_targets`)."""
    glob = global_from_targets(pose_targets(batch, frame, rest_wrist))       # (B, N, 18)
    dev = next(model.parameters()).device
    mu, _ = model.encode(batch["right_hand_pose"].to(dev))                  # (B, N, Z)
    return slot_tokens(mu.cpu(), glob.float().cpu())


@torch.no_grad()
def encode_latenthoi_store(data: str | Path, pose_vae: str | Path, splits: list[str] | None = None,
                           batch_size: int = 64, force: bool = False, progress: bool = True, *,
                           frame: str | None = None, hand: str | None = None,
                           mano_dir: str | None = None,
                           device: str | torch.device = "cpu") -> dict[str, tuple]:
    """Write ``latenthoi_tokens`` (num_seqs, N/4, D) per split with the pose VAE checkpoint
    ``pose_vae`` (missing hand: the other's slot duplicated) and their record; ``hand``: the
    hand model of the 'full' frame's rest wrist (default: the pose VAE's). Returns the shapes."""
    frame, source = resolve_frame(frame, None)
    model, rec = load_pose_vae(pose_vae, device=device)
    hand = hand or rec["hand"]
    store = Store(data)
    for s in splits or []:
        store.split(s)   # an unknown split fails before any work
    hand_model = load_hand(hand, side="right", mano_dir=mano_dir) if frame == "full" else None
    info = {"frame": frame, "hand": hand, "source": source,
            "latent_dim": model.cfg.latent_dim, "pose_vae": str(pose_vae),
            "pose_vae_fingerprint": pose_vae_fingerprint(rec["weights"])}
    written = {}
    for split in splits or store.splits:
        S = 4 * (model.cfg.latent_dim + 18)
        tokens = per_hand_arrays(store, split,
                                 lambda b, j0: latenthoi_slots(model, b, frame, j0),
                                 (store.frames // 4, S), hand_model, batch_size, progress,
                                 f"latenthoi tokens {split}")                 # (n, L, 2S)
        store.add_array(split, LATENTHOI_FIELD, tokens, force=force)
        atomic_write_text(_info_path(store, split), json.dumps(info, indent=1), force=True)
        written[split] = tokens.shape
    return written


def check_pose_vae(store: Store, record: dict, split: str = "train") -> dict:
    """The split's R2 token record, after checking that it was written with the pose VAE
    ``record`` (:func:`~hoflow.training.pose_vae.read_pose_vae`); an InputError otherwise."""
    info = latenthoi_token_info(store, split)
    if info is None:
        raise InputError(store.path, LATENTHOI_FIELD, "R2 tokens with their record (run "
                         "`hoflow encode --checkpoint POSE_VAE --data STORE` first)")
    have = pose_vae_fingerprint(record["weights"])
    if info.get("pose_vae_fingerprint") != have:
        raise InputError("--vae", None, f"the pose VAE the store's R2 tokens were encoded with "
                         f"({info.get('pose_vae')}, fingerprint "
                         f"{info.get('pose_vae_fingerprint')})", got=f"fingerprint {have}")
    return info
