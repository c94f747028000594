"""benchmarks.quality's R2 row (LatentHOI's representation): its extra steps parse as
``hoflow`` commands, the row sits after R1 when it is missing, and ``--no-r2`` exists."""

from __future__ import annotations

from pathlib import Path

from benchmarks import quality as Q
from benchmarks.quality_r2 import R1, R2, insert_row, r2_steps
from hoflow.cli import build_parser


def test_r2_steps_are_hoflow_commands(tmp_path):
    b = Q.BUDGETS["quick"]
    pv = tmp_path / "pose_vae" / "last.pt"
    steps = r2_steps(tmp_path / "store", pv, b, ["--device", "cpu"],
                     Q.train_args(b["pose_vae_steps"], b["pose_vae_batch"], b["pose_vae_lr"],
                                   pv.parent, 0))
    assert [name for name, _, _ in steps] == ["train_pose_vae", "encode_latenthoi"]
    assert steps[0][2] == pv and steps[1][2] == tmp_path / "encoded_latenthoi.ok"
    train = build_parser("train").parse_args(steps[0][1])
    assert train.stage == "pose-vae" and train.preset == "tiny" and train.max_steps == 4
    assert Path(train.out) == pv.parent
    enc = build_parser("encode").parse_args(steps[1][1])
    assert Path(enc.checkpoint) == pv and not enc.pose


def test_missing_rows_keep_the_paper_order():
    rows = {"GT": 1, "R4": 4}
    assert list(insert_row(rows, R2, 2, R1)) == ["GT", R2, "R4"]     # R1 not there (yet)
    assert list(insert_row({"GT": 1, R1: 0, "R4": 4}, R2, 2, R1)) == ["GT", R1, R2, "R4"]
    assert Q.parse_args(["--no-r2"]).no_r2 and not Q.parse_args([]).no_r2


def test_prepare_r2_runs_both_steps_or_names_the_failure(tmp_path):
    from benchmarks.quality_r2 import prepare_r2

    pv = tmp_path / "pose_vae" / "last.pt"
    ran = []
    ok = prepare_r2(lambda name, args, done: ran.append(name), Q.StepFailed, tmp_path / "s", pv,
                    Q.BUDGETS["quick"], [], ["--out", str(pv.parent)])
    assert ok is None and ran == ["train_pose_vae", "encode_latenthoi"]
    assert (tmp_path / "encoded_latenthoi.ok").exists()

    def fail(name, args, done):
        raise Q.StepFailed(f"step {name} failed")
    why = prepare_r2(fail, Q.StepFailed, tmp_path / "s", pv, Q.BUDGETS["quick"], [], [])
    assert why == "R2: not available (step train_pose_vae failed)"
