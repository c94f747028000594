"""``hoflow data prepare``: convert a dataset ONCE into a sharded memory-mapped store.

Sources (``--dataset``):

* ``grab | dexycb | oakink | graspxl``: the real dataset loaders (``hoflow.data.<name>``),
  which apply the dataset's own protocol (trimming, fps, split). ``--opt KEY=VALUE`` passes
  loader options (e.g. ``--opt max_files=1000 --opt num_test=5000`` for GraspXL).
* ``synthetic``: any folder of hoflow motion files (``.npz``), e.g. from ``hoflow data synth``.
  A split's files are, in this order of preference: the entries of ``manifest.json``
  (``{"sequences": [{"file" or "path", "split", "object"}, ...]}`` as ``hoflow data synth``
  writes, or a list of paths) whose ``split`` matches; the files under ``ROOT/<split>/``;
  otherwise an object-based split: ``--held-out-objects`` (10 %) of the objects are 'test'.

Listable sources (synthetic folders, GraspXL, and any loader module defining ``list_items`` /
``load_item``) convert in parallel with ``--workers`` and resume without re-reading committed
items; other loaders are iterated sequentially (a resume re-reads the committed sequences).

Sequences longer than ``--frames`` are truncated, shorter ones padded by repeating the last
frame (``length`` keeps the valid count). Default frames: the dataset protocol's
(``hoflow.data.splits.PROTOCOLS``: 160; 96 for DexYCB), 160 for synthetic.
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import hashlib
import importlib
import itertools
import json
import math
import os
import shutil
import sys
from pathlib import Path
from typing import Iterator

import numpy as np

from hoflow.utils.options import parse_key_values
from hoflow.errors import InputError

EXAMPLES = """examples:
  hoflow data prepare --dataset synthetic --root data/synth --out data/store
  hoflow data prepare --dataset graspxl --root ~/GraspXL --out data/graspxl --workers 2
  hoflow data prepare --dataset grab --root ~/GRAB --out data/grab --frames 160
  hoflow data prepare --dataset graspxl --root ~/GraspXL --out data/graspxl --resume
"""

DATASETS = ("grab", "dexycb", "oakink", "graspxl", "synthetic")


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("--dataset", required=True, choices=DATASETS, help="source dataset kind")
    p.add_argument("--root", required=True, help="dataset root folder (synthetic: a folder of "
                   "motion files, optionally with manifest.json)")
    p.add_argument("--out", required=True, help="store folder to create")
    p.add_argument("--frames", type=int, default=None,
                   help="fixed length F (pad by repeating the last frame / truncate); "
                   "default: the dataset protocol's (160; DexYCB 96)")
    p.add_argument("--shard-size", type=int, default=16384,
                   help="sequences per shard (16384: ~300 shards, i.e. ~600 open files, for 5M)")
    p.add_argument("--splits", default="train,test", help="comma-separated splits (train,test)")
    p.add_argument("--workers", type=int, default=0,
                   help="parallel conversion processes for listable sources (0: none)")
    p.add_argument("--held-out-objects", type=float, default=0.1, metavar="FRACTION",
                   help="synthetic folders without split information: this fraction of the "
                   "objects (stable hash of the name) forms the test split (0.1; 0: all train)")
    p.add_argument("--limit", type=int, default=None, help="at most this many source items per split")
    p.add_argument("--hands", default="right,left",
                   help="hands whose parameter columns are stored (right,left); 'right' halves "
                   "the size of right-hand-only data such as GraspXL")
    p.add_argument("--no-bps", action="store_true", help="do not compute per-object BPS codes")
    p.add_argument("--opt", action="append", default=[], metavar="KEY=VALUE",
                   help="loader option for real datasets (repeatable; VALUE parsed as JSON if possible)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--force", action="store_true", help="overwrite an existing store")
    g.add_argument("--resume", action="store_true",
                   help="continue an interrupted prepare from its last complete shard")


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
# listing, --resume jumps straight to the committed position and --workers converts in
# parallel. Real loaders may provide ``list_items(root, split, **opts)`` and
# ``load_item(root, item, **opts)``; GraspXL has an adapter here; otherwise the loader's
# iterator is used sequentially (a resume then re-reads the committed sequences).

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
    if set(opts) - known or not all(hasattr(graspxl, n) for n in (
            "find_motion_files", "mesh_path", "load_object", "read_graspxl_file")):
        return None  # options this adapter does not know: let the loader handle them
    num_test = opts.get("num_test", splits.GRASPXL_NUM_TEST_FILES)
    splits.check_split(split, "graspxl")
    items = [(i, str(f)) for i, f in enumerate(graspxl.find_motion_files(root))
             if split == "all" or splits.graspxl_split(i, num_test) == split]
    items = items[:opts["max_files"]] if opts.get("max_files") is not None else items
    return items, functools.partial(_load_graspxl, root, opts.get("prompt", graspxl.DEFAULT_PROMPT),
                                    opts.get("num_points", 1024), num_test)


def _source(args, split: str):
    """(items, load) for listable sources, or None (use the loader's iterator)."""
    if args.dataset == "synthetic":
        files = list_motion_files(args.root, split, args.held_out_objects)
        return [str(f) for f in files], _load_motion
    opts = _loader_opts(args.opt)
    mod = importlib.import_module(f"hoflow.data.{args.dataset}")
    if hasattr(mod, "list_items") and hasattr(mod, "load_item"):
        items = list(mod.list_items(args.root, split, **opts))
        return items, functools.partial(_call_load_item, args.dataset, args.root, opts)
    if args.dataset == "graspxl":
        return _graspxl_source(args.root, split, opts)
    return None


def _call_load_item(dataset: str, root: str, opts: dict, item):
    return importlib.import_module(f"hoflow.data.{dataset}").load_item(root, item, **opts)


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
                from hoflow.data.store_writer import _default_bps
                encode = _default_bps()
                obj.bps = None if encode is None else encode(np.asarray(obj.points, np.float32))
    return rec


def iter_records(args, split: str, start: int) -> tuple[Iterator[dict | None], int | None]:
    """(records of ``split`` from source position ``start`` (None = a skipped item), count)."""
    from hoflow.data.store import record_from_sequence
    src = _source(args, split)
    if src is None:
        from hoflow.data import LOADERS
        seqs = LOADERS[args.dataset](args.root, split, **_loader_opts(args.opt))
        seqs = itertools.islice(seqs, start, args.limit)  # deterministic order assumed
        return (dict(record_from_sequence(s), source_pos=start + k + 1)
                for k, s in enumerate(seqs)), None
    items, load = src
    items = items[:args.limit]
    todo = list(enumerate(items))[start:]
    if args.workers and args.workers > 1 and len(todo) > 1:
        fn = functools.partial(_star_convert, load, bps=not args.no_bps)
        return _parallel(fn, todo, args.workers), len(todo)
    return (_convert(load, k, it) for k, it in todo), len(todo)


def _star_convert(load, pair, bps: bool = False):
    return _convert(load, *pair, ship_once=True, bps=bps)


def _parallel(fn, todo: list, workers: int) -> Iterator:
    from hoflow.utils.pool import spawn_pool   # workers leave Ctrl-C to this process

    with spawn_pool(workers) as pool:
        # small chunks for small jobs (every worker busy), up to 8 items to cut IPC overhead
        yield from pool.imap(fn, todo, chunksize=max(1, min(8, len(todo) // (4 * workers))))


def _loader_opts(opts: list[str]) -> dict:
    return parse_key_values(opts, "--opt")


def _default_frames(dataset: str) -> int:
    if dataset == "synthetic":
        return 160
    from hoflow.data.splits import PROTOCOLS
    return PROTOCOLS[dataset].max_frames


def _check_root(args) -> None:
    root = Path(args.root).expanduser()
    if not root.is_dir():
        raise InputError("--root", None, f"an existing {args.dataset} dataset folder",
                         got=f"{root} (no such folder)")
    if args.dataset == "synthetic" and not (root / "manifest.json").is_file() \
            and next(root.rglob("*.npz"), None) is None:
        raise InputError(root, None, "a folder of hoflow motion files (*.npz) or a "
                         "manifest.json", got="no .npz files")


def _check_args(args) -> None:
    """Option ranges (before anything is read): a bad value must not give a silently odd
    store (``--held-out-objects 1.5``) or fail hours later in training (``--frames 0``)."""
    if args.frames is not None and (args.frames < 4 or args.frames % 4):
        raise InputError("--frames", None, "a positive multiple of 4 (the VAE halves time "
                         "twice)", got=args.frames)
    h = args.held_out_objects
    if not (math.isfinite(h) and 0 <= h < 1):
        raise InputError("--held-out-objects", None, "a fraction in [0, 1) of the objects",
                         got=h)
    for opt, value, lo in (("--shard-size", args.shard_size, 1), ("--workers", args.workers, 0),
                           ("--limit", args.limit, 1)):
        if value is not None and value < lo:
            raise InputError(opt, None, f"at least {lo}", got=value)
    hands = args.hands.split(",")
    if not hands or any(x not in ("right", "left") for x in hands) or len(set(hands)) < len(hands):
        raise InputError("--hands", None, "'right', 'left' or 'right,left'", got=repr(args.hands))


def _check_splits(args) -> list[str]:
    """The ``--splits`` names, each one the source can produce (see the module docstring)."""
    splits = args.splits.split(",")
    if args.dataset == "synthetic":
        root = Path(args.root)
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
                         f"{', '.join(sorted(known))}", got=repr(args.splits))
    return splits


# ---------------------------------------------------------------------------------- run
def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from hoflow import __version__
    from hoflow.data.store import StoreWriter

    _check_args(args)
    _check_root(args)
    args.root = str(Path(args.root).expanduser().resolve())
    frames = args.frames or _default_frames(args.dataset)
    splits = _check_splits(args)
    out = Path(args.out)
    if args.resume and (out / "store.json").is_file():
        from hoflow.data.store import read_info
        info = read_info(out)
        was = info.get("provenance", {}).get("source_root")
        if was and was != args.root:
            raise InputError(out / "store.json", "provenance.source_root",
                             f"{args.root} to resume this store", got=was)
        was_opts = info.get("provenance", {}).get("options")
        if was_opts is not None and was_opts != _options(args, splits):
            raise InputError(out / "store.json", "provenance.options",
                             f"{_options(args, splits)} to resume this store", got=was_opts)
        if info.get("status") == "complete":
            print(f"{out}: already complete ({_summary(info)}); nothing to resume")
            return 0
    provenance = {"source_root": args.root, "hoflow_version": __version__,
                  "command": _command(args, frames),
                  "options": _options(args, splits)}
    fresh = not out.exists() or (out.is_dir() and not any(out.iterdir())) or args.force
    writer = StoreWriter(out, dataset=args.dataset, frames=frames, shard_size=args.shard_size,
                         force=args.force, resume=args.resume, provenance=provenance,
                         bps_fn=False if args.no_bps else None,
                         hands=tuple(h for h in args.hands.split(",") if h))
    if writer.bps_fn is None and not args.no_bps:
        print("warning: hoflow.geometry.bps unavailable; the store has no BPS codes", file=sys.stderr)
    try:
        for split in splits:
            start = writer.resume_position(split)
            writer.ensure_split(split)
            records, total = iter_records(args, split, start)
            with contextlib.closing(records), tqdm(total=total, desc=f"prepare {split}",
                                                   unit="item", dynamic_ncols=True) as bar:
                for rec in records:
                    if rec is not None:
                        writer.add(split, rec)
                    bar.update(1)
            writer.flush(split)
    except BaseException:
        writer.abort()  # the committed shards stay; --resume continues after them
        if fresh and not writer.info["shards"]:  # nothing worth resuming: leave no skeleton
            shutil.rmtree(out, ignore_errors=True)
        raise
    writer.close()
    print(f"wrote {out}: {_summary(writer.info)}")
    return 0


def _command(args, frames: int) -> str:
    """The equivalent command line (for provenance), rebuilt from the parsed options."""
    import shlex
    parts = ["hoflow", "data", "prepare", "--dataset", args.dataset, "--root", args.root,
             "--out", str(args.out), "--frames", str(frames), "--shard-size", str(args.shard_size),
             "--splits", args.splits, "--hands", args.hands]
    if args.dataset == "synthetic":
        parts += ["--held-out-objects", str(args.held_out_objects)]
    parts += (["--limit", str(args.limit)] if args.limit is not None else []) + \
        (["--no-bps"] if args.no_bps else []) + [x for o in args.opt for x in ("--opt", o)]
    return " ".join(shlex.quote(p) for p in parts)


def _options(args, splits: list[str]) -> dict:
    """The options that decide which items go where (a resume must repeat them)."""
    return {"splits": splits, "limit": args.limit, "opts": list(args.opt),
            "held_out_objects": args.held_out_objects if args.dataset == "synthetic" else None}


def _summary(info: dict) -> str:
    parts = [f"{k} {v['count']}" for k, v in info["splits"].items()]
    return (", ".join(parts) + f" sequences; {info['num_objects']} objects, "
            f"{info['num_prompts']} prompts, {len(info['shards'])} shards, F={info['frames']}")
