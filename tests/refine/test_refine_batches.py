"""How :func:`hoflow.refine.refine_sequences` splits its work: batches (one sequence each on
a CPU) and the threads that refine them side by side (``cpu_workers``). The result must not
depend on either; every check compares refined arrays bit for bit, and the geometry against
the sphere's closed-form distance."""

from __future__ import annotations

import threading

import numpy as np
import torch
from _refine_scenes import make_scene, sphere_distance

from hoflow.config import RefineConfig
from hoflow.refine import refine_sequences
from hoflow.refine.schedule import MAX_AUTO_WORKERS, plan_batches, plan_workers

FIELDS = ("global_orient", "hand_pose", "transl")


def _same(a, b) -> bool:
    return all(np.array_equal(getattr(a.sequence.hands["right"], k),
                              getattr(b.sequence.hands["right"], k)) for k in FIELDS)


def _scenes(hand):
    return [make_scene(hand, gap=-0.005, moving=True), make_scene(hand, gap=0.01, moving=True),
            make_scene(hand, gap=-0.008, moving=False)]


def test_a_sequence_refines_the_same_alone_or_with_others(hand):
    seqs = _scenes(hand)
    cfg = RefineConfig(cpu_workers=1)
    together = refine_sequences(seqs, {"right": hand}, cfg)
    for s, t in zip(seqs, together):
        alone = refine_sequences([s], {"right": hand}, cfg)[0]
        assert _same(t, alone)
        assert sphere_distance(t.sequence, hand).min() > -0.001


def test_workers_give_the_same_result_and_report_progress(hand):
    seqs = _scenes(hand)
    one = refine_sequences(seqs, {"right": hand}, RefineConfig(cpu_workers=1))
    seen, names = [], set()

    def progress(done, total):
        seen.append((done, total))
        names.add(threading.current_thread().name)
    threads = torch.get_num_threads()
    two = refine_sequences(seqs, {"right": hand}, RefineConfig(cpu_workers=2),
                           progress=progress)
    assert torch.get_num_threads() == threads          # restored
    assert all(_same(a, b) for a, b in zip(one, two))
    assert any(n.startswith("hoflow-refine") for n in names)    # ran on the pool
    total = {t for _, t in seen}
    assert total == {3 * RefineConfig().iterations}
    assert max(d for d, _ in seen) <= total.pop()
    assert [d for d, _ in seen] == sorted(d for d, _ in seen)   # never goes back


def test_how_the_work_is_split(hand):
    seqs = _scenes(hand)
    cfg = RefineConfig()
    hands = {"right": hand}
    assert plan_batches(seqs, hands, cfg, torch.device("cpu")) == [[0], [1], [2]]
    # elsewhere: packed up to max_batch_frames rows (8 frames x 1 hand each)
    assert plan_batches(seqs, hands, cfg, torch.device("meta")) == [[0, 1, 2]]
    assert plan_batches(seqs, hands, RefineConfig(max_batch_frames=16),
                    torch.device("meta")) == [[0, 1], [2]]
    assert plan_workers(RefineConfig(cpu_workers=3), torch.device("cpu"), 2) == 2
    assert plan_workers(RefineConfig(cpu_workers=3), torch.device("cpu"), 5) == 3
    assert 1 <= plan_workers(cfg, torch.device("cpu"), 100) <= MAX_AUTO_WORKERS
    assert plan_workers(RefineConfig(cpu_workers=3), torch.device("meta"), 5) == 1


def test_slot_layout_holds_every_pair_once_whatever_the_line_split():
    # make_slots lays (row, vertex) pairs out in padded lines; with split_rows a long row
    # takes several lines of at most line_width(counts) slots. Either way every pair is in
    # exactly one slot, on a line of its own row, and the padding is masked out
    from hoflow.refine.select import line_width, make_slots

    g = torch.Generator().manual_seed(4)
    counts = torch.tensor([3, 400, 7, 150, 1, 64, 65])
    r = torch.repeat_interleave(torch.arange(len(counts)) * 3, counts)     # rows 0, 3, 6...
    v = torch.cat([torch.randperm(1102, generator=g)[:int(c)] for c in counts])
    perm = torch.randperm(len(r), generator=g)
    want = sorted(zip(r.tolist(), v.tolist()))
    groups = torch.arange(int(r.max()) + 1) % 2
    for split in (False, True):
        sets = make_slots(r[perm], v[perm], groups=groups, split_rows=split)
        got = []
        for k, sl in enumerate(sets):
            assert (groups[sl.rows] == k).all()
            for line in range(len(sl)):
                cols = torch.nonzero(sl.mask[line] > 0).flatten()
                got += [(int(sl.rows[line]), int(sl.verts[line, c])) for c in cols]
                if split:
                    assert len(cols) <= line_width(counts)
        assert sorted(got) == want
    w = line_width(counts)
    assert 16 <= w < 400     # the 400-pair row no longer sets every line's width
