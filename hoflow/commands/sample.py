"""``hoflow sample``: generate for every (prompt, object) pair of a store split."""

from __future__ import annotations

import argparse
import json

from hoflow.commands.generate import add_sampling_args, output_options
from hoflow.data.pairs import split_pairs
from hoflow.utils.checks import arg_type, int_in

EXAMPLES = """examples:
  hoflow sample --checkpoint runs/flow/last.pt --data data/store --split test --num-samples 4 \\
      --out samples/test
  hoflow evaluate samples/test --out samples/test/eval.json     # the paper's metrics
  hoflow sample --checkpoint runs/flow/last.pt --data data/store --no-refine --out samples/raw
  hoflow sample --checkpoint runs/flow/last.pt --data data/store --hands both --out samples/2h

Samples are refined (contact-aware, see hoflow generate --help) unless --no-refine.
"""


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("--data", required=True, help="a data store")
    p.add_argument("--split", default="test")
    p.add_argument("--max-pairs", type=arg_type(int_in, "--max-pairs", 1), default=None,
                   help="only the first N pairs (>= 1; default: every pair)")
    p.add_argument("--out", required=True, help="output folder")
    add_sampling_args(p)   # their ranges are checked while parsing
    p.set_defaults(num_samples=4, checkpoint=None)


def run(args: argparse.Namespace) -> int:
    from hoflow.errors import InputError
    from hoflow.pipeline import Pipeline
    from hoflow.pipeline.outputs import slug, write_outputs

    if not args.checkpoint:
        raise InputError("--checkpoint", None, "a flow checkpoint (runs/flow/last.pt)")
    options = output_options(args)     # (--refine-set is checked before the model loads)
    pairs = split_pairs(args.data, args.split)
    if not pairs:
        raise InputError(args.data, f"split {args.split!r}", "at least one sequence",
                         got="an empty split")
    pairs = pairs[: args.max_pairs]
    pipe = Pipeline.from_pretrained(args.checkpoint, device=args.device, mano_dir=args.mano_dir)
    names = [f"{i:03d}_{slug(t)}_{o.name}" for i, (t, o) in enumerate(pairs)]
    done = write_outputs(pipe, pairs, args.out, names=names, **options)
    _record_intents(done.files, args.data, args.split, len(pairs), args.num_samples)
    print(json.dumps({"sequences": done.sequences,
                      "seconds_per_sequence": done.seconds_per_sequence,
                      "refined": done.refined,
                      "refine_seconds": done.refine_wall_seconds}))
    print(f"wrote {done.sequences} motion files to {args.out}; "
          f"run `hoflow evaluate {args.out}` for the full metric table")
    return 0


def _record_intents(files: list, data: str, split: str, num_pairs: int, k: int) -> None:
    """Put the intent of each pair's source sequence (its ``metadata["intent"]``, or its
    prompt inverted through the synthetic templates) into its samples' ``metadata["intent"]``,
    the label ``hoflow evaluate --evaluator`` scores action accuracy against (rewritten
    atomically; pairs without an intent are left as they are)."""
    from hoflow.data.sequence import Sequence
    from hoflow.evaluator.labels import pair_intents

    intents = pair_intents(data, split)[:num_pairs]
    for i, f in enumerate(files):
        intent = intents[i // k] if i // k < len(intents) else None
        if intent is not None:
            seq = Sequence.load(f)
            seq.metadata["intent"] = intent
            seq.save(f, force=True)
