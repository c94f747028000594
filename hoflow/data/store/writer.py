"""Writing a store (format: :mod:`hoflow.data.store.format`): :class:`StoreWriter`.

Records come from :func:`hoflow.data.store.records.record_from_sequence`; the writer
pads/truncates per-frame arrays to ``frames``, deduplicates objects (by name + geometry hash;
canonical points and BPS computed once per object), prompts and hand conventions, and commits
shard by shard (temp folder -> fsync -> rename -> atomic store.json), so an interrupted run is
resumable and never leaves a visible partial shard.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import time
import warnings
from pathlib import Path
from typing import Any, Callable

import numpy as np

from hoflow.data.store.files import LOCK, check_lock, save_npy, shrink_npy, write_json
from hoflow.data.store.format import (FORMAT, FORMAT_VERSION, OBJECT_POINTS, SIDES, field_spec,
                                      object_dtype, pad_frames, read_info, record_dtype)
from hoflow.data.store.records import ObjectEntry
from hoflow.errors import InputError, OutputExistsError
from hoflow.utils.io import atomic_write_text

__all__ = ["StoreWriter"]


class StoreWriter:
    """Append sequences (as records, see :func:`record_from_sequence`) into a store.

    ``add(split, record)`` writes the record's padded rows into the split's pending shard
    (a temp memmap); every ``shard_size`` sequences of a split become one committed shard.
    ``close()`` commits the remainders and marks the store complete; ``abort()`` drops the
    pending shards (call it on errors; a crash leaves only invisible temp folders).
    ``bps_fn(points (1024,3)) -> (D,)`` defaults to :func:`hoflow.geometry.bps.bps_encode`
    (``False``: no BPS column). A resumed writer (``resume=True``) keeps the committed
    shards: ``committed(split)`` counts their sequences and ``resume_position(split)`` says
    how many source items they consumed (where to continue).

    Example::

        w = StoreWriter("data/store", dataset="synthetic", frames=160, shard_size=16384)
        for seq in sequences:
            w.add("train", record_from_sequence(seq))
        w.close()
    """

    def __init__(self, path: str | os.PathLike, *, dataset: str, frames: int = 160,
                 shard_size: int = 16384, force: bool = False, resume: bool = False,
                 provenance: dict | None = None, bps_fn: Callable | None | bool = None,
                 object_points: int = OBJECT_POINTS, hands: tuple[str, ...] = SIDES):
        if not hands or any(h not in SIDES for h in hands):
            raise InputError("store", "hands", f"a non-empty subset of {SIDES}", got=hands)
        if frames < 1 or shard_size < 1:
            raise InputError("store", "frames/shard_size", "positive integers",
                             got=f"{frames}/{shard_size}")
        self.path = Path(path)
        self._locked = False  # set by _lock, cleared by _unlock
        if bps_fn is None:
            from hoflow.geometry.bps import bps_encode  # lazy: scipy only when a store is written
            bps_fn = bps_encode
        self.bps_fn = None if bps_fn is False else bps_fn
        self._pending: dict[str, dict] = {}  # split -> the shard being filled
        if resume and (self.path / "store.json").is_file():
            self.info = read_info(self.path)
            want = {"dataset": dataset, "frames": frames, "shard_size": shard_size,
                    "hands": list(hands)}
            for k, v in want.items():
                if self.info.get(k) != v:
                    raise InputError(self.path / "store.json", k, f"{v!r} to resume this store",
                                     got=repr(self.info.get(k)))
            self._lock()
            self._remove_unregistered()
            self._load_tables()
            return
        if (self.path / LOCK).is_file():
            check_lock(self.path)  # never --force over a live writer
        self._prepare_empty_dir(force)
        self._lock()
        self.info = {
            "format": FORMAT, "format_version": FORMAT_VERSION, "status": "writing",
            "dataset": dataset, "frames": frames, "shard_size": shard_size,
            "hands": list(hands), "fields": field_spec(frames, tuple(hands)),
            "object_points": object_points, "bps_dim": None,
            "splits": {}, "shards": [], "num_objects": 0, "num_prompts": 0,
            "conventions": [], "extra": {},
            "provenance": dict(provenance or {}, created=time.strftime("%Y-%m-%dT%H:%M:%SZ",
                                                                         time.gmtime())),
        }
        self._obj_index: dict[str, int] = {}
        self._obj_keys: dict[tuple[str, str], int] = {}
        self._prompt_index: dict[str, int] = {}
        self._commit_info()

    # -- setup ----------------------------------------------------------------------------
    def _lock(self) -> None:
        """One writer per store: ``STORE/.lock`` holds the writer's pid (stale ones reclaimed)."""
        check_lock(self.path)
        self.path.mkdir(parents=True, exist_ok=True)
        with open(self.path / LOCK, "w") as f:
            f.write(str(os.getpid()))
        self._locked = True

    def _unlock(self) -> None:
        if self._locked:
            with contextlib.suppress(FileNotFoundError):
                (self.path / LOCK).unlink()
            self._locked = False

    def _prepare_empty_dir(self, force: bool) -> None:
        p = self.path
        if p.exists() and (not p.is_dir() or any(p.iterdir())):
            if not force:
                raise OutputExistsError(p)
            # --force only deletes something that is recognisably a store (never a home dir).
            if not (p / "store.json").is_file():
                raise InputError(p, None, "a hoflow store (store.json) or an empty folder to "
                                 "overwrite with --force; refusing to delete it", got="other files")
            shutil.rmtree(p)
        (p / "splits").mkdir(parents=True, exist_ok=True)

    def _remove_unregistered(self) -> None:
        """Delete temp folders and shards that store.json does not list (crash leftovers)."""
        known = {s["path"] for s in self.info["shards"]}
        for split_dir in (self.path / "splits").glob("*"):
            for d in split_dir.iterdir():
                rel = d.relative_to(self.path).as_posix()
                if d.name.startswith(".tmp-") or (d.name.startswith("shard-") and rel not in known):
                    shutil.rmtree(d) if d.is_dir() else d.unlink()

    def _load_tables(self) -> None:
        self._obj_index, self._obj_keys, self._prompt_index = {}, {}, {}
        for sh in self.info["shards"]:
            d = self.path / sh["path"]
            lo = sh["objects"][0]
            if sh["objects"][1] > lo:
                for k, e in enumerate(json.loads((d / "objects" / "index.json").read_text())):
                    self._obj_index.setdefault(e["name"], lo + k)
                    self._obj_keys[(e.get("base", e["name"]), e["hash"])] = lo + k
            for k, s in enumerate(json.loads((d / "prompts.json").read_text())):
                self._prompt_index[s] = sh["prompts"][0] + k

    def _commit_info(self) -> None:
        self.info["provenance"]["updated"] = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
        atomic_write_text(self.path / "store.json", json.dumps(self.info, indent=1))

    # -- appending ------------------------------------------------------------------------
    def committed(self, split: str) -> int:
        """Sequences of ``split`` already committed (a resumed writer keeps them)."""
        return int(self.info["splits"].get(split, {}).get("count", 0))

    def resume_position(self, split: str) -> int:
        """Source items of ``split`` consumed by the committed shards: where to continue.

        Records may carry ``source_pos`` (items consumed up to and including this one, which
        differs from the sequence count when a source skips items); otherwise the count."""
        ends = [s.get("source_end") for s in self.info["shards"] if s["split"] == split]
        return int(ends[-1]) if ends and ends[-1] is not None else self.committed(split)

    def ensure_split(self, split: str) -> None:
        """Register ``split`` (possibly empty) so readers can open it."""
        if split not in self.info["splits"]:
            self.info["splits"][split] = {"count": 0}
            self._commit_info()

    def add(self, split: str, record: dict) -> None:
        """Write one record's (padded) arrays straight into the pending shard of ``split``.

        Memory stays flat: rows go into a memmap in the shard's temp folder; only the table
        rows (object, prompt, convention, metadata) wait in memory until the shard commits."""
        pend = self._pending.get(split) or self._start_shard(split)
        frames, spec, rows, i = self.info["frames"], self.info["fields"], pend["rows"], pend["count"]
        for k, a in record["arrays"].items():
            if k not in spec:  # a hand this store does not keep
                raise InputError(_source(record), k.split("_")[0] + " hand",
                                 f"only the hands {self.info['hands']} kept by this store "
                                 "(prepare with --hands right,left)", got="present")
            rows[k][i] = pad_frames(a, frames) if spec[k]["per_frame"] else a
        rows["length"][i] = min(int(rows["length"][i]), frames)  # truncated sequences
        pend["tables"].append((record["object"], record.get("prompt") or "",
                               _jsonable(record.get("convention") or {}),
                               _jsonable(record.get("meta") or {})))
        pend["source_end"] = record.get("source_pos")
        pend["count"] += 1
        if pend["count"] >= self.info["shard_size"]:
            self.flush(split)

    def _start_shard(self, split: str) -> dict:
        index = len([s for s in self.info["shards"] if s["split"] == split])
        final = self.path / "splits" / split / f"shard-{index:05d}"
        tmp = final.parent / f".tmp-{final.name}-{os.getpid()}"
        if tmp.exists():
            shutil.rmtree(tmp)
        (tmp / "objects").mkdir(parents=True)
        rows = np.lib.format.open_memmap(tmp / "records.npy", mode="w+",
                                         dtype=record_dtype(self.info["fields"]),
                                         shape=(self.info["shard_size"],))
        self._pending[split] = {"final": final, "tmp": tmp, "rows": rows, "count": 0,
                                "tables": [], "source_end": None}
        return self._pending[split]

    def abort(self) -> None:
        """Drop every pending (uncommitted) shard and its temp folder; release the lock."""
        for pend in self._pending.values():
            pend["rows"] = None
            shutil.rmtree(pend["tmp"], ignore_errors=True)
        self._pending = {}
        self._unlock()

    def flush(self, split: str) -> None:
        """Commit the pending sequences of ``split`` as one shard (no-op when none)."""
        pend = self._pending.get(split)
        if not pend or not pend["count"]:
            return
        n, rows, tmp, final = pend["count"], pend["rows"], pend["tmp"], pend["final"]
        n_obj, n_prompt = self.info["num_objects"], self.info["num_prompts"]
        new_objs: list[tuple[ObjectEntry, str, str, np.ndarray]] = []
        new_prompts: list[str] = []
        conventions = self.info["conventions"]
        n_conv = len(conventions)
        try:
            ids = np.zeros((n, 3), np.int32)
            for i, (obj, prompt, conv, _) in enumerate(pend["tables"]):
                if prompt not in self._prompt_index:
                    self._prompt_index[prompt] = n_prompt + len(new_prompts)
                    new_prompts.append(prompt)
                if conv not in conventions:
                    conventions.append(conv)
                ids[i] = (self._object_id(obj, n_obj, new_objs), self._prompt_index[prompt],
                          conventions.index(conv))
            for j, k in enumerate(("object_id", "prompt_id", "convention_id")):
                rows[k][:n] = ids[:, j]
            rows.flush()
            full = len(rows)
            pend["rows"] = rows = None  # unmap before resizing
            shrink_npy(tmp / "records.npy", n, full)  # a split's last shard: filled rows only
            write_json(tmp / "prompts.json", new_prompts)
            write_json(tmp / "meta.json", [t[3] for t in pend["tables"]])
            if new_objs:
                self._write_objects(tmp / "objects", new_objs)
            os.rename(tmp, final)
        except BaseException:
            for obj, base, h, _ in new_objs:  # roll back the in-memory tables
                self._obj_keys.pop((base, h), None)
                if self._obj_index.get(obj.name, -1) >= n_obj:
                    del self._obj_index[obj.name]
            for p in new_prompts:
                self._prompt_index.pop(p, None)
            del conventions[n_conv:]
            self.abort()
            raise
        del self._pending[split]
        self.info["shards"].append({"split": split,
                                    "path": final.relative_to(self.path).as_posix(), "count": n,
                                    "objects": [n_obj, n_obj + len(new_objs)],
                                    "prompts": [n_prompt, n_prompt + len(new_prompts)],
                                    "source_end": pend["source_end"]})
        self.info["splits"].setdefault(split, {"count": 0})["count"] += n
        self.info["num_objects"] += len(new_objs)
        self.info["num_prompts"] += len(new_prompts)
        self._commit_info()

    def _object_id(self, obj: ObjectEntry, n_obj: int, new_objs: list) -> int:
        """Id of ``obj`` in the object table, appending (points + BPS, once) if it is new."""
        h = obj.geometry_hash()
        key = (obj.name, h)
        if key in self._obj_keys:
            return self._obj_keys[key]
        if obj.vertices is None:
            raise RuntimeError(f"object reference {key} arrived before its full entry")
        name = obj.name
        if name in self._obj_index:  # same name, different geometry: keep both, say so
            k = 2
            while f"{obj.name}#{k}" in self._obj_index:
                k += 1
            name = f"{obj.name}#{k}"
            self.info["object_name_collisions"] = self.info.get("object_name_collisions", 0) + 1
            if self.info["object_name_collisions"] == 1:  # once: GraspXL can have millions
                warnings.warn(f"object {obj.name!r}: a different mesh under the same name; "
                              f"stored as {name!r} (counted in store.json "
                              "object_name_collisions)", stacklevel=3)
        pts = obj.points
        if pts is None:  # the loader gave no canonical points: sample them (seeded)
            from hoflow.geometry.mesh import sample_surface
            pts = sample_surface(obj.vertices, obj.faces, n=self.info["object_points"], seed=0)
        pts = np.asarray(pts, np.float32)
        if pts.shape != (self.info["object_points"], 3):
            raise InputError(obj.name, "points", f"({self.info['object_points']}, 3) canonical "
                             "points", got=pts.shape)
        bps = None
        if self.bps_fn is not None:
            code = obj.bps if obj.bps is not None and obj.points is not None else self.bps_fn(pts)
            bps = np.asarray(code, np.float32).reshape(-1)
            self.info["bps_dim"] = self.info["bps_dim"] or int(bps.shape[0])
        oid = n_obj + len(new_objs)
        new_objs.append((ObjectEntry(name, obj.vertices, obj.faces, pts), obj.name, h, bps))
        self._obj_keys[key] = oid
        self._obj_index[name] = oid
        return oid

    @staticmethod
    def _write_objects(d: Path, objs: list) -> None:
        vo = np.cumsum([0] + [len(o.vertices) for o, *_ in objs]).tolist()
        fo = np.cumsum([0] + [len(o.faces) for o, *_ in objs]).tolist()
        write_json(d / "index.json", [
            {"name": o.name, "base": b, "hash": h, "vertices": vo[k:k + 2], "faces": fo[k:k + 2]}
            for k, (o, b, h, _) in enumerate(objs)])
        with_bps = objs[0][3] is not None
        table = np.zeros(len(objs), object_dtype(len(objs[0][0].points),
                                                 len(objs[0][3]) if with_bps else None))
        table["points"] = np.stack([o.points for o, *_ in objs])
        if with_bps:
            table["bps"] = np.stack([b for *_, b in objs])
        save_npy(d / "table.npy", table)
        save_npy(d / "vertices.npy",
                  np.concatenate([np.asarray(o.vertices, np.float32) for o, *_ in objs]))
        save_npy(d / "faces.npy",
                  np.concatenate([np.asarray(o.faces, np.int32) for o, *_ in objs]))

    def close(self, complete: bool = True) -> None:
        """Commit every partial shard; mark the store complete (readers accept either)."""
        for split in list(self._pending):
            self.flush(split)
        if complete:
            self.info["status"] = "complete"
        self._commit_info()
        self._unlock()


def _source(rec: dict) -> str:
    meta = rec.get("meta") or {}
    return str(meta.get("source", "sequence")) if isinstance(meta, dict) else "sequence"


def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return x.tolist() if x.size <= 64 else f"<array {x.shape} {x.dtype}>"
    if isinstance(x, np.generic):
        return x.item()
    if x is None or isinstance(x, (bool, int, float, str)):
        return x
    return str(x)
