"""benchmarks.hand_sets: truth from a store's presence flags, scoring against a stand-in
pipeline, and the free-text prompt list's objects (the benchmark itself is run by hand)."""

from __future__ import annotations

from dataclasses import replace

import trimesh

from _tiny_store import F, tiny_sequence

from benchmarks import hand_sets as H
from hoflow.data.sequence import ObjectInfo
from hoflow.data.store import StoreWriter, record_from_sequence


class _Pipe:
    """predict_hands: 'left' in the prompt -> left, 'both' -> both, else right."""

    def predict_hands(self, requests):
        out = []
        for text, _ in requests:
            sides = ("right", "left") if "both" in text else ("left",) if "left" in text \
                else ("right",)
            out.append({"right": float("right" in sides), "left": float("left" in sides),
                        "source": "predicted", "hands": sides})
        return out


def test_truth_and_score(tmp_path):
    box = trimesh.creation.box(extents=(0.06, 0.05, 0.1))
    obj = ObjectInfo.from_mesh("box", box.vertices, box.faces, seed=0)
    w = StoreWriter(tmp_path / "s", dataset="test", frames=F, shard_size=8)
    w.add("train", record_from_sequence(tiny_sequence(0, obj)))
    kinds = [("lift the box", "right"), ("lift the box with your left hand", "left"),
             ("lift the box with both hands", "both"), ("pass the box on", "both")]
    for k, (text, kind) in enumerate(kinds):
        s = tiny_sequence(k, obj, left=kind != "right")
        if kind == "left":
            s = replace(s, hands={"left": s.hands["left"]})
        w.add("test", record_from_sequence(replace(s, text=text)))
    w.close()
    rows = H.store_truth(str(tmp_path / "s"), "test")
    assert [(r["text"], r["truth"]) for r in rows] == kinds
    H.score(_Pipe(), rows, samples=0)
    assert [r["pred"] for r in rows] == ["right", "left", "both", "right"]
    assert H._share(rows) == "3/4 (75.0 %)"
    table = str(H._group_table(rows, "truth")).splitlines()
    assert table[2] == "| both | 2 | 1/2 (50.0 %) | 1 / 0 / 1 |"
    assert H.hand_set_name(["left", "right"]) == "both" and H.hand_set_name([]) == "none"


def test_free_text_objects_build():
    for _, family, want in H.FREE_TEXT:
        o = H.free_text_object(family)
        assert len(o.points) == 1024 and want in ("right", "left", "both")
