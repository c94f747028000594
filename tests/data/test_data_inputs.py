"""Bad input to `hoflow data prepare / inspect / synth`: one line, a non-zero exit, nothing
left behind; Ctrl-C (and SIGTERM) while `data synth --workers 2` starts gives no worker
tracebacks."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import trimesh

from hoflow.cli import main

from _tiny_store import tiny_sequence  # noqa: E402


def _one_line_error(capsys, *needles):
    err = capsys.readouterr().err
    lines = [ln for ln in err.strip().splitlines() if ln]
    assert len(lines) == 1 and "Traceback" not in err, err
    for n in needles:
        assert n in lines[0], (n, lines[0])


@pytest.fixture
def motions(tmp_path):
    from hoflow.data.sequence import ObjectInfo

    box = trimesh.creation.box(extents=(0.06, 0.05, 0.1))
    obj = ObjectInfo.from_mesh("box", box.vertices, box.faces, seed=0)
    root = tmp_path / "motions"
    root.mkdir()
    for k in range(2):
        tiny_sequence(k, obj).save(root / f"m{k}.npz")
    return root


@pytest.mark.parametrize("extra, needle", [
    (["--held-out-objects", "1.5"], "--held-out-objects"),
    (["--held-out-objects", "nan"], "--held-out-objects"),
    (["--held-out-objects", "-0.1"], "--held-out-objects"),
    (["--frames", "0"], "--frames"),
    (["--frames", "18"], "--frames"),
    (["--shard-size", "0"], "--shard-size"),
    (["--limit", "0"], "--limit"),
    (["--hands", "right,foot"], "--hands"),
    (["--splits", "bogus"], "--splits"),
    (["--splits", "train,train"], "--splits"),
    (["--splits", ","], "--splits"),
])
def test_prepare_refuses_bad_options(motions, tmp_path, capsys, extra, needle):
    out = tmp_path / "store"
    assert main(["data", "prepare", "--dataset", "synthetic", "--root", str(motions),
                 "--out", str(out), "--no-bps", *extra]) == 2
    _one_line_error(capsys, needle)
    assert not out.exists()


def test_prepare_accepts_a_split_the_manifest_names(motions, tmp_path, capsys):
    import json

    (motions / "manifest.json").write_text(json.dumps({"sequences": [
        {"file": "m0.npz", "split": "train"}, {"file": "m1.npz", "split": "val"}]}))
    assert main(["data", "prepare", "--dataset", "synthetic", "--root", str(motions),
                 "--out", str(tmp_path / "s"), "--no-bps", "--frames", "16",
                 "--splits", "train,val"]) == 0


def test_inspect_folder_with_invalid_files_fails_naming_them(motions, capsys):
    assert main(["data", "inspect", str(motions)]) == 0
    capsys.readouterr()
    (motions / "junk.npz").write_bytes(os.urandom(300))
    (motions / "text.npz").write_text("not a motion\n")
    assert main(["data", "inspect", str(motions)]) == 2
    cap = capsys.readouterr()
    assert "m0.npz: 16 frames" in cap.out and cap.out.count("INVALID") == 2
    _one_line_error_text = [ln for ln in cap.err.strip().splitlines() if ln]
    assert len(_one_line_error_text) == 1 and "Traceback" not in cap.err
    assert "2 of 4" in cap.err and "junk.npz" in cap.err and "text.npz" in cap.err
    for f in motions.glob("m*.npz"):
        f.unlink()
    assert main(["data", "inspect", str(motions)]) == 2   # nothing valid at all
    assert "2 of 2" in capsys.readouterr().err


def test_synth_that_makes_no_sequence_fails_and_leaves_nothing(tmp_path, capsys):
    meshes = tmp_path / "meshes"
    meshes.mkdir()
    trimesh.creation.box(extents=(2.0, 2.0, 2.0)).export(meshes / "huge.obj")  # fails the scale check
    out = tmp_path / "synth"
    assert main(["data", "synth", "--out", str(out), "--objects", str(meshes),
                 "--num-objects", "1", "--per-object", "1", "--quiet"]) == 2
    _one_line_error(capsys, "0 sequences", "huge")
    assert not out.exists()


def _pool_workers(pid: int) -> list[int]:
    """The multiprocessing 'spawn' workers whose parent is ``pid`` (from /proc)."""
    out = []
    for p in Path("/proc").iterdir():
        if p.name.isdigit():
            try:
                ppid = int((p / "stat").read_text().rsplit(")", 1)[1].split()[1])
                if ppid == pid and b"spawn_main" in (p / "cmdline").read_bytes():
                    out.append(int(p.name))
            except (OSError, IndexError, ValueError):
                pass
    return out


def _group_alive(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
        return True
    except ProcessLookupError:
        return False


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc").is_dir(), reason="needs /proc to find the workers")
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_signal_while_synth_workers_start_gives_no_worker_tracebacks(tmp_path, sig):
    cmd = [sys.executable, "-m", "hoflow", "data", "synth", "--out", str(tmp_path / "s"),
           "--num-objects", "4", "--per-object", "1", "--workers", "2", "--quiet"]
    # its own process group, as a shell job: the signal reaches the parent and every worker
    # SIGINT as in a terminal: a suite started in the background by a shell script inherits
    # it ignored (POSIX: asynchronous commands without job control), and so would the job
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        deadline = time.time() + 60
        while len(_pool_workers(proc.pid)) < 2 and time.time() < deadline and \
                proc.poll() is None:
            time.sleep(0.05)
        time.sleep(0.3)                  # the workers are importing torch now
        if sig == signal.SIGINT:
            # a terminal's Ctrl-C reaches every process of the group in no set order: the
            # workers first (the order that showed their tracebacks), then the parent
            for w in _pool_workers(proc.pid):
                os.kill(w, sig)
            time.sleep(0.5)
        os.killpg(proc.pid, sig)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert "Traceback" not in err, err
    assert proc.returncode != 0
    if sig == signal.SIGINT:
        assert proc.returncode == 130 and "interrupted" in err
    assert not (tmp_path / "s" / "manifest.json").exists()
    deadline = time.time() + 10          # multiprocessing's resource tracker exits last
    while _group_alive(proc.pid) and time.time() < deadline:
        time.sleep(0.1)
    assert not _group_alive(proc.pid)    # no worker outlived the parent


def test_prepare_store_is_a_library_call(motions, tmp_path, capsys):
    from hoflow.data.prepare import PreparedStore, prepare_store
    from hoflow.data.store import Store

    out = tmp_path / "s"
    done = prepare_store("synthetic", motions, out, frames=16, splits=["train"], bps=False,
                         held_out_objects=0.0, progress=False)
    assert isinstance(done, PreparedStore) and not done.already_complete
    assert len(Store(out).split("train")) == 2 and done.summary().startswith("train 2 sequences")
    assert "--splits train" in done.info["provenance"]["command"]
    again = prepare_store("synthetic", motions, out, frames=16, splits=["train"], bps=False,
                          held_out_objects=0.0, resume=True, progress=False)
    assert again.already_complete and again.summary() == done.summary()
    # the CLI says the same
    assert main(["data", "prepare", "--dataset", "synthetic", "--root", str(motions), "--out",
                 str(out), "--frames", "16", "--splits", "train", "--no-bps",
                 "--held-out-objects", "0", "--resume"]) == 0
    assert "already complete (train 2 sequences" in capsys.readouterr().out
