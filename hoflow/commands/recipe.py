"""``hoflow recipe paper``: the paper's whole training and evaluation recipe, step by step.

The steps are defined once, here (:func:`paper_steps`), as ``hoflow`` command lines:
``--dry-run`` prints them as a shell script (the training steps behind ``--launcher``, e.g.
torchrun), and without it they run one after another in this process (the same command code
as from a shell, without a Python start and a torch import per step). Every hyper-parameter
is the paper's (line numbers of shared/paper/hoflow-paper.tex in the comments of
:func:`paper_steps`), except where the paper gives none (said there). The steps are rerunnable:
stores and training runs continue (``--resume``; a finished one is kept), tokens, samples and
reports are rewritten; ``--from N`` restarts at step N.
"""

from __future__ import annotations

import argparse
import importlib
import os
import shlex
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

EXAMPLES = """examples:
  hoflow recipe paper --dry-run --graspxl ~/GraspXL --grab ~/GRAB --dexycb ~/DexYCB \\
      --oakink ~/oakink --mano-dir ~/mano --clip-dir ~/clip-vit-base-patch32 --work runs/paper \\
      --launcher "torchrun --nproc_per_node 4 -m hoflow" > paper.sh
  hoflow recipe paper --graspxl ~/GraspXL --grab ~/GRAB --dexycb ~/DexYCB --oakink ~/oakink \\
      --mano-dir ~/mano --clip-dir ~/clip-vit-base-patch32 --work runs/paper
  hoflow recipe paper ... --from 11                  # restart at step 11 (see --dry-run)
  hoflow recipe paper --work runs/paper --table-only # the paper's tables from the reports
  hoflow recipe paper ... --preset tiny --hand builtin --steps 2 --max-pairs 2   # a smoke run

Steps: prepare the four stores; Inter-VAE pre-training on GraspXL, fine-tuning on GRAB;
encoding GraspXL and GRAB with the GRAB VAE; flow pre-training on GraspXL and fine-tuning on
GRAB; the same chain for DexYCB (its own VAE and flow, from the GraspXL VAE); sampling the GRAB
test pairs (17 on the real data), OakInk (GRAB model) and DexYCB; `hoflow evaluate` in both
protocols; the paper's table layout (WORK/paper_tables.md).
"""

BENCHMARKS = ("grab", "oakink", "dexycb")
PROTOCOLS = ("exact", "latenthoi")


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("name", choices=("paper",), help="the recipe (the paper's)")
    p.add_argument("--work", required=True, help="folder for stores/, runs/, samples/, eval/")
    for ds in ("graspxl", "grab", "dexycb", "oakink"):
        p.add_argument(f"--{ds}", default=None, help=f"the {ds} dataset root")
    p.add_argument("--benchmarks", default=",".join(BENCHMARKS),
                   help="which evaluations (default grab,oakink,dexycb; oakink uses the GRAB "
                   "model)")
    p.add_argument("--preset", default="paper-exact", help="VAE and flow preset (default "
                   "paper-exact: the paper's objective, frame and sizes)")
    p.add_argument("--hand", choices=("mano", "builtin"), default="mano",
                   help="hand model (default mano, as the paper)")
    p.add_argument("--mano-dir", default=None, help="MANO_RIGHT.pkl / MANO_LEFT.pkl folder")
    p.add_argument("--clip-dir", default=None, help="CLIP ViT-B/32 folder (HOFLOW_CLIP_DIR)")
    p.add_argument("--vae-pretrain-steps", type=int, default=100_000)
    p.add_argument("--vae-finetune-steps", type=int, default=100_000)
    p.add_argument("--flow-pretrain-steps", type=int, default=100_000,
                   help="not given in the paper (default 100000, the VAE's)")
    p.add_argument("--flow-finetune-steps", type=int, default=300_000)
    p.add_argument("--steps", type=int, default=None, help="all four step counts at once")
    p.add_argument("--batch-size", type=int, default=32)
    p.add_argument("--frames", type=int, default=None, help="frames of every store (default: "
                   "each protocol's, 160; DexYCB 96) - for smoke runs")
    p.add_argument("--workers", type=int, default=0, help="GraspXL conversion processes")
    p.add_argument("--num-samples", type=int, default=4, help="samples per test pair")
    p.add_argument("--max-pairs", type=int, default=None, help="only the first N test pairs")
    p.add_argument("--device", default="auto")
    p.add_argument("--launcher", default="hoflow", help="how training steps start, e.g. "
                   "'torchrun --nproc_per_node 4 -m hoflow' (default: this process)")
    p.add_argument("--from", dest="start", type=int, default=1, help="first step to run")
    p.add_argument("--to", dest="stop", type=int, default=None, help="last step to run")
    p.add_argument("--dry-run", action="store_true", help="print the steps as a shell script")
    p.add_argument("--table-only", action="store_true",
                   help="only write WORK/paper_tables.md from WORK/eval/*.json")
    p.add_argument("--no-progress", action="store_true")


@dataclass
class Step:
    """One ``hoflow`` command line of the recipe."""

    title: str
    argv: list[str]                      # starts with the command name ('data', 'train', ...)
    train: bool = False                  # started through --launcher
    env: dict[str, str] = field(default_factory=dict)


def _sched(steps: int, lr: float, args) -> list[str]:
    # AdamW, linear warm-up and cosine decay (l. 292; warm-up length not given: our 500),
    # batch 32 (l. 292), EMA 0.9999 (l. 292)
    return ["--max-steps", str(steps), "--batch-size", str(args.batch_size), "--lr", f"{lr:g}",
            "--min-lr", f"{lr / 10:g}", "--ema", "0.9999", "--device", args.device]


def paper_steps(args) -> list[Step]:
    """The recipe's steps for the parsed options (see the module docstring)."""
    w = Path(args.work)
    st, runs, smp, ev = w / "stores", w / "runs", w / "samples", w / "eval"
    mano = ["--mano-dir", args.mano_dir] if args.mano_dir else []
    hand = ["--hand", args.hand] + (mano if args.hand == "mano" else [])
    opt_mano = ["--opt", f"mano_dir={args.mano_dir}"] if args.mano_dir else []
    env = {"HOFLOW_CLIP_DIR": args.clip_dir} if args.clip_dir else {}
    quiet = ["--no-progress"] if args.no_progress else []
    frames = ["--frames", str(args.frames)] if args.frames else []
    bench = _benchmarks(args)
    steps = [
        # GraspXL: right hand only, 155 frames padded to 160 by repeating the last (l. 526-528);
        # pre-training only (the paper evaluates nothing on it): every file in 'train'
        Step("prepare GraspXL", ["data", "prepare", "--dataset", "graspxl", "--root",
                                 args.graspxl, "--out", str(st / "graspxl"), "--hands", "right",
                                 "--splits", "train", "--opt", "num_test=0", "--workers",
                                 str(args.workers), "--resume", *frames]),
        # GRAB: LatentHOI's object split, from first contact, 160 frames (l. 257-260)
        Step("prepare GRAB", ["data", "prepare", "--dataset", "grab", "--root", args.grab,
                              "--out", str(st / "grab"), "--resume", *opt_mano, *frames]),
    ]
    if "oakink" in bench:   # 100 novel objects x GRAB intents, no motion (l. 262)
        steps.append(Step("prepare OakInk", ["data", "prepare", "--dataset", "oakink", "--root",
                                             args.oakink, "--out", str(st / "oakink"),
                                             "--splits", "test", "--resume", *frames]))
    if "dexycb" in bench:   # 4 unseen objects, from the first frame, 96 frames (l. 264)
        steps.append(Step("prepare DexYCB", ["data", "prepare", "--dataset", "dexycb", "--root",
                                             args.dexycb, "--out", str(st / "dexycb"),
                                             "--resume", *opt_mano, *frames]))
    vae = ["train", "vae", "--preset", args.preset, *hand, "--augment", "so3", *quiet]
    flow = ["train", "flow", "--preset", args.preset, *quiet]
    steps += [
        # Inter-VAE pre-training on GraspXL: 100k steps, 2e-4 -> 2e-5, random global 3D
        # rotations (l. 292; 'so3' is a no-op in the 'full' frame of the non-exact presets)
        Step("VAE pre-training on GraspXL", vae + ["--data", str(st / "graspxl"), "--out",
             str(runs / "vae_graspxl"), *_sched(args.vae_pretrain_steps, 2e-4, args),
             "--resume"], train=True),
        # fine-tuning on GRAB: 100k steps at 1e-4 -> 1e-5 (l. 292, 530)
        Step("VAE fine-tuning on GRAB", vae + ["--data", str(st / "grab"), "--init",
             str(runs / "vae_graspxl" / "last.pt"), "--out", str(runs / "vae_grab"),
             *_sched(args.vae_finetune_steps, 1e-4, args), "--resume"], train=True),
    ]
    steps += _flow_chain("grab", st, runs, flow, mano, env, args)
    for b in ("grab", "oakink"):
        if b in bench:   # OakInk is sampled with the GRAB model (l. 262)
            steps.append(_sample(b, runs / "flow_grab" / "last.pt", st, smp, hand, args))
    if "dexycb" in bench:   # its own fine-tuned VAE and flow, from the GraspXL VAE (l. 292)
        steps.append(Step("VAE fine-tuning on DexYCB", vae + [
            "--data", str(st / "dexycb"), "--init", str(runs / "vae_graspxl" / "last.pt"),
            "--out", str(runs / "vae_dexycb"), *_sched(args.vae_finetune_steps, 1e-4, args),
            "--resume"], train=True))
        steps += _flow_chain("dexycb", st, runs, flow, mano, env, args)
        steps.append(_sample("dexycb", runs / "flow_dexycb" / "last.pt", st, smp, hand, args))
    for b in bench:
        for prot in PROTOCOLS:
            steps.append(Step(f"evaluate {b} ({prot})", [
                "evaluate", str(smp / b), "--protocol", prot, *hand, "--out",
                str(ev / f"{b}_{prot}.json"), "--force", *quiet]))
    steps.append(Step("the paper's tables", ["recipe", "paper", "--work", str(w), "--table-only",
                                            "--benchmarks", ",".join(bench)]))
    return steps


def _flow_chain(ds: str, st: Path, runs: Path, flow: list[str], mano: list[str], env: dict,
                args) -> list[Step]:
    """Encode GraspXL and ``ds`` with the ``ds`` VAE, pre-train the flow model on GraspXL,
    fine-tune it on ``ds`` (300k steps at 1e-4 -> 1e-5, l. 292, 530). The pre-training tokens
    come from the final VAE, so one token space serves both stages (the paper does not say
    which VAE encodes GraspXL). The flow pre-training schedule is the VAE's (l. 292: "the same
    warmup and decay schedules"): 2e-4 -> 2e-5; its length is not given."""
    vae = str(runs / f"vae_{ds}" / "last.pt")
    enc = ["encode", "--checkpoint", vae, *mano, "--device", args.device, "--force"] + (
        ["--no-progress"] if args.no_progress else [])
    pre = runs / f"flow_graspxl_{ds}"
    return [
        Step(f"encode GraspXL with the {ds} VAE", enc + ["--data", str(st / "graspxl")]),
        Step(f"encode {ds} with the {ds} VAE", enc + ["--data", str(st / ds)]),
        Step(f"flow pre-training on GraspXL ({ds} tokens)", flow + [
            "--vae", vae, "--data", str(st / "graspxl"), "--out", str(pre),
            *_sched(args.flow_pretrain_steps, 2e-4, args), "--resume"], train=True, env=env),
        Step(f"flow fine-tuning on {ds}", flow + [
            "--vae", vae, "--data", str(st / ds), "--init", str(pre / "last.pt"), "--out",
            str(runs / f"flow_{ds}"), *_sched(args.flow_finetune_steps, 1e-4, args),
            "--resume"], train=True, env=env),
    ]


def _sample(b: str, ck: Path, st: Path, smp: Path, hand: list[str], args) -> Step:
    # 18 steps, guidance 1.5 (l. 292); the paper's raw model output (no refinement stage)
    pairs = ["--max-pairs", str(args.max_pairs)] if args.max_pairs else []
    return Step(f"sample the {b} test pairs", [
        "sample", "--checkpoint", str(ck), "--data", str(st / b), "--split", "test",
        "--num-samples", str(args.num_samples), "--steps", "18", "--cfg", "1.5", "--no-refine",
        "--no-view", "--no-metrics", *hand, "--device", args.device, "--out", str(smp / b),
        "--force", *pairs])


def _benchmarks(args) -> list[str]:
    from hoflow.errors import InputError

    bench = [b.strip() for b in args.benchmarks.split(",") if b.strip()]
    if not bench or any(b not in BENCHMARKS for b in bench):
        raise InputError("--benchmarks", None, f"a comma-separated subset of "
                         f"{','.join(BENCHMARKS)}", got=repr(args.benchmarks))
    return [b for b in BENCHMARKS if b in bench]


def shell_script(steps: list[Step], launcher: str) -> str:
    """The steps as a bash script (``--dry-run``)."""
    lines = ["#!/usr/bin/env bash", "# HO-Flow, the paper's recipe: `hoflow recipe paper "
             "--dry-run` (hoflow/commands/recipe.py)", "set -euo pipefail"]
    for i, s in enumerate(steps, 1):
        head = launcher if s.train else "hoflow"
        env = "".join(f"{k}={shlex.quote(v)} " for k, v in s.env.items())
        lines += ["", f"# {i}. {s.title}",
                  env + head + " " + " ".join(shlex.quote(a) for a in s.argv)]
    return "\n".join(lines) + "\n"


def _check(args, steps: list[Step]) -> None:
    """Every input before the first step: roots, counts, MANO files, CLIP folder."""
    from hoflow.config import get_flow_config, get_vae_config
    from hoflow.errors import InputError

    for name in ("vae_pretrain_steps", "vae_finetune_steps", "flow_pretrain_steps",
                 "flow_finetune_steps", "batch_size", "num_samples", "workers"):
        if getattr(args, name) < (0 if name == "workers" else 1):
            raise InputError("--" + name.replace("_", "-"), None, "at least 1 (--workers: 0)",
                             got=getattr(args, name))
    if args.frames is not None and (args.frames < 4 or args.frames % 4):
        raise InputError("--frames", None, "a positive multiple of 4", got=args.frames)
    stop = len(steps) if args.stop is None else args.stop
    if not 1 <= args.start <= stop <= len(steps):
        raise InputError("--from/--to", None, f"steps 1 <= from <= to <= {len(steps)}",
                         got=f"{args.start}/{stop}")
    need = ["graspxl", "grab"] + [b for b in ("oakink", "dexycb") if b in _benchmarks(args)]
    for ds in need:
        root = getattr(args, ds)
        if not root or not Path(root).expanduser().is_dir():
            raise InputError(f"--{ds}", None, f"the {ds} dataset folder", got=root)
    get_vae_config(args.preset)
    flow = get_flow_config(args.preset)
    if args.hand == "mano":
        from hoflow.hands import check_mano_files
        check_mano_files(args.mano_dir, ("right", "left"))
    if flow.text_encoder == "clip" and not (args.clip_dir or os.environ.get("HOFLOW_CLIP_DIR")):
        raise InputError("--clip-dir", None, f"the CLIP ViT-B/32 folder (preset "
                         f"{args.preset!r} encodes text with CLIP)", got="none")


def run_step(step: Step, launcher: str) -> int:
    """Run one step: in this process (the command's own ``configure`` / ``run``), or through
    ``launcher`` as a subprocess for a training step with a launcher other than 'hoflow'."""
    if step.train and launcher != "hoflow":
        env = {**os.environ, **step.env}
        return subprocess.call(shlex.split(launcher) + step.argv, env=env)
    old = {k: os.environ.get(k) for k in step.env}
    os.environ.update(step.env)
    try:
        name = step.argv[0]
        mod = importlib.import_module(f"hoflow.commands.{name.replace('-', '_')}")
        parser = argparse.ArgumentParser(prog=f"hoflow {name}")
        mod.configure(parser)
        args = parser.parse_args(step.argv[1:])
        args.command = name
        return int(mod.run(args) or 0)
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def run(args: argparse.Namespace) -> int:
    from hoflow.commands._recipe_tables import write_tables
    from hoflow.errors import InputError, stage

    if args.table_only:
        print(write_tables(Path(args.work), _benchmarks(args)))
        return 0
    if args.steps is not None:
        for name in ("vae_pretrain_steps", "vae_finetune_steps", "flow_pretrain_steps",
                     "flow_finetune_steps"):
            setattr(args, name, args.steps)
    if args.dry_run:
        for ds in ("graspxl", "grab", "dexycb", "oakink"):   # placeholders are fine here
            setattr(args, ds, getattr(args, ds) or f"${ds.upper()}")
        sys.stdout.write(shell_script(paper_steps(args), args.launcher))
        return 0
    steps = paper_steps(args)
    _check(args, steps)
    for i, s in enumerate(steps, 1):
        if not args.start <= i <= (args.stop or len(steps)):
            continue
        print(f"hoflow recipe: step {i}/{len(steps)}: {s.title}", file=sys.stderr, flush=True)
        t0 = time.perf_counter()
        with stage(f"step {i} ({s.title})"):
            rc = run_step(s, args.launcher)
        if rc:
            raise InputError(f"step {i}", s.title, "exit status 0 (fix it, then rerun with "
                             f"--from {i})", got=rc)
        print(f"hoflow recipe: step {i} done in {time.perf_counter() - t0:.1f} s",
              file=sys.stderr, flush=True)
    return 0
