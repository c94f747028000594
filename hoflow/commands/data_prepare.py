"""``hoflow data prepare``: convert a dataset ONCE into a sharded memory-mapped store
(:func:`hoflow.data.prepare.prepare_store`; its docstring describes the sources)."""

from __future__ import annotations

import argparse
import math

EXAMPLES = """Sources: grab | dexycb | oakink | graspxl (the dataset's own protocol: trimming, fps,
split; --opt KEY=VALUE passes loader options, e.g. --opt max_files=1000 --opt num_test=5000
for GraspXL), or synthetic: a folder of hoflow motion files (.npz, e.g. from hoflow data
synth), split by its manifest.json, by ROOT/<split>/ folders, or else by object
(--held-out-objects). Sequences longer than --frames are truncated, shorter ones padded by
repeating the last frame. An interrupted prepare continues with --resume.

examples:
  hoflow data prepare --dataset synthetic --root data/synth --out data/store
  hoflow data prepare --dataset graspxl --root ~/GraspXL --out data/graspxl --workers 2
  hoflow data prepare --dataset grab --root ~/GRAB --out data/grab --frames 160
  hoflow data prepare --dataset graspxl --root ~/GraspXL --out data/graspxl --resume
"""

# = hoflow.data.prepare.DATASETS (not imported: the parser stays import-light)
DATASETS = ("grab", "dexycb", "oakink", "graspxl", "synthetic")


def configure(p: argparse.ArgumentParser) -> None:
    """Add the ``hoflow data prepare`` options to ``p``."""
    p.add_argument("--dataset", required=True, choices=DATASETS, help="source dataset kind")
    p.add_argument("--root", required=True, help="dataset root folder (synthetic: a folder of "
                   "motion files, optionally with manifest.json)")
    p.add_argument("--out", required=True, help="store folder to create")
    p.add_argument("--frames", type=int, default=None,
                   help="fixed length F (pad by repeating the last frame / truncate); "
                   "default: the dataset protocol's (160; DexYCB 96)")
    p.add_argument("--shard-size", type=int, default=16384,
                   help="sequences per shard (16384: ~300 shards, i.e. ~600 open files, for 5M)")
    p.add_argument("--splits", default="train,test", help="comma-separated splits (train,test)")
    p.add_argument("--workers", type=int, default=0,
                   help="parallel conversion processes for listable sources (0: none)")
    p.add_argument("--held-out-objects", type=float, default=0.1, metavar="FRACTION",
                   help="synthetic folders without split information: this fraction of the "
                   "objects (stable hash of the name) forms the test split (0.1; 0: all train)")
    p.add_argument("--limit", type=int, default=None,
                   help="at most this many source items per split")
    p.add_argument("--hands", default="right,left",
                   help="hands whose parameter columns are stored (right,left); 'right' halves "
                   "the size of right-hand-only data such as GraspXL")
    p.add_argument("--no-bps", action="store_true", help="do not compute per-object BPS codes")
    p.add_argument("--opt", action="append", default=[], metavar="KEY=VALUE",
                   help="loader option for real datasets (repeatable; VALUE parsed as JSON if "
                   "possible)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--force", action="store_true", help="overwrite an existing store")
    g.add_argument("--resume", action="store_true",
                   help="continue an interrupted prepare from its last complete shard")


def check_args(args: argparse.Namespace) -> None:
    """Option ranges (before anything is read): a bad value must not give a silently odd
    store (``--held-out-objects 1.5``) or fail hours later in training (``--frames 0``)."""
    from hoflow.errors import InputError

    if args.frames is not None and (args.frames < 4 or args.frames % 4):
        raise InputError("--frames", None, "a positive multiple of 4 (the VAE halves time "
                         "twice)", got=args.frames)
    h = args.held_out_objects
    if not (math.isfinite(h) and 0 <= h < 1):
        raise InputError("--held-out-objects", None, "a fraction in [0, 1) of the objects",
                         got=h)
    for opt, value, lo in (("--shard-size", args.shard_size, 1), ("--workers", args.workers, 0),
                           ("--limit", args.limit, 1)):
        if value is not None and value < lo:
            raise InputError(opt, None, f"at least {lo}", got=value)
    hands = args.hands.split(",")
    if not hands or any(x not in ("right", "left") for x in hands) or len(set(hands)) < len(hands):
        raise InputError("--hands", None, "'right', 'left' or 'right,left'", got=repr(args.hands))


def run(args: argparse.Namespace) -> int:
    from hoflow.data.prepare import prepare_store

    check_args(args)
    done = prepare_store(args.dataset, args.root, args.out, frames=args.frames,
                         splits=args.splits.split(","), shard_size=args.shard_size,
                         workers=args.workers, held_out_objects=args.held_out_objects,
                         limit=args.limit, hands=args.hands.split(","), bps=not args.no_bps,
                         loader_options=args.opt, force=args.force, resume=args.resume)
    if done.already_complete:
        print(f"{done.path}: already complete ({done.summary()}); nothing to resume")
    else:
        print(f"wrote {done.path}: {done.summary()}")
    return 0
