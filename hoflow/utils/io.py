"""Atomic writes: every file hoflow writes appears whole or not at all.

Write to a temporary file in the destination folder, fsync, then ``os.replace`` (atomic on
POSIX and Windows). A Ctrl-C or crash leaves at most a ``.tmp-*`` file, never a half file.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path
from typing import IO, Iterator

from hoflow.errors import OutputExistsError


def _default_mode() -> int:
    """0o666 minus the process umask: what a plain ``open(path, 'w')`` would create
    (``mkstemp`` creates 0o600, which would make shared outputs unreadable to others)."""
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


def check_writable(path: str | os.PathLike, force: bool = False) -> Path:
    """Return ``Path(path)``; raise :class:`OutputExistsError` if it exists and not ``force``."""
    p = Path(path)
    if p.exists() and not force:
        raise OutputExistsError(p)
    return p


@contextlib.contextmanager
def atomic_open(path: str | os.PathLike, mode: str = "wb", force: bool = True) -> Iterator[IO]:
    """Open a temporary sibling of ``path`` for writing; rename it onto ``path`` on success.

    ``force=False`` refuses to replace an existing file. On any exception (including
    KeyboardInterrupt) the temporary file is removed and ``path`` is left untouched.
    """
    p = check_writable(path, force)
    p.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".tmp-{p.name}.", dir=p.parent)
    try:
        os.chmod(tmp, _default_mode())
        with os.fdopen(fd, mode) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, p)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def atomic_write_bytes(path: str | os.PathLike, data: bytes, force: bool = True) -> Path:
    """Write ``data`` to ``path`` atomically."""
    with atomic_open(path, "wb", force=force) as f:
        f.write(data)
    return Path(path)


def atomic_write_text(path: str | os.PathLike, text: str, force: bool = True) -> Path:
    """Write UTF-8 ``text`` to ``path`` atomically."""
    return atomic_write_bytes(path, text.encode("utf-8"), force=force)


def atomic_save_npz(path: str | os.PathLike, arrays: dict, force: bool = True,
                    compressed: bool = True) -> Path:
    """``np.savez(_compressed)`` through :func:`atomic_open` (no pickled objects allowed)."""
    import numpy as np

    save = np.savez_compressed if compressed else np.savez
    with atomic_open(path, "wb", force=force) as f:
        save(f, **arrays)
    return Path(path)
