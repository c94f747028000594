"""Finding the official MANO files (``MANO_RIGHT.pkl`` / ``MANO_LEFT.pkl``) without importing
torch: :func:`find_mano_file` and :func:`check_mano_files` (re-exported by :mod:`hoflow.hands`;
``hoflow generate`` checks the files before it loads a model, and :class:`hoflow.hands.mano.MANO`
uses the same search).
"""

from __future__ import annotations

import os
from pathlib import Path

from hoflow.errors import InputError

__all__ = ["find_mano_file", "check_mano_files", "MANO_HINT"]

# What a missing MANO folder needs, for the errors of --hand mano and load_hand("mano").
MANO_HINT = ("a folder with MANO_RIGHT.pkl / MANO_LEFT.pkl (pass --mano-dir or set "
             "HOFLOW_MANO_DIR; download from mano.is.tue.mpg.de)")


def find_mano_file(directory, side: str = "right") -> Path:
    """``MANO_RIGHT.pkl`` / ``MANO_LEFT.pkl`` (``.npz`` also accepted) in ``directory`` or its
    ``models`` / ``mano`` subfolder (the layouts of the official zip and of ``smplx.create``).
    Raises InputError listing where it looked."""
    base = Path(directory).expanduser()
    stem = f"MANO_{side.upper()}"
    for d in (base, base / "models", base / "mano"):
        for ext in (".pkl", ".npz"):
            if (d / f"{stem}{ext}").is_file():
                return d / f"{stem}{ext}"
    where = "missing folder" if not base.is_dir() else "none of these exist"
    raise InputError(base, "MANO model", f"{stem}.pkl in {base} (or {base}/models, "
                     f"{base}/mano; .npz also accepted) from mano.is.tue.mpg.de", got=where)


def check_mano_files(mano_dir: str | None = None, sides=("right",)) -> None:
    """Raise InputError unless the MANO files of ``sides`` can be found (``mano_dir``, else
    ``$HOFLOW_MANO_DIR``): the cheap check ``--hand mano`` runs before any model loads."""
    mano_dir = mano_dir or os.environ.get("HOFLOW_MANO_DIR")
    if not mano_dir:
        raise InputError("--hand mano", "mano_dir", MANO_HINT)
    for side in sides:
        find_mano_file(mano_dir, side)

