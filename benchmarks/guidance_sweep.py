"""Classifier-free guidance sweep: text faithfulness, diversity and penetration vs the CFG scale
(issue 16; MAR and MDM report the same trade-off).

    python -m benchmarks.guidance_sweep --checkpoint CKPT --data STORE [--evaluator synthetic]
        [--scales 1,1.5,2,3,4] [--pairs 96] [--iv-samples 32] [--threads 1]

For each scale: one raw sample (no refinement; seed 0, the checkpoint's other sampler
settings) per (prompt, object) pair of the store's ``test`` split, ``--pairs`` pairs spread over
the split; scored by the text-motion evaluator (R-precision top-1/3, FID against the test
ground truth, Diversity, MultiModality is not measured: one sample per prompt) and the action
accuracy; the hand-set match (sample's hands vs the pair's, :mod:`benchmarks.hand_sets`); and
the exact-protocol IV / ID / CR / Phy (:class:`hoflow.metrics.evaluate.SequenceEvaluator`)
of the first ``--iv-samples`` samples. The ground truth's own evaluator scores head the table.
Saves ``benchmarks/results/guidance_sweep.md``.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np
import torch

from benchmarks.common import Table, command_line, fmt, machine_info, render_report, \
    save_report


def physical(seqs, n: int) -> dict[str, float]:
    """Mean exact-protocol IV (cm^3), ID (cm), CR, Phy of the first ``n`` sequences."""
    from hoflow.hands import load_hand
    from hoflow.metrics.evaluate import SequenceEvaluator

    ev = SequenceEvaluator(lambda side: load_hand("builtin", side=side), protocol="exact")
    rows = [ev.evaluate(s)[0] for s in seqs[:n]]
    return {k: float(np.nanmean([r[k] for r in rows])) for k in ("IV", "ID", "CR", "Phy")}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog="example:\n  python -m benchmarks.guidance_sweep "
                                       "--checkpoint small --data data/store")
    p.add_argument("--checkpoint", default="small", help="'small' or a generator checkpoint")
    p.add_argument("--data", required=True, help="store whose test split is sampled")
    p.add_argument("--evaluator", default="synthetic", help="text-motion evaluator")
    p.add_argument("--scales", default="1,1.5,2,3,4", help="comma-separated CFG scales")
    p.add_argument("--pairs", type=int, default=96, help="test pairs (one sample each)")
    p.add_argument("--iv-samples", type=int, default=32, help="samples scored for IV/ID/CR")
    p.add_argument("--threads", type=int, default=None, help="torch threads")
    p.add_argument("--name", default="guidance_sweep", help="results file name")
    args = p.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    from benchmarks.flow_curves import sample_and_score, spread
    from benchmarks.hand_sets import hand_set_name, store_truth
    from hoflow.evaluator.evaluate import Evaluator, evaluate_text_motion, read_motions
    from hoflow.evaluator.labels import pair_intents
    from hoflow.pipeline import Pipeline

    scales = [float(s) for s in args.scales.split(",")]
    ev = Evaluator.load(args.evaluator)
    reference = read_motions([args.data], split="test", frame_step=ev.frame_step)
    truth, intents = store_truth(args.data, "test"), pair_intents(args.data, "test")
    idx = spread(len(truth), args.pairs)
    pairs = [(truth[i]["text"], truth[i]["object"]) for i in idx]
    pipe = Pipeline.from_pretrained(args.checkpoint, device="cpu")
    gt = evaluate_text_motion(ev, reference)
    t = Table(["motion", "CFG", "n", "R@1 %", "R@3 %", "action acc. %", "FID", "Diversity",
               "hand set match %", "IV cm³", "ID cm", "CR", "Phy", "s / sample"])
    t.add(["ground truth (test split)", "-", gt["num_sequences"],
           fmt(100 * gt["R_precision_top1"]), fmt(100 * gt["R_precision_top3"]),
           fmt(100 * gt["action_accuracy"]), "-", fmt(gt["Diversity"]), "100", "-", "-", "-",
           "-", "-"])
    for scale in scales:
        t0 = time.perf_counter()
        seqs, rep = sample_and_score(pipe, pairs, [intents[i] for i in idx], ev, reference,
                                     cfg_scale=scale)
        sec = (time.perf_counter() - t0) / len(pairs)
        match = np.mean([hand_set_name(s.hands) == truth[i]["truth"]
                         for s, i in zip(seqs, idx)])
        ph = physical(seqs, args.iv_samples)
        t.add(["generated (raw)", fmt(scale), len(seqs), fmt(100 * rep["R_precision_top1"]),
               fmt(100 * rep["R_precision_top3"]), fmt(100 * rep["action_accuracy"]),
               fmt(rep["FID"]), fmt(rep["Diversity"]), fmt(100 * match), fmt(ph["IV"]),
               fmt(ph["ID"]), fmt(ph["CR"]), fmt(ph["Phy"]), fmt(sec)])
        print(t, flush=True)
    notes = [f"checkpoint: {args.checkpoint}; data: {args.data} (test split, {len(truth)} "
             f"pairs, {len(idx)} sampled); evaluator: {args.evaluator}",
             f"IV / ID / CR / Phy: exact protocol, first {args.iv_samples} samples, raw model "
             "output (refinement off); s / sample includes sampling and decoding"]
    text = render_report("CFG sweep: text faithfulness, diversity, penetration",
                         [("Sweep", t)], command=command_line(argv), machine=machine_info(),
                         notes=notes)
    save_report(args.name, text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
