"""Training the evaluator on a tiny store (tiny preset, hash text encoder, a few steps): resume,
checkpoint round trip, ``hoflow evaluate --evaluator`` keys and units, bad inputs."""

import json

import numpy as np
import pytest
import torch

from hoflow.cli import main
from hoflow.data.store import StoreWriter, record_from_sequence
from hoflow.evaluator.checkpoint import EvaluatorCheckpoint
from hoflow.evaluator.evaluate import Evaluator, read_motions
from hoflow.training.evaluator import train_evaluator
from hoflow.training.loop import Trainer

from _tiny_store import F, tiny_sequence, tiny_train_config

INTENTS = ("lift", "pour", "shake")


def _objects():
    import trimesh
    from hoflow.data.sequence import ObjectInfo
    box = trimesh.creation.box(extents=(0.06, 0.05, 0.1))
    ball = trimesh.creation.icosphere(subdivisions=2, radius=0.035)
    return [ObjectInfo.from_mesh("box", box.vertices, box.faces, seed=0),
            ObjectInfo.from_mesh("ball", ball.vertices, ball.faces, seed=1)]


def _seqs(n, start=0, labelled=True):
    objs, out = _objects(), []
    for k in range(start, start + n):
        s = tiny_sequence(k, objs[k % 2], left=(k % 4 == 3))
        if labelled:
            s.metadata["intent"] = INTENTS[k % 3]
            s.text = f"{INTENTS[k % 3]} the {s.object.name}"
        else:
            s.text = f"hold the {s.object.name}"      # no synthetic template: no label
        s.metadata["dataset"] = "toy"
        out.append(s)
    return out


def _store(path, labelled=True):
    w = StoreWriter(path, dataset="test", frames=F, shard_size=8)
    for s in _seqs(9, 0, labelled):
        w.add("train", record_from_sequence(s))
    for s in _seqs(4, 9, labelled):
        w.add("test", record_from_sequence(s))
    w.close()
    return path


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    root = tmp_path_factory.mktemp("evaluator")
    store = _store(root / "store")
    cfg = tiny_train_config(steps=12, ckpt_every=6, batch_size=4)
    train_evaluator(store, root / "run", "tiny", train=cfg, progress=False)
    return root, store, cfg


def test_resume_continues_bit_for_bit(trained, tmp_path, monkeypatch):
    root, store, cfg = trained
    real = Trainer.train_step

    def crash(self, step):
        if step == 9:
            raise KeyboardInterrupt
        return real(self, step)
    monkeypatch.setattr(Trainer, "train_step", crash)
    with pytest.raises(KeyboardInterrupt):
        train_evaluator(store, tmp_path / "run", "tiny", train=cfg, progress=False)
    monkeypatch.setattr(Trainer, "train_step", real)
    assert EvaluatorCheckpoint.from_file(tmp_path / "run" / "last.pt").step == 6
    train_evaluator(store, tmp_path / "run", "tiny", train=cfg, resume=True, progress=False)
    a = torch.load(root / "run" / "last.pt", weights_only=True)
    b = torch.load(tmp_path / "run" / "last.pt", weights_only=True)
    assert b["step"] == 12
    for k, v in a["model"].items():
        assert torch.equal(v, b["model"][k]), k
    steps = [int(r.split(",")[0]) for r in (tmp_path / "run" / "log.csv").read_text()
             .splitlines()[1:]]
    assert steps == list(range(1, 13))


def test_checkpoint_round_trip(trained, tmp_path):
    root, store, _ = trained
    run = EvaluatorCheckpoint.from_file(root / "run" / "last.pt")
    assert run.intents == sorted(INTENTS) and run.config.text_encoder == "hash"
    assert len(run.feature_mean) == run.config.feature_dim == 137
    run.save(tmp_path / "copy.pt")
    again = EvaluatorCheckpoint.from_file(tmp_path / "copy.pt")
    assert again.config == run.config and again.intents == run.intents
    assert all(torch.equal(v, again.weights[k]) for k, v in run.weights.items())
    # the run's float16 inference copy embeds as the float32 run does (fp16 rounding)
    items = read_motions([store], "test")
    m32, t32, p32 = Evaluator(run).embed(items)
    m16, t16, p16 = Evaluator.load(root / "run" / "evaluator.pt").embed(items)
    assert np.abs(m32 - m16).max() < 2e-2 and np.abs(t32 - t16).max() < 2e-2
    np.testing.assert_allclose(np.linalg.norm(m32, axis=1), 1.0, atol=1e-5)
    rep = json.loads((root / "run" / "heldout.json").read_text())
    assert rep["num_sequences"] == 4 and rep["reference"]["split"] == "train"
    assert 0 <= rep["R_precision_top1"] <= rep["R_precision_top3"] <= 1


def test_evaluate_cli_adds_text_motion_keys(trained, tmp_path, capsys):
    root, store, _ = trained
    d = tmp_path / "motions"
    d.mkdir()
    for k, s in enumerate(_seqs(4, 20)):
        s.save(d / f"m{k}.npz")
    ck = str(root / "run" / "evaluator.pt")
    out = tmp_path / "eval.json"
    assert main(["evaluate", str(d), "--evaluator", ck, "--reference", str(store),
                 "--out", str(out), "--no-progress"]) == 0
    rep = json.loads(out.read_text())
    assert {"datasets", "sequences", "protocol"} <= set(rep)     # the usual report, unchanged
    tm = rep["text_motion"]
    for key in ("R_precision_top1", "R_precision_top2", "R_precision_top3", "FID", "MM_Dist",
                "Diversity", "MultiModality", "action_accuracy"):
        assert key in tm and key in tm["units"] and key in rep["units"], key
    assert tm["units"]["R_precision_top1"] == "fraction (0-1)"
    assert tm["num_sequences"] == 4 and tm["num_labelled"] == 4 and tm["FID"] is not None
    assert tm["reference"] == {"source": str(store), "split": "test", "num_sequences": 4}
    assert "R@1 (%)" in capsys.readouterr().out
    # ground truth of a store, text-motion metrics only (FID of test vs train)
    out2 = tmp_path / "gt.json"
    assert main(["evaluate", str(store), "--split", "test", "--evaluator", ck,
                 "--evaluator-only", "--reference", str(store), "--reference-split", "train",
                 "--out", str(out2), "--no-progress"]) == 0
    gt = json.loads(out2.read_text())
    assert set(gt) == {"text_motion", "units"} and gt["text_motion"]["num_sequences"] == 4


def _one_line_error(capsys, argv, *words):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and all(w in err[0] for w in words), err


def test_bad_inputs_are_one_line(trained, tmp_path, capsys):
    root, store, _ = trained
    d = tmp_path / "m"
    d.mkdir()
    _seqs(1)[0].save(d / "a.npz")
    _one_line_error(capsys, ["evaluate", str(d), "--evaluator", str(tmp_path / "none.pt")],
                    "none.pt", "no such file")
    _one_line_error(capsys, ["evaluate", str(d), "--reference", str(store)],
                    "--reference", "--evaluator")
    _one_line_error(capsys, ["evaluate", str(store), "--evaluator", str(root / "run" /
                                                                       "evaluator.pt")],
                    "--evaluator-only")
    plain = _store(tmp_path / "plain", labelled=False)
    _one_line_error(capsys, ["train", "evaluator", "--data", str(plain), "--out",
                             str(tmp_path / "r"), "--preset", "tiny", "--max-steps", "2",
                             "--no-progress"], "intent")
