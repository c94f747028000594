"""A handful of the real shared meshes through ``hoflow generate`` (metrics on) and ``hoflow
evaluate``, in-process: no failure, and every row says which IV path it took, whether it is
approximate and what was repaired. (``python -m benchmarks.meshes`` runs all 130.)

Chosen to cover each path: an open OakInk scan (proxy, approximate), a double-sided OakInk
mesh (repaired to a closed solid: exact boolean), the largest mesh (18,480 faces), a closed
12-face GraspXL box and a non-manifold GraspXL mesh. Short motions (``--frames 64 --steps 6``)
keep it to well under a minute on 2 cores: the meshes, not the model, are under test."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
from _paths import SHARED_DATA

SHARED = SHARED_DATA
MESHES = {
    "drill_0": ("oakink_novel/oakink_aligned/drill_0.ply", "proxy", True),
    "bowl_s107": ("oakink_novel/oakink_aligned/bowl_s107.ply", "boolean", False),
    "camera_s107": ("oakink_novel/oakink_aligned/camera_s107.ply", "proxy", True),
    "000a6774ed02497391fc40ef378faef6": (
        "graspxl_example/object_dataset/large/000a6774ed02497391fc40ef378faef6/"
        "000a6774ed02497391fc40ef378faef6.obj", "boolean", False),
    "0000627f531e4fbc8668b79be7471b8b": (
        "graspxl_example/object_dataset/large/0000627f531e4fbc8668b79be7471b8b/"
        "0000627f531e4fbc8668b79be7471b8b.obj", "proxy", True),
}
FLAGS = ("IV_method", "approximate", "mesh_repairs")


@pytest.mark.shared_data
@pytest.mark.slow
def test_real_meshes_generate_and_evaluate(tmp_path):
    paths = {k: SHARED / rel for k, (rel, _, _) in MESHES.items()}
    missing = [str(p) for p in paths.values() if not p.is_file()]
    if missing:
        pytest.skip(f"shared meshes absent: {missing[0]}")
    from hoflow.cli import main

    rows = tmp_path / "rows.csv"
    with open(rows, "w", newline="") as fh:
        csv.writer(fh).writerows([["text", "mesh"]] + [["lift it", str(p)]
                                                       for p in paths.values()])
    out = tmp_path / "out"
    assert main(["generate", "--prompts", str(rows), "--num-samples", "1", "--out", str(out),
                 "--no-view", "--frames", "64", "--steps", "6"]) == 0
    summary = json.loads((out / "metrics.json").read_text())
    assert len(summary["files"]) == len(MESHES)
    for m in summary["metrics"]:
        assert "error" not in m, m
        assert all(k in m for k in FLAGS), m          # copied into metrics.json
    report = tmp_path / "report.json"
    assert main(["evaluate", str(out), "--out", str(report), "--no-progress"]) == 0
    seqs = json.loads(report.read_text())["sequences"]
    assert len(seqs) == len(MESHES)
    by_mesh = {next(k for k in MESHES if k in Path(s["path"]).name): s for s in seqs}
    for name, (_, method, approximate) in MESHES.items():
        s = by_mesh[name]
        assert s["IV_method"] in (method, "none"), (name, s["IV_method"])
        assert s["approximate"] is approximate, name
        assert isinstance(s["mesh_repairs"], list)
        for k in ("IV", "ID", "CR", "Phy"):
            assert s[k] is not None and np.isfinite(s[k]) and s[k] >= 0, (name, k, s[k])
    assert any("double-sided" in r for r in by_mesh["bowl_s107"]["mesh_repairs"])
