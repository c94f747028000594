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
