"""``hoflow encode``: write the frozen VAE's latent token targets into a data store."""

from __future__ import annotations

import argparse

EXAMPLES = """examples:
  hoflow encode --checkpoint runs/vae/last.pt --data data/store
  hoflow encode --checkpoint runs/vae/last.pt --data data/store --splits train --force
"""


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("--checkpoint", required=True, help="a VAE checkpoint")
    p.add_argument("--data", required=True, help="the data store to add `tokens` to")
    p.add_argument("--splits", default=None, help="comma-separated (default: all)")
    p.add_argument("--batch-size", type=int, default=32)
    p.add_argument("--device", default="auto")
    p.add_argument("--mano-dir", default=None)
    p.add_argument("--force", action="store_true", help="replace existing tokens")
    p.add_argument("--no-progress", action="store_true")


def run(args: argparse.Namespace) -> int:
    from hoflow.training.distributed import resolve_device
    from hoflow.training.vae import encode_store, load_vae

    dev = resolve_device(args.device)
    model = load_vae(args.checkpoint, device=dev, mano_dir=args.mano_dir)
    splits = args.splits.split(",") if args.splits else None
    shapes = encode_store(model, args.data, splits, args.batch_size, dev, args.force,
                          progress=not args.no_progress)
    for s, shp in shapes.items():
        print(f"{s}: tokens {shp}")
    return 0
