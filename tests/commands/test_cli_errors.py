"""The CLI's error contract (hoflow/cli.py): a bad input is one line and exit 2; any other
exception is ONE line (command, stage, type, message, saved traceback file) and exit 1;
``--debug`` (anywhere) or HOFLOW_DEBUG=1 prints the traceback; Ctrl-C exits 130 and SIGTERM
143, both through the same clean-up (no temporary file left by an atomic write)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from fixtures.bad_inputs import small_sequence
from hoflow.cli import main
from hoflow.errors import Terminated


@pytest.fixture
def motion(tmp_path) -> Path:
    return small_sequence().save(tmp_path / "m.npz")


@pytest.fixture
def crash(monkeypatch):
    """Make `hoflow render` hit an unexpected bug while posing the hands."""
    from hoflow.viz import scene

    def boom(*a, **k):
        raise ZeroDivisionError("division by zero in a bug")
    monkeypatch.setattr(scene, "build_scene", boom)


def test_unexpected_error_is_one_line_with_a_saved_traceback(crash, motion, tmp_path,
                                                             monkeypatch, capsys):
    import tempfile

    monkeypatch.delenv("HOFLOW_DEBUG", raising=False)
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path / "tmp"))
    (tmp_path / "tmp").mkdir()
    assert main(["render", str(motion), "--out", str(tmp_path / "v.mp4")]) == 1
    err = capsys.readouterr().err
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1
    line = lines[0]
    assert line.startswith("hoflow render: unexpected error while posing the hands: "
                           "ZeroDivisionError: division by zero in a bug")
    saved = [p for p in (tmp_path / "tmp").iterdir()]
    assert len(saved) == 1 and str(saved[0]) in line and "--debug" in line
    text = saved[0].read_text()
    assert "Traceback (most recent call last)" in text and "boom" in text
    assert not (tmp_path / "v.mp4").exists()


@pytest.mark.parametrize("how", ["before", "after", "env"])
def test_debug_prints_the_traceback(how, crash, motion, tmp_path, monkeypatch, capsys):
    args = ["render", str(motion), "--out", str(tmp_path / "v.mp4")]
    if how == "before":
        args = ["--debug"] + args
    elif how == "after":
        args = args[:2] + ["--debug"] + args[2:]
    else:
        monkeypatch.setenv("HOFLOW_DEBUG", "1")
    assert main(args) == 1
    err = capsys.readouterr().err
    assert "Traceback (most recent call last)" in err and "ZeroDivisionError" in err
    assert "unexpected error while posing the hands" in err


def test_input_errors_stay_one_line_exit_2(tmp_path, capsys):
    assert main(["view", str(tmp_path / "nope.npz"), "--out", str(tmp_path / "v.html")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("hoflow view: error: ") and "nope.npz" in err[0]
    with pytest.raises(SystemExit) as e:
        main(["render", "--debug", "x.npz"])  # --out missing: argparse, one line
    assert e.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--out" in err[0]


@pytest.mark.parametrize("exc, code, word", [(KeyboardInterrupt(), 130, "interrupted"),
                                             (Terminated(), 143, "terminated")])
def test_interrupts_exit_codes(exc, code, word, motion, tmp_path, monkeypatch, capsys):
    from hoflow.viz import scene

    def stop(*a, **k):
        raise exc
    monkeypatch.setattr(scene, "build_scene", stop)
    assert main(["render", str(motion), "--out", str(tmp_path / "v.mp4")]) == code
    assert word in capsys.readouterr().err


def test_sigterm_handler_is_restored_after_main(tmp_path):
    before = signal.getsignal(signal.SIGTERM)
    main(["view", str(tmp_path / "nope.npz"), "--out", str(tmp_path / "v.html")])
    assert signal.getsignal(signal.SIGTERM) is before


@pytest.mark.slow
def test_sigterm_during_render_leaves_no_temporary_file(tmp_path):
    """SIGTERM (kill, Slurm, Docker) mid-render: exit 143, no .tmp-*.mp4, no video."""
    seq = small_sequence(n=600)
    seq.object_pose[:, 0, 3] = np.linspace(0, 0.3, 600)
    motion = seq.save(tmp_path / "long.npz")
    out = tmp_path / "out"
    out.mkdir()
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen([sys.executable, "-m", "hoflow", "render", str(motion), "--out",
                             str(out / "v.mp4"), "--size", "320x240"], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        while not any(p.name.startswith(".tmp-") for p in out.iterdir()):
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline, "render never started writing"
            time.sleep(0.05)
        time.sleep(0.3)  # some frames into the video
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 143, err
    assert "terminated" in err and "Traceback" not in err
    assert list(out.iterdir()) == []


def test_warnings_are_one_line(motion, tmp_path, monkeypatch, capsys):
    import warnings

    from hoflow.errors import InputError
    from hoflow.viz import scene

    class MeshWarning(UserWarning):
        pass

    def warn_then_fail(*a, **k):
        warnings.warn("mesh is open;\n  IV is approximate", MeshWarning)
        raise InputError("m.npz", "object", "a closed mesh")
    monkeypatch.setattr(scene, "build_scene", warn_then_fail)
    with warnings.catch_warnings():
        warnings.simplefilter("always")
        assert main(["render", str(motion), "--out", str(tmp_path / "v.mp4")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["hoflow: warning (MeshWarning): mesh is open; IV is approximate",
                   "hoflow render: error: m.npz: object: expected a closed mesh"]


def test_closed_pipe_is_not_a_crash():
    # `hoflow evaluate ... | head`: the reader closes early and a print raises BrokenPipeError;
    # that is no "unexpected error" (and no saved traceback), just exit 141 as after SIGPIPE
    import subprocess
    import sys

    code = ("import sys, hoflow.cli as c, hoflow.commands.view as v\n"
            "def run(args):\n"
            "    raise BrokenPipeError(32, 'Broken pipe')\n"
            "v.run = run\n"
            "sys.exit(c.main(['view', 'x.npz', '--out', 'x.html']))\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 141, r.stderr
    assert "unexpected error" not in r.stderr and "Traceback" not in r.stderr, r.stderr
