"""``hoflow encode``: write the frozen VAE's latent token targets into a data store."""

from __future__ import annotations

import argparse

EXAMPLES = """examples:
  hoflow encode --checkpoint runs/vae/last.pt --data data/store
  hoflow encode --checkpoint runs/vae/last.pt --data data/store --splits train --force
  hoflow encode --pose --data data/store        # pose-space tokens for the R1 ablation
"""


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("--checkpoint", default=None, help="a VAE checkpoint (not with --pose)")
    p.add_argument("--pose", action="store_true", help="write pose-space tokens for the R1 "
                   "ablation instead (no VAE)")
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
    splits = args.splits.split(",") if args.splits else None
    store = Store(args.data)             # the store and its splits, before the VAE loads
    for s in splits or []:
        store.split(s)
    if args.pose:
        shapes = encode_pose_store(args.data, splits, args.batch_size, args.force,
                                   progress=not args.no_progress)
    else:
        dev = resolve_device(args.device)
        model = load_vae(args.checkpoint, device=dev, mano_dir=args.mano_dir)
        shapes = encode_store(model, args.data, splits, args.batch_size, dev, args.force,
                              progress=not args.no_progress)
    for s, shp in shapes.items():
        print(f"{s}: tokens {shp}")
    return 0
