"""Refinement through ``hoflow generate`` / ``demo`` / ``sample``: on by default, ``--no-refine``
writes the raw model output, ``--refine-steps`` sets its iterations, metrics.json holds the
refined and the raw metrics side by side, and ``hoflow evaluate`` says which motion it measured.

The model is :class:`fixtures.bad_inputs.FakePipe` (its ``refine`` moves every hand 1 mm along
+x), and the evaluator is replaced by one whose numbers are read off the hand translation, so
the rows show which sequence (raw or refined) each number came from. The real refinement
through the real pipeline: tests/pipeline/test_refine_default.py.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from fixtures.bad_inputs import FakePipe, small_sequence, write_box
from hoflow.cli import main
from hoflow.data.sequence import Sequence


@pytest.fixture
def transl_metrics(monkeypatch):
    """IV = 1000 x the mean hand x translation (mm), so raw and refined rows differ by 1."""
    from hoflow.metrics import evaluate as ev

    def evaluate(self, seq):
        x = 1000.0 * float(seq.hands["right"].transl[:, 0].mean())
        return {"CR": 0.5, "ID": 0.1, "IV": x, "Phy": 1.0, "IV_method": "boolean"}, None
    monkeypatch.setattr(ev.SequenceEvaluator, "evaluate", evaluate)


@pytest.fixture
def box(tmp_path) -> Path:
    return write_box(tmp_path / "box.obj")


def _gen(box, out, *extra) -> list[str]:
    return ["generate", "--text", "lift the box", "--object", str(box), "--out", str(out),
            "--no-view", *extra]


def _one_error_line(capsys, *needles) -> str:
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert "Traceback" not in err and len(lines) == 1, err
    for n in needles:
        assert n in lines[0], (n, lines[0])
    return lines[0]


def test_generate_refines_by_default(fake, transl_metrics, box, tmp_path, capsys):
    from hoflow.config import RefineConfig

    out = tmp_path / "o"
    assert main(_gen(box, out, "--num-samples", "2")) == 0
    printed = capsys.readouterr().out
    (cfg, seed, n), = fake.refine_calls              # one batched call over both samples
    assert cfg == RefineConfig() and n == 2 and seed == 0
    raw = small_sequence(text="lift the box")
    for k in (0, 1):
        seq = Sequence.load(out / f"lift_the_box_box_{k}.npz")
        meta = seq.metadata["refine"]
        assert meta["iterations"] == RefineConfig().iterations and "summary" in meta
        assert RefineConfig.from_metadata(meta) == RefineConfig()
        np.testing.assert_allclose(seq.hands["right"].transl,
                                   raw.hands["right"].transl + [FakePipe.SHIFT, 0, 0],
                                   atol=1e-7)
    summary = json.loads((out / "metrics.json").read_text())
    assert summary["refined"] is True and summary["refine"] == RefineConfig().to_dict()
    # the refinement's wall time (not the files' own times added up: they may overlap)
    assert FakePipe.REFINE_WALL <= summary["refine_seconds"] < FakePipe.REFINE_WALL + 1.0
    assert summary["refine_seconds_per_sequence"] == pytest.approx(
        summary["refine_seconds"] / 2)
    row = summary["metrics"][0]
    # the refined file's metrics, and the raw output's beside them (1 mm = 1 unit apart)
    raw_x = 1000.0 * float(raw.hands["right"].transl[:, 0].mean())
    assert row["IV"] == pytest.approx(raw_x + 1.0, abs=1e-3)
    assert row["raw"]["IV"] == pytest.approx(raw_x, abs=1e-3)
    assert set(row["raw"]) == {"CR", "ID", "IV", "Phy", "IV_method"}
    assert row["refine_seconds"] == pytest.approx(0.01)
    assert "lift_the_box_box_0.npz: raw -> refined:" in printed
    assert f"IV {raw_x:.2f} -> {raw_x + 1:.2f} cm^3" in printed
    assert "penetration 0.10 -> 0.10 cm" in printed and "refined in" in printed


def test_no_refine_writes_the_raw_output(fake, transl_metrics, box, tmp_path, capsys):
    out = tmp_path / "o"
    assert main(_gen(box, out, "--no-refine")) == 0
    assert fake.refine_calls == [] and fake.hands_loaded == 0
    assert "raw, not refined" in capsys.readouterr().out
    seq = Sequence.load(out / "lift_the_box_box_0.npz")
    raw = small_sequence(text="lift the box")
    assert seq.metadata["refine"] is False
    np.testing.assert_array_equal(seq.hands["right"].transl, raw.hands["right"].transl)
    np.testing.assert_array_equal(seq.object_pose, raw.object_pose)
    summary = json.loads((out / "metrics.json").read_text())
    assert summary["refined"] is False and summary["refine"] is None
    assert summary["refine_seconds"] == 0 and "raw" not in summary["metrics"][0]


def test_refine_steps_sets_the_iterations(fake, box, tmp_path):
    from hoflow.config import RefineConfig

    assert main(_gen(box, tmp_path / "o", "--refine-steps", "7", "--no-metrics")) == 0
    (cfg, _, _), = fake.refine_calls
    assert cfg == RefineConfig(iterations=7)
    seq = Sequence.load(tmp_path / "o" / "lift_the_box_box_0.npz")
    assert seq.metadata["refine"]["iterations"] == 7


def test_refine_set_passes_any_setting(fake, box, tmp_path):
    from hoflow.config import RefineConfig

    assert main(_gen(box, tmp_path / "o", "--refine-set", "w_contact_shallow=30",
                     "--refine-set", "iterations=12", "--no-metrics")) == 0
    (cfg, _, _), = fake.refine_calls
    assert cfg == RefineConfig(w_contact_shallow=30.0, iterations=12)
    seq = Sequence.load(tmp_path / "o" / "lift_the_box_box_0.npz")
    assert seq.metadata["refine"]["w_contact_shallow"] == 30.0


@pytest.mark.parametrize("command", ["generate", "demo"])
@pytest.mark.parametrize("item, needle", [("nope=1", "nope"), ("iterations", "KEY=VALUE"),
                                          ("w_contact_shallow=-3", "w_contact_shallow")])
def test_bad_refine_set_is_one_line_error_before_the_model_loads(command, item, needle, box,
                                                                 tmp_path, capsys, monkeypatch):
    from hoflow.pipeline import Pipeline

    def no_load(cls, *a, **k):
        raise AssertionError("the model was loaded")
    monkeypatch.setattr(Pipeline, "from_pretrained", classmethod(no_load))
    base = {"generate": _gen(box, tmp_path / "o"),
            "demo": ["demo", "--out", str(tmp_path / "o"), "--no-view"]}[command]
    assert main(base + ["--refine-set", item]) != 0
    _one_error_line(capsys, "--refine-set", needle)
    assert not (tmp_path / "o").exists()


def test_library_call_takes_refine_settings(box, tmp_path):
    from hoflow.config import RefineConfig
    from hoflow.errors import InputError
    from hoflow.pipeline.outputs import write_outputs

    pipe = FakePipe()
    run = write_outputs(pipe, [("lift the box", str(box))], tmp_path / "a", view=False,
                        metrics=False, progress=False, refine={"iterations": 3, "lr": 0.002})
    assert pipe.refine_calls[0][0] == RefineConfig(iterations=3, lr=0.002)
    assert run.refined and run.refine["iterations"] == 3 and run.refine_seconds == [0.01]
    run = write_outputs(pipe, [("lift the box", str(box))], tmp_path / "b", view=False,
                        metrics=False, progress=False, refine=False)
    assert not run.refined and len(pipe.refine_calls) == 1
    for bad, needle in (({"iterations": -1}, "iterations"), ({"step": 3}, "step"),
                        ("yes", "refine")):
        with pytest.raises(InputError, match=needle):
            write_outputs(pipe, [("lift the box", str(box))], tmp_path / "c", view=False,
                          metrics=False, progress=False, refine=bad)
    assert not (tmp_path / "c").exists()


@pytest.mark.parametrize("command", ["generate", "demo", "sample"])
@pytest.mark.parametrize("args, needle", [
    (["--refine-steps", "0"], "argument --refine-steps: expected an integer between 1 and"),
    (["--refine-steps", "-2"], "argument --refine-steps: expected an integer between 1 and"),
    (["--refine-steps", "ten"], "argument --refine-steps: expected an integer"),
    (["--refine-steps", "2.5"], "argument --refine-steps: expected an integer"),
    (["--refine-steps", "99999999"], "argument --refine-steps: expected an integer between"),
    (["--no-refine", "--refine-steps", "5"], "not allowed with argument --no-refine"),
    (["--no-refine", "--refine-set", "lr=0.01"], "not allowed with argument --no-refine")])
def test_bad_refine_options_are_one_line_errors(command, args, needle, box, tmp_path, capsys):
    base = {"generate": _gen(box, tmp_path / "o"), "demo": ["demo", "--out", str(tmp_path)],
            "sample": ["sample", "--data", str(tmp_path), "--out", str(tmp_path / "o"),
                       "--checkpoint", "x.pt"]}[command]
    with pytest.raises(SystemExit) as e:
        main(base + args)
    assert e.value.code == 2
    _one_error_line(capsys, needle)
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("command", ["generate", "demo", "sample"])
def test_help_describes_refinement(command, capsys):
    with pytest.raises(SystemExit) as e:
        main([command, "--help"])
    assert e.value.code == 0
    text = capsys.readouterr().out
    assert "--no-refine" in text and "--refine-steps" in text and "examples:" in text


def test_evaluate_says_which_motion_it_measured(fake, box, tmp_path, monkeypatch, capsys):
    """The table's first line and the report name refined / raw / mixed / not recorded."""
    import hoflow.hands
    from hoflow.metrics.evaluate import refine_state

    from _hands import SphereHand  # a cheap hand model: the labels, not the numbers, matter
    monkeypatch.setattr(hoflow.hands, "load_hand",
                        lambda kind="builtin", side="right", mano_dir=None: SphereHand(side))
    assert main(_gen(box, tmp_path / "ref", "--no-metrics")) == 0
    assert main(_gen(box, tmp_path / "raw", "--no-metrics", "--no-refine")) == 0
    old = small_sequence()
    old.metadata.pop("refine", None)
    old.save(tmp_path / "old" / "old.npz")
    capsys.readouterr()
    cases = [([tmp_path / "ref"], "refined", "motion: refined"),
             ([tmp_path / "raw"], "raw", "motion: raw model output"),
             ([tmp_path / "old"], "not recorded", "motion: refinement not recorded"),
             ([tmp_path / "ref", tmp_path / "raw"], "mixed", "motion: mixed (1 refined, 1 raw)")]
    for i, (paths, label, line) in enumerate(cases):
        out = tmp_path / f"e{i}.json"
        assert main(["evaluate", *map(str, paths), "--out", str(out), "--no-progress"]) == 0
        text = capsys.readouterr().out
        assert text.splitlines()[0] == line or text.splitlines()[0].startswith(line), text
        rep = json.loads(out.read_text())
        assert rep["refinement"] == label
        states = {Path(r["path"]).parent.name: r["refined"] for r in rep["sequences"]}
        assert states == {p.name: {"ref": True, "raw": False, "old": None}[p.name]
                          for p in paths}
    assert refine_state({"refine": {"iterations": 1}}) is True
    assert refine_state({"refine": False}) is False and refine_state({}) is None
