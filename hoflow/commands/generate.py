"""``hoflow generate``: hand-object motion for your text prompt(s) and object mesh(es)."""

from __future__ import annotations

import argparse
import csv
import json
import re
import sys
import time
from pathlib import Path

from hoflow.errors import HoflowError, InputError

EXAMPLES = """examples:
  hoflow generate --text "pour water from the bottle" --object bottle.obj --num-samples 4
  hoflow generate --text "lift the mug" --object mug.ply --scale 0.001 --out out/mug --force
  hoflow generate --prompts requests.csv --num-samples 2 --skip-bad      # rows: text,mesh
  hoflow generate --text "pass the box" --object box.stl --checkpoint runs/flow/last.pt \\
      --steps 18 --cfg 1.5 --solver heun --device cuda

--steps is the number of unmasking iterations (the paper's 18); --ode-steps the flow-head
ODE steps per iteration. Each sample is written as a motion file (.npz, see README), plus
index.html (a self-contained viewer) and metrics.json (contact, penetration, Phy per sample).
"""


def add_sampling_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--num-samples", type=int, default=1, help="samples per prompt (one batch)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--steps", type=int, default=None, help="unmasking iterations (default 18)")
    p.add_argument("--ode-steps", type=int, default=None, help="flow ODE steps per iteration")
    p.add_argument("--cfg", type=float, default=None, help="guidance weight (default 1.5)")
    p.add_argument("--solver", choices=("euler", "midpoint", "heun", "dopri5"), default=None)
    p.add_argument("--frames", type=int, default=None, help="frames (multiple of 4; default 160)")
    p.add_argument("--checkpoint", default="small", help="'small' (bundled) or a checkpoint")
    p.add_argument("--hand", choices=("builtin", "mano"), default="builtin",
                   help="hand model for the viewer and metrics")
    p.add_argument("--mano-dir", default=None)
    p.add_argument("--device", default="auto", help="auto | cpu | cuda[:N]")
    p.add_argument("--bf16", action="store_true", help="bfloat16 sampling")
    p.add_argument("--no-view", action="store_true", help="skip the viewer page")
    p.add_argument("--no-metrics", action="store_true", help="skip the metrics summary")
    p.add_argument("--force", action="store_true", help="overwrite existing outputs")


def configure(p: argparse.ArgumentParser) -> None:
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--text", help="the task prompt")
    src.add_argument("--prompts", help="a CSV (text,mesh) or JSONL ({text, mesh}) file")
    p.add_argument("--object", help="object mesh (.obj/.ply/.stl/.off/.glb), metres")
    p.add_argument("--scale", type=float, default=None, help="multiply mesh vertices by this")
    p.add_argument("--skip-bad", action="store_true", help="report bad prompt rows, go on")
    p.add_argument("--out", default="hoflow_out", help="output folder (default hoflow_out)")
    add_sampling_args(p)


def read_prompt_file(path: str, skip_bad: bool) -> list[tuple[str, str]]:
    """Rows of (text, mesh); bad rows raise (or are reported and skipped with skip_bad)."""
    p = Path(path)
    if not p.is_file():
        raise InputError(p, None, "an existing CSV or JSONL prompt file", got="no such file")
    rows, bad = [], []
    lines = p.read_text(encoding="utf-8").splitlines()
    if p.suffix.lower() in (".jsonl", ".json"):
        items = []
        for i, line in enumerate(lines, 1):
            if not line.strip():
                continue
            try:
                d = json.loads(line)
                items.append((i, d.get("text"), d.get("mesh") or d.get("object")))
            except (json.JSONDecodeError, AttributeError):
                items.append((i, None, None))
    else:
        items = [(i, *(r + [None, None])[:2]) for i, r in enumerate(csv.reader(lines), 1)
                 if r and not (i == 1 and [c.strip().lower() for c in r[:2]] == ["text", "mesh"])]
    for i, text, mesh in items:
        if not (isinstance(text, str) and text.strip()):
            why = "a non-empty text"
        elif not (isinstance(mesh, str) and mesh.strip()):
            why = "a mesh path"
        else:
            m = Path(mesh.strip()).expanduser()
            m = m if m.is_absolute() else p.parent / m
            if m.is_file():
                rows.append((text.strip(), str(m)))
                continue
            why = f"an existing mesh file ({m} not found)"
        err = InputError(p, f"row {i}", why)
        if not skip_bad:
            raise err
        bad.append(str(err))
    for b in bad:
        print(f"skipped: {b}", file=sys.stderr)
    if not rows:
        raise InputError(p, None, "at least one valid row", got="none")
    return rows


def slug(text: str) -> str:
    return re.sub(r"[^a-z0-9]+", "_", text.lower()).strip("_")[:40] or "prompt"


def generate_and_write(pipe, requests: list[tuple[str, object]], out: Path, args,
                       names: list[str] | None = None) -> dict:
    """Run one batched generation, write motion files, viewer and metrics. Returns summary."""
    from tqdm.auto import tqdm

    from hoflow.utils.io import atomic_write_text, check_writable

    out.mkdir(parents=True, exist_ok=True)
    objs = [pipe.prepare_object(m, scale=getattr(args, "scale", None)) for _, m in requests]
    names = names or [f"{slug(t)}_{o.name}" for (t, _), o in zip(requests, objs)]
    paths = [[out / f"{n}_{k}.npz" for k in range(args.num_samples)] for n in names]
    for p in [q for row in paths for q in row] + [out / "index.html", out / "metrics.json"]:
        check_writable(p, args.force)
    t0 = time.perf_counter()
    bar = tqdm(total=None, desc="generate", unit="it", disable=not sys.stderr.isatty())

    def tick(done, total):
        bar.total = total
        bar.n = done
        bar.refresh()
    seqs = pipe.generate_many([(t, o) for (t, _), o in zip(requests, objs)],
                              num_samples=args.num_samples, seed=args.seed,
                              iterations=args.steps, cfg=args.cfg, solver=args.solver,
                              steps=args.ode_steps, frames=args.frames, bf16=args.bf16,
                              progress=tick)
    bar.close()
    t_gen = time.perf_counter() - t0
    files = []
    for row, prow in zip(seqs, paths):
        for s, p in zip(row, prow):
            s.save(p, force=args.force)
            files.append(p)
    summary = {"files": [str(f) for f in files], "generation_seconds": t_gen,
               "sequences": len(files), "seconds_per_sequence": t_gen / max(1, len(files))}
    if not args.no_metrics:
        summary["metrics"] = _metrics(files, args)
        atomic_write_text(out / "metrics.json", json.dumps(summary, indent=2), force=True)
    if not args.no_view:
        try:
            from hoflow.viz import write_viewer
        except ImportError:
            write_viewer = None
        if write_viewer is not None:
            write_viewer(files, out / "index.html", force=True, hand=args.hand)
            summary["viewer"] = str(out / "index.html")
    return summary


def _metrics(files: list[Path], args) -> list[dict]:
    from hoflow.data.sequence import Sequence
    from hoflow.hands import load_hand
    from hoflow.metrics.evaluate import SequenceEvaluator

    ev = SequenceEvaluator(lambda side: load_hand(args.hand, side=side, mano_dir=args.mano_dir))
    rows = []
    for f in files:
        r, _ = ev.evaluate(Sequence.load(f))
        rows.append({"file": f.name, **{k: r.get(k) for k in ("CR", "ID", "IV", "Phy")}})
        print(f"  {f.name}: contact {100 * (r.get('CR') or 0):.1f} %  penetration "
              f"{r.get('ID') or 0:.2f} cm  IV {r.get('IV') or 0:.2f} cm^3  "
              f"Phy {100 * (r.get('Phy') or 0):.0f} %")
    return rows


def run(args: argparse.Namespace) -> int:
    from hoflow.pipeline import Pipeline

    if args.num_samples < 1:
        raise InputError("--num-samples", None, "at least 1", got=args.num_samples)
    if args.text is not None:
        if not args.text.strip():
            raise InputError("--text", None, "a non-empty prompt")
        if not args.object:
            raise InputError("--object", None, "a mesh file to go with --text")
        requests = [(args.text.strip(), args.object)]
    else:
        requests = read_prompt_file(args.prompts, args.skip_bad)
    t0 = time.perf_counter()
    pipe = Pipeline.from_pretrained(args.checkpoint, device=args.device, mano_dir=args.mano_dir)
    summary = generate_and_write(pipe, requests, Path(args.out), args)
    n = summary["sequences"]
    print(f"generated {n} sequence(s) in {summary['generation_seconds']:.2f} s "
          f"({summary['seconds_per_sequence']:.2f} s each; {time.perf_counter() - t0:.1f} s "
          f"total) -> {args.out}" + (f"; viewer: {summary['viewer']}" if "viewer" in summary
                                     else ""))
    return 0


__all__ = ["configure", "run", "generate_and_write", "add_sampling_args", "HoflowError"]
