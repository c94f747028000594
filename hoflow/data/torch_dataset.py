"""Torch access to a store: :class:`StoreDataset`, :class:`DistributedShardSampler`, a loader.

Per item the cost is a few memmap slices (no file opening, no unpickling). Batches are fetched
whole: ``DataLoader`` calls :meth:`StoreDataset.__getitems__` with the batch's indices, which
does ONE fancy-index per field and shard, so use :func:`collate_batched` (or
:func:`make_loader`, which sets it) as ``collate_fn``.

Items are dicts of tensors: every stored field (see :mod:`hoflow.data.store`) plus the
derived fields

* ``valid_mask`` (F,) bool: ``arange(F) < length`` (False on padded frames)
* ``object_points`` (1024,3) float32: canonical points of the item's object (metres)
* ``object_bps`` (D,) float32: BPS code of the object (only if the store has BPS)
* ``object_pose`` (F,4,4) float32: world-from-object, assembled from object_rot/transl
  (only when asked for in ``fields``)

``augment(batch) -> batch`` receives the batched dict of tensors (leading dim B), e.g. the
trainer's random global rotation.
"""

from __future__ import annotations

import math
import os
from typing import Callable, Iterator, Sequence as Seq

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset, Sampler

from hoflow.data.store import Split, Store
from hoflow.errors import InputError

DERIVED = ("valid_mask", "object_points", "object_bps", "object_pose")
_NEEDS = {"valid_mask": "length", "object_points": "object_id", "object_bps": "object_id",
          "object_pose": "object_rot"}


class StoreDataset(Dataset):
    """Items of one split of a store as dicts of torch tensors.

    Args:
        store: a :class:`Store` or its folder.
        split: split name, e.g. ``"train"``.
        fields: names to return (stored, extra or derived); default every stored and extra
            field plus ``valid_mask``, ``object_points`` and ``object_bps`` (if present).
        augment: optional ``callable(batch: dict[str, Tensor]) -> dict`` applied per batch.
    """

    def __init__(self, store: Store | str | os.PathLike, split: str = "train",
                 fields: Seq[str] | None = None, augment: Callable | None = None):
        self.path = store.path if isinstance(store, Store) else os.fspath(store)
        self.split_name = split
        self.augment = augment
        self._store: Store | None = store if isinstance(store, Store) else None
        sp = self.split
        has_bps = self.store.objects.bps is not None if len(self.store.objects) else False
        if fields is None:
            fields = sp.fields + ["valid_mask", "object_points"] + (["object_bps"] if has_bps else [])
        unknown = [f for f in fields if f not in sp.fields and f not in DERIVED]
        if unknown or ("object_bps" in fields and not has_bps):
            raise InputError(self.path, "fields", f"names among {sp.fields + list(DERIVED)} "
                             "(object_bps needs a store written with BPS)", got=unknown or ["object_bps"])
        self.fields = list(fields)
        self._stored = sorted({f for f in self.fields if f in sp.fields} |
                              {_NEEDS[f] for f in self.fields if f in DERIVED} |
                              ({"object_transl"} if "object_pose" in self.fields else set()))

    # Memmaps must not be pickled into DataLoader workers (that would copy the data): each
    # worker reopens the store by path on first use.
    def __getstate__(self):
        state = dict(self.__dict__)
        state["_store"] = None
        return state

    @property
    def store(self) -> Store:
        if self._store is None:
            self._store = Store(self.path)
        return self._store

    @property
    def split(self) -> Split:
        return self.store.split(self.split_name)

    def __len__(self) -> int:
        return len(self.split)

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        n = len(self)
        if not -n <= int(i) < n:
            raise IndexError(f"index {i} out of range for {n} items")
        return {k: v[0] for k, v in self.batch([int(i) % n]).items()}

    def __getitems__(self, indices: list[int]) -> dict[str, torch.Tensor]:
        return self.batch(indices)

    def batch(self, indices) -> dict[str, torch.Tensor]:
        """Fetch many items at once: dict of (B, ...) tensors."""
        raw = self.split.batch(indices, self._stored)
        out: dict[str, np.ndarray] = {k: raw[k] for k in self.fields if k in raw}
        if "valid_mask" in self.fields:
            out["valid_mask"] = np.arange(self.store.frames)[None] < raw["length"][:, None]
        if "object_points" in self.fields:
            out["object_points"] = self.store.objects.points.take(raw["object_id"])
        if "object_bps" in self.fields:
            out["object_bps"] = self.store.objects.bps.take(raw["object_id"])
        if "object_pose" in self.fields:
            rot, t = raw["object_rot"], raw["object_transl"]
            pose = np.zeros(rot.shape[:-2] + (4, 4), np.float32)
            pose[..., :3, :3], pose[..., :3, 3], pose[..., 3, 3] = rot, t, 1.0
            out["object_pose"] = pose
        batch = {k: torch.from_numpy(np.ascontiguousarray(out[k])) for k in self.fields}
        return self.augment(batch) if self.augment is not None else batch


def collate_batched(batch):
    """``collate_fn`` for :meth:`StoreDataset.__getitems__` (already a batched dict)."""
    if isinstance(batch, dict):
        return batch
    return torch.utils.data.default_collate(batch)


class DistributedShardSampler(Sampler[int]):
    """DDP-aware sampler with ``torch.utils.data.DistributedSampler`` semantics.

    Every epoch the indices are permuted with a generator seeded ``seed + epoch`` (call
    :meth:`set_epoch`), padded by wrapping around (or truncated with ``drop_last``) to a
    multiple of ``num_replicas``, and rank r takes ``indices[r::num_replicas]``: ranks never
    overlap and all get the same count. With ``block_size=None`` the order is exactly
    ``DistributedSampler``'s. With ``block_size=k`` the order is a random permutation of
    blocks of k consecutive indices, each block shuffled internally: reads stay close together
    in the memmaps (use it when the store is larger than RAM).
    """

    def __init__(self, dataset_or_len, num_replicas: int | None = None, rank: int | None = None,
                 shuffle: bool = True, seed: int = 0, drop_last: bool = False,
                 block_size: int | None = None):
        dist = torch.distributed
        if num_replicas is None:
            num_replicas = dist.get_world_size() if dist.is_available() and dist.is_initialized() else 1
        if rank is None:
            rank = dist.get_rank() if dist.is_available() and dist.is_initialized() else 0
        if not 0 <= rank < num_replicas:
            raise InputError("sampler", "rank", f"in [0, {num_replicas})", got=rank)
        if block_size is not None and block_size < 1:
            raise InputError("sampler", "block_size", "a positive integer or None", got=block_size)
        self.n = dataset_or_len if isinstance(dataset_or_len, int) else len(dataset_or_len)
        self.num_replicas, self.rank, self.shuffle = num_replicas, rank, shuffle
        self.seed, self.drop_last, self.block_size, self.epoch = seed, drop_last, block_size, 0
        if drop_last and self.n % num_replicas:
            self.num_samples = math.ceil((self.n - num_replicas) / num_replicas)
        else:
            self.num_samples = math.ceil(self.n / num_replicas)
        self.total_size = self.num_samples * num_replicas

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def order(self) -> list[int]:
        """The full (all-rank) index order of this epoch, before padding."""
        if not self.shuffle:
            return list(range(self.n))
        g = torch.Generator()
        g.manual_seed(self.seed + self.epoch)
        if self.block_size is None:
            return torch.randperm(self.n, generator=g).tolist()
        k = self.block_size
        nblocks = math.ceil(self.n / k)
        block_rank = torch.randperm(nblocks, generator=g).numpy()
        within = torch.rand(self.n, generator=g).numpy()
        block_of = np.arange(self.n) // k
        return np.lexsort((within, block_rank[block_of])).tolist()

    def __iter__(self) -> Iterator[int]:
        idx = self.order()
        if not self.drop_last:
            pad = self.total_size - len(idx)
            if pad > 0:  # wrap around (repeatedly if the dataset is tiny), as torch does
                idx += (idx * math.ceil(pad / max(len(idx), 1)))[:pad]
        else:
            idx = idx[:self.total_size]
        return iter(idx[self.rank:self.total_size:self.num_replicas])

    def __len__(self) -> int:
        return self.num_samples


def make_loader(dataset: StoreDataset, batch_size: int, sampler: Sampler | None = None,
                shuffle: bool = False, num_workers: int = 0, drop_last: bool = False,
                seed: int = 0, **kwargs) -> DataLoader:
    """A DataLoader that fetches whole batches through ``__getitems__``.

    Without a sampler and with ``shuffle``, a seeded generator makes the order reproducible.
    """
    gen = None
    if sampler is None and shuffle:
        gen = torch.Generator()
        gen.manual_seed(seed)
    return DataLoader(dataset, batch_size=batch_size, sampler=sampler,
                      shuffle=shuffle if sampler is None else False, num_workers=num_workers,
                      drop_last=drop_last, collate_fn=collate_batched, generator=gen,
                      persistent_workers=num_workers > 0, **kwargs)
