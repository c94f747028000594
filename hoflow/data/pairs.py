"""The distinct (prompt, object) pairs of a store split: what ``hoflow sample`` generates for.

    >>> from hoflow.data.pairs import split_pairs
    >>> pairs = split_pairs("data/store", "test")      # [(prompt, ObjectInfo), ...]
"""

from __future__ import annotations

import os

import numpy as np

from hoflow.data.sequence import ObjectInfo
from hoflow.data.store import Store

__all__ = ["split_pairs"]


def split_pairs(data: str | os.PathLike, split: str) -> list[tuple[str, ObjectInfo]]:
    """Distinct (prompt, ObjectInfo) pairs of ``split`` of the store ``data``, in order of
    first appearance (the object: the store's mesh in metres, its canonical points).

    (Not named ``test_*``: pytest would collect it from any test module importing it.)"""
    store = Store(data)
    sp = store.split(split)
    ids = sp.batch(np.arange(len(sp)), ["prompt_id", "object_id"])
    seen, pairs = set(), []
    for pid, oid in zip(ids["prompt_id"].tolist(), ids["object_id"].tolist()):
        if (pid, oid) in seen:
            continue
        seen.add((pid, oid))
        v, f = store.objects.mesh(oid)
        obj = ObjectInfo(store.objects.names[oid], np.array(v, np.float32),
                         np.array(f, np.int64), np.array(store.objects.points[oid], np.float32))
        pairs.append((store.prompts[pid], obj))
    return pairs
