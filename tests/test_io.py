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
