"""Reading hoflow motion files (``.npz``) defensively: the format is in
:mod:`hoflow.data.sequence`'s docstring; :meth:`Sequence.load` / :meth:`Sequence.from_arrays`
call these functions.

A motion file may come from anyone, so reading it must never run code (``allow_pickle=False``)
and never fail with a raw exception: a missing file, a damaged archive (truncated, bad CRC,
bad deflate stream), a pickled object array, a missing key, a field of the wrong kind or rank
(``format_version`` stored as a 1-element array, ``hands`` as a 0-d string) or bad values all
raise one :class:`hoflow.errors.InputError` naming the file and, where known, the field.
"""

from __future__ import annotations

import json
import os
import zipfile
import zlib
from pathlib import Path

import numpy as np

from hoflow.errors import InputError

__all__ = ["load_motion_file", "sequence_from_arrays"]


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


def sequence_from_arrays(z, source: str = "motion file"):
    """A :class:`~hoflow.data.sequence.Sequence` from a motion file's key -> array mapping
    (e.g. an open NpzFile); the inverse of ``Sequence.to_arrays``."""
    from hoflow.data.sequence import FORMAT_VERSION, HAND_SIDES, HandParams, ObjectInfo, Sequence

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
        hands[s] = HandParams(
            global_orient=r.array(f"{s}_global_orient"), hand_pose=r.array(f"{s}_hand_pose"),
            transl=r.array(f"{s}_transl"), betas=r.array(f"{s}_betas"),
            flat_hand_mean=r.scalar(f"{s}_flat_hand_mean", "b"),
            pca_expanded=r.scalar(f"{s}_pca_expanded", "b"),
            hand_model=r.scalar(f"{s}_hand_model", "U"),
            rest_wrist=r.array(f"{s}_rest_wrist", optional=True),
            contact=r.array(f"{s}_contact", optional=True))
    obj = ObjectInfo(r.scalar("object_name", "U"), r.array("object_vertices"),
                     r.array("object_faces"), r.array("object_points"))
    return Sequence(fps=r.scalar("fps", "f"), text=r.scalar("text", "U"), object=obj,
                    object_pose=r.array("object_pose"), hands=hands, metadata=meta)


def load_motion_file(path: str | os.PathLike):
    """Read the motion file at ``path`` -> Sequence (never unpickles)."""
    p = Path(path)
    if not p.is_file():
        got = "a directory" if p.is_dir() else "no such file"
        raise InputError(p, None, "an existing hoflow motion file (.npz)", got=got)
    if not zipfile.is_zipfile(p):
        raise InputError(p, None, "a hoflow motion file (.npz, a zip archive)",
                         got="not a zip archive")
    try:
        with np.load(p, allow_pickle=False) as z:
            return sequence_from_arrays(z, source=str(p))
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
