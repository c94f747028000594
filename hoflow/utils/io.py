"""Atomic writes: every file hoflow writes appears whole or not at all.

Write to a temporary file in the destination folder, fsync, then ``os.replace`` (atomic on
POSIX and Windows). A Ctrl-C (or SIGTERM, which the CLI turns into the same interrupt) removes
the temporary file; only a hard kill can leave a ``.tmp-*`` file, never a half file.

Output checks, run before any work: :func:`check_output_file` (a file hoflow will write) and
:func:`check_output_dir` (a folder it will write into) refuse an existing file without
``force``, a directory where a file is meant (and the reverse), and a location that cannot be
written (a read-only or immutable folder, ``/proc``, a path below a file), each in one line.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path
from typing import IO, Iterator

from hoflow.errors import InputError, OutputExistsError


def _default_mode() -> int:
    """0o666 minus the process umask: what a plain ``open(path, 'w')`` would create
    (``mkstemp`` creates 0o600, which would make shared outputs unreadable to others)."""
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


def check_writable(path: str | os.PathLike, force: bool = False) -> Path:
    """Return ``Path(path)``; raise :class:`OutputExistsError` if it exists and not ``force``,
    and :class:`InputError` if it is a directory (a file is to be written there)."""
    p = Path(path)
    if p.is_dir():
        raise InputError(p, None, "a file name to write", got="an existing directory")
    if (p.exists() or p.is_symlink()) and not force:
        raise OutputExistsError(p)
    return p


def nearest_existing(path: str | os.PathLike) -> Path:
    """``path`` itself if it exists, else its closest existing ancestor (absolute)."""
    a = Path(os.path.abspath(path))
    while not a.exists() and a != a.parent:
        a = a.parent
    return a


def check_location(folder: str | os.PathLike, option: str = "--out") -> Path:
    """Raise :class:`InputError` unless files can be created in ``folder`` (which may not exist
    yet: then in its closest existing ancestor, where the missing folders would be made).

    Probes by creating and removing a hidden temporary file: permission bits say nothing for
    root, immutable folders or pseudo file systems such as ``/proc``."""
    a = nearest_existing(folder)
    if not a.is_dir():
        raise InputError(option, None, "a location inside a folder",
                         got=f"{a} is a file, not a folder")
    try:
        fd, probe = tempfile.mkstemp(prefix=".hoflow-probe-", dir=a)
        os.close(fd)
        os.unlink(probe)
    except OSError as e:
        raise InputError(option, None, "a writable location",
                         got=f"cannot create files in {a} ({e.strerror or e})") from None
    return Path(folder)


def check_output_file(path: str | os.PathLike, force: bool = False,
                      option: str = "--out") -> Path:
    """Everything :func:`atomic_open` needs, checked up front: ``path`` is not a directory,
    does not exist unless ``force``, and its folder can be written."""
    p = Path(path)
    if p.is_dir():
        raise InputError(option, None, "a file name", got=f"{p} is an existing directory")
    if (p.exists() or p.is_symlink()) and not force:
        raise OutputExistsError(p)
    check_location(p.parent, option)
    return p


def check_output_dir(path: str | os.PathLike, option: str = "--out") -> Path:
    """``path`` is (or can become) a folder files can be written into."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise InputError(option, None, "a folder", got=f"{p} is an existing file")
    check_location(p, option)
    return p


def is_hoflow_output(path: str | os.PathLike) -> bool:
    """True if the existing file ``path`` is recognisably one hoflow writes into a folder (a
    motion file, viewer page, metrics.json, OBJ frame, traceback report).

    ``--force`` on an output *folder* replaces only such files: never a file of the user's that
    happens to share a name."""
    import json
    import zipfile

    p = Path(path)
    if not p.is_file():
        return False
    suffix = p.suffix.lower()
    try:
        if suffix == ".npz":
            with zipfile.ZipFile(p) as z:
                return "format_version.npy" in z.namelist()
        if suffix == ".json":
            d = json.loads(p.read_text(encoding="utf-8"))
            return isinstance(d, dict) and ("generation_seconds" in d or "protocol" in d)
        head = p.open("rb").read(16384)
        if suffix in (".html", ".htm"):
            return b'id="hoflow-data"' in head or b'name="generator" content="hoflow"' in head
        if suffix == ".obj":
            return head.startswith(b"# hoflow frame")
    except (OSError, ValueError, zipfile.BadZipFile):
        return False
    return False


def check_replaceable(path: str | os.PathLike, force: bool) -> Path:
    """A file hoflow will write inside an output folder: refuse an existing one without
    ``force``, and (even with ``force``) one that hoflow did not write."""
    p = check_writable(path, force)
    if (p.exists() or p.is_symlink()) and not is_hoflow_output(p):
        raise InputError(p, None, "a file hoflow wrote, to replace with --force (it replaces "
                         "only its own outputs in a folder)", got="a file that is not a hoflow "
                         "output; move it away or choose another --out")
    return p


def remove_empty_dirs(path: str | os.PathLike, stop: str | os.PathLike) -> None:
    """Remove ``path`` and its ancestors below ``stop`` while they are empty: undo the folders
    a failed command created (``stop`` = what :func:`nearest_existing` said before)."""
    p, stop = Path(os.path.abspath(path)), Path(os.path.abspath(stop))
    while p != stop and stop in p.parents:
        try:
            p.rmdir()  # only ever removes an empty folder
        except OSError:
            return
        p = p.parent


@contextlib.contextmanager
def atomic_open(path: str | os.PathLike, mode: str = "wb", force: bool = True) -> Iterator[IO]:
    """Open a temporary sibling of ``path`` for writing; rename it onto ``path`` on success.

    ``force=False`` refuses to replace an existing file. On any exception (including
    KeyboardInterrupt) the temporary file is removed and ``path`` is left untouched.
    """
    p = check_writable(path, force)
    try:
        p.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".tmp-{p.name}.", dir=p.parent)
    except OSError as e:  # the location, not the data: one line naming it
        raise InputError(p, None, "a writable location",
                         got=f"{e.strerror or e} ({e.filename or p.parent})") from None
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
