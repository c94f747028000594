"""The hoflow motion file (``.npz``): its format, the writer's key -> array dict, and the
defensive reader behind :meth:`Sequence.load` / :meth:`Sequence.from_arrays`
(:class:`hoflow.data.sequence.Sequence`).

A motion file may come from anyone, so reading it must never run code (``allow_pickle=False``)
and never fail with a raw exception: a missing file, a damaged archive (truncated, bad CRC,
bad deflate stream), a pickled object array, a missing key, a field of the wrong kind or rank
(``format_version`` stored as a 1-element array, ``hands`` as a 0-d string) or bad values all
raise one :class:`hoflow.errors.InputError` naming the file and, where known, the field.

This module knows the keys and builds no Sequence itself (``sequence`` imports it, not the
other way round): :func:`fields_from_arrays` returns the constructor fields and
:func:`read_motion_file` takes the builder.

Motion file (``.npz``, ``format_version`` 1)
-------------------------------------------
Written atomically by :meth:`Sequence.save`; read by :meth:`Sequence.load` with
``allow_pickle=False``. Strings are
numpy unicode arrays, booleans 0-d bool arrays, metadata a JSON string. ``<s>`` is a hand side.

| key | dtype | shape | meaning |
|---|---|---|---|
| `format_version` | int64 | () | 1; newer versions are refused ("written by a newer hoflow") |
| `fps` | float64 | () | frames per second |
| `text` | unicode | () | text prompt, e.g. "lift the mug" |
| `object_name` | unicode | () | object name |
| `object_vertices` | float32 | (V,3) | canonical object mesh vertices, metres, object frame |
| `object_faces` | int64 | (F,3) | triangle indices into `object_vertices` |
| `object_points` | float32 | (P,3) | surface samples (P = 1024 by default), object frame |
| `object_pose` | float32 | (N,4,4) | world-from-object rigid transform per frame |
| `hands` | unicode | (H,) | present hand sides, subset of ["right", "left"] |
| `<s>_global_orient` | float32 | (N,3) | wrist axis-angle, world frame |
| `<s>_hand_pose` | float32 | (N,45) | finger axis-angle, 15 joints x 3, MANO order |
| `<s>_transl` | float32 | (N,3) | MANO transl, metres |
| `<s>_betas` | float32 | (10,) | MANO shape coefficients |
| `<s>_flat_hand_mean` | bool | () | True: `hand_pose` absolute w.r.t. the flat hand |
| `<s>_pca_expanded` | bool | () | True: `hand_pose` is full 45-D axis-angle |
| `<s>_hand_model` | unicode | () | "mano" or "builtin": the model the params were made for |
| `<s>_rest_wrist` | float32 | (3,) | optional: J0 the `transl` refers to |
| `<s>_contact` | bool | (N,) | optional: per-frame hand-object contact |
| `metadata` | unicode | () | JSON object: dataset, source file, split, up_axis, provenance |
"""

from __future__ import annotations

import json
import os
import zipfile
import zlib
from pathlib import Path
from typing import Callable

import numpy as np

from hoflow.errors import InputError

__all__ = ["FORMAT_VERSION", "HAND_SIDES", "sequence_to_arrays", "fields_from_arrays",
           "read_motion_file"]

FORMAT_VERSION = 1
HAND_SIDES = ("right", "left")   # the hands a file (and a Sequence) can hold, in file order


class _Fields:
    """Typed access to a motion file's arrays: each key checked for presence, kind and rank,
    with the file and the key named in the error."""

    # kind code -> (accepted numpy dtype kinds, what the error says, Python conversion)
    _KINDS = {"i": ("iu", "an integer", int), "f": ("iuf", "a number", float),
              "b": ("b", "a boolean", bool), "U": ("U", "a string", str)}

    def __init__(self, z, source: str):
        self.z, self.keys, self.source = z, set(z.keys()), source

    def array(self, key: str, optional: bool = False):
        if key not in self.keys:
            if optional:
                return None
            raise InputError(self.source, key, "this key (a hoflow motion file)", got="missing")
        return self.z[key]

    def scalar(self, key: str, kind: str):
        a = self.array(key)
        kinds, what, conv = self._KINDS[kind]
        if a.ndim != 0 or a.dtype.kind not in kinds:
            raise InputError(self.source, key, f"{what} stored as a 0-d array",
                             got=f"{a.dtype} array of shape {a.shape}")
        return conv(a[()])

    def strings(self, key: str) -> list[str]:
        a = self.array(key)
        if a.ndim != 1 or (a.dtype.kind != "U" and a.size):
            raise InputError(self.source, key, "a 1-D array of strings",
                             got=f"{a.dtype} array of shape {a.shape}")
        return [str(x) for x in a]


def sequence_to_arrays(seq) -> dict[str, np.ndarray]:
    """The key -> array dict of a Sequence's motion file (the table above); ``np.savez`` it."""
    src = seq.metadata.get("source", "sequence")
    try:
        meta = json.dumps(seq.metadata, sort_keys=True, allow_nan=False)
    except (TypeError, ValueError) as e:
        raise InputError(src, "metadata", "JSON-serialisable values", got=str(e))
    out = {
        "format_version": np.array(FORMAT_VERSION, np.int64),
        "fps": np.array(seq.fps, np.float64),
        "text": np.array(seq.text, dtype=np.str_),
        "object_name": np.array(seq.object.name, dtype=np.str_),
        "object_vertices": seq.object.vertices, "object_faces": seq.object.faces,
        "object_points": seq.object.points, "object_pose": seq.object_pose,
        "hands": np.array(list(seq.hands), dtype="<U5").reshape(-1),
        "metadata": np.array(meta, dtype=np.str_),
    }
    for s, h in seq.hands.items():
        out.update({f"{s}_global_orient": h.global_orient, f"{s}_hand_pose": h.hand_pose,
                    f"{s}_transl": h.transl, f"{s}_betas": h.betas,
                    f"{s}_flat_hand_mean": np.array(h.flat_hand_mean),
                    f"{s}_pca_expanded": np.array(h.pca_expanded),
                    f"{s}_hand_model": np.array(h.hand_model, dtype=np.str_)})
        if h.rest_wrist is not None:
            out[f"{s}_rest_wrist"] = h.rest_wrist
        if h.contact is not None:
            out[f"{s}_contact"] = h.contact
    return out


def fields_from_arrays(z, source: str = "motion file") -> dict:
    """The Sequence fields stored in a motion file's key -> array mapping (e.g. an open
    NpzFile), checked key by key: ``{"fps", "text", "object": {name, vertices, faces,
    points}, "object_pose", "hands": {side: HandParams fields}, "metadata"}``. The
    Sequence's own validation (shapes, finiteness, rigidity) runs when it is built."""
    r = _Fields(z, source)
    ver = r.scalar("format_version", "i")
    if ver > FORMAT_VERSION:
        raise InputError(source, "format_version", f"<= {FORMAT_VERSION}", got=f"{ver} "
                         "(written by a newer hoflow; upgrade hoflow to read it)")
    if ver < 1:
        raise InputError(source, "format_version", "1", got=ver)
    try:
        meta = json.loads(r.scalar("metadata", "U"))
    except json.JSONDecodeError as e:
        raise InputError(source, "metadata", "a JSON object", got=str(e))
    if not isinstance(meta, dict):
        raise InputError(source, "metadata", "a JSON object", got=type(meta).__name__)
    hands = {}
    for s in r.strings("hands"):
        if s not in HAND_SIDES:
            raise InputError(source, "hands", f"sides among {HAND_SIDES}", got=repr(s))
        hands[s] = dict(
            global_orient=r.array(f"{s}_global_orient"), hand_pose=r.array(f"{s}_hand_pose"),
            transl=r.array(f"{s}_transl"), betas=r.array(f"{s}_betas"),
            flat_hand_mean=r.scalar(f"{s}_flat_hand_mean", "b"),
            pca_expanded=r.scalar(f"{s}_pca_expanded", "b"),
            hand_model=r.scalar(f"{s}_hand_model", "U"),
            rest_wrist=r.array(f"{s}_rest_wrist", optional=True),
            contact=r.array(f"{s}_contact", optional=True))
    obj = dict(name=r.scalar("object_name", "U"), vertices=r.array("object_vertices"),
               faces=r.array("object_faces"), points=r.array("object_points"))
    return {"fps": r.scalar("fps", "f"), "text": r.scalar("text", "U"), "object": obj,
            "object_pose": r.array("object_pose"), "hands": hands, "metadata": meta}


def read_motion_file(path: str | os.PathLike, build: Callable):
    """Open the motion file at ``path`` (never unpickles) and return ``build(arrays, source)``
    (``Sequence.from_arrays``); every failure, the builder's validation included, becomes
    one InputError naming the file."""
    p = Path(path)
    if not p.is_file():
        got = "a directory" if p.is_dir() else "no such file"
        raise InputError(p, None, "an existing hoflow motion file (.npz)", got=got)
    if not zipfile.is_zipfile(p):
        raise InputError(p, None, "a hoflow motion file (.npz, a zip archive)",
                         got="not a zip archive")
    try:
        with np.load(p, allow_pickle=False) as z:
            return build(z, str(p))
    except InputError as e:
        if e.source == str(p):
            raise
        # Sequence.validate names its metadata's source (or just "sequence"): name the file
        src = str(p) if e.source in ("sequence", "motion file") else f"{p} ({e.source})"
        raise InputError(src, e.field, e.expected, e.got) from None
    except ValueError as e:  # object arrays need pickle: refuse them (also reshape errors)
        raise InputError(p, None, "a hoflow motion file without pickled objects", got=str(e))
    except (OSError, EOFError, zipfile.BadZipFile, zlib.error) as e:  # truncated, bad CRC
        kind = "zlib.error" if isinstance(e, zlib.error) else type(e).__name__
        raise InputError(p, None, "a readable .npz motion file (this one is damaged)",
                         got=f"{kind}: {e}")
