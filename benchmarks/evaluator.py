"""The text-motion evaluator on ground truth and on generated samples (issue 16).

Rows (each: R-precision top-1/2/3, FID against a reference, MM-Dist, Diversity,
MultiModality, action accuracy; definitions in ``hoflow/evaluator/metrics.py``):

* **GT, evaluator held-out**: the test split of the evaluator's own store (objects it never
  saw), FID against that store's train split (the floor: two samples of real motion);
* **GT, generator test**: the test split of the generator's store, FID against its train split;
* **samples** (optional): generated motion files (e.g. ``hoflow sample --data GEN_STORE --split
  test``), FID against the generator store's test split (their ground truth); and the same
  restricted to the one-hand intents (a right-hand-only model cannot perform the bimanual
  ones or the hand-over), FID against the one-hand ground truth.

Then accuracy per intent and the confusion of intents for every row.

    python -m benchmarks.evaluator --evaluator synthetic --own-store runs/eval_store \\
        --gen-store runs/store --samples runs/eval_bundled

Prints the tables and writes ``benchmarks/results/evaluator.md`` (and ``--json``).
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import torch

from benchmarks.common import Table, busy_warning, command_line, fmt, machine_info, \
    render_report, save_report


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--evaluator", default="synthetic", help="checkpoint or 'synthetic'")
    p.add_argument("--own-store", default=None, help="the evaluator's own store (its test "
                   "split is held out from its training)")
    p.add_argument("--gen-store", default=None, help="the generator's store")
    p.add_argument("--samples", action="append", default=[], metavar="[NAME=]FOLDER",
                   help="generated motion files (repeatable), FID vs --gen-store's test split")
    p.add_argument("--json", default=None, help="also write every report here")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--name", default="evaluator", help="results file stem")
    return p.parse_args(argv)


def oracle_r_precision(items, seed: int = 0) -> dict:
    """R-precision of an oracle that knows each motion's intent and hand set exactly and
    nothing else: texts of the motion's (intent, hand set) are ranked in random order, above
    all others. The ceiling for any evaluator whose motion features cannot tell synonyms or
    objects apart (text of one (intent, hands) key: same embedding plus a random jitter per
    distinct string)."""
    import numpy as np
    from hoflow.evaluator.metrics import R_PRECISION_BATCH, r_precision
    from hoflow.evaluator.evaluate import R_PRECISION_REPEATS

    keys = sorted({(it.intent, it.hands) for it in items}, key=str)
    at = {k: i for i, k in enumerate(keys)}
    rng = np.random.default_rng(seed)
    jitter = {t: rng.normal(size=len(keys)) * 1e-3 for t in sorted({it.text for it in items})}
    m = np.eye(len(keys))[[at[(it.intent, it.hands)] for it in items]]
    t = m + np.stack([jitter[it.text] for it in items])
    return r_precision(m, t, [it.text for it in items], batch=R_PRECISION_BATCH,
                       repeats=R_PRECISION_REPEATS, seed=seed)


def _pct(v) -> str:
    return "-" if v is None else f"{100 * v:.1f}"


def main(argv=None) -> int:
    from hoflow.evaluator.evaluate import Evaluator, evaluate_text_motion, read_motions
    from hoflow.synth.prompts import INTENTS

    args = parse_args(argv)
    torch.set_num_threads(args.threads)
    ev = Evaluator.load(args.evaluator)
    step = ev.frame_step
    rows = []   # (name, report, seconds per motion)

    def run(name, paths, split, ref_paths, ref_split, one_hand=False):
        t0 = time.perf_counter()
        items = read_motions(paths, split, step, progress=True, desc=name)
        ref = read_motions(ref_paths, ref_split, step, progress=True, desc=f"{name} (ref)")
        info = {"source": " ".join(map(str, ref_paths)), "split": ref_split}
        rep = evaluate_text_motion(ev, items, ref, info)
        rep["oracle"] = oracle_r_precision(items) if not one_hand else None
        rows.append((name, rep, (time.perf_counter() - t0) / (len(items) + len(ref))))
        if one_hand:   # the prompts a one-hand model can follow at all (no two-hand intents)
            sub = [it for it in items if it.intent in INTENTS]
            if 2 <= len(sub) < len(items):
                r1 = evaluate_text_motion(ev, sub, [r for r in ref if r.intent in INTENTS], info)
                r1["oracle"] = None
                rows.append((f"{name}, one-hand intents only", r1, float("nan")))

    if args.own_store:
        run("GT, evaluator held-out (FID vs its train)", [args.own_store], "test",
            [args.own_store], "train")
    if args.gen_store:
        run("GT, generator test (FID vs its train)", [args.gen_store], "test",
            [args.gen_store], "train")
        for s in args.samples:
            name, _, folder = s.rpartition("=")
            run(f"{name or folder} (FID vs generator test GT)", [folder], "test",
                [args.gen_store], "test", one_hand=True)
    if not rows:
        print("nothing to evaluate: give --own-store and/or --gen-store", file=sys.stderr)
        return 2
    main_t = Table(["motion", "n", "R@1 (%)", "R@2 (%)", "R@3 (%)", "FID", "MM-Dist",
                    "Diversity", "MultiModality", "Acc (%)", "oracle R@1 / R@3 (%)",
                    "s / motion"])
    for name, r, sec in rows:
        o = r["oracle"] or {"top1": None, "top3": None}
        main_t.add([name, str(r["num_sequences"]), _pct(r["R_precision_top1"]),
                    _pct(r["R_precision_top2"]), _pct(r["R_precision_top3"]), fmt(r["FID"]),
                    fmt(r["MM_Dist"]), fmt(r["Diversity"]), fmt(r["MultiModality"]),
                    _pct(r["action_accuracy"]), f"{_pct(o['top1'])} / {_pct(o['top3'])}",
                    fmt(sec)])
    intents = list(ev.ckpt.intents)
    per_t = Table(["motion"] + intents)
    for name, r, _ in rows:
        per = r["action_accuracy_per_intent"]
        per_t.add([name] + [f"{_pct(per[i]['accuracy'])} ({per[i]['n']})" if i in per else "-"
                            for i in intents])
    sections = [("Text-motion metrics", main_t), ("Action accuracy per intent, % (n)", per_t)]
    for name, r, _ in rows:
        wrong = {t: {p: n for p, n in c.items() if p != t} for t, c in r["confusion"].items()}
        wrong = {t: c for t, c in wrong.items() if c}
        if wrong:
            sections.append((f"Misclassified: {name}", "\n".join(
                f"- {t} -> " + ", ".join(f"{p} x{n}" for p, n in sorted(c.items()))
                for t, c in wrong.items())))
    r0 = rows[0][1]
    notes = [f"evaluator: {args.evaluator} (step {ev.ckpt.step}, text encoder "
             f"{ev.ckpt.config.text_encoder}, trained on {ev.ckpt.data})",
             f"R-precision: batches of {r0.get('R_precision_batch')} motions, mean of "
             f"{r0.get('R_precision_repeats')} seeded shuffles; a text identical to the own "
             "prompt counts as the own text",
             "oracle R@k: an evaluator that knows each motion's intent and hand set exactly "
             "and nothing more (synonyms and other objects' prompts of the same intent ranked "
             "at random): the R-precision ceiling for motion features that cannot see the "
             "object's identity or the wording (ground-truth rows only)",
             "FID and distances in embedding units (unit-norm 256-d embeddings); FID is biased "
             "upward at small n: compare rows of similar n",
             "Diversity: 300 random pairs when n >= 300, else all pairs; MultiModality: up to "
             "10 pairs per prompt group (object name + prompt) with >= 2 motions"]
    if busy_warning():
        notes.append(busy_warning())
    for name, r, _ in rows:
        if r["num_labelled"] < r["num_sequences"]:
            notes.append(f"{name}: {r['num_sequences'] - r['num_labelled']} motions without an "
                         "intent label (left out of the accuracy)")
    text = render_report("Text-motion evaluator", sections, command=command_line(
        ["evaluator"] + list(argv if argv is not None else sys.argv[1:])),
        machine=machine_info(), notes=notes)
    print(text)
    path = save_report(args.name, text)
    print(f"wrote {path}")
    if args.json:
        from hoflow.utils.io import atomic_write_text
        atomic_write_text(args.json, json.dumps({n: {k: v for k, v in r.items() if k != "rows"}
                                                 for n, r, _ in rows}, indent=1), force=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
