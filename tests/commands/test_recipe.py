"""``hoflow recipe paper`` (issue 18, item 4): the paper's recipe as printed steps (every
hyper-parameter the paper's), and run end to end on the real-format fixtures of GraspXL, GRAB,
DexYCB and OakInk with the tiny presets (16 frames, 2 steps per training)."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from hoflow.cli import main

REPO = Path(__file__).resolve().parents[2]


def _dry(capsys, *extra) -> str:
    assert main(["recipe", "paper", "--dry-run", "--work", "W", *extra]) == 0
    return capsys.readouterr().out


def _step(script: str, title: str) -> str:
    """The command line under ``# N. title``."""
    m = re.search(r"# \d+\. " + re.escape(title) + r"\n(.+)\n", script)
    assert m, title
    return m.group(1)


def test_dry_run_has_the_papers_steps_and_hyper_parameters(capsys):
    s = _dry(capsys, "--launcher", "torchrun --nproc_per_node 4 -m hoflow", "--clip-dir", "C")
    titles = re.findall(r"# \d+\. (.+)", s)
    order = ["prepare GraspXL", "VAE pre-training on GraspXL", "VAE fine-tuning on GRAB",
             "encode GraspXL with the grab VAE", "encode grab with the grab VAE",
             "flow pre-training on GraspXL (grab tokens)", "flow fine-tuning on grab",
             "sample the grab test pairs", "sample the oakink test pairs",
             "evaluate grab (exact)", "evaluate grab (latenthoi)", "the paper's tables"]
    assert [t for t in titles if t in order] == order
    pre = _step(s, "VAE pre-training on GraspXL")
    assert pre.startswith("torchrun --nproc_per_node 4 -m hoflow train vae --preset paper-exact")
    for flag in ("--hand mano", "--augment so3", "--max-steps 100000", "--batch-size 32",
                 "--lr 0.0002", "--min-lr 2e-05", "--ema 0.9999"):
        assert flag in pre, flag
    fine = _step(s, "VAE fine-tuning on GRAB")
    for flag in ("--init W/runs/vae_graspxl/last.pt", "--max-steps 100000", "--lr 0.0001",
                 "--min-lr 1e-05"):
        assert flag in fine, flag
    fpre = _step(s, "flow pre-training on GraspXL (grab tokens)")
    assert "--data W/stores/graspxl" in fpre and "HOFLOW_CLIP_DIR=C " in fpre
    ffine = _step(s, "flow fine-tuning on grab")
    for flag in ("--init W/runs/flow_graspxl_grab/last.pt", "--max-steps 300000",
                 "--lr 0.0001", "--min-lr 1e-05", "--batch-size 32", "--ema 0.9999"):
        assert flag in ffine, flag
    smp = _step(s, "sample the oakink test pairs")
    assert "--checkpoint W/runs/flow_grab/last.pt" in smp      # OakInk: the GRAB model
    for flag in ("--steps 18", "--cfg 1.5", "--no-refine", "--split test"):
        assert flag in smp, flag
    assert "--hands right --splits train" in _step(s, "prepare GraspXL")
    assert _step(s, "evaluate dexycb (latenthoi)").startswith("hoflow evaluate W/samples/dexycb")
    assert "--init W/runs/vae_graspxl/last.pt" in _step(s, "VAE fine-tuning on DexYCB")


def test_recipe_script_wraps_the_command():
    text = (REPO / "recipes" / "paper.sh").read_text()
    assert text.startswith("#!/usr/bin/env bash") and "hoflow recipe paper" in text


def test_bad_root_is_refused_before_any_step(tmp_path, capsys):
    rc = main(["recipe", "paper", "--work", str(tmp_path / "w"), "--graspxl", str(tmp_path),
               "--grab", str(tmp_path / "nope"), "--oakink", str(tmp_path), "--dexycb",
               str(tmp_path), "--hand", "builtin", "--preset", "tiny"])
    assert rc == 2 and "--grab" in capsys.readouterr().err
    assert not (tmp_path / "w").exists()


@pytest.fixture(scope="module")
def raw(tmp_path_factory):
    import fixtures.datasets as F
    from fixtures.mano_fixture import write_fake_mano_dir

    root = tmp_path_factory.mktemp("recipe_raw")
    F.write_grab(root / "grab")
    F.write_graspxl(root / "graspxl")
    F.write_dexycb(root / "dexycb")
    F.write_oakink(root / "oakink")
    write_fake_mano_dir(root / "mano", seed=0, chumpy=False)
    return root


@pytest.mark.slow
def test_recipe_end_to_end_on_the_real_format_fixtures(raw, tmp_path, capsys):
    w = tmp_path / "work"
    argv = ["recipe", "paper", "--work", str(w), "--graspxl", str(raw / "graspxl"),
            "--grab", str(raw / "grab" / "GRAB"), "--dexycb", str(raw / "dexycb" / "DexYCB"),
            "--oakink", str(raw / "oakink"), "--mano-dir", str(raw / "mano"), "--hand",
            "builtin", "--preset", "tiny", "--steps", "2", "--batch-size", "2", "--frames",
            "16", "--num-samples", "2", "--max-pairs", "1", "--device", "cpu", "--no-progress"]
    assert main(argv) == 0
    text = (w / "paper_tables.md").read_text()
    for title in ("GRAB (Table sota_grab)", "OakInk (Table sota_oakink)", "DexYCB"):
        assert f"## {title}" in text
    assert text.count("| ours, exact (raw) | 2 |") == 3
    assert text.count("| ours, latenthoi (raw) | 2 |") == 3
    for b in ("grab", "oakink", "dexycb"):
        for prot in ("exact", "latenthoi"):
            rep = json.loads((w / "eval" / f"{b}_{prot}.json").read_text())
            assert rep["protocol"] == prot and rep["refinement"] == "raw"
    from hoflow.checkpoints import RunCheckpoint
    fine = RunCheckpoint.from_file(w / "runs" / "flow_grab" / "last.pt")
    assert fine.extra["data"].endswith("stores/grab") and fine.step == 2
    assert fine.extra["vae_checkpoint"].endswith("vae_grab/last.pt")
    # rerunnable: a second run keeps the finished stores and runs (continues nothing)
    capsys.readouterr()
    assert main(argv + ["--to", "6"]) == 0
    assert RunCheckpoint.from_file(w / "runs" / "vae_grab" / "last.pt").step == 2


def test_training_steps_go_through_the_launcher(tmp_path):
    """A launcher other than 'hoflow' starts a training step as a subprocess with the step's
    arguments and environment (e.g. torchrun); other steps stay in this process."""
    import shlex
    import sys

    from hoflow.commands.recipe import Step, run_step

    probe = ("import os, sys; sys.exit(0 if sys.argv[1:3] == ['train', 'flow'] and "
             "os.environ.get('HOFLOW_CLIP_DIR') == 'C' else 3)")
    launcher = f"{shlex.quote(sys.executable)} -c {shlex.quote(probe)}"
    assert run_step(Step("t", ["train", "flow", "--x"], train=True,
                         env={"HOFLOW_CLIP_DIR": "C"}), launcher) == 0
    assert run_step(Step("t", ["train", "vae"], train=True), launcher) == 3
