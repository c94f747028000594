"""Sampling-time guidance vs refinement after decoding vs both (issue 17), on the bundled model.

    python -m benchmarks.refine_guidance [--samples 2] [--seed 0] [--last 3] [--steps 2]
                                         [--lr 0.05] [--contact 50] [--threads N]

Three built-in objects (mug, bottle, box, :func:`hoflow.commands.demo.builtin_object`), two
prompts each, ``--samples`` samples per prompt, fixed seeds (``Pipeline.generate_many``'s
``seed + 1000 r + k``). Four rows:

* **raw**: ``generate_many(refine=False)``;
* **guidance**: the same sampler with ``guide=`` :class:`hoflow.sampling.guidance.
  PenetrationGuide` (penetration energy through the frozen decoder on the last ``--last``
  iterations, ``--steps`` normalised gradient steps of ``--lr`` token std each);
* **refine**: the raw samples through :func:`hoflow.refine.refine_sequences` (default
  ``RefineConfig``, via ``Pipeline.refine``);
* **guidance + refine**: the guided samples refined.

Metrics: :class:`hoflow.metrics.evaluate.SequenceEvaluator`, exact protocol, the built-in hand;
SD_rms per prompt (:mod:`hoflow.metrics.diversity`, frames [::10]) averaged over prompts;
seconds per sequence = sampling + decode (+ guidance) (+ refinement, its SDF lattice included),
one run each. Saves ``benchmarks/results/refine_guidance.md``.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np
import torch

from benchmarks.common import (Table, busy_warning, command_line, machine_info, render_report,
                               save_report)

FAMILIES = ("mug", "bottle", "box")
PROMPTS = ("pick up the {}", "lift the {} and put it down")


class _GuidedSampler:
    """Stands in for the pipeline's cached FastSampler: the same sampler with ``guide=``."""

    def __init__(self, sampler, guide):
        self.sampler, self.guide = sampler, guide

    def sample(self, *args, **kw):
        return self.sampler.sample(*args, guide=self.guide, **kw)


def _metrics(seqs, evaluator) -> dict:
    from hoflow.metrics.diversity import reference_frames, sd_rms

    rows = [evaluator.evaluate(s)[0] for s in seqs]
    out = {k: float(np.nanmean([r[k] for r in rows])) for k in ("IV", "ID", "CR", "Phy")}
    out["IV_max"] = float(np.max([r["IV"] for r in rows]))
    groups: dict = {}
    for s in seqs:
        groups.setdefault((s.text, s.object.name), []).append(
            evaluator.hand_vertices(s, "right"))
    out["SD"] = float(np.mean([sd_rms(reference_frames(g)) for g in groups.values()
                               if len(g) > 1]))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--samples", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--last", type=int, default=3, help="guided iterations (the last ones)")
    ap.add_argument("--steps", type=int, default=2, help="gradient steps per guided iteration")
    ap.add_argument("--lr", type=float, default=0.05, help="step length, token std (rms)")
    ap.add_argument("--margin", type=float, default=0.002, help="clearance asked for (m)")
    ap.add_argument("--contact", type=float, default=50.0, help="contact term weight")
    ap.add_argument("--stride", type=int, default=2, help="guidance: every n-th frame")
    ap.add_argument("--grid", type=int, default=64, help="SDF volume nodes per axis")
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--repeats", type=int, default=2, help="timed runs per stage (least kept)")
    ap.add_argument("--rows", default="raw,guidance,refine,both",
                    help="comma list of raw, guidance, refine, both")
    args = ap.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    from hoflow.commands.demo import builtin_object
    from hoflow.geometry.sdf_grid import SDFGrid
    from hoflow.hands import load_hand
    from hoflow.metrics.evaluate import SequenceEvaluator
    from hoflow.pipeline import Pipeline
    from hoflow.sampling.guidance import PenetrationGuide

    pipe = Pipeline.from_pretrained("small", device="cpu")
    objs = [pipe.prepare_object(builtin_object(f, 0)) for f in FAMILIES]
    requests = [(p.format(f), o) for f, o in zip(FAMILIES, objs) for p in PROMPTS]
    obj_of_request = [i for i in range(len(objs)) for _ in PROMPTS]
    K, n = args.samples, len(requests) * args.samples
    rows_wanted = args.rows.split(",")
    evaluator = SequenceEvaluator({"right": load_hand("builtin", side="right")}, "exact")
    flat = lambda res: [s for row in res for s in row]  # noqa: E731

    def best(fn, *a):
        """fn(*a) -> (value, seconds), run ``--repeats`` times: the last value, the least time
        (the machine is shared: the minimum is the steadiest estimate)."""
        runs = [fn(*a) for _ in range(max(1, args.repeats))]
        return runs[-1][0], min(t for _, t in runs)

    def sample(guide=None):
        cache = pipe._samplers
        real = pipe.sampler("fp32")
        if guide is not None:
            cache["fp32"] = _GuidedSampler(real, guide)
        try:
            t0 = time.perf_counter()
            with torch.no_grad():
                res = pipe.generate_many(requests, num_samples=K, seed=args.seed, refine=False)
            return flat(res), time.perf_counter() - t0
        finally:
            cache["fp32"] = real

    def refine(seqs):
        t0 = time.perf_counter()
        out = pipe.refine(seqs, True, seed=args.seed)
        return [r.sequence for r in out], time.perf_counter() - t0

    results, notes, stage = {}, [], {}
    sample()                                            # warm-up (text encoder, kernels)
    setup = {"raw": 0.0, "guidance": 0.0, "refine": 0.0}
    if "refine" in rows_wanted or "both" in rows_wanted:
        from hoflow.config import RefineConfig
        from hoflow.refine import object_lattice

        t0 = time.perf_counter()                        # cached per mesh inside hoflow.refine
        for o in objs:
            object_lattice(o, RefineConfig())
        setup["refine"] = time.perf_counter() - t0
    raw, t_raw = best(sample)
    results["raw"] = (raw, t_raw)
    if "guidance" in rows_wanted or "both" in rows_wanted:
        t0 = time.perf_counter()
        grids = [SDFGrid.from_mesh(o.vertices, o.faces, resolution=args.grid) for o in objs]
        t_grid = time.perf_counter() - t0
        hands = {"right": pipe.refine_hands(("right",))["right"]}
        guides = []

        def guided_sample():
            guides.append(PenetrationGuide(
                pipe.vae, hands, grids, [obj_of_request[r] for r in range(len(requests))
                                         for _ in range(K)],
                pipe.mean, pipe.std, last=args.last, steps=args.steps, lr=args.lr,
                margin=args.margin, contact_weight=args.contact, frame_stride=args.stride))
            return sample(guides[-1])
        guided, t_g = best(guided_sample)
        guide = guides[0]
        setup["guidance"] = t_grid
        results["guidance"] = (guided, t_g)
        e0 = guide.history[0].mean().item()
        notes.append(f"guidance: penetration energy (mm^2/frame, mean over sequences) at the "
                     f"guided iterations before stepping: "
                     + ", ".join(f"{h.mean().item():.3g}" for h in guide.history)
                     + f" (first {e0:.3g})")
    if "refine" in rows_wanted:
        ref, t_r = best(refine, raw)
        results["refine"] = (ref, t_raw + t_r)
        stage["refine"] = t_r
    if "both" in rows_wanted:
        both, t_b = best(refine, results["guidance"][0])
        results["both"] = (both, results["guidance"][1] + t_b)
        stage["both"] = t_b
    setup["both"] = setup["guidance"] + setup["refine"]

    table = Table(["row", "IV (cm^3)", "IV max (cm^3)", "ID (cm)", "CR (%)", "Phy (%)",
                   "SD_rms (m)", "s/seq", "of which refine", "setup s/object"])
    for name in ("raw", "guidance", "refine", "both"):
        if name not in results or name not in rows_wanted:
            continue
        seqs, secs = results[name]
        m = _metrics(seqs, evaluator)
        table.add([name, m["IV"], m["IV_max"], m["ID"], 100 * m["CR"], 100 * m["Phy"],
                   m["SD"], secs / n, stage[name] / n if name in stage else "-",
                   setup[name] / len(objs)])
    notes += [
        f"{n} sequences of 160 frames: {len(FAMILIES)} built-in objects x {len(PROMPTS)} "
        f"prompts x {K} samples, seed {args.seed}; bundled 'small' model, its default sampler in fp32, CPU.",
        "IV / ID / CR / Phy: SequenceEvaluator, exact protocol, built-in right hand, mean "
        "over sequences; SD_rms: per prompt over its samples (frames [::10]), mean of prompts.",
        f"s/seq: least of {args.repeats} timed runs of each stage (after one warm-up "
        "sampling run; the first refinement run warms it up too): sampling + decode, "
        "+ guidance + refinement. setup s/object: the one-off per mesh, not in s/seq "
        f"(guidance: a {args.grid}^3 SDFGrid volume; refinement: hoflow.refine's 2 mm "
        "lattice, cached per mesh).",
        f"guidance settings: last={args.last} iterations, steps={args.steps}, lr={args.lr} "
        f"token std, margin={args.margin} m, contact weight {args.contact}, frame stride "
        f"{args.stride}; refinement: default RefineConfig.",
    ]
    busy = busy_warning()
    if busy:
        notes.append(busy)
    text = render_report("Sampling-time guidance vs refinement (issue 17)", [("Rows", table)],
                         command=command_line(sys.argv if argv is None else
                                              ["refine_guidance", *argv]),
                         machine=machine_info("cpu"), notes=notes)
    print(text)
    save_report("refine_guidance", text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
