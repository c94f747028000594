"""benchmarks.quality's text-faithfulness and R4 + refine parts, on hand-written JSON reports
and a tiny store (no training): the table builders, the hand-set match, the notes, and where a
report is written (a --quick run never replaces benchmarks/results/quality*.md)."""

from __future__ import annotations

import json
from dataclasses import replace

import pytest
import torch
import trimesh

from _tiny_store import F, tiny_sequence

from benchmarks import quality as Q
from benchmarks import quality_tables as QT
from benchmarks.common import RESULTS_DIR, Table
from hoflow.data.sequence import ObjectInfo
from hoflow.data.store import StoreWriter, record_from_sequence


@pytest.fixture(autouse=True)
def _keep_threads():
    """--quick sets torch threads to 1; give the next tests their setting back."""
    n = torch.get_num_threads()
    yield
    torch.set_num_threads(n)


def _text_json(path, **tm):
    """A ``hoflow evaluate --evaluator`` report with the given ``text_motion`` entries."""
    base = {"num_sequences": 64, "R_precision_top1": 0.125, "R_precision_top2": 0.25,
            "R_precision_top3": 0.375, "FID": 0.75, "MM_Dist": 1.25, "Diversity": 1.5,
            "MultiModality": 0.5, "action_accuracy": 0.875,
            "reference": {"source": "/w/store", "split": "test", "num_sequences": 88},
            "action_accuracy_per_intent": {"lift": {"accuracy": 0.5, "n": 4},
                                           "pour": {"accuracy": 1.0, "n": 2}}}
    path.write_text(json.dumps({"text_motion": {**base, **tm}}))
    return path


def test_text_table_cells(tmp_path):
    gt = _text_json(tmp_path / "gt.json", num_sequences=88, R_precision_top1=0.5,
                    action_accuracy=1.0, FID=0.03125,
                    reference={"source": "/w/store", "split": "train", "num_sequences": 200})
    r4 = _text_json(tmp_path / "r4.json")
    nofid = _text_json(tmp_path / "n.json", FID=None, reference=None)
    folder = _text_json(tmp_path / "f.json", reference={"source": "/w/ref_motions",
                                                        "split": None})
    t = QT.text_table({"GT": gt, "R4": r4, "R1": "R1: not available (x)", "no ref": nofid,
                       "files": folder},
                      hands={"GT": (88, 88), "R4": (62, 64), "no ref": "- (one hand set: right)"})
    lines = str(t).splitlines()
    assert lines[0].startswith("| method | n | R@1 (%) |") and \
        lines[0].endswith("| Acc (%) | hand set match (%) |")
    assert lines[2] == ("| GT | 88 | 50.0 | 25.0 | 37.5 | 0.0312 | GT train (floor) | 1.25 | "
                        "1.5 | 0.5 | 100.0 | 100.0 (88/88) |")
    assert lines[3] == ("| R4 | 64 | 12.5 | 25.0 | 37.5 | 0.75 | GT test | 1.25 | 1.5 | 0.5 | "
                        "87.5 | 96.9 (62/64) |")     # 62/64 = 96.875 %
    assert lines[4] == "| R1 |" + " - |" * 10 + " R1: not available (x) |"
    assert lines[5].split(" | ")[5:7] == ["-", "-"]           # no reference: no FID
    assert lines[5].endswith("| - (one hand set: right) |")
    assert lines[6].split(" | ")[6] == "ref_motions" and lines[6].endswith("| - |")


def test_intent_table_union_of_intents(tmp_path):
    a = _text_json(tmp_path / "a.json")
    b = _text_json(tmp_path / "b.json", action_accuracy_per_intent={
        "shake": {"accuracy": 0.25, "n": 8}})
    lines = str(QT.intent_table({"A": a, "B": b, "C": "not requested"})).splitlines()
    assert lines[0] == "| method | lift | pour | shake |"
    assert lines[2:] == ["| A | 50.0 (4) | 100.0 (2) | - |", "| B | - | - | 25.0 (8) |"]
    assert "(no labelled motion)" in str(QT.intent_table({"C": "x"}))


def test_paper_rows_with_refine_and_refinement_note(tmp_path):
    def ev(name, label, iv):
        p = tmp_path / f"{name}.json"
        p.write_text(json.dumps({"refinement": label, "datasets": {"all": {
            "num_sequences": 4, "IV_r": iv, "Phy": 0.5}}}))
        return p
    evals = {"R4 (full model)": {"exact": ev("r4", "raw", 8.0), "latenthoi": ev("r4l", "raw", 9)},
             Q.REFINED: {"exact": ev("rr", "refined", 2.0), "latenthoi": ev("rrl", "refined", 3)}}
    lines = str(Q.paper_table(evals)).splitlines()
    assert [ln.split(" | ")[:4] for ln in lines[2:]] == [
        ["| R4 (full model)", "exact", "4", "8"], ["| R4 (full model)", "latenthoi", "4", "9"],
        ["| R4 + refine", "exact", "4", "2"], ["| R4 + refine", "latenthoi", "4", "3"]]
    note = QT.refinement_note({**evals, "R1": {"exact": "not available"}})
    assert note.endswith("R4 (full model): raw; R4 + refine: refined; R1: -")


def test_data_hands_note(tmp_path):
    m = tmp_path / "manifest.json"
    m.write_text(json.dumps({"config": {"hands": "mix"},
                             "hand_sets": {"right": 5, "both": 2, "left": 1}}))
    from collections import Counter
    note = QT.data_hands_note(m, {"test": Counter(right=2, both=1)})
    assert note == ("synthetic data: hoflow data synth --hands mix (sequences: both 2, left 1, "
                    "right 5); store test: both 1, right 2")
    m.write_text(json.dumps({"config": {}, "hand_sets": {"right": 3}}))   # before --hands
    assert "--hands right (written before --hands existed)" in QT.data_hands_note(m)
    assert "unknown (no manifest)" in QT.data_hands_note(tmp_path / "none.json")


def test_hand_match_against_pair_truth(tmp_path):
    box = trimesh.creation.box(extents=(0.06, 0.05, 0.1))
    obj = ObjectInfo.from_mesh("box", box.vertices, box.faces, seed=0)
    w = StoreWriter(tmp_path / "s", dataset="test", frames=F, shard_size=8)
    w.add("train", record_from_sequence(tiny_sequence(0, obj)))
    kinds = [("lift the box", "right"), ("lift the box with your left hand", "left"),
             ("lift the box with both hands", "both")]

    def seq(k, text, kind):
        s = tiny_sequence(k, obj, left=kind != "right")
        if kind == "left":
            s = replace(s, hands={"left": s.hands["left"]})
        return replace(s, text=text)
    for k, (text, kind) in enumerate(kinds):
        w.add("test", record_from_sequence(seq(k, text, kind)))
    w.close()
    out = tmp_path / "samples"
    out.mkdir()
    # pair 0 right (match), pair 1 both instead of left (miss), pair 2 both twice (match x2),
    # and a prompt no test pair has (not counted)
    for i, (text, kind) in enumerate([(kinds[0][0], "right"), (kinds[1][0], "both"),
                                      (kinds[2][0], "both"), (kinds[2][0], "both"),
                                      ("shake the box", "right")]):
        seq(10 + i, text, kind).save(out / f"{i:03d}.npz")
    assert Q.hand_match(tmp_path / "s", out) == (3, 4)
    sets = Q.store_hand_sets(tmp_path / "s")
    assert sets["train"] == {"right": 1} and sets["test"] == {"right": 1, "left": 1, "both": 1}


def test_quick_report_goes_to_the_workdir(tmp_path, monkeypatch):
    t = Table(["a"])
    t.add(["x"])
    monkeypatch.setattr(Q, "run_protocol", lambda args, b: ([("S", t)], ["a note"]))
    before = {p.name: p.stat().st_mtime_ns for p in RESULTS_DIR.glob("quality*.md")}
    assert Q.main(["--quick", "--workdir", str(tmp_path / "w")]) == 0
    text = (tmp_path / "w" / "quality_quick.md").read_text()
    assert "QUICK SMOKE RUN" in text and "| x |" in text and "- a note" in text
    assert {p.name: p.stat().st_mtime_ns for p in RESULTS_DIR.glob("quality*.md")} == before
    assert Q.main(["--workdir", str(tmp_path / "f"), "--results-dir", str(tmp_path / "r")]) == 0
    assert (tmp_path / "r" / "quality.md").exists()           # a full run: where it is told


def test_missing_store_or_vae_is_a_one_line_error(tmp_path):
    from benchmarks.quality import main

    with pytest.raises(SystemExit, match="--store .*store.json"):
        main(["--workdir", str(tmp_path / "w"), "--store", str(tmp_path / "none")])
    with pytest.raises(SystemExit, match="--vae .*checkpoint"):
        main(["--workdir", str(tmp_path / "w"), "--vae", str(tmp_path / "none.pt")])
    assert not (tmp_path / "w").exists()      # refused before anything is written
