"""``hoflow generate``: hand-object motion for your text prompt(s) and object mesh(es).

Everything the user gave is checked before the model loads (option ranges while the command
line is parsed; then the checkpoint path, every mesh, the MANO files for ``--hand mano`` and
the output folder and file names), so a bad input fails in a fraction of a second, not after
the ~7 s model load or a minute of sampling. The run itself (sampling, refinement, motion
files, metrics.json, viewer page) is :func:`hoflow.pipeline.outputs.write_outputs`.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from hoflow.commands._prompts import read_prompt_rows
from hoflow.config.refine import RefineConfig   # torch-free
from hoflow.errors import HoflowError, InputError, stage
from hoflow.utils.checks import (MAX_ODE_STEPS, MAX_SAMPLES, MAX_STEPS, SEED_MAX, arg_type,
                                 float_in, frames_value, int_in, seed_value)

MAX_REFINE_STEPS = 10_000   # refinement optimiser steps
REFINE_STEPS = RefineConfig().iterations   # the default

EXAMPLES = f"""examples:
  hoflow generate --text "pour water from the bottle" --object bottle.obj --num-samples 4
  hoflow generate --text "lift the mug" --object mug.ply --scale 0.001 --out out/mug --force
  hoflow generate --prompts requests.csv --num-samples 2 --skip-bad      # rows: text,mesh
  hoflow generate --text "pass the box" --object box.stl --checkpoint runs/flow/last.pt \\
      --steps 18 --cfg 1.5 --solver heun --device cuda
  hoflow generate --text "lift the mug" --object mug.obj --no-refine     # raw model output
  hoflow generate --text "lift the mug" --object mug.obj --refine-steps 100
  hoflow generate --text "lift the mug" --object mug.obj --refine-set w_contact_shallow=30
  hoflow generate --text "lift the box with both hands" --object box.obj --hands both

--steps is the number of unmasking iterations (the paper's 18); --ode-steps the flow-head
ODE steps per iteration (with --solver distilled: the few-step head's steps, 1 / 2 / 4); both
at least 1. A checkpoint with a distilled few-step head (the bundled one) uses it unless
--solver, --ode-steps or another --cfg asks for the multi-step ODE head. Every sample is then refined (on by default): its
hand poses are optimised against penetrating the object, missing contact while the object
moves, hand-hand penetration and jitter, staying close to what the model generated
(--refine-steps optimiser steps, default {REFINE_STEPS}; --refine-set KEY=VALUE any RefineConfig
setting, e.g. w_contact_shallow=30 for a firmer grip; --no-refine: the raw model output). Each
sample is written as a motion file (.npz, see README; its metadata records the refinement
settings), plus index.html (a self-contained viewer) and metrics.json (contact, penetration,
Phy per sample, refined and raw side by side). --force replaces only files hoflow wrote,
never other files in --out.
"""

# = hoflow.pipeline.BUNDLED's names (not imported: hoflow.pipeline pulls in torch)
BUNDLED_NAMES = ("small",)


def add_sampling_args(p: argparse.ArgumentParser) -> None:
    """The sampling options of generate / demo / sample, each range-checked while parsing."""
    p.add_argument("--num-samples", type=arg_type(
        int_in, "--num-samples", 1, MAX_SAMPLES, " (more: several runs with other --seed)"),
        default=1, help=f"samples per prompt, 1..{MAX_SAMPLES} (batched internally)")
    p.add_argument("--seed", type=arg_type(seed_value), default=0, help=f"0..{SEED_MAX}")
    p.add_argument("--steps", type=arg_type(int_in, "--steps", 1, MAX_STEPS), default=None,
                   help="unmasking iterations, >= 1 (default 18; capped at the token count)")
    p.add_argument("--ode-steps", type=arg_type(int_in, "--ode-steps", 1, MAX_ODE_STEPS),
                   default=None, help="flow ODE steps per iteration, >= 1")
    p.add_argument("--cfg", type=arg_type(float_in, "--cfg", 0.0), default=None,
                   help="guidance weight >= 0 (default 1.5; 1 = no guidance)")
    p.add_argument("--solver", choices=("distilled", "euler", "midpoint", "heun", "dopri5"),
                   default=None, help="the flow head's sampler: distilled (the few-step head, "
                   "default when the checkpoint has one and --cfg is its distilled weight) or "
                   "an ODE solver of the multi-step head (the checkpoint's, default heun)")
    p.add_argument("--frames", type=arg_type(frames_value), default=None,
                   help="frames (multiple of 4; default 160)")
    p.add_argument("--checkpoint", default="small", help="'small' (bundled) or a checkpoint")
    p.add_argument("--hands", choices=("auto", "right", "left", "both"), default="auto",
                   help="hands in each sample: auto (default: the model decides, from the "
                        "prompt for a model trained on mixed hand sets), right, left, both")
    p.add_argument("--hand", choices=("builtin", "mano"), default="builtin",
                   help="hand model for the viewer and metrics")
    p.add_argument("--mano-dir", default=None)
    p.add_argument("--device", default="auto", help="auto | cpu | cuda[:N]")
    p.add_argument("--precision", choices=("auto", "fp32", "bf16", "fp16"), default="auto",
                   help="sampling precision: auto (default: bf16 only where it measures faster "
                        "- CUDA, AMX / AVX512-BF16 CPUs, a cached probe elsewhere), fp32, "
                        "bf16, fp16")
    p.add_argument("--bf16", action="store_true", help="the same as --precision bf16")
    ref = p.add_mutually_exclusive_group()
    ref.add_argument("--no-refine", action="store_true",
                     help="write the raw model output (default: refine each sample against "
                          "penetration, missing contact and jitter)")
    ref.add_argument("--refine-steps", type=arg_type(int_in, "--refine-steps", 1,
                                                     MAX_REFINE_STEPS),
                     default=None, metavar="N",
                     help=f"refinement optimiser steps, 1..{MAX_REFINE_STEPS} (default "
                          f"{REFINE_STEPS}; a sample still deep inside the object after them "
                          f"gets {RefineConfig().extra_iterations} more)")
    ref.add_argument("--refine-set", nargs="+", action="extend", default=None,
                     metavar="KEY=VALUE",
                     help="refinement settings (hoflow.config.RefineConfig fields, JSON values), "
                          "e.g. --refine-set iterations=50 w_contact_shallow=30")
    p.add_argument("--no-view", action="store_true", help="skip the viewer page")
    p.add_argument("--no-metrics", action="store_true", help="skip the metrics summary")
    p.add_argument("--force", action="store_true",
                   help="replace outputs hoflow wrote before (never other files)")


def configure(p: argparse.ArgumentParser) -> None:
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--text", help="the task prompt")
    src.add_argument("--prompts", help="a CSV (text,mesh) or JSONL ({text, mesh}) file")
    p.add_argument("--object", help="object mesh (.obj/.ply/.stl/.off/.glb), metres")
    p.add_argument("--scale", type=arg_type(float_in, "--scale", 0.0, lo_open=True),
                   default=None, help="multiply mesh vertices by this")
    p.add_argument("--skip-bad", action="store_true",
                   help="report bad prompt rows (text, mesh or its size), go on")
    p.add_argument("--out", default="hoflow_out", help="output folder (default hoflow_out)")
    add_sampling_args(p)


def output_options(args: argparse.Namespace) -> dict:
    """The keyword options of :func:`hoflow.pipeline.outputs.write_outputs` taken from the
    options :func:`add_sampling_args` added (generate, demo and sample share them)."""
    return {"num_samples": args.num_samples, "seed": args.seed, "steps": args.steps,
            "ode_steps": args.ode_steps, "cfg": args.cfg, "solver": args.solver,
            "frames": args.frames, "bf16": args.bf16, "precision": args.precision,
            "force": args.force,
            "metrics": not args.no_metrics, "view": not args.no_view, "hand": args.hand,
            "mano_dir": args.mano_dir, "refine": refine_option(args), "hands": args.hands}


def refine_option(args: argparse.Namespace):
    """``write_outputs``' ``refine`` from --no-refine / --refine-steps / --refine-set: False
    (raw), True (the defaults), the settings dict (``RefineConfig.from_dict``) or the
    RefineConfig --refine-set describes (validated here, not parsed again later)."""
    if args.no_refine:
        return False
    if args.refine_set:     # checked here, before the model loads: one line naming the key
        from hoflow.utils.options import parse_key_values

        return RefineConfig.from_dict(parse_key_values(args.refine_set, "--refine-set"),
                                      source="--refine-set")
    return True if args.refine_steps is None else {"iterations": args.refine_steps}


def check_outputs(out: Path, stems: list[str], args: argparse.Namespace) -> None:
    """Refuse, before the model loads, an --out that is a file or not writable, and outputs
    that exist without --force or are not hoflow's (see
    :func:`~hoflow.pipeline.outputs.output_paths`)."""
    from hoflow.pipeline.outputs import output_paths

    output_paths(out, stems, args.num_samples, metrics=not args.no_metrics,
                 view=not args.no_view, force=args.force)


def check_hand(args: argparse.Namespace) -> None:
    """``--hand mano`` needs its files when metrics or the viewer are on: check up front."""
    if args.hand == "mano" and not (args.no_view and args.no_metrics):
        from hoflow.hands import check_mano_files
        check_mano_files(args.mano_dir)


def check_checkpoint(name: str) -> None:
    """A checkpoint path must exist (the bundled name is checked when it loads)."""
    if str(name) in BUNDLED_NAMES:
        return
    p = Path(name).expanduser()
    if not p.is_file():
        raise InputError("--checkpoint", None, "'small' (the bundled model) or an existing "
                         "checkpoint file", got=f"{p}: " + ("a directory" if p.is_dir()
                                                              else "no such file"))


def _rows(args) -> list[tuple[str, str, str]]:
    """(label, prompt, mesh path) per request (label: the row for error messages), with no
    mesh loaded yet."""
    if args.text is not None:
        if not args.text.strip():
            raise InputError("--text", None, "a non-empty prompt")
        if not args.object:
            raise InputError("--object", None, "a mesh file to go with --text")
        return [("--object", args.text.strip(), args.object)]
    field = "line" if Path(args.prompts).suffix.lower() in (".jsonl", ".json") else "row"
    return [(f"{args.prompts}: {field} {i}", t, m)
            for i, t, m in read_prompt_rows(args.prompts, args.skip_bad)]


def _load_meshes(args, rows, stems) -> tuple[list[tuple[str, object]], list[str]]:
    """(prompt, ObjectInfo) per request and its output stem; a bad mesh (unreadable, wrong
    size or units) raises, or with --skip-bad in a prompt file skips its row."""
    from hoflow.data.user_mesh import prepare_object

    reqs, kept, cache = [], [], {}
    for (label, text, mesh), stem in zip(rows, stems):
        try:
            if mesh not in cache:
                cache[mesh] = prepare_object(mesh, scale=args.scale)
        except HoflowError as e:
            if args.text is not None:
                raise
            err = HoflowError(f"{label}: {e}")
            if not args.skip_bad:
                raise err from None
            print(f"skipped: {err}", file=sys.stderr)
            continue
        reqs.append((text, cache[mesh]))
        kept.append(stem)
    if not reqs:
        raise InputError(args.prompts, None, "at least one row with a usable mesh", got="none")
    return reqs, kept


def run(args: argparse.Namespace) -> int:
    t0 = time.perf_counter()
    from hoflow.pipeline.outputs import request_key, slug, unique_names, write_outputs

    with stage("checking inputs"):  # cheapest first; the meshes last (they take the longest)
        check_checkpoint(args.checkpoint)
        options = output_options(args)     # (--refine-set is checked here)
        rows = _rows(args)
        # names from every valid row, so a row skipped for its mesh renames no other output
        stems = unique_names([f"{slug(t)}_{Path(m).stem}" for _, t, m in rows],
                             [request_key(t, m) for _, t, m in rows])
        check_outputs(Path(args.out), stems, args)
        check_hand(args)
        requests, stems = _load_meshes(args, rows, stems)
    with stage("loading the model"):
        from hoflow.pipeline import Pipeline
        pipe = Pipeline.from_pretrained(args.checkpoint, device=args.device,
                                        mano_dir=args.mano_dir)
    done = write_outputs(pipe, requests, args.out, names=stems, **options)
    n = done.sequences
    refined = (f", refined in {done.refine_wall_seconds:.2f} s" if done.refined
               else " (raw, not refined)")
    print(f"generated {n} sequence(s) in {done.generation_seconds:.2f} s "
          f"({done.seconds_per_sequence:.2f} s each){refined}; "
          f"{time.perf_counter() - t0:.1f} s total -> {args.out}"
          + (f"; viewer: {done.viewer}" if done.viewer else ""))
    if done.failed:
        print(f"hoflow generate: metrics failed for {len(done.failed)} of {n} file(s) (see "
              f"{Path(args.out) / 'metrics.json'}); the motion files are written",
              file=sys.stderr)
        return 1
    return 0
