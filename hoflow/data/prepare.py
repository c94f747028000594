"""Convert a dataset ONCE into a sharded memory-mapped store (``hoflow data prepare``).

    >>> from hoflow.data.prepare import prepare_store
    >>> done = prepare_store("synthetic", "data/synth", "data/store", frames=160)
    >>> done.summary()      # 'train 5, test 2 sequences; 3 objects, 2 prompts, 1 shards, F=160'

Sources (``dataset``):

* ``grab | dexycb | oakink | graspxl``: the real dataset loaders (``hoflow.data.<name>``),
  which apply the dataset's own protocol (trimming, fps, split). ``loader_options`` pass
  loader options as ``KEY=VALUE`` strings (``--opt``; e.g. ``max_files=1000``,
  ``num_test=5000`` for GraspXL).
* ``synthetic``: any folder of hoflow motion files (``.npz``), e.g. from ``hoflow data synth``.
  A split's files are, in this order of preference: the entries of ``manifest.json``
  (``{"sequences": [{"file" or "path", "split", "object"}, ...]}`` as ``hoflow data synth``
  writes, or a list of paths) whose ``split`` matches; the files under ``ROOT/<split>/``;
  otherwise an object-based split: ``held_out_objects`` (10 %) of the objects are 'test'.

Listable sources (synthetic folders, GraspXL) convert in parallel with ``workers`` and resume
without re-reading committed items; the other loaders are iterated sequentially (a resume
re-reads the committed sequences).

Sequences longer than ``frames`` are truncated, shorter ones padded by repeating the last
frame (``length`` keeps the valid count). Default frames: the dataset protocol's
(``hoflow.data.splits.PROTOCOLS``: 160; 96 for DexYCB), 160 for synthetic.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import itertools
import json
import os
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator, Sequence as Seq

import numpy as np

from hoflow.errors import InputError
from hoflow.utils.options import parse_key_values

__all__ = ["DATASETS", "PreparedStore", "prepare_store", "list_motion_files", "iter_records",
           "default_frames", "check_root", "check_splits"]

DATASETS = ("grab", "dexycb", "oakink", "graspxl", "synthetic")


# ------------------------------------------------------------------------- folder sources
def list_motion_files(root: str | os.PathLike, split: str, held_out: float = 0.0) -> list[Path]:
    """The motion files of ``split`` in a folder (see the module docstring), in a fixed order.

    Without split information, ``held_out`` > 0 makes an object-based split: that fraction of
    the objects (at least one when there are two or more), chosen by a stable hash of their
    names, goes to 'test', the rest to 'train' (unseen-object evaluation, as the protocols)."""
    root = Path(root)
    man = root / "manifest.json"
    objects = None
    if man.is_file():
        try:
            data = json.loads(man.read_text(encoding="utf-8"))
        except json.JSONDecodeError as e:
            raise InputError(man, None, "valid JSON", got=str(e)) from None
        entries = data.get("sequences", data.get("files", [])) if isinstance(data, dict) else data
        if not isinstance(entries, list) or not all(
                isinstance(e, str) or (isinstance(e, dict) and (e.get("path") or e.get("file")))
                for e in entries):
            raise InputError(man, "sequences", "a list of file names or {file|path, split, "
                             "object} entries", got=type(entries).__name__)
        entries = [{"file": e} if isinstance(e, str) else e for e in entries]
        if any(e.get("split") is not None for e in entries):
            return [root / (e.get("path") or e["file"]) for e in entries if e.get("split") == split]
        files = [root / (e.get("path") or e["file"]) for e in entries]
        if all(e.get("object") for e in entries):
            objects = [str(e["object"]) for e in entries]
    elif (root / split).is_dir():
        return sorted((root / split).rglob("*.npz"))
    else:
        files = sorted(f for f in root.rglob("*.npz") if not f.name.startswith("."))
    if held_out <= 0:
        return files if split == "train" else []
    if objects is None:  # read just the name member of each motion file
        objects = []
        for f in files:
            with np.load(f, allow_pickle=False) as z:
                objects.append(str(z["object_name"]))
    names = sorted(set(objects), key=lambda n: hashlib.sha1(n.encode()).hexdigest())
    k = min(len(names) - 1, max(1, round(held_out * len(names)))) if len(names) > 1 else 0
    test = set(names[:k])
    return [f for f, o in zip(files, objects) if (o in test) == (split == "test")]


# ------------------------------------------------------------------------- item sources
# A source is (items, load): a cheap, deterministic list of picklable items and a picklable
# ``load(item) -> Sequence | None`` (None: the dataset's protocol skips that item). With a
# listing, a resume jumps straight to the committed position and workers convert in
# parallel. Synthetic folders and GraspXL (an adapter here) are listable; for the other
# loaders their iterator is used sequentially (a resume then re-reads the committed sequences).

def _load_motion(path: str):
    from hoflow.data.sequence import Sequence
    return Sequence.load(path)


@functools.lru_cache(maxsize=4)  # per process: GraspXL files are grouped by object
def _graspxl_object(mesh: str, name: str, num_points: int):
    from hoflow.data import graspxl
    return graspxl.load_object(Path(mesh), name, num_points)


def _load_graspxl(root: str, prompt: str, num_points: int, num_test: int, item):
    from hoflow.data import graspxl, splits
    i, f = item
    obj = _graspxl_object(str(graspxl.mesh_path(root, Path(f))), Path(f).parent.name, num_points)
    return graspxl.read_graspxl_file(f, obj, prompt, splits.graspxl_split(i, num_test))


def _graspxl_source(root: str, split: str, opts: dict):
    from hoflow.data import graspxl, splits
    known = {"num_test", "prompt", "num_points", "max_files"}
    if set(opts) - known:
        return None  # options this adapter does not know: let the loader handle them
    num_test = opts.get("num_test", splits.GRASPXL_NUM_TEST_FILES)
    splits.check_split(split, "graspxl")
    items = [(i, str(f)) for i, f in enumerate(graspxl.find_motion_files(root))
             if split == "all" or splits.graspxl_split(i, num_test) == split]
    items = items[:opts["max_files"]] if opts.get("max_files") is not None else items
    return items, functools.partial(_load_graspxl, root, opts.get("prompt", graspxl.DEFAULT_PROMPT),
                                    opts.get("num_points", 1024), num_test)


def _source(dataset: str, root: str, split: str, held_out: float, opts: dict):
    """(items, load) for listable sources, or None (use the loader's iterator)."""
    if dataset == "synthetic":
        files = list_motion_files(root, split, held_out)
        return [str(f) for f in files], _load_motion
    if dataset == "graspxl":
        return _graspxl_source(root, split, opts)
    return None


_SENT: set = set()  # in a worker process: objects whose full entry this worker already sent


def _convert(load, pos: int, item, ship_once: bool = False, bps: bool = False):
    """Worker body: item -> record with its source position (or None if skipped).

    ``ship_once`` (parallel workers): an object's mesh, points and (``bps``) BPS code travel
    back to the writer with this worker's first record of it, later ones carry a reference.
    Results arrive in source order, so the writer always sees the full entry first."""
    from hoflow.data.store import record_from_sequence
    seq = load(item)
    if seq is None:
        return None
    rec = record_from_sequence(seq)
    rec["source_pos"] = pos + 1
    if ship_once:
        obj = rec["object"]
        key = (obj.name, obj.geometry_hash())
        if key in _SENT:
            rec["object"] = obj.reference()
        else:
            _SENT.add(key)
            if bps and obj.points is not None:
                from hoflow.geometry.bps import bps_encode  # numpy in, numpy out
                obj.bps = bps_encode(np.asarray(obj.points, np.float32))
    return rec


def iter_records(dataset: str, root: str, split: str, start: int = 0, *,
                 limit: int | None = None, workers: int = 0, bps: bool = True,
                 held_out_objects: float = 0.0, opts: dict | None = None
                 ) -> tuple[Iterator[dict | None], int | None]:
    """(records of ``split`` from source position ``start`` (None = a skipped item), their
    count, None for a loader's iterator); ``opts``: the loader's keyword options."""
    from hoflow.data.store import record_from_sequence
    opts = opts or {}
    src = _source(dataset, root, split, held_out_objects, opts)
    if src is None:
        from hoflow.data import LOADERS
        seqs = LOADERS[dataset](root, split, **opts)
        seqs = itertools.islice(seqs, start, limit)  # deterministic order assumed
        return (dict(record_from_sequence(s), source_pos=start + k + 1)
                for k, s in enumerate(seqs)), None
    items, load = src
    items = items[:limit]
    todo = list(enumerate(items))[start:]
    if workers and workers > 1 and len(todo) > 1:
        fn = functools.partial(_star_convert, load, bps=bps)
        return _parallel(fn, todo, workers), len(todo)
    return (_convert(load, k, it) for k, it in todo), len(todo)


def _star_convert(load, pair, bps: bool = False):
    return _convert(load, *pair, ship_once=True, bps=bps)


def _parallel(fn, todo: list, workers: int) -> Iterator:
    from hoflow.utils.pool import spawn_pool   # workers leave Ctrl-C to this process

    with spawn_pool(workers) as pool:
        # small chunks for small jobs (every worker busy), up to 8 items to cut IPC overhead
        yield from pool.imap(fn, todo, chunksize=max(1, min(8, len(todo) // (4 * workers))))


def default_frames(dataset: str) -> int:
    """The store length of ``dataset``: its protocol's ``max_frames`` (160 for synthetic)."""
    if dataset == "synthetic":
        return 160
    from hoflow.data.splits import PROTOCOLS
    return PROTOCOLS[dataset].max_frames


def check_root(dataset: str, root: str | os.PathLike) -> None:
    """``root`` is an existing folder (for synthetic: one with motion files or a manifest)."""
    root = Path(root).expanduser()
    if not root.is_dir():
        raise InputError("--root", None, f"an existing {dataset} dataset folder",
                         got=f"{root} (no such folder)")
    if dataset == "synthetic" and not (root / "manifest.json").is_file() \
            and next(root.rglob("*.npz"), None) is None:
        raise InputError(root, None, "a folder of hoflow motion files (*.npz) or a "
                         "manifest.json", got="no .npz files")


def check_splits(dataset: str, root: str | os.PathLike, splits: Seq[str]) -> list[str]:
    """``splits`` as a list, each a split the source can produce (see the module docstring):
    for a synthetic folder train, test, its sub-folders and its manifest's splits."""
    splits = list(splits)
    if dataset == "synthetic":
        root = Path(root)
        known = {"train", "test"} | {d.name for d in root.iterdir()
                                     if d.is_dir() and not d.name.startswith(".")}
        man = root / "manifest.json"
        if man.is_file():
            with contextlib.suppress(ValueError, OSError, AttributeError, TypeError):
                data = json.loads(man.read_text(encoding="utf-8"))
                entries = data.get("sequences", []) if isinstance(data, dict) else data
                known |= {str(e["split"]) for e in entries
                          if isinstance(e, dict) and e.get("split") is not None}
    else:
        from hoflow.data.splits import SPLITS
        known = set(SPLITS)
    bad = [x for x in splits if x not in known]
    if not splits or bad or len(set(splits)) < len(splits):
        raise InputError("--splits", None, "distinct comma-separated names among "
                         f"{', '.join(sorted(known))}", got=repr(",".join(splits)))
    return splits


# ---------------------------------------------------------------------------------- run
@dataclass
class PreparedStore:
    """What :func:`prepare_store` left: the store folder, its ``store.json`` info, and whether
    it was complete already (a resume of a finished store does nothing)."""

    path: Path
    info: dict
    already_complete: bool = False

    def summary(self) -> str:
        """One line: sequences per split, objects, prompts, shards, frames."""
        parts = [f"{k} {v['count']}" for k, v in self.info["splits"].items()]
        return (", ".join(parts) + f" sequences; {self.info['num_objects']} objects, "
                f"{self.info['num_prompts']} prompts, {len(self.info['shards'])} shards, "
                f"F={self.info['frames']}")


def prepare_store(dataset: str, root: str | os.PathLike, out: str | os.PathLike, *,
                  frames: int | None = None, splits: Seq[str] = ("train", "test"),
                  shard_size: int = 16384, workers: int = 0, held_out_objects: float = 0.1,
                  limit: int | None = None, hands: Seq[str] = ("right", "left"),
                  bps: bool = True, loader_options: Seq[str] = (), force: bool = False,
                  resume: bool = False, progress: bool = True) -> PreparedStore:
    """Convert ``dataset`` at ``root`` into the store ``out`` (see the module docstring).

    Args:
        dataset: one of :data:`DATASETS`.
        frames: fixed sequence length F (a multiple of 4; default :func:`default_frames`).
        splits: the splits to write (each one the source has, :func:`check_splits`).
        shard_size: sequences per shard; workers: conversion processes for listable sources
            (0 or 1: none); limit: at most this many source items per split.
        held_out_objects: synthetic folders without split information: this fraction of the
            objects (stable hash of the name) forms the test split (0: all train).
        hands: hands whose parameter columns are stored ('right' halves right-only data).
        bps: compute the per-object BPS codes.
        loader_options: ``KEY=VALUE`` strings for a real dataset's loader (VALUE parsed as
            JSON when it parses), recorded verbatim so a resume can compare them.
        force: overwrite an existing store; resume: continue an interrupted one from its last
            complete shard (with the same root and split options, else an InputError).
        progress: a progress bar per split.
    An interrupted conversion keeps its committed shards (``resume`` continues after them);
    if nothing was committed to a new store, its folder is removed again.
    """
    from tqdm import tqdm

    from hoflow.data.store import StoreWriter, read_info
    from hoflow.version import __version__

    check_root(dataset, root)
    root = str(Path(root).expanduser().resolve())
    frames = frames or default_frames(dataset)
    splits = check_splits(dataset, root, splits)
    hands, loader_options = list(hands), list(loader_options)
    opts = {} if dataset == "synthetic" else parse_key_values(loader_options, "--opt")
    out_given, out = str(out), Path(out)
    options = {"splits": splits, "limit": limit, "opts": loader_options,
               "held_out_objects": held_out_objects if dataset == "synthetic" else None}
    if resume and (out / "store.json").is_file():
        info = read_info(out)
        was = info.get("provenance", {}).get("source_root")
        if was and was != root:
            raise InputError(out / "store.json", "provenance.source_root",
                             f"{root} to resume this store", got=was)
        was_opts = info.get("provenance", {}).get("options")
        if was_opts is not None and was_opts != options:
            raise InputError(out / "store.json", "provenance.options",
                             f"{options} to resume this store", got=was_opts)
        if info.get("status") == "complete":
            return PreparedStore(out, info, already_complete=True)
    command = _command(dataset, root, out_given, frames, shard_size, splits, hands,
                       held_out_objects, limit, bps, loader_options)
    provenance = {"source_root": root, "hoflow_version": __version__, "command": command,
                  "options": options}
    fresh = not out.exists() or (out.is_dir() and not any(out.iterdir())) or force
    writer = StoreWriter(out, dataset=dataset, frames=frames, shard_size=shard_size,
                         force=force, resume=resume, provenance=provenance,
                         bps_fn=None if bps else False, hands=tuple(hands))
    try:
        for split in splits:
            start = writer.resume_position(split)
            writer.ensure_split(split)
            records, total = iter_records(dataset, root, split, start, limit=limit,
                                          workers=workers, bps=bps,
                                          held_out_objects=held_out_objects, opts=opts)
            with contextlib.closing(records), tqdm(total=total, desc=f"prepare {split}",
                                                   unit="item", dynamic_ncols=True,
                                                   disable=not progress) as bar:
                for rec in records:
                    if rec is not None:
                        writer.add(split, rec)
                    bar.update(1)
            writer.flush(split)
    except BaseException:
        writer.abort()  # the committed shards stay; a resume continues after them
        if fresh and not writer.info["shards"]:  # nothing worth resuming: leave no skeleton
            shutil.rmtree(out, ignore_errors=True)
        raise
    writer.close()
    return PreparedStore(out, writer.info)


def _command(dataset: str, root: str, out: str, frames: int, shard_size: int,
             splits: list[str], hands: list[str], held_out_objects: float, limit: int | None,
             bps: bool, loader_options: list[str]) -> str:
    """The equivalent ``hoflow data prepare`` command line (for provenance)."""
    import shlex
    parts = ["hoflow", "data", "prepare", "--dataset", dataset, "--root", root,
             "--out", out, "--frames", str(frames), "--shard-size", str(shard_size),
             "--splits", ",".join(splits), "--hands", ",".join(hands)]
    if dataset == "synthetic":
        parts += ["--held-out-objects", str(held_out_objects)]
    parts += (["--limit", str(limit)] if limit is not None else []) + \
        ([] if bps else ["--no-bps"]) + [x for o in loader_options for x in ("--opt", o)]
    return " ".join(shlex.quote(p) for p in parts)
