"""Datasets: the canonical :class:`Sequence`, its motion file, loaders, splits, preprocessing.

>>> from hoflow.data import Sequence, load_motion, LOADERS
>>> for seq in LOADERS["graspxl"]("~/GraspXL", split="test", max_files=10): ...

``LOADERS[name](root, split, **opts) -> Iterator[Sequence]`` is the uniform entry point the
store uses; each loader's own options are documented in its module
(:mod:`hoflow.data.grab`, :mod:`~hoflow.data.dexycb`, :mod:`~hoflow.data.oakink`,
:mod:`~hoflow.data.graspxl`).
"""

from __future__ import annotations

import importlib
from typing import Callable, Iterator

from hoflow.data.sequence import (FORMAT_VERSION, HandParams, ObjectInfo, Sequence, load_motion,
                                  sample_surface_points, save_motion)

__all__ = ["Sequence", "HandParams", "ObjectInfo", "save_motion", "load_motion",
           "sample_surface_points", "FORMAT_VERSION", "LOADERS", "DATASETS"]

DATASETS = ("grab", "dexycb", "oakink", "graspxl")


def _lazy_loader(name: str) -> Callable[..., Iterator[Sequence]]:
    # Importing hoflow.data must stay cheap: each loader module is imported on first use.
    def iter_sequences(root, split: str = "train", **opts) -> Iterator[Sequence]:
        return importlib.import_module(f"hoflow.data.{name}").iter_sequences(root, split, **opts)

    iter_sequences.__name__ = f"iter_{name}_sequences"
    iter_sequences.__doc__ = f"Sequences of {name} (see hoflow.data.{name}.iter_sequences)."
    return iter_sequences


LOADERS: dict[str, Callable[..., Iterator[Sequence]]] = {n: _lazy_loader(n) for n in DATASETS}
