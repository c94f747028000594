"""What the store writer takes: one record per sequence (:func:`record_from_sequence`) and
the object it shows (:class:`ObjectEntry`, deduplicated by name + geometry hash).

A record is ``{"arrays": unpadded per-sequence fields (see :mod:`hoflow.data.store.format`),
"object": ObjectEntry, "prompt": str, "convention": per-hand HandParams flags, "meta": dict}``
plus, from ``hoflow data prepare``, ``"source_pos"`` (source items consumed so far).
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

import numpy as np

from hoflow.data.store.format import SIDES

__all__ = ["ObjectEntry", "record_from_sequence"]


@dataclass
class ObjectEntry:
    """One object as the writer receives it: canonical mesh (metres) and optional points.

    A *reference* (``vertices is None``, ``hash`` set) names an object whose full entry an
    earlier record already carried: parallel workers send each mesh once, not per sequence.
    ``bps`` may be precomputed (by a worker); otherwise the writer computes it once."""

    name: str
    vertices: np.ndarray | None    # (V,3)
    faces: np.ndarray | None       # (F,3)
    points: np.ndarray | None = None  # (1024,3) canonical surface points, sampled if None
    hash: str | None = None
    bps: np.ndarray | None = None     # (D,) precomputed BPS code of ``points``

    def geometry_hash(self) -> str:
        """16 hex digits of SHA-1 over the float32 vertices and int64 faces (computed once)."""
        if self.hash is None:
            h = hashlib.sha1(np.ascontiguousarray(self.vertices, np.float32).tobytes())
            h.update(np.ascontiguousarray(self.faces, np.int64).tobytes())
            self.hash = h.hexdigest()[:16]
        return self.hash

    def reference(self) -> "ObjectEntry":
        """This object as a reference: name and hash only (its mesh was sent already)."""
        return ObjectEntry(self.name, None, None, hash=self.geometry_hash())


def record_from_sequence(seq) -> dict:
    """A :class:`hoflow.data.Sequence` -> the writer's record (unpadded arrays + table rows)."""
    n = seq.num_frames
    arrays = {"length": n, "num_frames": n, "fps": seq.fps,
              "object_rot": seq.object_pose[:, :3, :3], "object_transl": seq.object_pose[:, :3, 3]}
    convention = {}
    for s in SIDES:
        h = seq.hands.get(s)
        arrays[f"{s}_present"] = h is not None
        if h is None:
            continue
        arrays.update({f"{s}_global_orient": h.global_orient, f"{s}_hand_pose": h.hand_pose,
                       f"{s}_transl": h.transl, f"{s}_betas": h.betas})
        if h.contact is not None:
            arrays[f"{s}_contact"] = h.contact
        convention[s] = {"flat_hand_mean": bool(h.flat_hand_mean),
                         "pca_expanded": bool(h.pca_expanded), "hand_model": h.hand_model,
                         "rest_wrist": None if h.rest_wrist is None else h.rest_wrist.tolist(),
                         "has_contact": h.contact is not None}
    o = seq.object
    return {"arrays": arrays, "object": ObjectEntry(o.name, o.vertices, o.faces, o.points),
            "prompt": seq.text, "convention": convention, "meta": seq.metadata}
