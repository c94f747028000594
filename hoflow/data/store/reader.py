"""Reading a store (format: :mod:`hoflow.data.store.format`): :class:`Store`, its
:class:`Split` objects and :class:`ObjectTable`; :func:`describe_store` for ``hoflow data inspect``.

Opening is cheap: every shard's ``records.npy`` is one memory map, and an item is a few
zero-copy slices of it; tables that can be large (object names and mesh ranges, metadata) are
read only when asked for.

Reading::

    store = Store("data/store")
    sp = store.split("train")          # Split: len(sp), sp.fields
    item = sp[0]                       # dict of zero-copy views, e.g. item["right_hand_pose"] (F,45)
    batch = sp.batch([3, 1, 4])        # dict of (B, ...) copies, one gather per shard and field
    seq = sp.sequence(0)               # the hoflow.data.Sequence (first `length` frames)
    store.objects.points.take(batch["object_id"])   # (B,1024,3); .bps likewise (B,4096)
    store.prompts[int(item["prompt_id"])]
    store.add_array("train", "tokens", tokens)      # (len(sp), ...), then sp[i]["tokens"]

For torch: :class:`hoflow.data.torch_dataset.StoreDataset` and ``DistributedShardSampler``.
"""

from __future__ import annotations

import contextlib
import json
import os
from pathlib import Path
from typing import Iterator

import numpy as np

from hoflow.data.sequence import HandParams, ObjectInfo, Sequence
from hoflow.data.store.format import SIDES, read_info, record_dtype
from hoflow.errors import InputError, OutputExistsError
from hoflow.utils.io import atomic_write_text

__all__ = ["Store", "Split", "ObjectTable", "describe_store"]


class _Chunked:
    """Arrays concatenated along axis 0 without copying: ``[i]`` is a view, ``take`` a copy."""

    def __init__(self, arrays: list[np.ndarray]):
        self.arrays = arrays
        # plain-ndarray views of the memmaps: same pages, none of np.memmap's per-call overhead
        self.views = [a.view(np.ndarray) for a in arrays]
        self.starts = np.cumsum([0] + [len(a) for a in arrays]).astype(np.int64)

    def __len__(self) -> int:
        return int(self.starts[-1])

    def locate(self, i: int) -> tuple[int, int]:
        n = len(self)
        if not -n <= i < n:
            raise IndexError(f"index {i} out of range for {n} items")
        i = i + n if i < 0 else i
        c = int(np.searchsorted(self.starts, i, side="right") - 1)
        return c, i - int(self.starts[c])

    def __getitem__(self, i: int) -> np.ndarray:
        c, j = self.locate(int(i))
        return self.arrays[c][j]

    def plan(self, idx) -> list[tuple[np.ndarray | slice, int, np.ndarray]]:
        """Group global indices by chunk once: [(output positions, chunk, local indices)].

        Every column of a split shares one chunk layout, so a batch is planned once and the
        plan applied to each field (:meth:`take`)."""
        idx = np.asarray(idx, np.int64).reshape(-1)
        n = len(self)
        if idx.size and (idx.min() < -n or idx.max() >= n):
            raise IndexError(f"indices out of range for {n} items")
        idx = np.where(idx < 0, idx + n, idx)
        chunk = np.searchsorted(self.starts, idx, side="right") - 1
        if idx.size == 0 or chunk.min() == chunk.max():
            c = int(chunk[0]) if idx.size else 0
            return [(slice(None), c, idx - self.starts[c])]
        order = np.argsort(chunk, kind="stable")
        cuts = np.flatnonzero(np.diff(chunk[order])) + 1
        return [(pos, int(chunk[pos[0]]), idx[pos] - self.starts[chunk[pos[0]]])
                for pos in np.split(order, cuts)]

    def take(self, idx, plan=None) -> np.ndarray:
        """Copy of the rows ``idx`` (B, ...), in that order; ``plan`` from :meth:`plan`."""
        plan = self.plan(idx) if plan is None else plan
        if len(plan) == 1:  # one shard: a single fancy index, no scatter
            pos, c, local = plan[0]
            return self.views[c][local]
        a0 = self.views[0]
        out = np.empty((sum(len(p[2]) for p in plan),) + a0.shape[1:], a0.dtype)
        for pos, c, local in plan:
            out[pos] = self.views[c][local]
        return out


def _mmap(path: Path) -> np.ndarray:
    return np.load(path, mmap_mode="r", allow_pickle=False)


class ObjectTable:
    """Objects of a store: ``points`` / ``bps`` (chunked memmaps), ``names``, ``mesh(i)``.

    ``points.take(ids)`` -> (B,1024,3); ``bps.take(ids)`` -> (B,D) or ``bps is None`` when the
    store was written without BPS; ``mesh(i)`` -> (vertices (V,3) f32, faces (F,3) i32).
    Opening costs one memory map per part; names and mesh ranges (index.json, large for
    millions of objects) are read only when asked for, so training workers never parse them.
    """

    def __init__(self, root: Path, info: dict):
        parts = [s for s in info["shards"] if s["objects"][1] > s["objects"][0]]
        self._parts = [root / s["path"] / "objects" for s in parts]
        self._starts = np.array([s["objects"][0] for s in parts] + [info["num_objects"]], np.int64)
        tables = [_mmap(d / "table.npy") for d in self._parts]
        self.points = _Chunked([t["points"] for t in tables]) if tables else None
        has_bps = bool(tables) and all("bps" in t.dtype.names for t in tables)
        self.bps = _Chunked([t["bps"] for t in tables]) if has_bps else None
        self._entries: dict[int, list[dict]] = {}
        self._names: list[str] | None = None
        self._index: dict[str, int] | None = None

    def __len__(self) -> int:
        return int(self._starts[-1])

    def _part(self, c: int) -> list[dict]:
        if c not in self._entries:
            self._entries[c] = json.loads((self._parts[c] / "index.json").read_text(encoding="utf-8"))
        return self._entries[c]

    @property
    def names(self) -> list[str]:
        """Every object name, in id order (reads each part's index.json once)."""
        if self._names is None:
            self._names = [e["name"] for c in range(len(self._parts)) for e in self._part(c)]
        return self._names

    def index(self, name: str) -> int:
        """Object id of ``name``; InputError if the store has no such object."""
        if self._index is None:
            self._index = {n: i for i, n in enumerate(self.names)}
        if name not in self._index:
            raise InputError("store objects", "name", "a stored object name", got=repr(name))
        return self._index[name]

    def _entry(self, i: int) -> tuple[int, dict]:
        if not 0 <= i < len(self):
            raise IndexError(f"object {i} out of range for {len(self)} objects")
        c = int(np.searchsorted(self._starts, i, side="right") - 1)
        return c, self._part(c)[i - int(self._starts[c])]

    def name(self, i: int) -> str:
        """Name of object ``i``."""
        return self._entry(int(i))[1]["name"]

    def mesh(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """Canonical mesh of object ``i``: copies, read on demand (no lasting memory map)."""
        c, e = self._entry(int(i))
        (v0, v1), (f0, f1) = e["vertices"], e["faces"]
        v, f = _mmap(self._parts[c] / "vertices.npy"), _mmap(self._parts[c] / "faces.npy")
        out = np.array(v[v0:v1]), np.array(f[f0:f1])
        del v, f  # closes the maps
        return out


class Split:
    """The sequences of one split: ``len``, ``[i]`` -> dict of zero-copy memmap views,
    ``batch(indices)`` -> dict of (B, ...) arrays, ``sequence(i)`` -> a full Sequence."""

    def __init__(self, store: "Store", name: str):
        self.store, self.name = store, name
        shards = [s for s in store.info["shards"] if s["split"] == name]
        self._dirs = [store.path / s["path"] for s in shards]
        records = [_mmap(d / "records.npy") for d in self._dirs] or [
            np.zeros(0, record_dtype(store.info["fields"]))]
        # one strided (zero-copy) view per field and shard over the shard's single memmap
        self.columns: dict[str, _Chunked] = {
            k: _Chunked([r[k] for r in records]) for k in store.info["fields"]}
        self._extra = set(store.info.get("extra", {}).get(name, {}))
        for k, e in store.info.get("extra", {}).get(name, {}).items():
            self.columns[k] = _Chunked([_mmap(store.path / e["path"])])
        self._meta: dict[int, list] = {}
        for k in self._extra:
            if len(self.columns[k]) != len(self):  # e.g. shards appended after `hoflow encode`
                raise InputError(store.path / "store.json", f"extra.{name}.{k}",
                                 f"{len(self)} rows (one per sequence); re-create it with "
                                 "force=True", got=len(self.columns[k]))

    def __len__(self) -> int:
        return len(self.columns["length"])

    @property
    def fields(self) -> list[str]:
        """Field names of an item: the built-in fields, then the extra arrays."""
        return list(self.columns)

    def __getitem__(self, i: int) -> dict[str, np.ndarray]:
        c, j = self.columns["length"].locate(int(i))  # one lookup for every built-in field
        g = int(self.columns["length"].starts[c]) + j
        return {k: col.arrays[0][g] if k in self._extra else col.arrays[c][j]
                for k, col in self.columns.items()}

    def batch(self, indices, fields=None) -> dict[str, np.ndarray]:
        """Gather many items at once (one fancy-index per shard and field): (B, ...) arrays."""
        idx = np.asarray(indices, np.int64)
        plan = self.columns["length"].plan(idx)  # built-in fields share the shard layout
        return {k: self.columns[k].take(idx, None if k in self._extra else plan)
                for k in (fields or self.columns)}

    def prompt(self, i: int) -> str:
        """Text prompt of sequence ``i``."""
        return self.store.prompts[int(self.columns["prompt_id"][i])]

    def metadata(self, i: int) -> dict:
        """Metadata dict of sequence ``i`` (its shard's meta.json, read on first use)."""
        c, j = self.columns["length"].locate(int(i))
        if c not in self._meta:
            self._meta[c] = json.loads((self._dirs[c] / "meta.json").read_text(encoding="utf-8"))
        return self._meta[c][j]

    def sequence(self, i: int):
        """Rebuild the :class:`hoflow.data.Sequence` (first ``length`` frames, unpadded)."""
        it = self[i]
        n = int(it["length"])
        pose = np.zeros((n, 4, 4), np.float32)
        pose[:, :3, :3], pose[:, :3, 3], pose[:, 3, 3] = it["object_rot"][:n], it["object_transl"][:n], 1
        conv = self.store.info["conventions"][int(it["convention_id"])]
        hands = {}
        for s in SIDES:
            if not bool(it[f"{s}_present"]) or f"{s}_hand_pose" not in it:
                continue
            c = conv.get(s, {})
            rw = c.get("rest_wrist")
            hands[s] = HandParams(
                np.array(it[f"{s}_global_orient"][:n]), np.array(it[f"{s}_hand_pose"][:n]),
                np.array(it[f"{s}_transl"][:n]), np.array(it[f"{s}_betas"]),
                flat_hand_mean=c.get("flat_hand_mean", True), pca_expanded=c.get("pca_expanded", True),
                hand_model=c.get("hand_model", "mano"),
                rest_wrist=None if rw is None else np.asarray(rw, np.float32),
                contact=np.array(it[f"{s}_contact"][:n]) if c.get("has_contact") else None)
        oid = int(it["object_id"])
        v, f = self.store.objects.mesh(oid)
        obj = ObjectInfo(self.store.objects.name(oid), np.array(v), np.array(f, np.int64),
                         np.array(self.store.objects.points[oid]))
        return Sequence(fps=float(it["fps"]), text=self.prompt(i), object=obj, object_pose=pose,
                        hands=hands, metadata=self.metadata(i))


def _ensure_open_files(n: int) -> None:
    """Each memory map holds a file descriptor: raise the soft limit if a store needs more."""
    try:
        import resource
        soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
        want = n if hard == resource.RLIM_INFINITY else min(n, hard)
        if soft != resource.RLIM_INFINITY and soft < want:
            resource.setrlimit(resource.RLIMIT_NOFILE, (want, hard))
    except (ImportError, ValueError, OSError):  # not POSIX, or not allowed: keep the limit
        pass


class Store:
    """Open a store folder read-only. ``store.split('train')``, ``store.objects``,
    ``store.prompts``; ``add_array`` / ``array_writer`` register extra per-sequence arrays."""

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        self.info = read_info(self.path)
        _ensure_open_files(2 * len(self.info["shards"]) + 256)
        self._objects: ObjectTable | None = None
        self._prompts: list[str] | None = None
        self._splits: dict[str, Split] = {}

    @property
    def frames(self) -> int:
        """F: frames per stored sequence (padded / truncated to this)."""
        return int(self.info["frames"])

    @property
    def splits(self) -> list[str]:
        """Names of the splits in this store."""
        return list(self.info["splits"])

    def split(self, name: str) -> Split:
        """The :class:`Split` ``name`` (opened once, then cached); InputError if absent."""
        if name not in self.info["splits"]:
            raise InputError(self.path, "split", f"one of {self.splits}", got=repr(name))
        if name not in self._splits:
            self._splits[name] = Split(self, name)
        return self._splits[name]

    @property
    def objects(self) -> ObjectTable:
        """The :class:`ObjectTable` (opened on first use)."""
        if self._objects is None:
            self._objects = ObjectTable(self.path, self.info)
        return self._objects

    @property
    def prompts(self) -> list[str]:
        """The prompt table: every distinct prompt, in id order."""
        if self._prompts is None:
            self._prompts = []
            for s in self.info["shards"]:
                self._prompts += json.loads((self.path / s["path"] / "prompts.json").read_text(
                    encoding="utf-8"))
        return self._prompts

    @contextlib.contextmanager
    def array_writer(self, split: str, name: str, shape: tuple, dtype="float32",
                     force: bool = False) -> Iterator[np.ndarray]:
        """Yield a writable (num_seqs, *shape) memmap; on success it is renamed into place and
        registered in store.json (atomically); on error nothing becomes visible. Use this for
        arrays too large for memory (e.g. latents of 5M sequences)."""
        n = len(self.split(split))
        if name in self.info["fields"]:
            raise InputError(self.path, name, "a name that is not a built-in field", got=name)
        rel = f"splits/{split}/extra/{name}.npy"
        final = self.path / rel
        if (name in self.info.get("extra", {}).get(split, {}) or final.exists()) and not force:
            raise OutputExistsError(final)
        final.parent.mkdir(parents=True, exist_ok=True)
        for stale in final.parent.glob(f".tmp-{name}-*.npy"):  # left by a killed writer
            stale.unlink(missing_ok=True)
        tmp = final.parent / f".tmp-{name}-{os.getpid()}.npy"
        try:
            mm = np.lib.format.open_memmap(tmp, mode="w+", dtype=np.dtype(dtype),
                                           shape=(n, *tuple(shape)))
            yield mm
            mm.flush()
            del mm
            with open(tmp, "rb+") as f:
                os.fsync(f.fileno())
            os.replace(tmp, final)
        except BaseException:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(tmp)
            raise
        info = read_info(self.path)  # re-read: never clobber another writer's registration
        info.setdefault("extra", {}).setdefault(split, {})[name] = {
            "path": rel, "dtype": np.dtype(dtype).name, "shape": list(shape)}
        atomic_write_text(self.path / "store.json", json.dumps(info, indent=1))
        self.info = info
        self._splits.pop(split, None)

    def add_array(self, split: str, name: str, array, force: bool = False) -> None:
        """Store ``array`` (num_seqs, ...) as an extra per-sequence field of ``split``."""
        a = np.asarray(array)
        n = len(self.split(split))
        if a.ndim == 0 or a.shape[0] != n:
            raise InputError(f"add_array({split!r}, {name!r})", "array",
                             f"leading dimension {n} (one row per sequence)", got=a.shape)
        with self.array_writer(split, name, a.shape[1:], a.dtype, force=force) as mm:
            mm[...] = a


def describe_store(path: str | os.PathLike) -> str:
    """A human summary of a store (for ``hoflow data inspect STORE``)."""
    st = Store(path)
    info = st.info
    size = sum(f.stat().st_size for f in st.path.rglob("*") if f.is_file())
    prov = info.get("provenance", {})
    lines = [f"{st.path}: hoflow store v{info['format_version']} ({info['status']}), dataset "
             f"{info['dataset']}, F={info['frames']} frames, hands {info.get('hands')}, "
             f"{size / 2**20:.1f} MiB",
             f"  objects {info['num_objects']} (BPS dim {info['bps_dim']}), prompts "
             f"{info['num_prompts']}, hand conventions {len(info['conventions'])}, shards "
             f"{len(info['shards'])} of <= {info['shard_size']}"]
    for name in st.splits:
        sp = st.split(name)
        n = len(sp)
        extra = sorted(info.get("extra", {}).get(name, {}))
        desc = f"  split {name}: {n} sequences"
        if n:
            L = sp.columns["length"].take(np.arange(n))
            raw = sp.columns["num_frames"].take(np.arange(n))
            desc += (f"; valid length min/mean/max {L.min()}/{L.mean():.1f}/{L.max()}, "
                     f"{int((raw > info['frames']).sum())} truncated")
        lines.append(desc + (f"; extra arrays {extra}" if extra else ""))
    lines.append(f"  source {prov.get('source_root')} (hoflow {prov.get('hoflow_version')}), "
                 f"created {prov.get('created')}, updated {prov.get('updated')}")
    return "\n".join(lines)
