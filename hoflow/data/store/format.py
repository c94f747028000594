"""The store's on-disk format: layout, per-sequence fields, ``store.json`` (read by
:mod:`hoflow.data.store.reader`, written by :mod:`hoflow.data.store.writer`).

Why: GraspXL has > 5 million sequences; opening one motion file per item in the training loop
is I/O- and pickle-bound. ``hoflow data prepare`` converts a dataset ONCE into fixed-length,
padded ``.npy`` arrays that are memory-mapped (``np.load(mmap_mode='r')``): an item is a few
zero-copy slices, and the OS page cache does the rest.

Layout::

    STORE/
      store.json                        the only source of truth (rewritten atomically)
      .lock                             pid of the writer while one runs (one writer per store)
      splits/<split>/shard-00000/       one folder per shard (``shard_size`` sequences, the
        records.npy                     split's last one shorter): ONE structured array
                                        (count,) holding every per-sequence field below, so a
                                        shard costs one memory map / file descriptor however
                                        many fields there are (5M sequences = ~300 shards)
        prompts.json                    prompt-table rows first seen in this shard
        meta.json                       per-sequence metadata dicts (read only on demand)
        objects/                        object-table rows first seen in this shard:
          index.json                    [{"name", "hash", "vertices": [lo, hi], "faces": [lo, hi]}]
          table.npy (K,) structured     points (1024,3) f32 canonical surface points (metres,
                                        object frame); bps (4096,) f32 their BPS code,
                                        computed ONCE per object (absent with --no-bps)
          vertices.npy (sumV,3) f32, faces.npy (sumF,3) i32   ragged canonical meshes
                                        (faces local to their object; opened only on demand)
      splits/<split>/extra/<name>.npy   per-sequence arrays added later (``Store.add_array``),
                                        e.g. latent token targets written by ``hoflow encode``

Per-sequence fields (F = ``frames``, 160 by the HO-Flow protocol; 96 for DexYCB):

    length (), int32              valid frames before padding (min(N, F)); frames >= length
                                  repeat the last valid frame (padding protocol of the paper)
    num_frames (), int32          frames of the source sequence (N may exceed F: truncated)
    fps (), float32               frames per second
    object_id (), prompt_id (), convention_id (), int32   rows of the tables below
    object_rot (F,3,3), object_transl (F,3), float32      world-from-object pose (metres)
    {right,left}_present (), bool
    {right,left}_global_orient (F,3), _hand_pose (F,45), _transl (F,3), _betas (10,), float32
                                  MANO-convention parameters; zeros where the hand is absent
    {right,left}_contact (F,), bool   per-frame hand-object contact (False where not given)
                                  (a store written with ``--hands right`` has no left columns
                                  except ``left_present``; ``store.json["hands"]`` lists them)

``convention_id`` indexes ``store.json["conventions"]``: deduplicated per-hand flags of
:class:`hoflow.data.sequence.HandParams` (flat_hand_mean, pca_expanded, hand_model, rest_wrist,
has_contact), so consumers can interpret the parameters. The per-frame validity mask is
``arange(F) < length`` (:class:`hoflow.data.torch_dataset.StoreDataset` provides it as
``valid_mask``).
Rotation is kept as a full 3x3 (not 6D/9D) so ``Split.sequence(i)`` reconstructs the source
pose exactly; 6D is one slice away (``object_rot[..., :, :2]``).

Atomicity and resume: a shard is written into ``.tmp-*`` inside its split folder, fsynced, then
renamed into place, and only then is it registered in ``store.json`` (atomic replace). Anything
not listed in store.json (temp folders, a shard renamed just before a crash) is invisible to
readers and deleted by ``--resume``, which continues from the last committed shard. Object and
prompt ids are assigned in order of first appearance, so a resumed run reproduces an
uninterrupted one exactly, given a loader that yields sequences in a deterministic order.
Writing: :class:`hoflow.data.store.writer.StoreWriter`.

Size: one sequence is 73,386 bytes at F = 160 with both hands, 40,546 with ``--hands right``
(GraspXL's 5M right-hand sequences: ~200 GB, plus ~28 kB per object for points and BPS).
Each open shard holds one memory map (a file descriptor); the reader's ``Store`` raises the
soft open-file limit when a store needs more than it allows.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from hoflow.data.motion_file import HAND_SIDES
from hoflow.errors import InputError

FORMAT = "hoflow-store"
FORMAT_VERSION = 1
SIDES = HAND_SIDES            # hand sides with parameter columns, as in a motion file
OBJECT_POINTS = 1024
TABLE_FIELDS = ("object_id", "prompt_id", "convention_id")
__all__ = ["FORMAT", "FORMAT_VERSION", "SIDES", "OBJECT_POINTS", "TABLE_FIELDS", "field_spec",
           "record_dtype", "object_dtype", "pad_frames", "read_info"]


def field_spec(frames: int, hands: tuple[str, ...] = SIDES) -> dict[str, dict]:
    """Schema of the per-sequence fields: name -> {dtype, shape (per sequence), per_frame}.

    ``hands`` limits the per-hand parameter columns (``{side}_present`` is always there):
    ``("right",)`` halves the size of right-hand-only data such as GraspXL."""
    spec = {
        "length": ("int32", (), False), "num_frames": ("int32", (), False),
        "fps": ("float32", (), False), "object_id": ("int32", (), False),
        "prompt_id": ("int32", (), False), "convention_id": ("int32", (), False),
        "object_rot": ("float32", (frames, 3, 3), True),
        "object_transl": ("float32", (frames, 3), True),
    }
    for s in SIDES:
        spec[f"{s}_present"] = ("bool", (), False)
        if s not in hands:
            continue
        spec[f"{s}_global_orient"] = ("float32", (frames, 3), True)
        spec[f"{s}_hand_pose"] = ("float32", (frames, 45), True)
        spec[f"{s}_transl"] = ("float32", (frames, 3), True)
        spec[f"{s}_betas"] = ("float32", (10,), False)
        spec[f"{s}_contact"] = ("bool", (frames,), True)
    return {k: {"dtype": d, "shape": list(sh), "per_frame": pf} for k, (d, sh, pf) in spec.items()}


def record_dtype(fields: dict[str, dict]) -> np.dtype:
    """The structured dtype of one sequence's row in ``records.npy`` (from ``field_spec``)."""
    return np.dtype([(k, np.dtype(v["dtype"]), tuple(v["shape"])) for k, v in fields.items()])


def object_dtype(points: int, bps_dim: int | None) -> np.dtype:
    """The structured dtype of one row of an object part's ``table.npy``."""
    cols = [("points", np.float32, (points, 3))]
    return np.dtype(cols + ([("bps", np.float32, (bps_dim,))] if bps_dim else []))


def pad_frames(a: np.ndarray, frames: int) -> np.ndarray:
    """(N, ...) -> (frames, ...): truncate, or pad by repeating the last frame (zeros if N=0)."""
    a = np.asarray(a)
    n = a.shape[0]
    if n == 0:
        return np.zeros((frames,) + a.shape[1:], a.dtype)
    return a[np.minimum(np.arange(frames), n - 1)]


def read_info(path: str | os.PathLike) -> dict:
    """Parse and validate ``store.json`` of the store at ``path``."""
    f = Path(path) / "store.json"
    if not f.is_file():
        raise InputError(path, None, "a hoflow store folder containing store.json "
                         "(make one with `hoflow data prepare`)", got="no store.json")
    try:
        info = json.loads(f.read_text(encoding="utf-8"))
    except json.JSONDecodeError as e:
        raise InputError(f, None, "valid JSON", got=str(e)) from None
    if info.get("format") != FORMAT or info.get("format_version", 0) > FORMAT_VERSION:
        raise InputError(f, "format", f"{FORMAT} version <= {FORMAT_VERSION}",
                         got=f"{info.get('format')} {info.get('format_version')}")
    return info
