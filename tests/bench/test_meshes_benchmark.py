"""benchmarks.meshes: mesh selection, the per-mesh facts it reports (against trimesh and
manifold3d) and its summary table (counts of ok / failed / IV paths), without a model run."""

import trimesh

from benchmarks import meshes as bm


def test_select_quick_and_facts(tmp_path):
    d = tmp_path / "oakink_novel" / "oakink_aligned"
    d.mkdir(parents=True)
    box = trimesh.creation.box(extents=(0.05, 0.06, 0.07))
    for k in range(4):
        trimesh.Trimesh(box.vertices * (1 + k / 10), box.faces[: 12 - (k % 2)]).export(
            d / f"mug_{k}.ply")
    box.subdivide().export(d / "mug_4.ply")                    # the largest file
    (tmp_path / "oakink_novel" / "__MACOSX").mkdir()
    (tmp_path / "oakink_novel" / "__MACOSX" / "mug_9.ply").write_bytes(b"junk")
    full = bm.select(tmp_path, quick=False)
    assert [p.name for p in full["oakink"]] == [f"mug_{k}.ply" for k in range(5)]
    assert full["graspxl"] == []
    quick = bm.select(tmp_path, quick=True)["oakink"]
    assert quick == full["oakink"][:2] + full["oakink"][4:]
    closed, opened = bm.mesh_facts(d / "mug_0.ply"), bm.mesh_facts(d / "mug_1.ply")
    assert (closed["vertices"], closed["faces"]) == (8, 12)
    assert closed["watertight"] and closed["manifold"] and not closed["millimetres"]
    assert not opened["watertight"] and not opened["manifold"]
    assert bm.oakink_prompt(d / "mug_s102.ply") == "drink the mug"


def test_summary_counts_ok_failed_and_paths():
    base = {"vertices": 8, "faces": 12, "watertight": True, "manifold": True}
    rows = [dict(base, dataset="oakink", mesh="a.ply", status="ok", IV_method="boolean",
                 approximate=False, mesh_repairs=[], eval_seconds=1.0, CR=0.1, ID=0.5,
                 IV=2.0, Phy=0.8),
            dict(base, dataset="oakink", mesh="b.ply", status="ok", IV_method="proxy",
                 approximate=True, mesh_repairs=["flipped 2 faces"], eval_seconds=3.0,
                 CR=0.2, ID=1.0, IV=4.0, Phy=0.5, watertight=False, manifold=False),
            dict(base, dataset="oakink", mesh="c.ply", status="evaluate exit 1: boom")]
    summary, table = bm.tables(rows)
    line = str(summary).splitlines()[2]
    assert line.startswith("| oakink | 3 | 2 | 1 | 2 | 2 | 1 | 1 | boolean 1, proxy 1 | 4 / 3 |")
    text = str(table)
    assert "| oakink/b.ply | 8 | 12 | no | no | flipped 2 faces | proxy | yes | 3 | 20 |" in text
    assert "evaluate exit 1: boom" in text
