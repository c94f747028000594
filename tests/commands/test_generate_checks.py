"""``hoflow generate`` / ``hoflow demo`` check every input before the model loads, name their
outputs without collisions, never replace a user's file, and leave no empty --out behind.

The model is replaced by :class:`fixtures.bad_inputs.FakePipe` (or by a loader that fails the
test if called), so these tests run the command's own logic in milliseconds.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import pytest

from fixtures.bad_inputs import FakePipe, write_box
from hoflow.cli import main

FAST = ["--no-view", "--no-metrics"]


@pytest.fixture
def no_model(monkeypatch):
    """Fail the test if the model is loaded: every check must come before it."""
    from hoflow.pipeline import Pipeline

    def load(*a, **k):
        raise AssertionError("the model was loaded before the inputs were checked")
    monkeypatch.setattr(Pipeline, "from_pretrained", classmethod(lambda cls, *a, **k: load()))


@pytest.fixture
def box(tmp_path) -> Path:
    return write_box(tmp_path / "box.obj")


def _err_line(capsys, *needles) -> str:
    err = capsys.readouterr().err
    assert "Traceback" not in err, err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    for n in needles:
        assert str(n) in lines[0], (n, lines[0])
    return lines[0]


def _gen(box, out, *extra) -> list[str]:
    return ["generate", "--text", "lift the box", "--object", str(box), "--out", str(out),
            *extra]


# --------------------------------------------------------------------------- before the model

def test_bad_inputs_fail_fast_without_loading_the_model(no_model, box, tmp_path, capsys):
    write_box(tmp_path / "mm.obj", (80.0, 60.0, 100.0))
    write_box(tmp_path / "tiny.obj", (0.001, 0.001, 0.001))
    (tmp_path / "empty.obj").write_text("# nothing\n")
    (tmp_path / "afile").write_text("mine")
    (tmp_path / "nomano").mkdir()
    out = tmp_path / "o"
    cases = [
        (["--object", str(tmp_path / "nope.obj")], "nope.obj"),
        (["--object", str(tmp_path / "mm.obj")], "--scale 0.001"),
        (["--object", str(tmp_path / "tiny.obj")], "1-60 cm"),
        (["--object", str(tmp_path / "empty.obj")], "empty.obj"),
        (["--object", str(box), "--hand", "mano"], "--mano-dir"),
        (["--object", str(box), "--hand", "mano", "--mano-dir", str(tmp_path / "nomano")],
         "MANO_RIGHT.pkl"),
        (["--object", str(box), "--out", str(tmp_path / "afile")], "existing file"),
        (["--object", str(box), "--out", "/proc/hoflow_out"], "writable"),
        (["--object", str(box), "--out", "/proc/hoflow_new/sub"], "writable"),
        (["--object", str(box), "--checkpoint", str(tmp_path / "missing.pt")], "missing.pt"),
    ]
    for extra, needle in cases:
        t0 = time.perf_counter()
        assert main(["generate", "--text", "lift it", "--out", str(out)] + extra) == 2, extra
        assert time.perf_counter() - t0 < 1.5, extra
        _err_line(capsys, needle)
        assert not out.exists()
    assert (tmp_path / "afile").read_text() == "mine"


def test_demo_checks_before_loading_the_model(no_model, tmp_path, capsys):
    (tmp_path / "afile").write_text("x")
    assert main(["demo", "--out", str(tmp_path / "afile")]) == 2
    _err_line(capsys, "--out")
    assert main(["demo", "--out", str(tmp_path / "d"), "--hand", "mano"]) == 2
    _err_line(capsys, "--mano-dir")
    assert main(["demo", "--out", str(tmp_path / "d"), "--text", "  "]) == 2
    _err_line(capsys, "--text")
    assert not (tmp_path / "d").exists()


@pytest.mark.parametrize("command", ["generate", "demo"])
@pytest.mark.parametrize("args, option", [
    (["--steps", "-3"], "--steps"), (["--steps", "0"], "--steps"),
    (["--ode-steps", "0"], "--ode-steps"), (["--ode-steps", "-1"], "--ode-steps"),
    (["--seed", "1180591620717411303424"], "--seed"), (["--seed", "-1"], "--seed"),
    (["--num-samples", "0"], "--num-samples"), (["--num-samples", "10000"], "--num-samples"),
    (["--cfg", "nan"], "--cfg"), (["--cfg", "inf"], "--cfg"), (["--cfg", "-1"], "--cfg"),
    (["--frames", "7"], "--frames"), (["--frames", "0"], "--frames"),
    (["--frames", "-8"], "--frames")])
def test_sampling_options_are_checked_while_parsing(command, args, option, no_model, box,
                                                    tmp_path, capsys):
    base = _gen(box, tmp_path / "o") if command == "generate" else [
        "demo", "--out", str(tmp_path / "o")]
    with pytest.raises(SystemExit) as e:
        main(base + args)
    assert e.value.code == 2
    line = _err_line(capsys, f"argument {option}:")
    if option == "--ode-steps":
        assert "argument --steps" not in line


def test_scale_must_be_positive(no_model, box, tmp_path, capsys):
    with pytest.raises(SystemExit):
        main(_gen(box, tmp_path / "o", "--scale", "0"))
    _err_line(capsys, "argument --scale")


def test_library_sampling_checks_name_the_option():
    from hoflow.errors import InputError
    from hoflow.utils.checks import check_sampling

    check_sampling(4, 0, 18, 4, 1.5, 160)
    for kw, name in (({"iterations": 0}, "--steps"), ({"steps": 0}, "--ode-steps"),
                     ({"cfg": float("nan")}, "--cfg"), ({"seed": 2 ** 70}, "--seed"),
                     ({"num_samples": 0}, "--num-samples"), ({"frames": 6}, "--frames")):
        with pytest.raises(InputError, match=name):
            check_sampling(**kw)


# --------------------------------------------------------------------------- names and --force

def test_output_names_never_collide(fake, tmp_path, monkeypatch, capsys):
    from hoflow.metrics import evaluate as ev

    monkeypatch.setattr(ev.SequenceEvaluator, "evaluate", lambda self, seq: (
        {"CR": 0.1, "ID": 0.2, "IV": 0.3, "Phy": 0.5}, None))
    a, b = write_box(tmp_path / "a" / "model.obj"), write_box(tmp_path / "b" / "model.obj")
    box = write_box(tmp_path / "box.obj")
    long = "pick up the red box and place it onto the shelf, "
    rows = [("lift it", a), ("lift it", b), (long + "slowly", box), (long + "quickly", box),
            ("подними коробку", box), ("拿起盒子", box), ("lift it", a)]
    csv = tmp_path / "p.csv"
    csv.write_text("text,mesh\n" + "".join(f'"{t}",{m}\n' for t, m in rows), encoding="utf-8")
    out = tmp_path / "out"
    assert main(["generate", "--prompts", str(csv), "--out", str(out), "--no-view"]) == 0
    summary = json.loads((out / "metrics.json").read_text())
    files = [r["file"] for r in summary["metrics"]]
    assert len(files) == len(set(files)) == len(rows)
    assert len(set(summary["files"])) == len(rows)
    assert sorted(p.name for p in out.glob("*.npz")) == sorted(files)
    # each file holds its own request: prompt and mesh
    from hoflow.data.sequence import Sequence
    texts = sorted(Sequence.load(out / f).text for f in files)
    assert texts == sorted(t for t, _ in rows)
    # the same run again with --force replaces exactly its own files
    assert main(["generate", "--prompts", str(csv), "--out", str(out), "--no-view",
                 "--force"]) == 0
    assert sorted(p.name for p in out.glob("*.npz")) == sorted(files)


def test_force_replaces_only_hoflow_outputs(fake, box, tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    assert main(_gen(box, out, *FAST)) == 0
    assert main(_gen(box, out, *FAST)) == 2                  # exists, no --force
    _err_line(capsys, "--force")
    assert main(_gen(box, out, *FAST, "--force")) == 0
    assert (out / "notes.txt").read_text() == "mine"
    # a user's file that happens to have an output's name survives even --force
    (out / "lift_the_box_box_0.npz").write_text("my data")
    assert main(_gen(box, out, *FAST, "--force")) == 2
    _err_line(capsys, "lift_the_box_box_0.npz", "not a hoflow output")
    assert (out / "lift_the_box_box_0.npz").read_text() == "my data"
    (out / "lift_the_box_box_0.npz").unlink()
    (out / "index.html").write_text("<html>my page</html>")
    assert main(_gen(box, out, "--no-metrics", "--force")) == 2
    assert (out / "index.html").read_text() == "<html>my page</html>"


def test_failed_generate_leaves_no_empty_out_folder(monkeypatch, box, tmp_path, capsys):
    import tempfile

    from hoflow.errors import InputError
    from hoflow.pipeline import Pipeline

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))  # the saved traceback goes here
    out = tmp_path / "new" / "out"
    for fail, code in ((InputError("--frames", None, "a multiple of 4 up to 160"), 2),
                       (RuntimeError("sampler exploded"), 1), (KeyboardInterrupt(), 130)):
        monkeypatch.setattr(Pipeline, "from_pretrained",
                            classmethod(lambda cls, *a, f=fail, **k: FakePipe(fail=f)))
        assert main(_gen(box, out, *FAST)) == code
        err = capsys.readouterr().err
        assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
        if code == 1:  # an unexpected error: one line with the stage it happened in
            assert "unexpected error while sampling: RuntimeError: sampler exploded" in err
        assert not (tmp_path / "new").exists()


# --------------------------------------------------------------------------- prompt files

def test_prompt_file_messages_and_skip_bad(fake, box, tmp_path, capsys):
    write_box(tmp_path / "mm.obj", (80.0, 60.0, 100.0))
    jl = tmp_path / "p.jsonl"
    jl.write_text('{"text": "a", "mesh": "box.obj"}\n{"text": "b" "mesh": "box.obj"}\n[1]\n')
    assert main(["generate", "--prompts", str(jl), "--out", str(tmp_path / "o")] + FAST) == 2
    _err_line(capsys, "line 2", "invalid JSON")
    csv = tmp_path / "p.csv"
    csv.write_text("text,mesh\nlift the box,box.obj\nlift the big box,mm.obj\n")
    assert main(["generate", "--prompts", str(csv), "--out", str(tmp_path / "o")] + FAST) == 2
    _err_line(capsys, "row 3", "mm.obj", "--scale 0.001")
    assert main(["generate", "--prompts", str(csv), "--out", str(tmp_path / "o"), "--skip-bad"]
                + FAST) == 0
    assert "skipped" in capsys.readouterr().err
    assert [p.name for p in (tmp_path / "o").glob("*.npz")] == ["lift_the_box_box_0.npz"]


# --------------------------------------------------------------------------- metrics.json

def test_metrics_json_carries_the_evaluators_notes(fake, box, tmp_path, monkeypatch, capsys):
    from hoflow.metrics import evaluate as ev

    notes = {"IV_method": "voxel", "approximate": True, "mesh_repairs": ["merged 2 vertices"]}
    calls = []

    def evaluate(self, seq):
        calls.append(1)
        if len(calls) == 2:
            raise RuntimeError("not manifold")
        return {"CR": 0.1, "ID": 0.2, "IV": 0.3, "Phy": 0.5, **notes}, None
    monkeypatch.setattr(ev.SequenceEvaluator, "evaluate", evaluate)
    out = tmp_path / "o"
    # raw output: one evaluation per file (refined runs: tests/commands/test_refine_cli.py)
    rc = main(_gen(box, out, "--no-view", "--num-samples", "2", "--no-refine"))
    rows = json.loads((out / "metrics.json").read_text())["metrics"]
    assert rows[0] == {"file": "lift_the_box_box_0.npz", "CR": 0.1, "ID": 0.2, "IV": 0.3,
                       "Phy": 0.5, **notes}
    # one file's metrics failing: reported, the rest kept, non-zero exit, no traceback
    assert rows[1]["file"] == "lift_the_box_box_1.npz" and "not manifold" in rows[1]["error"]
    assert rc == 1 and len(list(out.glob("*.npz"))) == 2
    assert "Traceback" not in capsys.readouterr().err
    # an evaluator without the notes (before slice A's change) still works
    calls.clear()
    monkeypatch.setattr(ev.SequenceEvaluator, "evaluate", lambda self, seq: (
        {"CR": 0.1, "ID": 0.2, "IV": 0.3, "Phy": 0.5}, None))
    assert main(_gen(box, out, "--no-view", "--force")) == 0
    row = json.loads((out / "metrics.json").read_text())["metrics"][0]
    assert "IV_method" not in row and "IV_method" not in row["raw"]


def test_hand_models_load_before_sampling(monkeypatch, box, tmp_path, capsys):
    """A MANO file that is present but broken fails before sampling, and writes nothing."""
    from hoflow.pipeline import Pipeline

    pipe = FakePipe()
    monkeypatch.setattr(Pipeline, "from_pretrained", classmethod(lambda cls, *a, **k: pipe))
    mano = tmp_path / "mano"
    mano.mkdir()
    (mano / "MANO_RIGHT.pkl").write_bytes(b"not a pickle")
    assert main(_gen(box, tmp_path / "o", "--hand", "mano", "--mano-dir", str(mano))) == 2
    assert "Traceback" not in capsys.readouterr().err
    assert pipe.calls == [] and not (tmp_path / "o").exists()



# --------------------------------------------------------------------------- the library call

def test_write_outputs_is_a_library_call_with_a_typed_result(box, tmp_path, monkeypatch):
    """The output writing behind generate / demo / sample takes plain keyword options."""
    from hoflow.metrics import evaluate as ev
    from hoflow.pipeline.outputs import GenerationRun, output_paths, write_outputs

    monkeypatch.setattr(ev.SequenceEvaluator, "evaluate", lambda self, seq: (
        {"CR": 0.1, "ID": 0.2, "IV": 0.3, "Phy": 0.5}, None))
    pipe, out = FakePipe(), tmp_path / "o"
    run = write_outputs(pipe, [("lift the box", str(box))], out, num_samples=2, seed=5,
                        steps=3, ode_steps=2, view=False, progress=False)
    assert isinstance(run, GenerationRun)
    assert [f.name for f in run.files] == ["lift_the_box_box_0.npz", "lift_the_box_box_1.npz"]
    assert run.sequences == 2 and run.viewer is None and run.failed == []
    assert [r["file"] for r in run.metrics] == [f.name for f in run.files]
    (requests, k, kw), = pipe.calls
    assert k == 2 and (kw["iterations"], kw["steps"]) == (3, 2)
    from hoflow.data.sequence import Sequence
    assert Sequence.load(run.files[1]).metadata["seed"] == 5
    summary = json.loads((out / "metrics.json").read_text())
    assert summary == json.loads(json.dumps(run.summary()))
    assert not (out / "index.html").exists()
    # the planned names are what the command checks before loading the model
    assert output_paths(out, ["lift_the_box_box"], 2, view=False, force=True) == [run.files]
    with pytest.raises(Exception, match="--force"):
        write_outputs(pipe, [("lift the box", str(box))], out, num_samples=2, view=False)
