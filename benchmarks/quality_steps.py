"""The steps of :mod:`benchmarks.quality`: the ``hoflow`` CLI runner (logs, timing,
``--reuse``) and the argument lists and files its steps share."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

from hoflow.errors import HoflowError
from hoflow.utils.io import atomic_write_text

__all__ = ["StepFailed", "Runner", "train_args", "sample_args", "write_ground_truth"]


class StepFailed(HoflowError):
    pass


class Runner:
    """Runs ``hoflow`` CLI steps with logs, timing and --reuse.

    Each finished step's wall time is kept in WORKDIR/logs/times.json, so a ``--reuse`` run
    reports a reused step with the time it took when it ran (not 0)."""

    def __init__(self, work: Path, reuse: bool, env: dict):
        self.work, self.reuse, self.env = work, reuse, env
        self.logs = work / "logs"
        self.logs.mkdir(parents=True, exist_ok=True)
        self.record_path = self.logs / "times.json"
        self.record: dict[str, float] = {}
        if reuse and self.record_path.exists():
            self.record = json.loads(self.record_path.read_text())
        self.times: list[tuple[str, float | None, str]] = []

    def step(self, name: str, args: list[str], done: Path | None = None) -> None:
        """Run ``python -m hoflow ARGS`` unless ``--reuse`` and ``done`` exists."""
        if self.reuse and done is not None and done.exists():
            print(f"[{name}] reused {done}", flush=True)
            earlier = self.record.get(name)
            self.times.append((name, earlier, "reused" + ("" if earlier is None else
                                                          " (its time when it ran)")))
            return
        print(f"[{name}] hoflow {' '.join(args)}", flush=True)
        t0 = time.perf_counter()
        log = self.logs / f"{name}.log"
        with open(log, "w") as f:
            rc = subprocess.call([sys.executable, "-m", "hoflow", *args], stdout=f,
                                 stderr=subprocess.STDOUT, env=self.env)
        dt = time.perf_counter() - t0
        self.times.append((name, dt, "ok" if rc == 0 else f"exit {rc}"))
        if rc != 0:
            tail = log.read_text(errors="replace").strip().splitlines()[-3:]
            raise StepFailed(f"step {name} failed (exit {rc}, log {log}): " + " | ".join(tail))
        self.record[name] = round(dt, 2)
        atomic_write_text(self.record_path, json.dumps(self.record, indent=1) + "\n")
        print(f"[{name}] {dt:.1f} s", flush=True)

    def total_seconds(self) -> float | None:
        """Sum of every step's own time (reused ones as timed when they ran), if all known."""
        ts = [t for _, t, _ in self.times]
        return None if any(t is None for t in ts) else float(sum(ts))


def train_args(steps: int, batch: int, lr: tuple, out: Path, seed: int) -> list[str]:
    """CLI flags of one training step; ``lr`` = (peak lr, final lr, warm-up steps, EMA decay)."""
    peak, final, warmup, ema = lr
    return ["--max-steps", str(steps), "--batch-size", str(batch), "--lr", str(peak),
            "--min-lr", str(final), "--warmup", str(warmup), "--ema", str(ema),
            "--ckpt-every", str(steps), "--log-every", str(max(1, steps // 20)),
            "--seed", str(seed), "--out", str(out), "--no-progress", "--force"]


def write_ground_truth(store: Path, out: Path, split: str = "test",
                       max_pairs: int | None = None) -> int:
    """The test split's sequences as motion files (ground-truth row of the table)."""
    from hoflow.data.store import Store

    out.mkdir(parents=True, exist_ok=True)
    sp = Store(store).split(split)
    n = len(sp)
    for i in range(n):
        sp.sequence(i).save(out / f"gt_{i:04d}.npz")
    return n


def sample_args(ckpt: Path, store: Path, out: Path, b: dict, seed: int,
                 extra: list[str]) -> list[str]:
    pairs = [] if b["max_pairs"] is None else ["--max-pairs", str(b["max_pairs"])]
    return ["sample", "--checkpoint", str(ckpt), "--data", str(store), "--split", "test",
            "--num-samples", str(b["num_samples"]), "--seed", str(seed), "--out", str(out),
            "--no-view", "--no-metrics", "--force", *pairs, *extra]
