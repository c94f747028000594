"""``benchmarks.refine_ops``: it runs each op on motion files (a sphere scene here) and
refuses a folder without any with a one-line error."""

from __future__ import annotations

import torch
from _refine_scenes import make_scene

from benchmarks.refine_ops import CALLS, OPS, main, op_seconds


def test_ops_run_on_motion_files_and_report_every_op(hand, tmp_path, capsys):
    n = torch.get_num_threads()
    try:
        seq = make_scene(hand, gap=-0.004, moving=True, frames=16)
        seq.save(tmp_path / "a.npz")
        assert main([str(tmp_path), "--repeats", "1"]) == 0
        out = capsys.readouterr().out
        for op in OPS:
            assert f"| {op} | {CALLS[op]} |" in out
        secs = op_seconds([seq], repeats=1)
        assert set(secs) == set(OPS) and all(v > 0 for v in secs.values())
    finally:
        torch.set_num_threads(n)


def test_a_folder_without_motion_files_is_a_clear_error(tmp_path, capsys):
    n = torch.get_num_threads()
    try:
        assert main([str(tmp_path)]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "no motion files" in err[0] and str(tmp_path) in err[0]
    finally:
        torch.set_num_threads(n)
