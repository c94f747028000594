import os
import stat

import numpy as np
import pytest

from hoflow.errors import OutputExistsError
from hoflow.utils.io import atomic_open, atomic_save_npz, atomic_write_text


def test_atomic_write_refuses_overwrite_and_keeps_old_file_on_error(tmp_path):
    p = tmp_path / "a.txt"
    atomic_write_text(p, "one")
    with pytest.raises(OutputExistsError):
        atomic_write_text(p, "two", force=False)
    with pytest.raises(RuntimeError):
        with atomic_open(p, "wb") as f:
            f.write(b"half")
            raise RuntimeError("interrupted")
    assert p.read_text() == "one"
    assert [q.name for q in tmp_path.iterdir()] == ["a.txt"]   # no temp file left behind


def test_atomic_files_get_default_permissions(tmp_path):
    old = os.umask(0o022)
    try:
        p = atomic_save_npz(tmp_path / "m.npz", {"x": np.arange(3)})
    finally:
        os.umask(old)
    assert stat.S_IMODE(p.stat().st_mode) == 0o644
    with np.load(p, allow_pickle=False) as z:
        assert z["x"].tolist() == [0, 1, 2]


def test_output_checks_refuse_unwritable_and_wrong_kind_locations(tmp_path):
    from hoflow.errors import InputError
    from hoflow.utils.io import check_location, check_output_dir, check_output_file

    (tmp_path / "afile").write_text("x")
    (tmp_path / "adir").mkdir()
    assert check_output_file(tmp_path / "new" / "deeper" / "a.txt") == \
        tmp_path / "new" / "deeper" / "a.txt"
    assert not (tmp_path / "new").exists()            # checking creates nothing
    with pytest.raises(InputError, match="directory"):
        check_output_file(tmp_path / "adir", force=True)
    with pytest.raises(OutputExistsError):
        check_output_file(tmp_path / "afile")
    with pytest.raises(InputError, match="is a file"):
        check_output_file(tmp_path / "afile" / "a.txt")
    with pytest.raises(InputError, match="existing file"):
        check_output_dir(tmp_path / "afile")
    if os.path.isdir("/proc/self"):
        with pytest.raises(InputError, match="writable"):
            check_location("/proc/hoflow_probe_test/sub")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["adir", "afile"]  # no probe left


def test_atomic_open_reports_an_unwritable_location_in_one_line(tmp_path):
    from hoflow.errors import InputError

    (tmp_path / "afile").write_text("x")
    with pytest.raises(InputError, match="writable location"):
        atomic_write_text(tmp_path / "afile" / "b.txt", "y")
    if os.path.isdir("/proc/self"):
        with pytest.raises(InputError, match="writable location"):
            atomic_write_text("/proc/hoflow_test.txt", "y")


def test_is_hoflow_output_recognises_only_hoflow_files(tmp_path):
    import json

    from hoflow.utils.io import check_replaceable, is_hoflow_output

    atomic_save_npz(tmp_path / "m.npz", {"format_version": np.array(1)})
    atomic_save_npz(tmp_path / "other.npz", {"x": np.arange(3)})
    (tmp_path / "metrics.json").write_text(json.dumps({"generation_seconds": 1.0}))
    (tmp_path / "user.json").write_text(json.dumps({"a": 1}))
    (tmp_path / "index.html").write_text('<meta name="generator" content="hoflow">')
    (tmp_path / "page.html").write_text("<html>mine</html>")
    (tmp_path / "frame_00000.obj").write_text("# hoflow frame 0 t=0\nv 0 0 0\n")
    (tmp_path / "frame_00001.obj").write_text("v 0 0 0\n")
    (tmp_path / "bad.npz").write_bytes(b"PK\x03\x04garbage")
    ours = {"m.npz", "metrics.json", "index.html", "frame_00000.obj"}
    for p in tmp_path.iterdir():
        assert is_hoflow_output(p) == (p.name in ours), p.name
    assert check_replaceable(tmp_path / "m.npz", force=True)
    with pytest.raises(OutputExistsError):
        check_replaceable(tmp_path / "m.npz", force=False)
    from hoflow.errors import InputError
    with pytest.raises(InputError, match="not a hoflow output"):
        check_replaceable(tmp_path / "page.html", force=True)


def test_remove_empty_dirs_removes_only_what_was_created_and_empty(tmp_path):
    from hoflow.utils.io import nearest_existing, remove_empty_dirs

    target = tmp_path / "a" / "b" / "c"
    before = nearest_existing(target)
    assert before == tmp_path
    target.mkdir(parents=True)
    (tmp_path / "a" / "keep.txt").write_text("x")
    remove_empty_dirs(target, before)
    assert not (tmp_path / "a" / "b").exists() and (tmp_path / "a" / "keep.txt").exists()
    remove_empty_dirs(tmp_path, tmp_path)                   # existed before: untouched
    assert tmp_path.is_dir()
