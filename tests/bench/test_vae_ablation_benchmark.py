"""benchmarks/vae_ablation.py: the GraspXL-layout writer round-trips through hoflow's own
GraspXL reader, and a smoke run (2 steps per row, tiny preset) writes the table."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh

from benchmarks import vae_ablation
from hoflow.data.graspxl import find_motion_files, load_object, mesh_path, read_graspxl_file
from hoflow.data.sequence import ObjectInfo
from hoflow.hands import load_hand

from _tiny_store import tiny_sequence, write_tiny_store  # noqa: E402


@pytest.fixture(autouse=True)
def _keep_threads():
    n = torch.get_num_threads()
    yield
    torch.set_num_threads(n)


def _synth(folder, n=2):
    box = trimesh.creation.box(extents=(0.06, 0.05, 0.1))
    obj = ObjectInfo.from_mesh("synthbox", box.vertices, box.faces, seed=0)
    folder.mkdir(parents=True, exist_ok=True)
    seqs = [tiny_sequence(k, obj) for k in range(n)]
    for k, s in enumerate(seqs):
        s.save(folder / f"s{k}.npz")
    return seqs


def test_graspxl_layout_round_trip(tmp_path):
    """Written in GraspXL's layout and read back by hoflow.data.graspxl: the same object
    trajectory, wrist rotation, absolute finger pose and posed hand (builtin hand)."""
    seqs = _synth(tmp_path / "synth")
    assert vae_ablation.write_graspxl_layout(sorted((tmp_path / "synth").glob("*.npz")),
                                             tmp_path / "gx") == 2
    files = find_motion_files(tmp_path / "gx")
    assert [f.name for f in files] == ["mano_1.npy", "mano_2.npy"]
    obj = load_object(mesh_path(tmp_path / "gx", files[0]), files[0].parent.name, 64)
    back = read_graspxl_file(files[0], obj)
    src = seqs[0]
    np.testing.assert_allclose(back.object_pose, src.object_pose, atol=1e-6)
    hb, hs = back.hands["right"], src.hands["right"]
    np.testing.assert_allclose(hb.global_orient, hs.global_orient, atol=1e-6)
    np.testing.assert_allclose(hb.hand_pose, hs.hand_pose, atol=1e-5)
    hand = load_hand("builtin", side="right")
    # GraspXL's transl refers to MANO's J0 (hb.rest_wrist); the posed wrist must not move
    j0 = hand.rest_joints[0].numpy()
    np.testing.assert_allclose(hb.transl + hb.rest_wrist, hs.transl + j0, atol=1e-6)
    np.testing.assert_allclose(np.sort(obj.vertices, 0), np.sort(src.object.vertices, 0),
                               atol=1e-6)                               # the mesh as written


@pytest.mark.slow
def test_smoke_run_writes_the_table(tmp_path, capsys):
    data = write_tiny_store(tmp_path / "store")
    _synth(tmp_path / "synth", n=1)
    rc = vae_ablation.main(["--data", str(data), "--preset", "tiny", "--steps", "2",
                            "--rows", "R3,R5", "--batch-size", "4", "--graspxl-limit", "3",
                            "--graspxl-synth", str(tmp_path / "synth"), "--results-dir",
                            str(tmp_path / "res"), "--threads", "1", "--no-progress"])
    assert rc == 0
    text = (tmp_path / "res" / "vae_ablation.md").read_text()
    assert "| R3 | yes | yes | no | no |" in text and "| R5 | yes | yes | yes | yes |" in text
    assert "CPU:" in text and "E_v^r (mm)" in text and "| R1 | no | no | no | no | 23.9" in text
