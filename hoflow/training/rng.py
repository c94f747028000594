"""The RNG states of a training process, as plain containers a checkpoint can hold.

A run checkpoint (:class:`hoflow.checkpoints.RunCheckpoint`) stores one :func:`rng_state` per
rank and :func:`set_rng_state` restores it on ``--resume``, so a resumed run draws the same
random numbers as the uninterrupted one. Only tensors, lists, dicts and scalars are used:
``torch.load(weights_only=True)`` refuses anything else (numpy arrays, tuples of objects).
"""

from __future__ import annotations

import random
from typing import Any

import numpy as np
import torch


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
