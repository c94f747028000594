"""Durable file writes for the store writer: fsynced ``.npy`` / JSON, in-place shrinking of a
shard's ``records.npy``, and the one-writer-per-store lock (``STORE/.lock`` holds the pid).

Every function fsyncs before returning: a shard folder is renamed into place only after all
of its files are on disk (see :mod:`hoflow.data.store.format`, "Atomicity and resume").
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from hoflow.errors import InputError

__all__ = ["LOCK", "save_npy", "shrink_npy", "write_json", "check_lock"]

LOCK = ".lock"


def save_npy(path: Path, array: np.ndarray) -> None:
    """Write ``array`` as a ``.npy`` (no pickles) and fsync it."""
    with open(path, "wb") as f:
        np.save(f, np.ascontiguousarray(array), allow_pickle=False)
        f.flush()
        os.fsync(f.fileno())


def shrink_npy(path: Path, n: int, full: int) -> None:
    """Keep the first ``n`` rows of a 1-D ``.npy`` of ``full`` rows in place, then fsync.

    Rewrites the header's shape (padded to its old length, which the .npy format allows) and
    truncates the data: no copy, no second file."""
    with open(path, "r+b") as f:
        if n < full:
            version = np.lib.format.read_magic(f)
            start = f.tell()  # header-length field follows the magic
            read = (np.lib.format.read_array_header_1_0 if version == (1, 0)
                    else np.lib.format.read_array_header_2_0)
            _, _, dtype = read(f)
            offset = f.tell()
            head = start + (2 if version == (1, 0) else 4)
            text = repr({"descr": np.lib.format.dtype_to_descr(dtype), "fortran_order": False,
                         "shape": (n,)})
            room = offset - head - 1
            if len(text) > room:  # cannot happen: fewer rows never need more digits
                raise RuntimeError("npy header does not fit")
            f.seek(head)
            f.write((text + " " * (room - len(text)) + "\n").encode("latin1"))
            f.truncate(offset + n * dtype.itemsize)
        f.flush()
        os.fsync(f.fileno())


def write_json(path: Path, obj: Any) -> None:
    """Write ``obj`` as JSON and fsync it."""
    with open(path, "w", encoding="utf-8") as f:
        json.dump(obj, f)
        f.flush()
        os.fsync(f.fileno())


def check_lock(path: Path) -> None:
    """Raise if another live process holds ``path/.lock`` (same machine; pid check)."""
    try:
        pid = int((path / LOCK).read_text().strip() or 0)
    except (FileNotFoundError, ValueError):
        return
    if pid and pid != os.getpid():
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return  # stale: that writer died (e.g. killed); safe to take over
        except PermissionError:
            pass
        raise InputError(path, None, "a store no other process is writing",
                         got=f"process {pid} holds {path / LOCK} (wait, or remove the file "
                         "if that process is not a hoflow writer)")
