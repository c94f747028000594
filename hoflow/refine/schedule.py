"""How :func:`hoflow.refine.refine_sequences` splits its work: which sequences share a batch,
and how many threads refine batches side by side."""

from __future__ import annotations

import os

from hoflow.config.refine import RefineConfig

__all__ = ["plan_batches", "plan_workers", "MAX_AUTO_WORKERS"]

MAX_AUTO_WORKERS = 4    # cpu_workers = 0: at most this many threads (more meet the GIL)


def plan_batches(seqs, hands, cfg: RefineConfig, device) -> list[list[int]]:
    """Sequence indices per batch: on a CPU one sequence each; elsewhere the sequences of
    the same hand models (one skinning kind) packed up to ``max_batch_frames`` rows."""
    if device.type == "cpu":
        return [[i] for i in range(len(seqs))]
    groups: dict[tuple, list[int]] = {}
    for i, s in enumerate(seqs):
        key = tuple(sorted((side, id(hands[side])) for side in s.hands))
        groups.setdefault(key, []).append(i)
    batches = []
    for idx in groups.values():
        cur, rows = [], 0
        for i in idx:
            n = seqs[i].num_frames * len(seqs[i].hands)
            if cur and rows + n > cfg.max_batch_frames:
                batches.append(cur)
                cur, rows = [], 0
            cur.append(i)
            rows += n
        batches.append(cur)
    return batches


def plan_workers(cfg: RefineConfig, device, num_batches: int) -> int:
    """Batches refined side by side: ``cpu_workers`` (0: the usable cores, at most
    :data:`MAX_AUTO_WORKERS`) on a CPU, never more than the batches; 1 elsewhere."""
    if device.type != "cpu" or num_batches < 2:
        return 1
    w = cfg.cpu_workers
    if not w:
        cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None
        w = min(cores or os.cpu_count() or 1, MAX_AUTO_WORKERS)
    return max(1, min(w, num_batches))
