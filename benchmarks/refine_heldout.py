"""The refinement on held-out raw samples (issue 17): refine existing raw motion files, score
them raw and refined, and time the refinement.

    python -m benchmarks.refine_heldout RAW_DIR [--limit N] [--set KEY=VALUE ...]
                                        [--frames N] [--save DIR] [--batch 1] [--threads 1]
                                        [--no-score] [--save-results [--name NAME]]

Inputs: motion files (.npz) written by ``hoflow sample ... --no-refine`` (e.g. the bundled
model's samples of the synthetic mix store's test split, 2 per pair). The default
:class:`~hoflow.config.RefineConfig` with the ``--set`` overrides refines every file with
:func:`hoflow.refine.refine_sequences`, ``--batch`` sequences per call (the result does not
depend on the batch), lattices built before the clock starts (cached per mesh, as in a run
of ``hoflow sample``); wall and CPU seconds (this process) per sequence, and per 1- and
2-hand sequence with ``--batch 1``.

Scores: :class:`hoflow.metrics.evaluate.SequenceEvaluator` (``--protocol``, default exact),
the dataset means of ``hoflow evaluate`` (IV_r, ID_r, CR_r over sequences with a right
hand, IV_l / ID_l over those with a left one, IV_hh over two-hand ones, Phy over all), and
SD_rms per prompt (the files ``<prompt>_<k>.npz`` of one prompt, frames [::10]) averaged over
prompts. ``s/seq``: refinement wall time per sequence (lattices cached). Action accuracy
needs the text-motion evaluator: ``--save DIR`` writes the refined files for ``hoflow
evaluate DIR --evaluator synthetic --reference STORE``.

Saves ``benchmarks/results/refine_heldout[_NAME].md``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import re
import sys
import time
from pathlib import Path

import numpy as np
import torch

from benchmarks.common import (Table, busy_warning, command_line, machine_info, render_report,
                               save_report)

KEYS = ("IV_r", "ID_r", "CR_r", "IV_l", "ID_l", "CR_l", "IV_hh", "ID_hh", "Phy")


def parse_sets(items: list[str]) -> dict:
    """['iterations=40', 'optimizer=adam'] -> RefineConfig overrides (JSON values, else str)."""
    out = {}
    for it in items:
        if "=" not in it:
            raise SystemExit(f"--set wants KEY=VALUE, got {it!r}")
        k, v = it.split("=", 1)
        try:
            out[k] = json.loads(v)
        except json.JSONDecodeError:
            out[k] = v
    return out


def score(seqs, names, evaluator) -> dict:
    """Dataset means (as ``hoflow evaluate``) and SD_rms of ``seqs`` named ``names``."""
    from hoflow.metrics.diversity import reference_frames, sd_rms

    rows, verts = [], []
    for s in seqs:
        row, v = evaluator.evaluate(s)
        rows.append(row)
        verts.append(v)
    out = {}
    for k in KEYS:
        vals = np.array([r.get(k) for r in rows if r.get(k) is not None], float)
        vals = vals[~np.isnan(vals)]
        out[k] = float(vals.mean()) if len(vals) else float("nan")
    groups: dict[str, list] = {}
    for n, v in zip(names, verts):
        groups.setdefault(re.sub(r"_\d+$", "", Path(n).stem), []).append(v)
    sd = [sd_rms(reference_frames(g, 10)) for g in groups.values() if len(g) > 1]
    out["SD_rms"] = float(np.mean(sd)) if sd else float("nan")
    out["rows"] = rows
    return out


def refine_all(seqs, hands, cfg, batch: int):
    """Refined sequences, the refinement's wall and CPU seconds (lattices built beforehand;
    CPU time: this process's, steadier than wall time on a shared machine)."""
    from hoflow.refine import refine_sequences
    from hoflow.refine.core import object_lattice

    for s in seqs:
        object_lattice(s.object, cfg)
    t0, c0 = time.perf_counter(), time.process_time()
    out, per = [], []
    for i in range(0, len(seqs), batch):
        c1 = time.process_time()
        out += refine_sequences(seqs[i:i + batch], hands, cfg)
        per.append((len(seqs[i].hands), time.process_time() - c1))
    if batch == 1:
        for k in (1, 2):
            ts = [t for n, t in per if n == k]
            if ts:
                print(f"  {k} hand(s): {len(ts)} sequences, CPU s/seq mean {np.mean(ts):.3f}, "
                      f"median {np.median(ts):.3f}")
    return out, time.perf_counter() - t0, time.process_time() - c0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog="example: python -m benchmarks.refine_heldout "
                                       "/work/runs/final/raw --limit 32 --set iterations=40")
    p.add_argument("raw", help="folder of raw motion files")
    p.add_argument("--limit", type=int, default=None, help="the first N files (sorted)")
    p.add_argument("--set", nargs="+", action="extend", default=[], metavar="KEY=VALUE",
                   help="RefineConfig overrides of the measured setting (repeatable: "
                        "--set a=1 b=2 or --set a=1 --set b=2)")
    p.add_argument("--save", default=None, help="write the refined motion files here")
    p.add_argument("--batch", type=int, default=1, help="sequences per refine call")
    p.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    p.add_argument("--protocol", default="exact", choices=("exact", "latenthoi"))
    p.add_argument("--frames", type=int, default=None,
                   help="score only N evenly spaced frames per sequence (faster tuning runs; "
                        "default: the protocol's)")
    p.add_argument("--no-raw", action="store_true", help="skip the raw row")
    p.add_argument("--no-score", action="store_true",
                   help="only refine, time and --save (score with hoflow evaluate)")
    p.add_argument("--name", default=None, help="results file suffix")
    p.add_argument("--save-results", action="store_true",
                   help="save benchmarks/results/refine_heldout[_NAME].md")
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    from hoflow.config import RefineConfig
    from hoflow.data.sequence import Sequence
    from hoflow.hands import load_hand
    from hoflow.metrics.evaluate import SequenceEvaluator
    from hoflow.metrics.protocols import get_protocol

    files = sorted(Path(args.raw).glob("*.npz"))[:args.limit]
    seqs = [Sequence.load(f) for f in files]
    hands = {"right": load_hand("builtin", "right"), "left": load_hand("builtin", "left")}
    protocol = get_protocol(args.protocol)
    if args.frames:
        protocol = dataclasses.replace(protocol, num_frames=args.frames)
    ev = SequenceEvaluator(hands, protocol)
    over = parse_sets(args.set)
    cfg = RefineConfig(**over).validate("--set")
    table = Table(["motion", "n", "IV_r cm3", "ID_r cm", "CR_r", "IV_l cm3", "ID_l cm",
                   "IV_hh cm3", "Phy", "SD_rms m", "refine s/seq (wall)",
                   "refine CPU s/seq"])
    runs = [] if args.no_raw else [("raw", seqs, None, None)]
    res, sec, cpu = refine_all(seqs, hands, cfg, args.batch)
    label = "refined (" + (", ".join(f"{k}={v}" for k, v in over.items()) or "default") + ")"
    runs.append((label, [r.sequence for r in res], sec / len(seqs), cpu / len(seqs)))
    print(f"refined {len(seqs)} files in {sec:.1f} s wall ({sec / len(seqs):.3f} s/seq), "
          f"{cpu:.1f} s CPU ({cpu / len(seqs):.3f} s/seq)", flush=True)
    if args.save:
        out = Path(args.save)
        out.mkdir(parents=True, exist_ok=True)
        for f, r in zip(files, res):
            r.sequence.save(out / f.name, force=True)
    if args.no_score:
        return 0
    worst = None
    for name, ss, s_seq, c_seq in runs:
        m = score(ss, [f.name for f in files], ev)
        n = sum(1 for r in m["rows"] if r.get("IV_r") is not None)
        table.add([name, n, m["IV_r"], m["ID_r"], m["CR_r"], m["IV_l"], m["ID_l"], m["IV_hh"],
                   m["Phy"], m["SD_rms"], "-" if s_seq is None else s_seq,
                   "-" if c_seq is None else c_seq])
        worst = sorted(((r.get("IV_r") or 0.0) + (r.get("IV_l") or 0.0), f.name)
                       for r, f in zip(m["rows"], files))[-5:]
    print(table, flush=True)
    print("largest IV_r + IV_l (refined):", "; ".join(f"{n} {v:.2f}" for v, n in worst))
    if args.save_results:
        notes = [f"{len(files)} files of {args.raw}; protocol {args.protocol}"
                 + (f" on {args.frames} evenly spaced frames" if args.frames else "")
                 + f"; torch threads "
                 f"{args.threads}; {args.batch} sequence(s) per refine call",
                 "IV_r / ID_r / CR_r: means over sequences with a right hand, IV_l / ID_l over "
                 "those with a left hand, IV_hh over two-hand ones (as hoflow evaluate)"]
        warn = busy_warning()
        if warn:
            notes.append(warn)
        text = render_report("Refinement on held-out raw samples (issue 17)", [("Rows", table)],
                             command=command_line(argv if argv is not None else sys.argv),
                             machine=machine_info("cpu"), notes=notes)
        print("saved", save_report("refine_heldout" + (f"_{args.name}" if args.name else ""),
                                   text))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
