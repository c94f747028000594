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
