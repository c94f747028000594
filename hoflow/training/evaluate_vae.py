"""``hoflow evaluate vae``: Inter-VAE reconstruction metrics (paper Table abl_vae).

Options are added to ``hoflow evaluate``'s parser (which already has --out, --force,
--mano-dir); imports stay lazy so building the parser is cheap.
"""

from __future__ import annotations

import argparse
import json


def configure(parser: argparse.ArgumentParser) -> None:
    """Add the VAE-mode options to ``hoflow evaluate``'s parser."""
    g = parser.add_argument_group("VAE mode (hoflow evaluate vae ...)")
    g.add_argument("--checkpoint", help="a VAE checkpoint (runs/vae/last.pt)")
    g.add_argument("--data", help="a data store (hoflow data prepare)")
    g.add_argument("--split", default="test", help="store split (default: test)")
    g.add_argument("--batch-size", type=int, default=16)
    g.add_argument("--max-items", type=int, default=None, help="evaluate only the first N")
    g.add_argument("--device", default="auto", help="auto | cpu | cuda[:N]")


def run(args: argparse.Namespace) -> int:
    """Evaluate a VAE checkpoint on a store split; print a table, optionally write JSON."""
    from hoflow.errors import InputError
    from hoflow.training.distributed import resolve_device
    from hoflow.training.vae import evaluate_vae, load_vae
    from hoflow.utils.io import atomic_write_text, check_writable

    if not args.checkpoint or not args.data:
        raise InputError("hoflow evaluate vae", "--checkpoint/--data", "both a VAE checkpoint "
                         "and a data store")
    if args.batch_size < 1:
        raise InputError("--batch-size", None, "at least 1", got=args.batch_size)
    if args.max_items is not None and args.max_items < 1:
        raise InputError("--max-items", None, "at least 1 (omit it for the whole split)",
                         got=args.max_items)
    extra = args.paths[1:]
    if extra:
        raise InputError("hoflow evaluate vae", None, "no motion files (the VAE mode reads "
                         "--data)", got=" ".join(extra))
    if args.out:
        check_writable(args.out, args.force)
    from hoflow.data.store import Store
    Store(args.data).split(args.split)   # a missing store or split fails before the model loads
    dev = resolve_device(args.device)
    model = load_vae(args.checkpoint, device=dev, mano_dir=getattr(args, "mano_dir", None))
    res = evaluate_vae(model, args.data, args.split, args.batch_size, dev, args.max_items,
                       progress=not getattr(args, "no_progress", False))
    res.update({"checkpoint": str(args.checkpoint), "data": str(args.data),
                "units": {"E_v": "mm", "E_j": "mm", "E_o": "mm", "CD_o": "cm^2"}})
    print("| metric | value |\n|---|---|")
    for k in ("E_v_mm", "E_v_right_mm", "E_v_left_mm", "E_j_mm", "E_j_right_mm",
              "E_j_left_mm", "E_o_mm", "CD_o_cm2"):
        v = res.get(k)
        print(f"| {k} | {'-' if v is None else f'{v:.3f}'} |")
    if args.out:
        atomic_write_text(args.out, json.dumps(res, indent=2), force=args.force)
        print(f"wrote {args.out}")
    return 0
