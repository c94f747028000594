"""The refinement's building blocks on a fixed workload (issue 17): what one step costs,
independent of where the optimisation goes.

    python -m benchmarks.refine_ops [MOTION_FILES_OR_DIRS ...] [--limit 12] [--repeats 3]
                                    [--save-results [--name NAME]]

Why a fixed workload: a whole refinement's trajectory is chaotic at the level of float
rounding (a change that only reorders a sum ends some held-out sequences with a 20 %
different energy, some with a second round more or less), so comparing the end-to-end time
of two code versions mixes their speed with the work their trajectories happened to need.
Here every op runs at each sequence's generated pose (zero correction), the same work for any
version that selects the same vertices:

* ``batch set-up``: :class:`hoflow.refine.batch.Batch` (held frames, rigs, the first selection
  of watched vertices, hand-hand pairs);
* ``evaluate+backward (all frames)`` / ``(one parity)``: the energy and its gradient, every
  frame / the penetration term on odd frames only (what most Adam steps do);
* ``re-selection``: :func:`hoflow.refine.energy.reselect` (skinning, lattice lookups, slots).

CPU seconds of this process (torch threads 1), the best of ``--repeats`` per file, summed
over the files; lattices are built before the clock starts. Inputs: motion files (e.g. raw
held-out samples written by ``hoflow sample --no-refine``); none given: the bundled model's
samples of 'pick up the mug' / 'pick up the bottle' (2 each, seed 0), as ``benchmarks.refine
--quick``.

Prints the table; ``--save-results`` writes ``benchmarks/results/refine_ops[_NAME].md``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import torch

from benchmarks.common import (Table, busy_warning, command_line, machine_info, render_report,
                               save_report)

OPS = ("batch set-up", "evaluate+backward (all frames)", "evaluate+backward (one parity)",
       "re-selection")
CALLS = {"batch set-up": 1, "evaluate+backward (all frames)": 5,
         "evaluate+backward (one parity)": 5, "re-selection": 3}


def _files(paths: list[str], limit: int) -> list[Path]:
    out: list[Path] = []
    for p in map(Path, paths):
        out += sorted(p.glob("*.npz")) if p.is_dir() else [p]
    return out[:limit] if limit else out


def _best(fn, repeats: int) -> float:
    best = float("inf")
    for _ in range(repeats):
        c = time.process_time()
        fn()
        best = min(best, time.process_time() - c)
    return best


def op_seconds(seqs, repeats: int = 3) -> dict[str, float]:
    """CPU seconds per op (:data:`OPS`, :data:`CALLS` calls each) summed over ``seqs``."""
    from hoflow.config import RefineConfig
    from hoflow.hands import load_hand
    from hoflow.refine.batch import Batch
    from hoflow.refine.core import _rig, object_lattice
    from hoflow.refine.energy import Variables, evaluate, reselect
    from hoflow.refine.sdf import SDFBank

    cfg, dev = RefineConfig(), torch.device("cpu")
    hands = {s: load_hand("builtin", s) for s in ("right", "left")}
    rigs = {s: _rig(h, cfg, dev) for s, h in hands.items()}
    banks = [SDFBank([object_lattice(s.object, cfg)]) for s in seqs]
    tot = dict.fromkeys(OPS, 0.0)
    for s, bank in zip(seqs, banks):
        r = {k: rigs[k] for k in s.hands}
        make = lambda: Batch([s], r, hands, bank, [0], cfg, dev)          # noqa: E731
        tot["batch set-up"] += _best(make, repeats)
        b = make()
        x = Variables(b, False)

        def step(parity):
            for _ in range(CALLS["evaluate+backward (all frames)"]):
                for p in x.tensors():
                    p.grad = None
                evaluate(b, x, cfg, parity=parity, need=True)["objective"].sum().backward()
        tot["evaluate+backward (all frames)"] += _best(lambda: step(None), repeats)
        tot["evaluate+backward (one parity)"] += _best(lambda: step(1), repeats)
        tot["re-selection"] += _best(lambda: [reselect(b, x) for _ in range(CALLS[
            "re-selection"])], repeats)
    return tot


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog="examples:\n  python -m benchmarks.refine_ops\n"
                                       "  python -m benchmarks.refine_ops runs/raw --limit 12 "
                                       "--save-results")
    p.add_argument("inputs", nargs="*", help="motion files or folders of them")
    p.add_argument("--limit", type=int, default=12, help="files at most (0: all; default 12)")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--save-results", action="store_true")
    p.add_argument("--name", default="")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    from hoflow.data.sequence import Sequence
    from hoflow.errors import InputError

    if args.inputs:
        files = _files(args.inputs, args.limit)
        if not files:
            print(f"error: no motion files (.npz) in {' '.join(args.inputs)}", file=sys.stderr)
            return 2
        try:
            seqs = [Sequence.load(f) for f in files]
        except InputError as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
        what = f"{len(seqs)} motion files ({', '.join(args.inputs)})"
    else:
        from benchmarks.refine import _generate
        from hoflow.pipeline import Pipeline

        pipe = Pipeline.from_pretrained("small", device="cpu")
        seqs = [s for g in _generate(pipe, ["mug", "bottle"], 2, 0) for s in g]
        what = "the bundled model's 4 samples ('pick up the mug' / 'the bottle', seed 0)"
    tot = op_seconds(seqs, args.repeats)
    n = len(seqs)
    t = Table(["op", "calls per file", "CPU s (all files)", "ms per call"])
    for op in OPS:
        t.add([op, CALLS[op], tot[op], 1e3 * tot[op] / (CALLS[op] * n)])
    t.add(["sum", "", sum(tot.values()), ""])
    print(f"inputs: {what}\n{t}")
    if args.save_results:
        notes = [f"inputs: {what}; each sequence at its generated pose (zero correction)",
                 f"CPU seconds (torch threads 1), best of {args.repeats} per file"]
        warn = busy_warning()
        if warn:
            notes.append(warn)
        text = render_report("Refinement ops on a fixed workload (issue 17)", [("Ops", t)],
                             command=command_line(argv if argv is not None else sys.argv),
                             machine=machine_info("cpu"), notes=notes)
        print("saved", save_report("refine_ops" + (f"_{args.name}" if args.name else ""),
                                   text))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
