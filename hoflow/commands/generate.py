"""``hoflow generate``: hand-object motion for your text prompt(s) and object mesh(es).

Everything the user gave is checked before the model loads (option ranges while the command
line is parsed; then the checkpoint path, every mesh, the MANO files for ``--hand mano`` and
the output folder and file names), so a bad input fails in a fraction of a second, not after
the ~7 s model load or a minute of sampling.
"""

from __future__ import annotations

import argparse
import hashlib
import sys
import time
from pathlib import Path

from hoflow.commands._prompts import read_prompt_file, read_prompt_rows
from hoflow.errors import HoflowError, InputError, stage
from hoflow.utils.checks import (MAX_ODE_STEPS, MAX_SAMPLES, MAX_STEPS, SEED_MAX, arg_type,
                                 float_in, frames_value, int_in, seed_value)

EXAMPLES = """examples:
  hoflow generate --text "pour water from the bottle" --object bottle.obj --num-samples 4
  hoflow generate --text "lift the mug" --object mug.ply --scale 0.001 --out out/mug --force
  hoflow generate --prompts requests.csv --num-samples 2 --skip-bad      # rows: text,mesh
  hoflow generate --text "pass the box" --object box.stl --checkpoint runs/flow/last.pt \\
      --steps 18 --cfg 1.5 --solver heun --device cuda

--steps is the number of unmasking iterations (the paper's 18); --ode-steps the flow-head
ODE steps per iteration; both at least 1. Each sample is written as a motion file (.npz, see
README), plus index.html (a self-contained viewer) and metrics.json (contact, penetration,
Phy per sample). --force replaces only files hoflow wrote, never other files in --out.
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
    p.add_argument("--solver", choices=("euler", "midpoint", "heun", "dopri5"), default=None)
    p.add_argument("--frames", type=arg_type(frames_value), default=None,
                   help="frames (multiple of 4; default 160)")
    p.add_argument("--checkpoint", default="small", help="'small' (bundled) or a checkpoint")
    p.add_argument("--hand", choices=("builtin", "mano"), default="builtin",
                   help="hand model for the viewer and metrics")
    p.add_argument("--mano-dir", default=None)
    p.add_argument("--device", default="auto", help="auto | cpu | cuda[:N]")
    p.add_argument("--bf16", action="store_true", help="bfloat16 sampling")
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


def slug(text: str) -> str:
    """File-name stem from a prompt: lower-case ASCII words joined by '_', <= 40 chars."""
    import re
    return re.sub(r"[^a-z0-9]+", "_", text.lower()).strip("_")[:40] or "prompt"


def unique_names(names: list[str], keys: list[str] | None = None) -> list[str]:
    """Make output stems distinct: a stem shared by different requests gets ``_<6 hex>`` of its
    key (prompt + mesh path: stable across runs), and any repeat left a ``_2``, ``_3``..."""
    keys = keys or names
    groups: dict[str, set] = {}
    for n, k in zip(names, keys):
        groups.setdefault(n, set()).add(k)
    out, used = [], set()
    for n, k in zip(names, keys):
        if len(groups[n]) > 1:
            n = f"{n}_{hashlib.sha1(k.encode('utf-8')).hexdigest()[:6]}"
        base, i = n, 2
        while n in used:
            n, i = f"{base}_{i}", i + 1
        used.add(n)
        out.append(n)
    return out


def _key(text: str, mesh, obj) -> str:
    """What tells two requests apart: the prompt and the mesh file (or the mesh itself)."""
    if isinstance(mesh, (str, Path)):
        return f"{text}\0{Path(mesh).resolve()}"
    return f"{text}\0{obj.name}\0" + hashlib.sha1(obj.vertices.tobytes()).hexdigest()


def check_outputs(out: Path, stems: list[str], args) -> list[list[Path]]:
    """Planned motion-file paths per request; refuse, before any work, an --out that is a
    file or not writable, and files that exist without --force or are not hoflow's."""
    from hoflow.utils.io import check_output_dir, check_replaceable

    check_output_dir(out)
    paths = [[out / f"{n}_{k}.npz" for k in range(args.num_samples)] for n in stems]
    extra = ([] if args.no_metrics else [out / "metrics.json"]) + \
        ([] if args.no_view else [out / "index.html"])
    for p in [q for row in paths for q in row] + extra:
        check_replaceable(p, args.force)
    return paths


def check_hand(args) -> None:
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


def _load_hands(pipe, args) -> dict:
    """side -> HandModel for the sides the model generates (before sampling: a bad MANO file
    fails now, not after a minute of sampling); empty if neither metrics nor viewer run."""
    if args.no_metrics and args.no_view:
        return {}
    from hoflow.hands import load_hand
    return {s: load_hand(args.hand, side=s, mano_dir=args.mano_dir) for s in pipe.hands}


def generate_and_write(pipe, requests: list[tuple[str, object]], out: Path, args,
                       names: list[str] | None = None, keys: list[str] | None = None) -> dict:
    """Run batched generation, write motion files, viewer and metrics. Returns the summary.

    ``requests``: (prompt, mesh path | ObjectInfo); ``names``: output stems (default: prompt
    slug + object name), made distinct with :func:`unique_names` (``keys`` tell requests
    apart, default the stems). Nothing is written (and --out not created) unless every
    output can be; a folder this call created is removed again if it fails before writing.
    """
    from tqdm.auto import tqdm

    from hoflow.utils.io import atomic_write_text, nearest_existing, remove_empty_dirs

    with stage("checking inputs"):
        objs = [pipe.prepare_object(m, scale=getattr(args, "scale", None)) for _, m in requests]
        stems = names or [f"{slug(t)}_{o.name}" for (t, _), o in zip(requests, objs)]
        stems = unique_names(stems, keys or [_key(t, m, o) for (t, m), o in zip(requests, objs)])
        paths = check_outputs(out, stems, args)
    with stage("loading the hand model"):
        hands = _load_hands(pipe, args)
    existed = nearest_existing(out)
    try:
        return _generate(pipe, requests, objs, paths, out, args, hands, tqdm, atomic_write_text)
    finally:
        remove_empty_dirs(out, existed)  # only empty folders: undoes a failure before writing


def _generate(pipe, requests, objs, paths, out, args, hands, tqdm, atomic_write_text) -> dict:
    t0 = time.perf_counter()
    bar = tqdm(total=None, desc="generate", unit="it", disable=not sys.stderr.isatty())

    def tick(done, total):
        bar.total = total
        bar.n = done
        bar.refresh()
    with stage("sampling"):
        seqs = pipe.generate_many([(t, o) for (t, _), o in zip(requests, objs)],
                                  num_samples=args.num_samples, seed=args.seed,
                                  iterations=args.steps, cfg=args.cfg, solver=args.solver,
                                  steps=args.ode_steps, frames=args.frames, bf16=args.bf16,
                                  progress=tick)
    bar.close()
    t_gen = time.perf_counter() - t0
    files = []
    with stage("writing motion files"):
        for row, prow in zip(seqs, paths):
            for s, p in zip(row, prow):
                s.save(p, force=args.force)
                files.append(p)
    summary = {"files": [str(f) for f in files], "generation_seconds": t_gen,
               "sequences": len(files), "seconds_per_sequence": t_gen / max(1, len(files))}
    if not args.no_metrics:
        with stage("computing metrics"):
            summary["metrics"] = _metrics(files, args, hands)
        with stage("writing metrics.json"):
            atomic_write_text(out / "metrics.json", _json(summary), force=True)
    if not args.no_view:
        try:
            from hoflow.viz import write_viewer
        except ImportError:
            write_viewer = None
        if write_viewer is not None:
            with stage("writing the viewer page"):
                write_viewer(files, out / "index.html", force=True, hand=args.hand,
                             mano_dir=args.mano_dir)
            summary["viewer"] = str(out / "index.html")
    return summary


def _json(summary: dict) -> str:
    from hoflow.metrics.evaluate import to_json  # strict JSON: NaN (e.g. no moving frame) -> null
    return to_json(summary)


# per-sequence keys of the evaluator's row copied into metrics.json (when it has them)
METRIC_KEYS = ("CR", "ID", "IV", "Phy", "IV_method", "approximate", "mesh_repairs")


def _metrics(files: list[Path], args, hands: dict | None = None) -> list[dict]:
    """Per-file metrics rows; a file whose metrics fail gets an ``error`` entry (and a line
    on stderr) instead of stopping the run after its motion files are written."""
    from hoflow.data.sequence import Sequence
    from hoflow.hands import load_hand
    from hoflow.metrics.evaluate import SequenceEvaluator

    hands = dict(hands or {})
    ev = SequenceEvaluator(lambda side: hands[side] if side in hands else load_hand(
        args.hand, side=side, mano_dir=args.mano_dir))
    rows = []
    for f in files:
        try:
            r, _ = ev.evaluate(Sequence.load(f))
        except Exception as e:  # noqa: BLE001 - reported per file, the others still count
            msg = f"{type(e).__name__}: {e}" if not isinstance(e, HoflowError) else str(e)
            rows.append({"file": f.name, "error": msg})
            print(f"  {f.name}: metrics failed: {msg}", file=sys.stderr)
            continue
        rows.append({"file": f.name, **{k: r.get(k) for k in METRIC_KEYS[:4]},
                     **{k: r[k] for k in METRIC_KEYS[4:] if k in r}})
        note = " (approximate)" if r.get("approximate") else ""
        print(f"  {f.name}: contact {100 * (r.get('CR') or 0):.1f} %  penetration "
              f"{r.get('ID') or 0:.2f} cm  IV {r.get('IV') or 0:.2f} cm^3{note}  "
              f"Phy {100 * (r.get('Phy') or 0):.0f} %")
    return rows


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
    with stage("checking inputs"):  # cheapest first; the meshes last (they take the longest)
        check_checkpoint(args.checkpoint)
        rows = _rows(args)
        # names from every valid row, so a row skipped for its mesh renames no other output
        stems = unique_names([f"{slug(t)}_{Path(m).stem}" for _, t, m in rows],
                             [_key(t, m, None) for _, t, m in rows])
        check_outputs(Path(args.out), stems, args)
        check_hand(args)
        requests, stems = _load_meshes(args, rows, stems)
    with stage("loading the model"):
        from hoflow.pipeline import Pipeline
        pipe = Pipeline.from_pretrained(args.checkpoint, device=args.device,
                                        mano_dir=args.mano_dir)
    summary = generate_and_write(pipe, requests, Path(args.out), args, names=stems)
    n = summary["sequences"]
    print(f"generated {n} sequence(s) in {summary['generation_seconds']:.2f} s "
          f"({summary['seconds_per_sequence']:.2f} s each; {time.perf_counter() - t0:.1f} s "
          f"total) -> {args.out}" + (f"; viewer: {summary['viewer']}" if "viewer" in summary
                                     else ""))
    failed = [r["file"] for r in summary.get("metrics", []) if "error" in r]
    if failed:
        print(f"hoflow generate: metrics failed for {len(failed)} of {n} file(s) (see "
              f"{Path(args.out) / 'metrics.json'}); the motion files are written",
              file=sys.stderr)
        return 1
    return 0


__all__ = ["configure", "run", "generate_and_write", "add_sampling_args", "read_prompt_file",
           "slug", "unique_names", "HoflowError"]
