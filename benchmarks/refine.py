"""Speed and quality of the contact-aware refinement (issue 17), on the bundled model.

    python -m benchmarks.refine [--objects mug bottle box cylinder] [--samples 4]
                                [--threads 1] [--repeats 3] [--quick]

Inputs: the bundled model's raw samples (``Pipeline.from_pretrained('small')``,
``generate_many``, seeds ``seed + 1000 r + k``) of one prompt per built-in object
(:func:`hoflow.commands.demo.builtin_object`, seed 0), 160 frames at 20 fps, the built-in hand
(1,102 vertices); the demo's two samples ('pick up the mug', seed 0).

* **Speed**: wall seconds per sequence of :func:`hoflow.refine.refine_sequences`, best of
  ``--repeats`` after a warm-up (the object's SDF lattice cached: its build is timed on its
  own), for one hand, two hands (the right hand mirrored into a left one, x -> -x), and
  batches of 4 sequences (refined side by side by ``cpu_workers`` threads: the default, the
  usable cores up to 4, and one); several optimiser settings. ``--threads`` torch threads
  per worker.
* **Quality**: :class:`hoflow.metrics.evaluate.SequenceEvaluator` (exact protocol) means of
  IV / ID / CR / Phy over the samples, raw and refined with the default :class:`RefineConfig`,
  SD_rms per prompt (frames [::10]) averaged over prompts; the demo's samples one by one.

Saves ``benchmarks/results/refine_speed.md``.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time

import numpy as np
import torch

from benchmarks.common import (Table, busy_warning, command_line, machine_info, render_report,
                               save_report, time_call)

SETTINGS = {   # name -> RefineConfig overrides
    "default (adam+lbfgs, 30)": {},
    "adam+lbfgs, 20": {"iterations": 20, "lbfgs_steps": 4},
    "adam+lbfgs, 40": {"iterations": 40, "lbfgs_steps": 6},
    "adam+lbfgs, 60": {"iterations": 60, "lbfgs_steps": 10},
    "adam, 30": {"optimizer": "adam"},
    "w_contact_shallow 30 (the CR-leaning opt-in)": {"w_contact_shallow": 30.0},
    "default, cpu_workers 1 (one sequence at a time)": {"cpu_workers": 1},
    "previous default (lr 0.003, 12 contact vertices, 30)": {
        "lr": 0.003, "lbfgs_steps": 10, "w_penetration": 10.0, "w_hand_hand": 10.0,
        "penetration_margin": 0.0005, "contact_margin": 0.003, "contact_vertices": 12,
        "keep_depth": None, "hand_hand_margin": 0.001},
}
_PROMPT = "pick up the {}"


def _generate(pipe, objects, samples, seed):
    from hoflow.commands.demo import builtin_object

    reqs = [(_PROMPT.format(f), builtin_object(f, 0)) for f in objects]
    return pipe.generate_many(reqs, num_samples=samples, seed=seed, refine=False)


def _two_hands(seq, offset: float = 0.0):
    """The sequence with a left hand: the right one mirrored across the plane x = the
    object's first-frame centre (for a bottle: the same grasp from the other side), then
    moved ``offset`` metres along x, away from the right hand."""
    from hoflow.hands.mirror import mirror_hand_params

    h = seq.hands["right"]
    go, hp, tr = mirror_hand_params(h.global_orient, h.hand_pose, h.transl)
    tr = np.array(tr, dtype=np.float32, copy=True)
    tr[:, 0] += 2.0 * seq.object_pose[0, 0, 3]
    away = 1.0 if tr[:, 0].mean() >= h.transl[:, 0].mean() else -1.0
    tr[:, 0] += away * offset
    left = dataclasses.replace(h, global_orient=np.asarray(go, np.float32),
                               hand_pose=np.asarray(hp, np.float32), transl=tr)
    return dataclasses.replace(seq, hands={"right": h, "left": left})


def _evaluate(seqs, evaluator):
    from hoflow.metrics.diversity import reference_frames, sd_rms

    rows, verts = [], []
    for s in seqs:
        row, v = evaluator.evaluate(s)
        rows.append(row)
        verts.append(v)
    mean = {k: float(np.nanmean([r[k] for r in rows])) for k in ("IV", "ID", "CR", "Phy")}
    return mean, rows, verts, sd_rms, reference_frames


def _sd(groups, sd_rms, reference_frames):
    return float(np.mean([sd_rms(reference_frames(g, 10)) for g in groups if len(g) > 1]))


def speed_table(seqs, hands, repeats):
    from hoflow.config import RefineConfig
    from hoflow.refine import refine_sequences
    from hoflow.refine.core import _LATTICES, object_lattice

    t = Table(["setting", "input", "s / sequence", "CPU s / sequence",
               "max pen. mm (before -> after)", "evaluations"])
    bottle = [s for s in seqs if s.object.name.startswith("bottle")]
    one = seqs[0]
    two = _two_hands((bottle or seqs)[0])
    apart = _two_hands(one, offset=1.0)
    four = seqs[:4]
    for name, over in SETTINGS.items():
        cfg = RefineConfig(**over)
        for label, batch in (("1 hand, 160 frames", [one]),
                             ("2 hands, 160 frames, the left one 1 m away", [apart]),
                             (f"2 hands, 160 frames, {two.object.name} gripped from both sides "
                              "(hands interpenetrating)", [two]),
                             ("batch of 4, 1 hand", four)):
            if name.startswith("default, cpu_workers"):
                if label != "batch of 4, 1 hand":   # the batch is what the threads share
                    continue
            elif name != "default (adam+lbfgs, 30)" and label != "1 hand, 160 frames":
                continue
            out, cpu = [], []

            def run():
                c0 = time.process_time()
                out.append(refine_sequences(batch, hands, cfg))
                cpu.append(time.process_time() - c0)
            tm = time_call(run, warmup=1, repeats=repeats)
            res = out[-1]
            pen = "; ".join(f"{r.energies_before['max_penetration_mm']:.1f} -> "
                            f"{r.energies_after['max_penetration_mm']:.1f}" for r in res)
            t.add([name, label, tm.best / len(batch), min(cpu[1:] or cpu) / len(batch), pen,
                   res[0].iterations])
    _LATTICES.clear()
    lat = Table(["object", "lattice nodes", "pitch mm", "build s"])
    for s in seqs[::max(1, len(seqs) // 4)][:4]:
        t0 = time.perf_counter()
        x = object_lattice(s.object, RefineConfig())
        lat.add([s.object.name, int(np.prod(x.values.shape)), x.pitch * 1e3,
                 time.perf_counter() - t0])
    return t, lat


QUALITY = {"refined (default)": {},
           "refined (adam+lbfgs, 20)": SETTINGS["adam+lbfgs, 20"],
           "refined (adam+lbfgs, 60)": SETTINGS["adam+lbfgs, 60"],
           "refined (w_contact_shallow 30)": SETTINGS[
               "w_contact_shallow 30 (the CR-leaning opt-in)"]}


def quality_tables(groups, demo, hands):
    from hoflow.config import RefineConfig
    from hoflow.metrics.evaluate import SequenceEvaluator
    from hoflow.refine import refine_sequences

    ev = SequenceEvaluator(hands, "exact")
    t = Table(["motion", "n", "IV cm³", "ID cm", "CR", "Phy", "SD_rms m", "refine s/seq"])
    flat = [s for g in groups for s in g]
    runs = [("raw", flat, "-")]
    for name, over in QUALITY.items():
        t0 = time.perf_counter()
        refined = [r.sequence for r in refine_sequences(flat, hands, RefineConfig(**over))]
        runs.append((name, refined, (time.perf_counter() - t0) / len(flat)))
    for name, seqs, sec in runs:
        mean, rows, verts, sd_rms, refs = _evaluate(seqs, ev)
        vg, k = [], 0
        for g in groups:
            vg.append(verts[k:k + len(g)])
            k += len(g)
        t.add([name, len(rows), mean["IV"], mean["ID"], mean["CR"], mean["Phy"],
               _sd(vg, sd_rms, refs), sec])
    d = Table(["demo sample", "setting", "IV cm³ raw -> refined", "ID cm", "CR", "Phy"])
    raw = [ev.evaluate(s)[0] for s in demo]
    for name, over in QUALITY.items():
        for k, r in enumerate(refine_sequences(demo, hands, RefineConfig(**over))):
            a, b = raw[k], ev.evaluate(r.sequence)[0]
            d.add([k, name.replace("refined ", ""), f"{a['IV']:.3g} -> {b['IV']:.3g}",
                   f"{a['ID']:.3g} -> {b['ID']:.3g}", f"{a['CR']:.3g} -> {b['CR']:.3g}",
                   f"{a['Phy']:.3g} -> {b['Phy']:.3g}"])
    return t, d


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog="example: python -m benchmarks.refine --quick")
    p.add_argument("--objects", nargs="+", default=["mug", "bottle", "box", "cylinder"])
    p.add_argument("--samples", type=int, default=4, help="samples per object (default 4)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    p.add_argument("--repeats", type=int, default=None,
                   help="timed runs per setting, the least kept (default 3; --quick: 1)")
    p.add_argument("--quick", action="store_true",
                   help="2 objects x 2 samples, 1 repeat unless --repeats says")
    args = p.parse_args(argv)
    if args.quick:
        args.objects, args.samples = args.objects[:2], 2
    if args.repeats is None:
        args.repeats = 1 if args.quick else 3
    torch.set_num_threads(args.threads)
    from hoflow.config import RefineConfig
    from hoflow.hands import load_hand
    from hoflow.pipeline import Pipeline

    hands = {"right": load_hand("builtin", "right"), "left": load_hand("builtin", "left")}
    pipe = Pipeline.from_pretrained("small", device="cpu")
    t0 = time.perf_counter()
    groups = _generate(pipe, args.objects, args.samples, args.seed)
    demo = _generate(pipe, ["mug"], 2, 0)[0]
    print(f"generated {sum(map(len, groups)) + 2} samples in {time.perf_counter() - t0:.0f} s",
          flush=True)
    speed, lattices = speed_table([s for g in groups for s in g], hands, args.repeats)
    print(speed, flush=True)
    quality, demo_t = quality_tables(groups, demo, hands)
    print(quality, demo_t, sep="\n", flush=True)
    cfg = RefineConfig()
    settings = Table(["setting", "value"])
    for k, v in cfg.to_dict().items():
        settings.add([k, str(v)])
    notes = [f"objects: {', '.join(args.objects)}; {args.samples} samples each of "
             f"'{_PROMPT}', seed {args.seed}; the demo: 'pick up the mug', seed 0",
             "s / sequence: wall time of refine_sequences (lattice cached) / sequences, best "
             f"of {args.repeats}; CPU s / sequence: this process's CPU time (torch threads "
             f"{args.threads}), best of the same runs: steadier than wall time when other jobs "
             "share the cores; the lattice build is per distinct object mesh and is cached "
             "across calls",
             "max pen. mm: the deepest watched hand vertex per sequence, from the refinement's "
             "own lattice (the metrics' ID is the exact mean over penetrating frames)"]
    warn = busy_warning()
    if warn:
        notes.append(warn)
    text = render_report("Refinement: speed and quality (issue 17)",
                         [("Speed", speed), ("SDF lattice build", lattices),
                          ("Quality (exact protocol, built-in hand)", quality),
                          ("The demo's two samples", demo_t),
                          ("Default RefineConfig", settings)],
                         command=command_line(argv if argv is not None else sys.argv),
                         machine=machine_info("cpu"), notes=notes)
    print("saved", save_report("refine_speed", text))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
