"""Bad input to `hoflow train / sample / evaluate-vae` and bad checkpoints: one line naming the
option (or file), exit 2, nothing written, and the options are checked before any data or model
is read (a missing --data / --checkpoint would otherwise be the error reported)."""

import os
import time

import pytest
import torch

from hoflow.cli import main as _cli_main

from _tiny_store import write_tiny_store  # noqa: E402


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    from hoflow.training.pose_tokens import encode_pose_store

    path = write_tiny_store(tmp_path_factory.mktemp("inputs") / "store")
    encode_pose_store(path, progress=False)   # what `train flow --variant pose` reads
    return path


def main(argv) -> int:
    """The CLI's exit code, whether the option parser (SystemExit) or the command refused."""
    try:
        return _cli_main(argv)
    except SystemExit as e:
        return e.code


def _one_line_error(capsys, *needles):
    err = capsys.readouterr().err
    lines = [ln for ln in err.strip().splitlines() if ln]
    assert len(lines) == 1 and "Traceback" not in err, err
    for n in needles:
        assert n in lines[0], (n, lines[0])
    return lines[0]


def _train(stage, out, *extra, data="/nonexistent/store"):
    argv = ["train", stage, "--data", str(data), "--out", str(out), "--preset", "tiny",
            "--device", "cpu", "--no-progress", "--batch-size", "4", *extra]
    if stage == "flow" and "--vae" not in extra:
        argv += ["--variant", "pose"]
    return main(argv)


@pytest.mark.parametrize("stage", ["vae", "flow"])
@pytest.mark.parametrize("extra, needle", [
    (["--batch-size", "0"], "--batch-size"),
    (["--lr", "nan"], "--lr"),
    (["--lr", "0"], "--lr"),
    (["--min-lr", "1"], "--min-lr"),
    (["--ckpt-every", "0"], "--ckpt-every"),
    (["--log-every", "0"], "--log-every"),
    (["--max-steps", "0"], "--max-steps"),
    (["--warmup", "-1"], "--warmup"),
    (["--ema", "2"], "--ema"),
    (["--grad-clip", "nan"], "--grad-clip"),
    (["--seed", "1180591620717411303424"], "--seed"),
    (["--device", "tpu"], "--device"),
])
def test_bad_training_options_fail_before_reading_data(stage, extra, needle, tmp_path, capsys):
    t0 = time.perf_counter()
    assert _train(stage, tmp_path / "run", *extra) == 2
    assert time.perf_counter() - t0 < 1.0
    _one_line_error(capsys, needle)
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize("stage, item, needles", [
    ("vae", "hidden_dim=abc", ["hidden_dim", "an integer", "'abc'"]),
    ("vae", "hidden_dim=-4", ["hidden_dim", "at least 1", "-4"]),
    ("vae", "loss.w_mesh=nan", ["loss.w_mesh", "finite"]),
    ("vae", "hiden=512", ["'hiden'", "hidden_dim", "VAEConfig"]),
    ("vae", "loss.w_msh=1", ["'loss.w_msh'", "w_mesh"]),
    ("vae", "frames=32", ["frames", "store"]),
    ("flow", "hiden=512", ["'hiden'", "hidden", "FlowConfig"]),
    ("flow", "hidden=abc", ["hidden", "an integer"]),
    ("flow", "hidden=-4", ["hidden", "at least 1"]),
    ("flow", "heads=5", ["hidden", "multiple of heads=5"]),
    ("flow", "cond_drop=1.5", ["cond_drop", "[0, 1]"]),
    ("flow", "num_tokens=3", ["num_tokens", "store's tokens"]),
])
def test_bad_config_overrides(store, tmp_path, capsys, stage, item, needles):
    assert _train(stage, tmp_path / "run", "--set", item, data=store) == 2
    _one_line_error(capsys, "--set", *needles)
    assert not (tmp_path / "run").exists()


@pytest.fixture(scope="module")
def vae_run(store, tmp_path_factory):
    out = tmp_path_factory.mktemp("vae_run") / "vae"
    assert main(["train", "vae", "--data", str(store), "--out", str(out), "--preset", "tiny",
                 "--device", "cpu", "--no-progress", "--batch-size", "4", "--max-steps", "2",
                 "--ckpt-every", "2", "--warmup", "1"]) == 0
    return out


def test_resume_checks(store, vae_run, tmp_path, capsys):
    capsys.readouterr()
    # a flow resume of a VAE run: the wrong kind, said in one line
    assert _train("flow", vae_run, "--resume", data=store) == 2
    _one_line_error(capsys, "last.pt", "kind", "'flow'", "'vae'")
    # a resume that would have to go backwards
    assert _train("vae", vae_run, "--resume", "--max-steps", "1", data=store) == 2
    _one_line_error(capsys, "--max-steps", "step 2")
    assert _train("vae", vae_run, "--resume", "--force", data=store) == 2
    _one_line_error(capsys, "--resume/--force")
    # no --resume, no --force: the run is kept
    before = (vae_run / "last.pt").read_bytes()
    assert _train("vae", vae_run, data=store) == 2
    _one_line_error(capsys, "already exists")
    assert (vae_run / "last.pt").read_bytes() == before
    # a longer schedule on resume is allowed, and said
    assert _train("vae", vae_run, "--resume", "--max-steps", "3", "--warmup", "1",
                  data=store) == 0
    err = capsys.readouterr().err
    assert "max_steps 2 -> 3" in err and "learning rate" in err and "Traceback" not in err
    # --out naming a file
    f = tmp_path / "file"
    f.write_text("x")
    assert _train("vae", f, data=store) == 2
    _one_line_error(capsys, "--out", "file")
    assert f.read_text() == "x"


def test_resume_without_a_run_says_it_starts_a_new_one(store, tmp_path, capsys):
    out = tmp_path / "new"
    assert _train("vae", out, "--resume", "--max-steps", "1", "--warmup", "0",
                  data=store) == 0
    captured = capsys.readouterr()
    assert "does not exist; starting a new run" in captured.err
    assert (out / "last.pt").is_file() and str(out / "last.pt") in captured.out


class _Marker:
    """Unpickling this calls os.mkdir(path): a visible side effect if code ever ran."""

    def __init__(self, path):
        self.path = str(path)

    def __reduce__(self):
        return (os.mkdir, (self.path,))


@pytest.mark.parametrize("content, needle", [
    (os.urandom(512), "not a PyTorch checkpoint"),
    (b"hello\nthis is a text file\n", "not a PyTorch checkpoint"),
    (b"", "empty file"),
    (None, "could execute code"),
])
def test_refused_checkpoints_say_why_in_plain_words(tmp_path, content, needle):
    from hoflow.errors import InputError
    from hoflow.checkpoints import load_checkpoint

    path, marker = tmp_path / "x.pt", tmp_path / "code_ran"
    if content is None:
        torch.save({"format": "hoflow-checkpoint", "evil": _Marker(marker)}, path)
    else:
        path.write_bytes(content)
    with pytest.raises(InputError) as e:
        load_checkpoint(path)
    msg = str(e.value)
    assert needle in msg and "Re-running" not in msg and "\n" not in msg
    assert "hoflow checkpoint" in msg
    assert not marker.exists()   # nothing in the file ran


def test_sample_encode_and_evaluate_vae_options(store, capsys):
    from hoflow.commands import sample

    assert not hasattr(sample, "test_pairs")   # pytest would collect it where imported
    base = ["sample", "--checkpoint", "/nonexistent.pt", "--data", "/nonexistent",
            "--out", "/nonexistent/out"]
    for extra, needle in ((["--max-pairs", "0"], "--max-pairs"),
                          (["--max-pairs", "-1"], "--max-pairs"),
                          (["--num-samples", "0"], "--num-samples"),
                          (["--ode-steps", "0"], "--ode-steps"),
                          (["--cfg", "nan"], "--cfg")):
        assert main(base + extra) == 2
        _one_line_error(capsys, needle)
    assert len(sample.split_pairs(str(store), "test")) == 2
    assert main(["encode", "--checkpoint", "/nonexistent.pt", "--data", str(store),
                 "--batch-size", "0"]) == 2
    _one_line_error(capsys, "--batch-size")
    assert main(["encode", "--checkpoint", "/nonexistent.pt", "--data", str(store),
                 "--splits", "bogus"]) == 2   # the split is checked before the VAE is read
    _one_line_error(capsys, "split", "'bogus'")
    ev = ["evaluate-vae", "--checkpoint", "/nonexistent.pt", "--data", str(store)]
    for extra, needle in ((["--max-items", "0"], "--max-items"),
                          (["--batch-size", "0"], "--batch-size")):
        assert main(ev + extra) == 2
        _one_line_error(capsys, needle)


def test_evaluate_vae_function_refuses_an_empty_selection(store, vae_run):
    from hoflow.errors import InputError
    from hoflow.training.vae import evaluate_vae, load_vae

    model = load_vae(vae_run / "last.pt")
    for kw in ({"max_items": 0}, {"batch_size": 0}):
        with pytest.raises(InputError):
            evaluate_vae(model, store, "test", progress=False, **kw)
    res = evaluate_vae(model, store, "test", max_items=1, progress=False)
    assert res["items"] == 1


@pytest.mark.parametrize("name, content", [("config.json", '{"my": "settings"}'),
                                           ("log.csv", "date,amount\n"),
                                           ("last.pt", "not a checkpoint")])
def test_force_never_replaces_a_file_hoflow_did_not_write(store, tmp_path, capsys, name,
                                                           content):
    out = tmp_path / "mine"
    out.mkdir()
    (out / name).write_text(content)
    for extra in ([], ["--force"], ["--resume"]):
        assert _train("vae", out, "--max-steps", "1", *extra, data=store) == 2
        _one_line_error(capsys, name)
        assert (out / name).read_text() == content and sorted(os.listdir(out)) == [name]


def test_flow_config_round_trip_and_strict_loading():
    import dataclasses

    from hoflow.errors import InputError
    from hoflow.config import FLOW_PRESETS, FlowConfig, get_flow_config

    for name in FLOW_PRESETS:
        cfg = get_flow_config(name)
        assert FlowConfig.from_dict(cfg.to_dict()) == cfg
    d = dataclasses.asdict(get_flow_config("tiny"))
    with pytest.raises(InputError, match="'hiden'"):   # was silently dropped
        FlowConfig.from_dict({**d, "hiden": 3})
    with pytest.raises(InputError, match="hidden: expected an integer"):
        FlowConfig.from_dict({**d, "hidden": "64"})
    with pytest.raises(InputError, match="text_dim"):
        get_flow_config("tiny", text_dim=65)
    assert get_flow_config("tiny", text_encoder="minilm").text_dim == 384
    assert get_flow_config("tiny", cfg=2).cfg == 2.0 and isinstance(
        get_flow_config("tiny", cfg=2).cfg, float)
