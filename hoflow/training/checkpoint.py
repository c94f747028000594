"""Checkpoints that never execute code when loaded.

A checkpoint is one file written with ``torch.save`` holding only tensors and plain Python
containers/scalars, and read back with ``torch.load(weights_only=True)``: a downloaded
checkpoint cannot run code on the user's machine (a plain ``torch.load`` unpickles anything).
Writes are atomic (temporary file, then rename), so a run killed mid-save keeps its previous
checkpoint.

Layout (all keys optional except ``format``, ``format_version``, ``kind``, ``config``, ``model``)::

    format          "hoflow-checkpoint"
    format_version  int (CHECKPOINT_VERSION)
    hoflow_version  str, the writer's package version
    kind            "vae" | "flow" | "pipeline" | ...
    config          JSON-able dict: everything needed to rebuild the model
    model           state_dict
    ema             state_dict of the EMA weights (or absent)
    optimizer, ema_state, step, rng, extra
"""

from __future__ import annotations

import io
import random
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import torch

from hoflow import __version__
from hoflow.errors import InputError
from hoflow.utils.io import atomic_write_bytes

CHECKPOINT_FORMAT = "hoflow-checkpoint"
CHECKPOINT_VERSION = 1


def rng_state() -> dict[str, Any]:
    """The torch / numpy-global / python RNG states of this process (plain containers)."""
    st = {"torch": torch.get_rng_state(), "numpy": _np_state_to_plain(np.random.get_state()),
          "python": _to_lists(random.getstate())}
    if torch.cuda.is_available():
        st["cuda"] = torch.cuda.get_rng_state_all()
    return st


def set_rng_state(st: dict[str, Any]) -> None:
    """Restore the states captured by :func:`rng_state`."""
    torch.set_rng_state(st["torch"])
    np.random.set_state(_np_state_from_plain(st["numpy"]))
    random.setstate(_to_tuples(st["python"]))
    if "cuda" in st and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(st["cuda"])


def save_checkpoint(path: str | Path, payload: dict[str, Any]) -> Path:
    """Atomically write ``payload`` (must contain ``kind``, ``config``, ``model``)."""
    for key in ("kind", "config", "model"):
        if key not in payload:
            raise ValueError(f"checkpoint payload lacks {key!r}")
    data = {"format": CHECKPOINT_FORMAT, "format_version": CHECKPOINT_VERSION,
            "hoflow_version": __version__, **payload}
    buf = io.BytesIO()
    torch.save(data, buf)
    return atomic_write_bytes(path, buf.getvalue(), force=True)


def load_checkpoint(path: str | Path, map_location: str | torch.device = "cpu",
                    kind: str | None = None) -> dict[str, Any]:
    """Load a checkpoint safely (``weights_only=True``), checking format, version and kind."""
    p = Path(path).expanduser()
    if not p.is_file():
        raise InputError(p, None, "an existing hoflow checkpoint file", got="no such file")
    try:
        with warnings.catch_warnings():  # torch warns about foreign pickles before refusing
            warnings.simplefilter("ignore", UserWarning)
            data = torch.load(p, map_location=map_location, weights_only=True)
    except Exception as e:  # unpickling refused or corrupt file
        raise InputError(p, None, "a hoflow checkpoint", got=_why_refused(p, e)) from None
    if not isinstance(data, dict) or data.get("format") != CHECKPOINT_FORMAT:
        raise InputError(p, "format", f"{CHECKPOINT_FORMAT!r}", got="another kind of file")
    ver = data.get("format_version")
    if ver != CHECKPOINT_VERSION:
        raise InputError(p, "format_version", f"checkpoint format {CHECKPOINT_VERSION} "
                         f"(hoflow {__version__})",
                         got=f"format {ver} written by hoflow {data.get('hoflow_version')}")
    if kind is not None and data.get("kind") != kind:
        raise InputError(p, "kind", f"a {kind!r} checkpoint", got=repr(data.get("kind")))
    return data


_ZIP_MAGIC = b"PK\x03\x04"   # torch.save's default container
_PICKLE_PROTO = 0x80          # first byte of a protocol >= 2 pickle (torch's legacy format)


def _why_refused(path: Path, err: Exception) -> str:
    """Plain words for a failed ``weights_only`` load (torch's own message advises turning the
    protection off, which is the one thing a user must not do with a file they cannot trust)."""
    try:
        with open(path, "rb") as f:
            head = f.read(4)
    except OSError as e:
        return f"an unreadable file ({e.strerror or e})"
    text = str(err)
    if "Weights only load failed" in text and (head == _ZIP_MAGIC or
                                               head[:1] == bytes([_PICKLE_PROTO])):
        import re

        found = re.search(r"GLOBAL ([\w.]+)", text)
        what = f" ({found.group(1)})" if found else ""
        kind = "a PyTorch file" if head == _ZIP_MAGIC else "a Python pickle"
        return (f"{kind} holding Python objects{what} that could execute code when loaded; "
                "refused: it was not loaded and nothing in it ran (hoflow reads checkpoints "
                "with weights_only=True, tensors and plain containers only)")
    if not head:
        return "an empty file"
    if head == _ZIP_MAGIC:
        return "a damaged or truncated file, or a zip archive that is not a PyTorch checkpoint"
    return "a file that is not a PyTorch checkpoint"


# -- plain-container conversions (weights_only=True accepts only these) -------------------
def _np_state_to_plain(st: tuple) -> dict:
    name, keys, pos, has_gauss, cached = st
    return {"name": name, "keys": torch.from_numpy(np.asarray(keys, dtype=np.int64)),
            "pos": int(pos), "has_gauss": int(has_gauss), "cached": float(cached)}


def _np_state_from_plain(d: dict) -> tuple:
    return (d["name"], d["keys"].numpy().astype(np.uint32), d["pos"], d["has_gauss"],
            d["cached"])


def _to_lists(x):
    return [_to_lists(v) for v in x] if isinstance(x, tuple) else x


def _to_tuples(x):
    return tuple(_to_tuples(v) for v in x) if isinstance(x, list) else x
