"""Bad inputs to view / render / export / evaluate (issue 13's bad-input review): damaged or
malformed motion files, outputs that cannot be written, option values out of range, and
--force on a folder never touching a user's file. Each must give ONE line naming the file or
option, a non-zero exit, no traceback, and leave nothing behind.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from fixtures.bad_inputs import BAD_MOTION_KINDS, small_sequence, write_bad_motion
from hoflow.cli import main

IS_ROOT = hasattr(os, "geteuid") and os.geteuid() == 0


@pytest.fixture(scope="module")
def good(tmp_path_factory) -> Path:
    return small_sequence().save(tmp_path_factory.mktemp("motion") / "good.npz")


def _one_line_error(capsys, *needles) -> str:
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip() and "%|" not in ln]
    assert "Traceback" not in err, err
    assert len(lines) == 1, err
    for n in needles:
        assert str(n) in lines[0], (n, lines[0])
    return lines[0]


def _cmd(name: str, motion: Path, out_dir: Path) -> list[str]:
    return {"view": ["view", str(motion), "--out", str(out_dir / "v.html")],
            "render": ["render", str(motion), "--out", str(out_dir / "v.mp4"), "--size",
                       "64x48"],
            "export": ["export", str(motion), "--out", str(out_dir / "v.glb")],
            "evaluate": ["evaluate", str(motion), "--no-progress"]}[name]


# --------------------------------------------------------------------------- motion files

@pytest.mark.parametrize("kind", BAD_MOTION_KINDS)
@pytest.mark.parametrize("command", ["view", "render", "export", "evaluate"])
def test_bad_motion_file_is_one_line_naming_it(kind, command, good, tmp_path, capsys):
    bad = write_bad_motion(kind, good, tmp_path / f"{kind}.npz")
    assert main(_cmd(command, bad, tmp_path)) == 2
    _one_line_error(capsys, bad)
    assert sorted(p.name for p in tmp_path.iterdir()) == [bad.name]  # nothing written


def test_malformed_fields_name_the_field(good, tmp_path, capsys):
    for kind, field in (("version_1elem", "format_version"), ("hands_0d", "hands"),
                        ("text_1elem", "text"), ("missing_key", "object_faces"),
                        ("nan", "object_pose")):
        bad = write_bad_motion(kind, good, tmp_path / f"{kind}.npz")
        assert main(["view", str(bad), "--out", str(tmp_path / "v.html")]) == 2
        _one_line_error(capsys, bad, field)


def test_pickled_motion_file_runs_no_code(good, tmp_path, capsys):
    """An object array whose unpickling would run code is refused before it is unpickled."""
    marker = tmp_path / "ran"

    class Evil:
        def __reduce__(self):
            return (Path.touch, (marker,))
    arrays = dict(np.load(good, allow_pickle=False))
    arrays["metadata"] = np.empty(1, dtype=object)
    arrays["metadata"][0] = Evil()  # np.savez pickles it; np.load(allow_pickle=True) would run it
    np.savez(tmp_path / "evil.npz", **arrays)
    for command in ("view", "render", "export", "evaluate"):
        assert main(_cmd(command, tmp_path / "evil.npz", tmp_path)) == 2
        _one_line_error(capsys, "evil.npz", "pickled")
    assert not marker.exists()


# --------------------------------------------------------------------------- outputs

@pytest.mark.parametrize("command", ["view", "render", "export", "evaluate"])
@pytest.mark.parametrize("where", ["/proc/hoflow_test_out", "/proc/hoflow_new_dir/sub"])
def test_unwritable_output_location_is_refused_before_the_work(command, where, good, capsys):
    if not Path("/proc/self").exists():
        pytest.skip("needs /proc")
    name = {"view": "v.html", "render": "v.mp4", "export": "v.glb", "evaluate": "e.json"}
    out = f"{where}/{name[command]}"
    args = _cmd(command, good, Path("/nonexistent"))
    args = args[:2] + ["--out", out] + ([] if command != "evaluate" else ["--no-progress"])
    assert main(args) == 2
    _one_line_error(capsys, "--out", "writable")


def test_read_only_folder_is_refused(good, tmp_path, capsys):
    if IS_ROOT:
        pytest.skip("root writes into a chmod 555 folder (the /proc test covers it)")
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        for out in (ro / "v.html", ro / "new" / "v.html"):
            assert main(["view", str(good), "--out", str(out)]) == 2
            _one_line_error(capsys, "--out", "writable")
        assert main(["export", str(good), "--format", "obj", "--out", str(ro / "o")]) == 2
        _one_line_error(capsys, "writable")
    finally:
        ro.chmod(0o755)


def test_directory_where_a_file_is_meant_and_the_reverse(good, tmp_path, capsys):
    (tmp_path / "x.html").mkdir()
    (tmp_path / "x.mp4").mkdir()
    (tmp_path / "x.json").mkdir()
    (tmp_path / "afile").write_text("mine")
    assert main(["view", str(good), "--out", str(tmp_path / "x.html"), "--force"]) == 2
    _one_line_error(capsys, "x.html", "directory")
    assert main(["render", str(good), "--out", str(tmp_path / "x.mp4")]) == 2
    _one_line_error(capsys, "x.mp4", "directory")
    assert main(["evaluate", str(good), "--out", str(tmp_path / "x.json"), "--force"]) == 2
    _one_line_error(capsys, "x.json", "directory")
    assert main(["export", str(good), "--format", "obj", "--out", str(tmp_path / "afile"),
                 "--force"]) == 2
    _one_line_error(capsys, "afile")
    # a path below a file
    assert main(["view", str(good), "--out", str(tmp_path / "afile" / "v.html")]) == 2
    _one_line_error(capsys, "afile", "folder")
    assert (tmp_path / "afile").read_text() == "mine"


# --------------------------------------------------------------------------- numbers

@pytest.mark.parametrize("args, option", [
    (["--every", "0"], "--every"), (["--every", "-2"], "--every"),
    (["--fps", "0"], "--fps"), (["--fps", "nan"], "--fps"), (["--fps", "-5"], "--fps"),
    (["--fps", "1e9"], "--fps"), (["--every", "x"], "--every")])
def test_render_option_values_fail_while_parsing(args, option, good, tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        main(["render", str(good), "--out", str(tmp_path / "v.mp4")] + args)
    assert e.value.code == 2
    _one_line_error(capsys, f"argument {option}")


def test_render_every_larger_than_the_motion(good, tmp_path, capsys):
    assert main(["render", str(good), "--out", str(tmp_path / "v.mp4"), "--every",
                 "100000"]) == 2
    _one_line_error(capsys, "--every", "8 frames")
    assert list(tmp_path.iterdir()) == []


def test_view_and_evaluate_thresholds(good, tmp_path, capsys):
    with pytest.raises(SystemExit):
        main(["view", str(good), "--out", str(tmp_path / "v.html"), "--contact-threshold",
              "nan"])
    _one_line_error(capsys, "--contact-threshold")
    assert main(["evaluate", str(good), "--contact-threshold", "nan", "--no-progress"]) == 2
    _one_line_error(capsys, "--contact-threshold")
    assert main(["view", str(good), "--out", str(tmp_path / "v.html"), "--title", "a",
                 "--title", "b"]) == 2
    _one_line_error(capsys, "--title")


# --------------------------------------------------------------------------- --force on folders

def test_export_obj_force_keeps_the_users_files(good, tmp_path, capsys):
    out = tmp_path / "objs"
    out.mkdir()
    (out / "notes.txt").write_text("my notes")
    assert main(["export", str(good), "--format", "obj", "--out", str(out)]) == 2  # not empty
    _one_line_error(capsys, "--force")
    assert main(["export", str(good), "--format", "obj", "--out", str(out), "--force"]) == 0
    assert (out / "notes.txt").read_text() == "my notes"
    assert len(list(out.glob("frame_*.obj"))) == 8
    # a longer earlier export: its extra hoflow frames go, the user's file stays
    (out / "frame_00020.obj").write_text((out / "frame_00000.obj").read_text())
    assert main(["export", str(good), "--format", "obj", "--out", str(out), "--force"]) == 0
    assert not (out / "frame_00020.obj").exists()
    # a file of the user's that only shares a frame's name is never replaced
    (out / "frame_00003.obj").write_text("my own mesh\n")
    assert main(["export", str(good), "--format", "obj", "--out", str(out), "--force"]) == 2
    _one_line_error(capsys, "frame_00003.obj", "not a hoflow output")
    assert (out / "frame_00003.obj").read_text() == "my own mesh\n"
    assert sorted(p.name for p in out.iterdir() if p.name.startswith(".")) == []


def test_export_obj_into_the_current_folder(good, tmp_path, monkeypatch, capsys):
    work = tmp_path / "work"
    work.mkdir()
    (work / "keep.txt").write_text("x")
    monkeypatch.chdir(work)
    assert main(["export", str(good), "--format", "obj", "--out", ".", "--force"]) == 0
    assert Path.cwd() == work and (work / "keep.txt").read_text() == "x"
    assert len(list(work.glob("frame_*.obj"))) == 8
    assert [p.name for p in tmp_path.iterdir()] == ["work"]  # nothing renamed beside it


# --------------------------------------------------------------------------- evaluate folders

def test_evaluate_folder_names_the_bad_file_and_skip_bad_goes_on(good, tmp_path, capsys):
    import shutil

    folder = tmp_path / "samples"
    folder.mkdir()
    shutil.copy(good, folder / "a.npz")
    write_bad_motion("crc", good, folder / "b.npz")
    assert main(["evaluate", str(folder), "--no-progress"]) == 2
    _one_line_error(capsys, "b.npz")
    out = tmp_path / "e.json"
    assert main(["evaluate", str(folder), "--no-progress", "--skip-bad", "--out",
                 str(out)]) == 0
    err = capsys.readouterr().err
    assert "skipped" in err and "b.npz" in err
    import json
    assert [Path(r["path"]).name for r in json.loads(out.read_text())["sequences"]] == ["a.npz"]


def test_evaluate_names_a_file_that_fails_inside_the_evaluator(good, tmp_path, monkeypatch,
                                                               capsys):
    """The evaluator's own errors may not name the file (a Sequence knows no path)."""
    import shutil

    from hoflow.errors import InputError
    from hoflow.metrics import evaluate as ev

    folder = tmp_path / "s"
    folder.mkdir()
    for name in ("a.npz", "b.npz", "c.npz"):
        shutil.copy(good, folder / name)
    seen = []
    real = ev.SequenceEvaluator.evaluate

    def evaluate(self, seq):
        seen.append(1)
        if len(seen) == 2:
            raise InputError("sequence", "hands", "at least one hand", got="none")
        return real(self, seq)
    monkeypatch.setattr(ev.SequenceEvaluator, "evaluate", evaluate)
    assert main(["evaluate", str(folder), "--no-progress"]) == 2
    _one_line_error(capsys, "b.npz", "hands")
    seen.clear()
    assert main(["evaluate", str(folder), "--no-progress", "--skip-bad"]) == 0
    err = capsys.readouterr().err
    assert "skipped" in err and "b.npz" in err
