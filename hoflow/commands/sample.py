"""``hoflow sample``: generate for every (prompt, object) pair of a store split."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

from hoflow.commands.generate import add_sampling_args, generate_and_write, slug

EXAMPLES = """examples:
  hoflow sample --checkpoint runs/flow/last.pt --data data/store --split test --num-samples 4 \\
      --out samples/test
  hoflow evaluate samples/test --out samples/test/eval.json     # the paper's metrics
"""


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("--data", required=True, help="a data store")
    p.add_argument("--split", default="test")
    p.add_argument("--max-pairs", type=int, default=None, help="only the first N pairs")
    p.add_argument("--out", required=True, help="output folder")
    add_sampling_args(p)
    p.set_defaults(num_samples=4, checkpoint=None)


def split_pairs(data: str, split: str) -> list[tuple[str, object]]:
    """Distinct (prompt, ObjectInfo) pairs of a split, in order of first appearance.

    (Not named ``test_*``: pytest would collect it from any test module importing it.)"""
    import numpy as np

    from hoflow.data.sequence import ObjectInfo
    from hoflow.data.store import Store

    store = Store(data)
    sp = store.split(split)
    ids = sp.batch(np.arange(len(sp)), ["prompt_id", "object_id"])
    seen, pairs = set(), []
    for pid, oid in zip(ids["prompt_id"].tolist(), ids["object_id"].tolist()):
        if (pid, oid) in seen:
            continue
        seen.add((pid, oid))
        v, f = store.objects.mesh(oid)
        obj = ObjectInfo(store.objects.names[oid], np.array(v, np.float32),
                         np.array(f, np.int64), np.array(store.objects.points[oid], np.float32))
        pairs.append((store.prompts[pid], obj))
    return pairs


def check_args(args: argparse.Namespace) -> None:
    """The options' ranges, checked before the store and the model are read."""
    from hoflow.errors import InputError

    if not args.checkpoint:
        raise InputError("--checkpoint", None, "a flow checkpoint (runs/flow/last.pt)")
    if args.max_pairs is not None and args.max_pairs < 1:
        raise InputError("--max-pairs", None, "at least 1 (omit it for every pair)",
                         got=args.max_pairs)
    if args.num_samples < 1:
        raise InputError("--num-samples", None, "at least 1", got=args.num_samples)
    for opt, value in (("--steps", args.steps), ("--ode-steps", args.ode_steps)):
        if value is not None and value < 1:
            raise InputError(opt, None, "at least 1 (omit it for the model's default)",
                             got=value)
    if args.cfg is not None and not (math.isfinite(args.cfg) and args.cfg >= 0):
        raise InputError("--cfg", None, "a finite guidance weight >= 0", got=args.cfg)
    if args.frames is not None and (args.frames < 4 or args.frames % 4):
        raise InputError("--frames", None, "a positive multiple of 4", got=args.frames)
    if not 0 <= args.seed < 2**63:
        raise InputError("--seed", None, "an integer in [0, 2^63)", got=args.seed)


def run(args: argparse.Namespace) -> int:
    from hoflow.errors import InputError
    from hoflow.pipeline import Pipeline

    check_args(args)
    pairs = split_pairs(args.data, args.split)
    if not pairs:
        raise InputError(args.data, f"split {args.split!r}", "at least one sequence",
                         got="an empty split")
    pairs = pairs[: args.max_pairs]
    pipe = Pipeline.from_pretrained(args.checkpoint, device=args.device, mano_dir=args.mano_dir)
    names = [f"{i:03d}_{slug(t)}_{o.name}" for i, (t, o) in enumerate(pairs)]
    summary = generate_and_write(pipe, pairs, Path(args.out), args, names=names)
    print(json.dumps({k: summary[k] for k in ("sequences", "seconds_per_sequence")}))
    print(f"wrote {summary['sequences']} motion files to {args.out}; "
          f"run `hoflow evaluate {args.out}` for the full metric table")
    return 0
