"""The few-step flow head against the multi-step ODE head: what users get (text faithfulness,
diversity, penetration on held-out pairs) and what it costs (seconds per sequence at batch 1),
measured in one run on one machine (issue 19).

    python -m benchmarks.few_step --checkpoint GEN --data STORE [--pairs 96] [--threads 2]
        [--no-quality] [--no-speed] [--paper-repeats 1]

Quality (``--checkpoint``: a generator with a few-step head, e.g. ``runs/distill/
generator.pt`` or the bundled 'small'): for each sampler, one raw sample (no refinement, seed 0)
per held-out (prompt, object) pair of the store's ``test`` split (``--pairs`` spread over it):
the text-motion evaluator's R@1 / R@3 / action accuracy / FID against the test ground truth,
the hand-set match, exact-protocol IV / ID / CR / Phy of the first ``--iv-samples``, and
SD_rms over ``--sd-samples`` samples of each of the first ``--sd-pairs`` pairs.

Speed (batch 1, T = 18, CFG 1.5): the checkpoint end to end (``Pipeline.generate_many``,
text encoding + BPS + sampling + decoding, refinement off), and the paper preset's sampler
with random weights (a trained paper-size model does not exist here; the cost does not depend
on the weights) and a random-weight student of its head's shape.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np
import torch

from benchmarks.common import Table, command_line, fmt, machine_info, render_report, \
    save_report, time_call

# (label, generate_many options): today's default first
SAMPLERS = [("ODE head, Heun 8 (the default before the few-step head)",
             {"solver": "heun", "steps": 8}),
            ("ODE head, Heun 4", {"solver": "heun", "steps": 4}),
            ("few-step head, 1 step", {"solver": "distilled", "steps": 1}),
            ("few-step head, 2 steps", {"solver": "distilled", "steps": 2}),
            ("few-step head, 4 steps", {"solver": "distilled", "steps": 4})]


def diversity(pipe, pairs, k: int, opts: dict) -> float:
    """Mean SD_rms (m) of ``k`` raw samples of each pair (exact protocol's vertex sequences)."""
    from hoflow.hands import load_hand
    from hoflow.metrics.diversity import diversity_by_prompt
    from hoflow.metrics.evaluate import SequenceEvaluator

    ev = SequenceEvaluator(lambda side: load_hand("builtin", side=side), protocol="exact")
    groups = {}
    rows = pipe.generate_many(pairs, num_samples=k, seed=0, refine=False, **opts)
    for j, row in enumerate(rows):
        groups[str(j)] = [ev.evaluate(s)[1] for s in row]
    return diversity_by_prompt(groups)["SD_rms"]


def quality(args, variants) -> Table:
    from benchmarks.flow_curves import sample_and_score, spread
    from benchmarks.guidance_sweep import physical
    from benchmarks.hand_sets import hand_set_name, store_truth
    from hoflow.evaluator.evaluate import Evaluator, evaluate_text_motion, read_motions
    from hoflow.evaluator.labels import pair_intents
    from hoflow.pipeline import Pipeline

    ev = Evaluator.load(args.evaluator)
    reference = read_motions([args.data], split="test", frame_step=ev.frame_step)
    truth, intents = store_truth(args.data, "test"), pair_intents(args.data, "test")
    idx = spread(len(truth), args.pairs)
    pairs = [(truth[i]["text"], truth[i]["object"]) for i in idx]
    pipe = Pipeline.from_pretrained(args.checkpoint, device="cpu")
    gt = evaluate_text_motion(ev, reference)
    t = Table(["sampler", "n", "R@1 %", "R@3 %", "action acc. %", "FID", "hand set match %",
               f"IV cm³ (first {args.iv_samples})", "ID cm", "CR", "Phy",
               f"SD_rms m ({args.sd_pairs} pairs x {args.sd_samples})", "s / sample (batched)"])
    t.add(["ground truth (test split)", gt["num_sequences"], fmt(100 * gt["R_precision_top1"]),
           fmt(100 * gt["R_precision_top3"]), fmt(100 * gt["action_accuracy"]), "-", "100",
           "-", "-", "-", "-", "-", "-"])
    for label, opts in variants:
        seqs, rep = sample_and_score(pipe, pairs, [intents[i] for i in idx], ev, reference,
                                     **opts)
        sec = pipe.last_stats.seconds / len(pairs)      # sampling + decoding, not scoring
        match = np.mean([hand_set_name(s.hands) == truth[i]["truth"] for s, i in zip(seqs, idx)])
        ph = physical(seqs, args.iv_samples)
        sd = diversity(pipe, pairs[:args.sd_pairs], args.sd_samples, opts)
        t.add([label, len(seqs), fmt(100 * rep["R_precision_top1"]),
               fmt(100 * rep["R_precision_top3"]), fmt(100 * rep["action_accuracy"]),
               fmt(rep["FID"]), fmt(100 * match), fmt(ph["IV"]), fmt(ph["ID"]), fmt(ph["CR"]),
               fmt(ph["Phy"]), fmt(sd), fmt(sec)])
        print(t, flush=True)
    return t


def token_errors(args) -> Table:
    """Endpoint error of each head sampler against a fine solution (guided Heun 64) of the
    teacher's ODE, on contexts of the store's held-out ``test`` split."""
    from hoflow.checkpoints import GeneratorCheckpoint
    from hoflow.models.flow.few_step import FewStepHead
    from hoflow.models.flow.mar import FlowModel
    from hoflow.pipeline.core import BUNDLED, bundled_checkpoint
    from hoflow.sampling.ode import integrate
    from hoflow.training.distill import context_rows, guided_velocity, token_items

    path = bundled_checkpoint(args.checkpoint) if args.checkpoint in BUNDLED else args.checkpoint
    ck = GeneratorCheckpoint.from_file(path)
    flow = FlowModel(ck.flow_config).eval()
    flow.load_state_dict(ck.flow_weights)
    student = FewStepHead.from_teacher(flow.head).eval()
    student.load_state_dict(ck.few_step["weights"])
    w = float(ck.few_step["config"]["cfg"])
    c, u = context_rows(flow, token_items(ck, args.data, "test"), args.error_rows, seed=7,
                        progress=False)
    x0 = torch.randn(len(c), ck.flow_config.token_dim, generator=torch.Generator().manual_seed(8))
    vel = guided_velocity(flow.head, c, u, w)
    with torch.no_grad():
        fine = integrate(vel, x0, steps=64, solver="heun").x
        scale = fine.pow(2).mean().sqrt()
        runs = [(f"ODE head, {name} {k}", lambda s=solver, k=k: integrate(vel, x0, steps=k,
                                                                          solver=s).x)
                for name, solver, k in (("Heun", "heun", 8), ("Heun", "heun", 4),
                                        ("Heun", "heun", 2), ("Euler", "euler", 1))]
        runs += [(f"few-step head, {k} step{'s' if k > 1 else ''}",
                  lambda k=k: student.sample(x0, c, k)) for k in (1, 2, 4)]
        t = Table(["sampler", "head evaluations / token", "token RMS error vs Heun 64",
                   "relative to the token RMS"])
        for label, fn in runs:
            err = (fn() - fine).pow(2).mean().sqrt()
            nfe = {"Heun 8": 32, "Heun 4": 16, "Heun 2": 8, "Euler 1": 2}.get(
                label.split(", ")[1], None)
            t.add([label, nfe if nfe else label.split(", ")[1].split()[0],
                   fmt(float(err)), fmt(float(err / scale))])
    return t


def speed_checkpoint(args, variants) -> Table:
    from hoflow.commands.demo import builtin_object
    from hoflow.pipeline import Pipeline

    pipe = Pipeline.from_pretrained(args.checkpoint, device="cpu")
    req = [("pick up the mug", builtin_object("mug"))]
    t = Table(["sampler", "precision", "s / sequence (batch 1, end to end, raw)",
               "speed-up vs the first row"])
    base = None
    for label, opts in variants:
        for prec in args.precisions:
            def run(opts=opts, prec=prec):
                pipe.generate_many(req, num_samples=1, seed=0, refine=False, precision=prec,
                                   **opts)
            s = time_call(run, warmup=1, repeats=args.repeats).best
            base = base or s
            t.add([label, prec, fmt(s), f"{base / s:.1f}x"])
            print(t, flush=True)
    return t


def speed_paper(args) -> Table:
    from benchmarks.sampling_models import make_inputs, random_model
    from hoflow.models.flow.few_step import FewStepHead
    from hoflow.sampling.sampler import FastSampler

    m = random_model("paper", torch.device("cpu"))
    student = FewStepHead.from_teacher(m.head).eval()
    inp = make_inputs(m, 1, torch.device("cpu"))
    kw = dict(iterations=18, noise=inp.noise, orders=inp.orders)
    t = Table(["sampler (paper preset, random weights)", "precision", "s / sequence",
               "head rows / seq", "speed-up vs the first row"])
    base = None
    rows = [("ODE head, Heun 8, CFG 1.5 (the default before)", dict(cfg=1.5, solver="heun",
                                                                    steps=8)),
            ("ODE head, Heun 4, CFG 1.5", dict(cfg=1.5, solver="heun", steps=4)),
            ("few-step head, 1 step", dict(distilled=True, steps=1)),
            ("few-step head, 2 steps", dict(distilled=True, steps=2))]
    for prec in args.precisions:
        sampler = FastSampler(m, precision=prec, few_step=student)
        for label, opts in rows:
            out = {}

            def run(opts=opts):
                out["r"] = sampler.sample(inp.e_text, inp.e_bps, **kw, **opts)
            s = time_call(run, warmup=1, repeats=args.paper_repeats, max_seconds=60).best
            base = base or s
            t.add([label, prec, fmt(s), out["r"].head_rows, f"{base / s:.1f}x"])
            print(t, flush=True)
        del sampler
    return t


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog="example:\n  python -m benchmarks.few_step --checkpoint "
                                       "small --data data/store --threads 2")
    p.add_argument("--checkpoint", default="small", help="a generator with a few-step head")
    p.add_argument("--data", required=True, help="store whose test split is sampled")
    p.add_argument("--evaluator", default="synthetic", help="text-motion evaluator")
    p.add_argument("--pairs", type=int, default=96)
    p.add_argument("--iv-samples", type=int, default=32)
    p.add_argument("--sd-pairs", type=int, default=16)
    p.add_argument("--sd-samples", type=int, default=4)
    p.add_argument("--repeats", type=int, default=3, help="timed repeats (checkpoint)")
    p.add_argument("--paper-repeats", type=int, default=1, help="timed repeats (paper preset)")
    p.add_argument("--precisions", default="fp32", help="comma-separated, e.g. fp32,bf16")
    p.add_argument("--threads", type=int, default=None, help="torch threads")
    p.add_argument("--samplers", default=None,
                   help="comma-separated row numbers of SAMPLERS to run (default all: 0 = Heun "
                        "8, 1 = Heun 4, 2-4 = few-step 1 / 2 / 4 steps)")
    p.add_argument("--no-quality", action="store_true")
    p.add_argument("--no-speed", action="store_true")
    p.add_argument("--no-paper", action="store_true")
    p.add_argument("--error-rows", type=int, default=2048, help="held-out context rows")
    p.add_argument("--no-errors", action="store_true")
    p.add_argument("--name", default="few_step", help="results file name")
    args = p.parse_args(argv)
    args.precisions = args.precisions.split(",")
    variants = SAMPLERS if args.samplers is None else [
        SAMPLERS[int(i)] for i in args.samplers.split(",")]
    if args.threads:
        torch.set_num_threads(args.threads)
    sections, notes = [], []
    if not args.no_errors:
        sections.append(("Token error against the teacher's ODE (held-out contexts)",
                         token_errors(args)))
        print(sections[-1][1], flush=True)
    if not args.no_speed:
        sections.append(("Speed: the checkpoint at batch 1 (T = 18)",
                         speed_checkpoint(args, variants)))
        if not args.no_paper:
            sections.append(("Speed: the paper preset's sampler at batch 1 (T = 18)",
                             speed_paper(args)))
    if not args.no_quality:
        sections.append(("Quality: held-out pairs, raw samples", quality(args, variants)))
    from hoflow.utils.precision import resolve_precision

    auto = resolve_precision("auto", "cpu")
    notes.append(f"--precision auto on this machine: {auto.precision} ({auto.reason})")
    notes.append(f"checkpoint: {args.checkpoint}; data: {args.data}; evaluator: "
                 f"{args.evaluator}; torch threads {torch.get_num_threads()}")
    notes.append("'few-step head': the distilled student (guidance 1.5 distilled in: one "
                 "backbone pass over the conditional rows per iteration); 'ODE head': the "
                 "trained head with CFG 1.5 (two rows per token) integrated by Heun")
    text = render_report("Few-step flow head vs the ODE head", sections,
                         command=command_line(argv), machine=machine_info(), notes=notes)
    save_report(args.name, text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
