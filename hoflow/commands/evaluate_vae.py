"""``hoflow evaluate-vae``: Inter-VAE reconstruction metrics on a store split (paper Table
abl_vae), computed by :func:`hoflow.training.vae.evaluate_vae`."""

from __future__ import annotations

import argparse
import json

from hoflow.utils.checks import arg_type, int_in

EXAMPLES = """E_v / E_j: hand vertex / joint error (mm) per side and overall; E_o: object
translation error (mm); CD_o: object Chamfer distance (cm^2); over valid frames, z = mu.

examples:
  hoflow evaluate-vae --checkpoint runs/vae/last.pt --data data/store --split test
  hoflow evaluate-vae --checkpoint runs/vae/last.pt --data data/store --max-items 200 \\
      --out vae_eval.json --force
"""

# the metrics' units, recorded in the JSON report
UNITS = {"E_v": "mm", "E_j": "mm", "E_o": "mm", "CD_o": "cm^2"}
TABLE = ("E_v_mm", "E_v_right_mm", "E_v_left_mm", "E_j_mm", "E_j_right_mm", "E_j_left_mm",
         "E_o_mm", "CD_o_cm2")


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("--checkpoint", required=True, help="a VAE checkpoint (runs/vae/last.pt)")
    p.add_argument("--data", required=True, help="a data store (hoflow data prepare)")
    p.add_argument("--split", default="test", help="store split (default: test)")
    p.add_argument("--batch-size", type=arg_type(int_in, "--batch-size", 1), default=16,
                   help="sequences per batch, >= 1 (default 16)")
    p.add_argument("--max-items", type=arg_type(int_in, "--max-items", 1), default=None,
                   help="evaluate only the first N (>= 1; default: the whole split)")
    p.add_argument("--device", default="auto", help="auto | cpu | cuda[:N]")
    p.add_argument("--mano-dir", default=None,
                   help="folder with MANO_RIGHT.pkl (for a checkpoint trained with --hand mano)")
    p.add_argument("--out", default=None, help="write the JSON report here")
    p.add_argument("--force", action="store_true", help="overwrite --out if it exists")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")


def run(args: argparse.Namespace) -> int:
    """Evaluate the checkpoint; print a markdown table, optionally write the JSON report."""
    from hoflow.data.store import Store
    from hoflow.training.vae import evaluate_vae, load_vae
    from hoflow.utils.device import resolve_device
    from hoflow.utils.io import atomic_write_text, check_writable

    if args.out:
        check_writable(args.out, args.force)
    Store(args.data).split(args.split)   # a missing store or split fails before the model loads
    dev = resolve_device(args.device)
    model = load_vae(args.checkpoint, device=dev, mano_dir=args.mano_dir)
    res = evaluate_vae(model, args.data, args.split, args.batch_size, dev, args.max_items,
                       progress=not args.no_progress)
    res.update({"checkpoint": str(args.checkpoint), "data": str(args.data), "units": UNITS})
    print("| metric | value |\n|---|---|")
    for k in TABLE:
        v = res.get(k)
        print(f"| {k} | {'-' if v is None else f'{v:.3f}'} |")
    if args.out:
        atomic_write_text(args.out, json.dumps(res, indent=2), force=args.force)
        print(f"wrote {args.out}")
    return 0
