"""``hoflow evaluate --evaluator``: the text-motion part of the report (options, checks, work).

Kept apart from :mod:`hoflow.commands.evaluate` so that command's own flow stays as it was:
without ``--evaluator`` nothing here runs and its output is unchanged.
"""

from __future__ import annotations

import argparse

HELP = """text-motion metrics (--evaluator CKPT | synthetic):
  A T2M-style evaluator (hoflow train evaluator; 'synthetic' = the bundled one, trained on
  synthetic data of another seed and other objects than the bundled generator) embeds each
  motion and its prompt: R-precision top-1/2/3 (batches of 32, the own text among 32 by
  distance), FID vs --reference (ground-truth motion: a store's --reference-split, default
  test, or motion files), MM-Dist, Diversity, MultiModality (samples of one prompt), action
  accuracy (the intent: metadata["intent"], or the synthetic prompt templates inverted).
  Definitions: hoflow/evaluator/metrics.py. --evaluator-only skips the interaction metrics
  (and lets PATH be a store: its --split), e.g. for ground truth's ceiling and floor:
    hoflow evaluate data/store --split test --evaluator synthetic --evaluator-only \\
        --reference data/store --reference-split train
    hoflow evaluate samples/ --evaluator synthetic --reference data/store --out eval.json
"""


def add_evaluator_args(parser: argparse.ArgumentParser) -> None:
    """The ``--evaluator`` options of ``hoflow evaluate``."""
    g = parser.add_argument_group("text-motion metrics")
    g.add_argument("--evaluator", default=None, metavar="CKPT",
                   help="an evaluator checkpoint (hoflow train evaluator) or 'synthetic' "
                        "(bundled): adds R-precision, FID, MM-Dist, Diversity, MultiModality "
                        "and action accuracy")
    g.add_argument("--reference", default=None, metavar="STORE_OR_FOLDER",
                   help="ground-truth motion for FID: a store (its --reference-split) or "
                        "motion files / folders")
    g.add_argument("--reference-split", default="test",
                   help="split of a --reference store (default test)")
    g.add_argument("--split", default="test",
                   help="split of a store given as PATH (with --evaluator-only; default test)")
    g.add_argument("--evaluator-only", action="store_true",
                   help="only the text-motion metrics (PATH may then be a store)")


def check(args: argparse.Namespace):
    """Fail fast, before any metric work: returns the loaded Evaluator (or None without
    --evaluator). Bad combinations and a missing checkpoint / reference are one line."""
    from hoflow.errors import InputError
    from hoflow.evaluator.evaluate import is_store

    if args.evaluator is None:
        for opt, v in (("--evaluator-only", args.evaluator_only),
                       ("--reference", args.reference)):
            if v:
                raise InputError(opt, None, "--evaluator CKPT (or 'synthetic') as well",
                                 got="no --evaluator")
        return None
    stores = [p for p in args.paths if is_store(p)]
    if stores and not args.evaluator_only:
        raise InputError(stores[0], None, "motion files or folders (a store is evaluated with "
                         "--evaluator-only: the interaction metrics read motion files)",
                         got="a data store")
    if args.reference is not None:
        from pathlib import Path
        if not Path(args.reference).exists():
            raise InputError("--reference", None, "a store or motion files / folder",
                             got=f"{args.reference}: no such file or folder")
        if is_store(args.reference):
            from hoflow.data.store import Store
            Store(args.reference).split(args.reference_split)   # the split must exist
    for p in stores:
        from hoflow.data.store import Store
        Store(p).split(args.split)
    from hoflow.evaluator.evaluate import Evaluator
    return Evaluator.load(args.evaluator)


def add_report(report: dict, ev, paths: list, args: argparse.Namespace) -> None:
    """Compute the text-motion metrics of ``paths`` into ``report["text_motion"]`` (units
    also in ``report["units"]``) and print their table."""
    from hoflow.evaluator.evaluate import evaluate_text_motion, format_text_motion, read_motions

    show = not args.no_progress
    items = read_motions(paths, args.split, ev.frame_step, progress=show)
    ref = info = None
    if args.reference is not None:
        ref = read_motions([args.reference], args.reference_split, ev.frame_step,
                           progress=show, desc="features (reference)")
        from hoflow.evaluator.evaluate import is_store
        info = {"source": args.reference,
                "split": args.reference_split if is_store(args.reference) else None}
    rep = evaluate_text_motion(ev, items, ref, info)
    report["text_motion"] = rep
    report.setdefault("units", {}).update(rep["units"])
    print(format_text_motion(rep))
