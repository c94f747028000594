"""The synthetic-data quality protocol, end to end at a fixed budget, as one command.

    python -m benchmarks.quality --workdir runs/quality            # ~80 min on 2 quiet cores
    python -m benchmarks.quality --quick --workdir /tmp/q          # smoke run, a few minutes
    python -m benchmarks.quality --workdir runs/quality --reuse    # skip finished steps
    python -m benchmarks.quality --workdir runs/q2 --store data/store --vae runs/vae/last.pt
                                                # flow rows only, on your store and Inter-VAE

(Full budget: 67 min measured before the R4 + refine and text-motion steps were added; they
add an estimated 5 min, the R2 row an estimated 8 min: its pose VAE at ~0.16 s/step (batch
32 x 160 frames), its flow run and evaluations. Quick: 4.4-4.8 min measured on the shared
2-core machine, load 3-4; 6.4 min with the R2 row, load 4.)

Steps (each a ``hoflow`` CLI call in a subprocess, logged to WORKDIR/logs/STEP.log):

1. ``hoflow data synth --hands mix`` (fixed seed; the two-hand mix, the CLI's default) ->
   ``hoflow data prepare --dataset synthetic`` (objects held out for the test split)
2. ``hoflow train vae`` (small preset) -> ``hoflow evaluate-vae`` (E_j, E_v, E_o, CD_o)
3. ``hoflow encode`` -> ``hoflow train flow`` for R4 (``--variant mar``) and R3
   (``--variant parallel``, sampled with 1 iteration); R1 (``--variant pose`` on
   ``hoflow encode --pose`` tokens) when that path exists — otherwise the table says so;
   R2 (LatentHOI's representation: ``hoflow train pose-vae`` -> ``hoflow encode`` with the
   pose VAE -> ``--variant latenthoi``), trained and sampled like R1 (same flow budget).
   R1-R3 are non-autoregressive as in the paper's table (``--set autoregressive=false``:
   every token masked in training, one sampling iteration); R4 is the only "Auto-reg." row
4. ``hoflow sample --no-refine`` on the held-out test pairs (R1-R4 rows: the raw model
   output, as the paper compares models), and the "R4 + refine" row: ``hoflow sample`` with
   its default refinement, same seed, so those are the raw R4 samples refined
5. ``hoflow evaluate`` with both protocols (exact, latenthoi) on every row and on the
   ground-truth test sequences, and ``hoflow evaluate --evaluator synthetic --evaluator-only``
   (the text-motion evaluator: R-precision, FID, MM-Dist, Diversity, MultiModality, action
   accuracy; FID of generated rows vs the test ground truth, of the ground truth vs the train
   split: the floor); the hand-set match (samples whose hands are their pair's) where the
   data has more than one hand set
6. the paper-style table (IV, ID, CR, IVU, Phy, SD per method and protocol), the text
   faithfulness table, action accuracy per intent and the VAE's reconstruction metrics,
   printed and saved to benchmarks/results/quality.md (a --quick run: WORKDIR/quality_quick.md,
   so a smoke run never replaces the saved result; --results-dir / --name override)

``--reuse`` skips a step whose output exists (a store, a last.pt, a folder of samples, an
evaluation JSON); without it an existing WORKDIR is refused unless ``--force``.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import time
from pathlib import Path

from benchmarks.common import Table, command_line, fmt, machine_info, render_report, \
    save_report
from benchmarks.quality_r2 import R1, R2, insert_row, prepare_r2
from benchmarks.quality_steps import Runner, StepFailed, sample_args, train_args, \
    write_ground_truth
from benchmarks.quality_tables import PROTOCOLS, data_hands_note, hand_match, intent_table, \
    paper_table, refinement_note, store_hand_sets, text_table, vae_table
from hoflow.errors import HoflowError, InputError

__all__ = ["BUDGETS", "Runner", "StepFailed", "train_args", "sample_args", "hand_match",
           "store_hand_sets", "paper_table", "vae_table", "text_table", "intent_table",
           "run_protocol", "main"]

GT = "ground truth (synthetic test)"
REFINED = "R4 + refine"
# the paper's R1 and R2 are non-autoregressive (Table abl_fm's "Auto-reg." column)
NON_AR = {v: ["--set", "autoregressive=false"] for v in ("pose", "latenthoi")}
EVALUATOR_SEED = 1001   # the bundled 'synthetic' evaluator's data seed (MODEL_CARD.md)

# budgets: full (67 min measured on a quiet 2-core CPU, benchmarks/results/quality.md: the small
# VAE runs ~2.6 s/step at batch 16 with two threads (43 min), each small flow ~0.25 s/step at
# batch 32 (4-5 min), each evaluation 0.5-1.5 min)
# and quick (a smoke run of the whole chain). The optimiser settings are the bundled model's
# recipe (MODEL_CARD.md): the CLI's defaults (lr 2e-4, EMA 0.9999) are tuned for long GPU runs
# and barely move a 1,000-step CPU run.
BUDGETS = {
    "full": dict(num_objects=48, per_object=8, frames=160, held_out=0.25, vae_preset="small",
                 flow_preset="small", vae_steps=1000, flow_steps=1000, batch=16,
                 flow_batch=32, vae_lr=(1e-3, 1e-4, 20, 0.998),
                 flow_lr=(3e-4, 3e-5, 100, 0.999), num_samples=4, max_pairs=16,
                 pose_vae_preset="small", pose_vae_steps=1000, pose_vae_batch=32,
                 pose_vae_lr=(1e-3, 1e-5, 50, 0.999)),
    "quick": dict(num_objects=6, per_object=2, frames=40, held_out=0.34, vae_preset="tiny",
                  flow_preset="tiny", vae_steps=4, flow_steps=4, batch=4, flow_batch=4,
                  vae_lr=(1e-3, 1e-4, 1, 0.9), flow_lr=(3e-4, 3e-5, 1, 0.9), num_samples=2,
                  max_pairs=2, pose_vae_preset="tiny", pose_vae_steps=4, pose_vae_batch=4,
                  pose_vae_lr=(1e-3, 1e-4, 1, 0.9)),
}


def run_protocol(args: argparse.Namespace, b: dict) -> tuple[list, list[str]]:
    """Every step of the protocol (module docstring) into WORKDIR; returns the report's
    (heading, table) sections and its notes."""
    w = Path(args.workdir)
    env = dict(os.environ)
    if args.threads:
        env.update(OMP_NUM_THREADS=str(args.threads), MKL_NUM_THREADS=str(args.threads))
    r = Runner(w, args.reuse, env)
    synth, store = w / "synth", w / "store"
    dev = ["--device", args.device]
    if args.store:      # the user's store, copied: the encode steps write tokens into it
        if not (store / "store.json").exists():
            shutil.rmtree(store, ignore_errors=True)
            shutil.copytree(args.store, store)
    else:
        _make_store(r, args, b, synth, store)
    if args.vae:        # the user's Inter-VAE: only the flow rows are trained
        vae = Path(args.vae)
    else:
        r.step("train_vae", ["train", "vae", "--data", str(store), "--preset", b["vae_preset"],
                             *dev, *train_args(b["vae_steps"], b["batch"], b["vae_lr"],
                                                w / "vae", args.seed)],
               done=w / "vae" / "last.pt")
        vae = w / "vae" / "last.pt"
    return _flow_rows(r, args, b, w, store, vae, dev)


def _make_store(r: Runner, args, b: dict, synth: Path, store: Path) -> None:
    """Steps 1: the synthetic data and its store (held-out objects for the test split)."""
    r.step("synth", ["data", "synth", "--out", str(synth), "--num-objects", str(b["num_objects"]),
                     "--per-object", str(b["per_object"]), "--seed", str(args.seed),
                     "--frames", str(b["frames"]), "--hands", args.hands,
                     "--workers", str(args.workers), "--quiet", "--force"],
           done=synth / "manifest.json")
    r.step("prepare", ["data", "prepare", "--dataset", "synthetic", "--root", str(synth),
                       "--out", str(store), "--frames", str(b["frames"]),
                       "--held-out-objects", str(b["held_out"]), "--force"],
           done=store / "store.json")


def _flow_rows(r: Runner, args, b: dict, w: Path, store: Path, vae: Path,
               dev: list[str]) -> tuple[list, list[str]]:
    """Steps 2 (the VAE's evaluation) to 6 on ``store`` with the Inter-VAE ``vae``."""
    r.step("evaluate_vae", ["evaluate-vae", "--checkpoint", str(vae), "--data", str(store),
                            "--out", str(w / "vae_eval.json"), "--force", *dev],
           done=w / "vae_eval.json")
    r.step("encode", ["encode", "--checkpoint", str(vae), "--data", str(store), "--force",
                      "--no-progress", *dev], done=w / "encoded.ok")
    (w / "encoded.ok").write_text("tokens written\n")
    notes: list[str] = []
    # method -> (variant, tag, extra sample flags); every model row is the raw model output.
    # R1-R3 are the paper's non-autoregressive rows: one sampling iteration (R1 and R2 train
    # with autoregressive=false, see NON_AR; 'parallel' implies it)
    one = ["--steps", "1"]
    runs = {"R4 (full model)": ("mar", "r4", []),
            "R3 (parallel latents)": ("parallel", "r3", one)}
    if args.no_r1:
        r1_reason = "R1: not requested (--no-r1)"
    else:
        r1_reason = None
        try:
            r.step("encode_pose", ["encode", "--pose", "--data", str(store), "--force",
                                   "--no-progress"], done=w / "encoded_pose.ok")
            (w / "encoded_pose.ok").write_text("pose tokens written\n")
            runs = {R1: ("pose", "r1", one), **runs}
        except StepFailed as e:
            r1_reason = f"R1: not available ({e})"
    pose_vae = w / "pose_vae" / "last.pt"
    r2_reason = "R2: not requested (--no-r2)" if args.no_r2 else prepare_r2(
        r.step, StepFailed, store, pose_vae, b, dev, train_args(
            b["pose_vae_steps"], b["pose_vae_batch"], b["pose_vae_lr"], pose_vae.parent,
            args.seed))
    if r2_reason is None:   # R2 sits after R1 (the paper's row order)
        runs = {k: v for k, v in runs.items() if k == R1} | {R2: ("latenthoi", "r2", one)} | {
            k: v for k, v in runs.items() if k != R1}
    gt = w / "samples_gt"
    if not (args.reuse and gt.exists()):
        shutil.rmtree(gt, ignore_errors=True)
        write_ground_truth(store, gt)
    jobs = [(GT, "gt", gt)]     # (method, tag, folder of motion files)
    for method, (variant, tag, sample_extra) in runs.items():
        out = w / f"flow_{tag}"
        try:
            vae_arg = [] if variant == "pose" else ["--vae", str(
                pose_vae if variant == "latenthoi" else vae)]
            r.step(f"train_flow_{tag}", ["train", "flow", "--data", str(store), *vae_arg,
                                         "--variant", variant, "--preset", b["flow_preset"], *dev,
                                         *NON_AR.get(variant, []),
                                         *train_args(b["flow_steps"], b["flow_batch"],
                                                      b["flow_lr"], out, args.seed)],
                   done=out / "last.pt")
            samples = w / f"samples_{tag}"
            r.step(f"sample_{tag}", sample_args(out / "last.pt", store, samples, b, args.seed,
                                                 ["--no-refine", *sample_extra, *dev]),
                   done=samples / "done.ok")
            (samples / "done.ok").write_text("sampled (raw, --no-refine)\n")
            jobs.append((method, tag, samples))
        except StepFailed as e:
            if variant not in ("pose", "latenthoi"):
                raise
            if variant == "pose":
                r1_reason = f"R1: not available ({e})"
            else:
                r2_reason = f"R2: not available ({e})"
            continue
        if tag == "r4":   # the same seed's R4 samples, refined (default RefineConfig)
            refined = w / "samples_r4_refine"
            r.step("sample_r4_refine", sample_args(out / "last.pt", store, refined, b,
                                                    args.seed, dev), done=refined / "done.ok")
            (refined / "done.ok").write_text("sampled and refined (default RefineConfig)\n")
            jobs.append((REFINED, "r4_refine", refined))
    evals: dict[str, dict] = {m: {} for m, _, _ in jobs}
    texts: dict[str, Path | str] = {}
    for method, tag, folder in jobs:
        for prot in PROTOCOLS:
            out = w / f"eval_{tag}_{prot}.json"
            r.step(f"evaluate_{tag}_{prot}", ["evaluate", str(folder), "--protocol", prot,
                                              "--out", str(out), "--force", "--no-progress"],
                   done=out)
            evals[method][prot] = out
        if args.evaluator == "none":
            texts[method] = "not requested (--evaluator none)"
            continue
        out = w / f"eval_{tag}_text.json"
        r.step(f"evaluate_{tag}_text", ["evaluate", str(folder), "--evaluator", args.evaluator,
                                        "--evaluator-only", "--reference", str(store),
                                        "--reference-split", "train" if tag == "gt" else "test",
                                        "--out", str(out), "--force", "--no-progress"],
               done=out)
        texts[method] = out
    sets = store_hand_sets(store)
    names = set(sets["train"]) | set(sets["test"])
    if len(names) > 1:
        hands = {m: hand_match(store, folder) for m, _, folder in jobs}
    else:
        hands = {m: f"- (one hand set: {', '.join(sorted(names))})" for m, _, _ in jobs}
    if r2_reason:   # after R1's row (inserted below, before it)
        evals = insert_row(evals, R2, {p: r2_reason for p in PROTOCOLS}, R1)
        texts = insert_row(texts, R2, r2_reason, R1)
        notes.append(r2_reason)
    if r1_reason:
        first = {GT: evals.pop(GT)}
        evals = {**first, R1: {p: r1_reason for p in PROTOCOLS}, **evals}
        texts = {GT: texts.pop(GT), R1: r1_reason, **texts}
        notes.append(r1_reason)
    notes += _notes(args, evals, texts, w, sets)
    times = Table(["step", "seconds", "status"])
    for name, dt, st in r.times:
        times.add([name, fmt(dt), st])
    steps_total = r.total_seconds()
    if steps_total is not None and any(st.startswith("reused") for _, _, st in r.times):
        notes.append(f"the steps' own times add up to {steps_total / 60:.1f} min "
                     "(reused steps counted as timed when they ran)")
    sections = [("Paper-style table (held-out objects)", paper_table(evals)),
                ("Text faithfulness (held-out objects)", text_table(texts, hands)),
                ("Action accuracy per intent, % (n)", intent_table(texts)),
                ("Inter-VAE reconstruction (test split)", vae_table(w / "vae_eval.json")),
                ("Step times", times)]
    return sections, notes


def _notes(args, evals: dict, texts: dict, w: Path, sets: dict) -> list[str]:
    """What the rows are: raw vs refined motion, the evaluator, the data's hand sets."""
    out = [f"R1-R4 rows: the raw model output (hoflow sample --no-refine); {REFINED}: "
           "the same checkpoint and seed sampled with hoflow sample's default refinement "
           "(default RefineConfig), i.e. the raw R4 samples refined",
           refinement_note(evals),
           "Auto-reg. (the paper's Table abl_fm): R1-R3 are non-autoregressive as in the "
           "paper (every token masked in training, sampled in one iteration; R1 and R2 train "
           "with --set autoregressive=false), R4 is masked autoregressive (18 iterations); "
           "each flow has the same budget and optimiser settings"]
    if any(isinstance(v, Path) for v in texts.values()):
        ev = ("the bundled 'synthetic' evaluator, trained on synthetic data of seed "
              f"{EVALUATOR_SEED} (its procedural objects differ from this run's seed-"
              f"{args.seed} instances; it never trained a generator)"
              if args.evaluator in ("synthetic", "bundled") else f"evaluator {args.evaluator}")
        out.append(f"text faithfulness: {ev}; R-precision in batches of 32 (fewer texts when "
                   "a row has < 32 motions), MM-Dist / Diversity / MultiModality in its "
                   "embedding's units; FID of generated rows vs the test ground truth, of the "
                   "ground-truth row vs the train split (the floor); hand set match = share of "
                   "motions whose hands (right / left / both) equal their prompt-object pair's")
        if args.evaluator in ("synthetic", "bundled") and args.seed == EVALUATOR_SEED:
            out.append(f"WARNING: --seed {args.seed} is the evaluator's data seed: its training "
                       "objects are this run's test objects")
    if args.store:
        out.append(f"data: the existing store {args.store} (copied to WORKDIR/store), not step "
                   "1's synthetic data; its test split is the held-out set")
    else:
        out.append(data_hands_note(w / "synth" / "manifest.json", sets))
    if args.vae:
        out.append(f"Inter-VAE: the existing checkpoint {args.vae}, not trained here (the "
                   "budget's synth and vae_* settings are unused); R3 and R4 use it, R1 and "
                   "R2 their own representations; every flow row has the same flow budget")
    return out


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m benchmarks.quality", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true",
                   help="smoke run (tiny data and models, a few steps; numbers mean nothing)")
    p.add_argument("--workdir", default=None, help="work folder (default runs/quality[_quick])")
    p.add_argument("--reuse", action="store_true", help="skip steps whose outputs exist")
    p.add_argument("--force", action="store_true", help="use an existing workdir anyway "
                   "(its steps are redone unless --reuse)")
    p.add_argument("--device", default="auto", help="auto | cpu | cuda")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--workers", type=int, default=2, help="synth worker processes (2)")
    p.add_argument("--threads", type=int, default=None, help="OMP threads of each step")
    p.add_argument("--no-r1", action="store_true", help="skip the pose-space R1 row")
    p.add_argument("--no-r2", action="store_true", help="skip the R2 row (LatentHOI's "
                   "representation: per-frame pose VAE + explicit global motion)")
    p.add_argument("--hands", default="mix", choices=("mix", "right", "left", "both"),
                   help="hoflow data synth --hands (default mix: the two-hand mix)")
    p.add_argument("--evaluator", default="synthetic",
                   help="text-motion evaluator: 'synthetic' (bundled, default), a checkpoint "
                        "from hoflow train evaluator, or 'none' (no text faithfulness table)")
    for k in ("vae_steps", "flow_steps", "num_objects", "per_object", "num_samples"):
        p.add_argument("--" + k.replace("_", "-"), type=int, default=None,
                       help=f"override the budget's {k}")
    p.add_argument("--store", default=None, help="an existing store to use instead of steps "
                   "1's synthetic data (copied into WORKDIR; its test split is the held-out set)")
    p.add_argument("--vae", default=None, help="an existing Inter-VAE checkpoint of --store's "
                   "data (a 'vae' run's last.pt) instead of training one: only the flow rows "
                   "are trained, each at the budget's flow_steps")
    p.add_argument("--results-dir", default=None,
                   help="where the report goes (default benchmarks/results; --quick: WORKDIR)")
    p.add_argument("--name", default=None, help="result file name (quality / quality_quick)")
    return p.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(argv)
    b = dict(BUDGETS["quick" if args.quick else "full"])
    for k in ("vae_steps", "flow_steps", "num_objects", "per_object", "num_samples"):
        if getattr(args, k) is not None:
            b[k] = getattr(args, k)
    if args.quick and args.threads is None:
        args.threads = 1      # quick runs share the CPU: avoid OpenMP oversubscription
    if args.threads:
        import torch
        torch.set_num_threads(args.threads)
    for flag, path, what in (("--store", args.store, "store.json"), ("--vae", args.vae, "")):
        if path and not (Path(path) / what).exists():
            raise SystemExit(f"benchmarks.quality: {flag} {path}: expected an existing "
                             + ("store folder (with store.json)" if what else
                                "Inter-VAE checkpoint file"))
    args.workdir = args.workdir or ("runs/quality_quick" if args.quick else "runs/quality")
    w = Path(args.workdir)
    if w.exists() and any(w.iterdir()) and not (args.reuse or args.force):
        raise SystemExit(f"benchmarks.quality: {w} exists; pass --reuse to continue it or "
                         "--force to redo its steps")
    w.mkdir(parents=True, exist_ok=True)
    machine = machine_info("cpu")
    print(machine, flush=True)
    t0 = time.perf_counter()
    try:
        sections, notes = run_protocol(args, b)
    except (HoflowError, InputError) as e:
        print(f"benchmarks.quality: {e}", file=sys.stderr)
        return 2
    total = time.perf_counter() - t0
    budget = Table(["setting", "value"])
    for k, v in b.items():
        budget.add([k, str(v)])
    sections.append(("Budget", budget))
    notes.insert(0, f"total wall time {total / 60:.1f} min")
    if args.quick:
        notes.insert(0, "QUICK SMOKE RUN: tiny data and models trained for a few steps; "
                        "the numbers mean nothing about quality")
    argv_list = sys.argv[1:] if argv is None else list(argv)
    text = render_report("Quality benchmark (synthetic-data protocol)", sections,
                         command=command_line(["quality"] + argv_list), machine=machine,
                         notes=notes)
    print(text)
    # a smoke run never replaces the saved result: it writes into its workdir
    results_dir = args.results_dir or (w if args.quick else None)
    path = save_report(args.name or ("quality_quick" if args.quick else "quality"), text,
                       results_dir)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
