"""``hoflow demo`` as a new user runs it, refined (the default) and with ``--no-refine``: wall
time of the whole command, sampling and refinement per sequence, and each sample's metrics raw
-> refined (from the refined run's metrics.json, which holds both).

    python -m benchmarks.demo_refine [--seeds 0 7] [--threads N] [--repeats R] [--work DIR]

Each run is a fresh ``hoflow demo --out DIR --seed S`` process (model load, text encoder, SDF
lattice, metrics and viewer page included: what ``make demo`` costs), timed from outside; the
least wall time of ``--repeats`` runs is kept (the machine may be shared), the two variants
alternating so that load affects both alike. The
issue-17 target for the demo: both samples below 1 cm^3 IV after refinement. Saves
``benchmarks/results/demo_refine.md``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from benchmarks.common import Table, machine_info, render_report, save_report


def _run(out: Path, seed: int, extra: list[str], threads: int | None) -> tuple[float, dict]:
    env = dict(os.environ)
    if threads:
        env["OMP_NUM_THREADS"] = str(threads)
    cmd = [sys.executable, "-m", "hoflow", "demo", "--out", str(out), "--seed", str(seed),
           "--force", *extra]
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, env=env, stdout=subprocess.DEVNULL,
                   stderr=subprocess.DEVNULL)
    return time.perf_counter() - t0, json.loads((out / "metrics.json").read_text())


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 7])
    ap.add_argument("--threads", type=int, default=None, help="OMP_NUM_THREADS of the runs")
    ap.add_argument("--repeats", type=int, default=1, help="runs per variant (least kept)")
    ap.add_argument("--work", default=None, help="scratch folder (default: a temporary one)")
    args = ap.parse_args(argv)
    work = Path(args.work or tempfile.mkdtemp(prefix="hoflow-demo-bench-"))
    runs = Table(["seed", "run", "wall s", "sampling s/seq", "refine s/seq"])
    samples = Table(["seed", "file", "IV raw -> refined (cm^3)", "ID raw -> refined (cm)",
                     "CR raw -> refined (%)", "Phy raw -> refined (%)", "refine s"])
    settings = None
    for seed in args.seeds:
        best: dict[str, tuple[float, dict]] = {}
        for _ in range(max(1, args.repeats)):
            for name, extra in (("raw", ["--no-refine"]), ("ref", [])):
                got = _run(work / f"{name}{seed}", seed, extra, args.threads)
                if name not in best or got[0] < best[name][0]:
                    best[name] = got
        (wall_raw, raw), (wall, ref) = best["raw"], best["ref"]
        settings = ref.get("refine")
        runs.add([seed, "--no-refine", wall_raw, raw["seconds_per_sequence"], "-"])
        runs.add([seed, "default (refined)", wall, ref["seconds_per_sequence"],
                  ref["refine_seconds_per_sequence"]])
        for row in ref["metrics"]:
            r0 = row.get("raw", {})

            def arrow(k, scale=1.0, row=row, r0=r0):
                a, b = r0.get(k), row.get(k)
                return "-" if a is None or b is None else f"{scale * a:.3g} -> {scale * b:.3g}"
            samples.add([seed, row["file"], arrow("IV"), arrow("ID"), arrow("CR", 100),
                         arrow("Phy", 100), row.get("refine_seconds")])
    notes = ["wall s: the whole `hoflow demo` process (2 samples of 160 frames; model load, "
             "text encoder, sampling, refinement with its SDF lattice, metrics raw and "
             f"refined, viewer page), least of {max(1, args.repeats)} run(s); "
             f"OMP_NUM_THREADS={args.threads or os.environ.get('OMP_NUM_THREADS', 'unset')}.",
             "sampling / refine s/seq: from the run's metrics.json (same run as wall s).",
             "IV / ID / CR / Phy: the exact protocol of `hoflow evaluate` (metrics.json).",
             f"refinement settings: {json.dumps(settings)}"]
    text = render_report("hoflow demo: refined vs raw", [("Runs", runs), ("Samples", samples)],
                         command="python -m benchmarks.demo_refine " + " ".join(
                             sys.argv[1:] if argv is None else argv),
                         machine=machine_info("cpu"), notes=notes)
    print(text)
    save_report("demo_refine", text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
