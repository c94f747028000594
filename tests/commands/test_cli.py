import subprocess
import sys

from hoflow import __version__
from hoflow.cli import COMMANDS, main


def test_version(capsys):
    try:
        main(["--version"])
    except SystemExit as e:
        assert e.code == 0
    assert __version__ in capsys.readouterr().out


def test_help_lists_commands(capsys):
    assert main([]) == 0
    out = capsys.readouterr().out
    for name in COMMANDS:
        assert name in out


def test_console_script_runs():
    r = subprocess.run([sys.executable, "-m", "hoflow", "--help"], capture_output=True, text=True)
    assert r.returncode == 0 and "generate" in r.stdout


def test_set_options_reach_nested_config_fields():
    import pytest

    from hoflow.commands._train_args import parse_overrides
    from hoflow.config import get_vae_config
    from hoflow.errors import InputError

    over = parse_overrides(["loss.w_mesh=10", "loss.beta_kl=0", "init=default", "frames=32"])
    assert over == {"loss": {"w_mesh": 10, "beta_kl": 0}, "init": "default", "frames": 32}
    cfg = get_vae_config("tiny", **over)
    assert (cfg.loss.w_mesh, cfg.loss.beta_kl, cfg.loss.w_pose, cfg.init) == (10, 0, 1.0, "default")
    with pytest.raises(InputError, match="--set"):
        parse_overrides(["frames=32", "frames.x=1"])


def _help(capsys, argv) -> str:
    import pytest

    with pytest.raises(SystemExit) as e:
        main(argv + ["--help"])
    assert e.value.code == 0
    return capsys.readouterr().out


def test_every_command_has_help_with_examples(capsys):
    for name in COMMANDS:
        assert "examples" in _help(capsys, [name]), name
    for sub in ("synth", "prepare", "inspect"):
        assert "examples" in _help(capsys, ["data", sub]), sub
    for stage in ("vae", "flow"):
        assert "examples" in _help(capsys, ["train", stage]), stage


def test_help_and_parsing_import_no_torch():
    """`hoflow --help` (and a command's --help) stays fast: no torch, no pipeline."""
    code = ("import sys\nfrom hoflow.cli import main\n"
            "for argv in ([], ['generate', '--help'], ['data', '--help']):\n"
            "    try:\n        main(argv)\n    except SystemExit:\n        pass\n"
            "print(sorted(m for m in ('torch', 'hoflow.pipeline') if m in sys.modules))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0 and r.stdout.strip().splitlines()[-1] == "[]", r.stdout + r.stderr


def test_bundle_command_checks_before_reading(tmp_path, capsys):
    assert main(["bundle", str(tmp_path / "missing.pt"), str(tmp_path / "out.pt")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "missing.pt" in err[0] and "no such file" in err[0]
    src, out = tmp_path / "flow.pt", tmp_path / "out.pt"
    src.write_bytes(b"not read: OUT is checked first")
    out.write_bytes(b"mine")
    assert main(["bundle", str(src), str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--force" in err[0] and out.read_bytes() == b"mine"
