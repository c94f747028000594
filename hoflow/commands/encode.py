"""``hoflow encode``: write the frozen VAE's latent token targets into a data store (R1's pose
tokens with ``--pose``; R2's LatentHOI-style tokens with a pose-VAE checkpoint)."""

from __future__ import annotations

import argparse

EXAMPLES = """examples:
  hoflow encode --checkpoint runs/vae/last.pt --data data/store
  hoflow encode --checkpoint runs/vae/last.pt --data data/store --splits train --force
  hoflow encode --pose --data data/store        # pose-space tokens for the R1 ablation
  hoflow encode --pose --checkpoint runs/vae/last.pt --data data/store   # in that VAE's frame
  hoflow encode --pose --frame translation --data data/store             # world axes kept
  hoflow encode --checkpoint runs/pose_vae/last.pt --data data/store     # R2 (latenthoi) tokens
"""


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("--checkpoint", default=None, help="a VAE checkpoint (with --pose: only "
                   "its scene frame and hand model are used), or a pose-VAE checkpoint (`hoflow "
                   "train pose-vae`): R2 tokens for `train flow --variant latenthoi`")
    p.add_argument("--pose", action="store_true", help="write pose-space tokens for the R1 "
                   "ablation instead (no VAE)")
    p.add_argument("--frame", choices=("full", "translation"), default=None,
                   help="--pose / R2: the scene frame (default: the --checkpoint VAE's, else "
                   "the VAE default 'full')")
    p.add_argument("--hand", choices=("builtin", "mano"), default=None,
                   help="--pose / R2: the hand model of the 'full' frame's rest wrist (default: "
                   "the --checkpoint VAE's or pose VAE's, else builtin)")
    p.add_argument("--data", required=True, help="the data store to add `tokens` to")
    p.add_argument("--splits", default=None, help="comma-separated (default: all)")
    p.add_argument("--batch-size", type=int, default=32)
    p.add_argument("--device", default="auto")
    p.add_argument("--mano-dir", default=None)
    p.add_argument("--force", action="store_true", help="replace existing tokens")
    p.add_argument("--no-progress", action="store_true")


def run(args: argparse.Namespace) -> int:
    from hoflow.errors import InputError
    from hoflow.utils.device import resolve_device
    from hoflow.training.pose_tokens import encode_pose_store
    from hoflow.training.vae import encode_store, load_vae

    from hoflow.data.store import Store

    if args.batch_size < 1:
        raise InputError("--batch-size", None, "at least 1", got=args.batch_size)
    if not args.pose and not args.checkpoint:
        raise InputError("--checkpoint", None, "a VAE checkpoint (or --pose)")
    r2 = not args.pose and _is_pose_vae(args.checkpoint)   # R2: a pose-VAE checkpoint
    if not args.pose and not r2 and (args.frame or args.hand):
        raise InputError("--frame/--hand", None, "only with --pose or a pose-VAE --checkpoint (a "
                         "VAE encodes in its own frame, with its own hand)",
                         got=args.frame or args.hand)
    splits = args.splits.split(",") if args.splits else None
    store = Store(args.data)             # the store and its splits, before the VAE loads
    for s in splits or []:
        store.split(s)
    if r2:
        from hoflow.training.latenthoi_tokens import encode_latenthoi_store

        shapes = encode_latenthoi_store(args.data, args.checkpoint, splits, args.batch_size,
                                        args.force, progress=not args.no_progress,
                                        frame=args.frame, hand=args.hand,
                                        mano_dir=args.mano_dir,
                                        device=resolve_device(args.device))
    elif args.pose:
        vae = None
        if args.checkpoint:
            from hoflow.checkpoints import VAECheckpoint
            vae = VAECheckpoint.from_file(args.checkpoint)
        shapes = encode_pose_store(args.data, splits, args.batch_size, args.force,
                                   progress=not args.no_progress, frame=args.frame,
                                   vae_config=vae and vae.config,
                                   hand=args.hand or (vae.hand if vae else "builtin"),
                                   mano_dir=args.mano_dir)
    else:
        dev = resolve_device(args.device)
        model = load_vae(args.checkpoint, device=dev, mano_dir=args.mano_dir)
        shapes = encode_store(model, args.data, splits, args.batch_size, dev, args.force,
                              progress=not args.no_progress)
    for s, shp in shapes.items():
        print(f"{s}: tokens {shp}")
    return 0


def _is_pose_vae(path: str | None) -> bool:
    """Whether ``path`` is an existing ``pose-vae`` checkpoint (anything else is left to the
    VAE path's own checks and messages)."""
    from pathlib import Path

    if not path or not Path(path).expanduser().is_file():
        return False
    from hoflow.checkpoints import is_checkpoint_file, load_checkpoint

    return is_checkpoint_file(path) and load_checkpoint(path).get("kind") == "pose-vae"
