"""The sharded, memory-mapped data store that training reads (one folder per prepared dataset).

>>> from hoflow.data.store import Store, StoreWriter, record_from_sequence
>>> sp = Store("data/store").split("train"); item = sp[0]; batch = sp.batch([3, 1, 4])

* :mod:`~hoflow.data.store.format`: the on-disk layout and per-sequence fields (read first)
* :mod:`~hoflow.data.store.reader`: :class:`Store`, :class:`Split`, :class:`ObjectTable`,
  :func:`describe_store`
* :mod:`~hoflow.data.store.records`: :func:`record_from_sequence`, :class:`ObjectEntry`
* :mod:`~hoflow.data.store.writer`: :class:`StoreWriter` (atomic shards, resume, one writer)
* :mod:`~hoflow.data.store.files`: fsynced writes and the writer's lock

For torch: :class:`hoflow.data.torch_dataset.StoreDataset` and ``DistributedShardSampler``.
"""

from hoflow.data.store.format import FORMAT_VERSION, field_spec, pad_frames, read_info
from hoflow.data.store.reader import ObjectTable, Split, Store, describe_store
from hoflow.data.store.records import ObjectEntry, record_from_sequence
from hoflow.data.store.writer import StoreWriter

__all__ = ["Store", "Split", "ObjectTable", "StoreWriter", "ObjectEntry", "field_spec",
           "pad_frames", "read_info", "record_from_sequence", "describe_store", "FORMAT_VERSION"]
