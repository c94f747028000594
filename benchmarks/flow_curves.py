"""Held-out flow loss and text faithfulness against training steps (issue 16).

    python -m benchmarks.flow_curves --run runs/flow --data STORE [--evaluator synthetic]
                                     [--pairs 96] [--cfg 1.5] [--png docs/curves.png]

For every ``step_NNNNNNN.pt`` snapshot of a flow run (``hoflow train flow --keep-every N``)
and its ``last.pt``:

* **held-out flow loss**: the model's training objective (masked flow matching, + the
  presence head's BCE for a two-hand model, reported separately) on the store's ``test``
  split, averaged over ``--passes`` fixed-seed draws of masks, noise and time (the same draws
  for every snapshot, so the curve is not noise);
* **text faithfulness** (with ``--evaluator``): raw samples (no refinement) of ``--pairs``
  test (prompt, object) pairs spread over the split (every k-th pair), one per pair, seed 0,
  scored by :mod:`hoflow.evaluator`: R-precision top-1/3, action accuracy, FID against the
  test ground truth;
* the train loss of ``log.csv`` (mean of the last 10 logged rows before the snapshot).

Prints and saves ``benchmarks/results/flow_curves.md`` (+ ``flow_curves.csv``) and, with
``--png``, a plot of both curves against steps. Each snapshot's row is cached in
``RUN/curves_cache.json`` (keyed by the settings), so re-running while training goes on only
measures the new snapshots.
"""

from __future__ import annotations

import argparse
import csv
import io
import re
import sys
from pathlib import Path

import numpy as np
import torch

from benchmarks.common import Table, command_line, fmt, machine_info, render_report, \
    save_report


def snapshots(run: Path) -> list[tuple[int, Path]]:
    """(step, path) of the run's step snapshots and last.pt, by step, without duplicates."""
    from hoflow.checkpoints import RunCheckpoint

    out = {int(m.group(1)): p for p in run.glob("step_*.pt")
           if (m := re.fullmatch(r"step_(\d+)\.pt", p.name))}
    last = run / "last.pt"
    if last.is_file():
        out.setdefault(int(RunCheckpoint.from_file(last).step), last)
    return sorted(out.items())


def heldout_loss(path: Path, store, passes: int, batch: int = 64) -> dict[str, float]:
    """Mean training objective of the snapshot on the test split (fixed seeds)."""
    from hoflow.checkpoints import GeneratorCheckpoint
    from hoflow.models.flow.mar import FlowModel
    from hoflow.training.flow import FlowItems, store_presence
    from hoflow.training.pose_tokens import POSE_FIELD
    from hoflow.training.vae import TOKEN_FIELD

    ck = GeneratorCheckpoint.from_file(path)
    cfg = ck.flow_config
    model = FlowModel(cfg)
    model.load_state_dict(ck.flow_weights)
    model.eval()   # dropout off: the objective's randomness is the masks / noise / time only
    pose = cfg.variant == "pose"
    pres = store_presence(store, "test") if ck.hand_presence == "predicted" else None
    items = FlowItems(store, "test", cfg.text_encoder, np.asarray(ck.token_mean, np.float32),
                      np.asarray(ck.token_std, np.float32),
                      token_field=POSE_FIELD if pose else TOKEN_FIELD, presence=pres, pose=pose)
    sums: dict[str, float] = {}
    count = 0
    with torch.no_grad():
        for p in range(passes):
            torch.manual_seed(1000 + p)
            for s in range(0, len(items), batch):
                b = items.__getitems__(range(s, min(len(items), s + batch)))
                loss, logs = model(b)
                n = len(b["tokens"])
                vals = {"loss": float(loss), **{k: float(v) for k, v in logs.items()}}
                for k, v in vals.items():
                    sums[k] = sums.get(k, 0.0) + v * n
                count += n
    out = {k: v / count for k, v in sums.items()}
    out["flow_loss"] = out["loss"] - cfg.presence_weight * out.get("presence_bce", 0.0)
    return out


def spread(n_total: int, n: int) -> np.ndarray:
    """``n`` indices spread evenly over ``range(n_total)`` (every k-th item)."""
    return np.unique(np.linspace(0, n_total - 1, min(n, n_total)).round().astype(int))


def sample_and_score(pipe, pairs: list, intents: list, ev, reference, cfg_scale=None,
                     seed: int = 0, **sampler) -> tuple[list, dict]:
    """One raw sample (no refinement) per (prompt, object) pair -> (sequences, the
    evaluator's report of them, :func:`hoflow.evaluator.evaluate.evaluate_text_motion`);
    ``sampler``: more ``generate_many`` options (e.g. ``solver``, ``steps``)."""
    from hoflow.evaluator.evaluate import MotionItem, evaluate_text_motion
    from hoflow.evaluator.features import motion_features
    from hoflow.evaluator.labels import hand_set

    seqs = [s[0] for s in pipe.generate_many(pairs, num_samples=1, seed=seed, cfg=cfg_scale,
                                             refine=False, **sampler)]
    items = [MotionItem(motion_features(s, ev.frame_step), s.text, intent,
                        f"{s.object.name} | {s.text}", hand_set(s), str(i))
             for i, (s, intent) in enumerate(zip(seqs, intents))]
    return seqs, evaluate_text_motion(ev, items, reference=reference)


def text_scores(path: Path, data: str, ev, pairs: int, cfg_scale: float | None,
                reference) -> dict:
    """Evaluator scores of raw samples of ``pairs`` test pairs (every k-th pair)."""
    from hoflow.data.pairs import split_pairs
    from hoflow.evaluator.labels import pair_intents
    from hoflow.pipeline import Pipeline

    all_pairs, intents = split_pairs(data, "test"), pair_intents(data, "test")
    idx = spread(len(all_pairs), pairs)
    pipe = Pipeline.from_pretrained(path, device="cpu")
    _, rep = sample_and_score(pipe, [all_pairs[i] for i in idx], [intents[i] for i in idx], ev,
                              reference, cfg_scale)
    return {"R@1": rep["R_precision_top1"], "R@3": rep["R_precision_top3"],
            "accuracy": rep["action_accuracy"], "FID": rep["FID"], "n": len(idx)}


def train_loss_at(run: Path, step: int) -> float | None:
    """Mean ``loss`` of the last 10 log rows at or before ``step``."""
    log = run / "log.csv"
    if not log.is_file():
        return None
    rows = [r for r in csv.DictReader(io.StringIO(log.read_text())) if int(r["step"]) <= step]
    return float(np.mean([float(r["loss"]) for r in rows[-10:]])) if rows else None


def plot(rows: list[dict], png: str) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    steps = [r["step"] for r in rows]
    fig, ax = plt.subplots(figsize=(6.4, 3.6), dpi=120)
    ax.plot(steps, [r["heldout_flow_loss"] for r in rows], "o-", label="held-out flow loss")
    if any(r.get("train_loss") is not None for r in rows):
        ax.plot(steps, [r.get("train_loss") for r in rows], "s--", alpha=0.6,
                label="train loss (log.csv)")
    ax.set_xlabel("training step")
    ax.set_ylabel("flow-matching loss")
    if any(r.get("R@3") is not None for r in rows):
        ax2 = ax.twinx()
        ax2.plot(steps, [100 * r["R@3"] for r in rows], "^-", color="tab:green",
                 label="R-precision top-3 (%)")
        ax2.plot(steps, [100 * r["accuracy"] for r in rows], "v-", color="tab:red",
                 label="action accuracy (%)")
        ax2.set_ylabel("%")
        ax2.set_ylim(0, 100)
        ax2.legend(loc="center right", fontsize=8)
    ax.legend(loc="upper right", fontsize=8)
    ax.set_title("flow model on held-out objects")
    fig.tight_layout()
    Path(png).parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(png).with_suffix(".tmp.png")
    fig.savefig(tmp)
    tmp.replace(png)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog="example:\n  python -m benchmarks.flow_curves --run "
                                       "runs/flow --data data/store --evaluator synthetic")
    p.add_argument("--run", required=True, help="flow run folder (step_*.pt snapshots)")
    p.add_argument("--data", required=True, help="the store it trained on (test split used)")
    p.add_argument("--evaluator", default=None, help="evaluator checkpoint or 'synthetic'")
    p.add_argument("--pairs", type=int, default=96, help="test pairs sampled per snapshot")
    p.add_argument("--passes", type=int, default=4, help="held-out loss draws")
    p.add_argument("--cfg", type=float, default=None, help="guidance (default: the model's)")
    p.add_argument("--threads", type=int, default=None, help="torch threads")
    p.add_argument("--png", default=None, help="also save a plot here")
    p.add_argument("--name", default="flow_curves", help="results file name")
    args = p.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    from hoflow.data.store import Store

    run, store = Path(args.run), Store(args.data)
    snaps = snapshots(run)
    if not snaps:
        print(f"{run}: no step_*.pt or last.pt", file=sys.stderr)
        return 1
    ev = reference = None
    if args.evaluator:
        from hoflow.evaluator.evaluate import Evaluator, read_motions
        ev = Evaluator.load(args.evaluator)
        reference = read_motions([args.data], split="test", frame_step=ev.frame_step)
    import json

    from hoflow.utils.io import atomic_write_text
    cache_path = run / "curves_cache.json"
    cache = json.loads(cache_path.read_text()) if cache_path.is_file() else {}
    rows = []
    for step, path in snaps:
        key = json.dumps([path.name, step, args.pairs, args.passes, args.evaluator, args.cfg])
        if key in cache:
            rows.append(cache[key])
            continue
        row = {"step": step, "snapshot": path.name}
        hl = heldout_loss(path, store, args.passes)
        row["heldout_flow_loss"] = hl["flow_loss"]
        row["heldout_presence_bce"] = hl.get("presence_bce")
        row["train_loss"] = train_loss_at(run, step)
        if ev is not None:
            row.update(text_scores(path, args.data, ev, args.pairs, args.cfg, reference))
        rows.append(row)
        cache[key] = row
        atomic_write_text(cache_path, json.dumps(cache, indent=1))
        print({k: (round(v, 4) if isinstance(v, float) else v) for k, v in row.items()},
              flush=True)
    cols = ["step", "held-out flow loss", "held-out presence BCE", "train loss"]
    if ev is not None:
        cols += ["R@1 %", "R@3 %", "action acc. %", "FID (vs test GT)", "samples"]
    t = Table(cols)
    for r in rows:
        cells = [r["step"], fmt(r["heldout_flow_loss"], 4), fmt(r["heldout_presence_bce"], 4),
                 fmt(r["train_loss"], 4)]
        if ev is not None:
            cells += [fmt(100 * r["R@1"], 3), fmt(100 * r["R@3"], 3),
                      fmt(100 * r["accuracy"], 3), fmt(r["FID"], 3), r["n"]]
        t.add(cells)
    text = render_report("Flow model: held-out loss and text faithfulness vs steps",
                         [("Curves", t)], command=command_line(argv), machine=machine_info())
    out = save_report(args.name, text)
    with open(out.with_suffix(".csv"), "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[-1]))
        w.writeheader()
        w.writerows(rows)
    if args.png:
        plot(rows, args.png)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
