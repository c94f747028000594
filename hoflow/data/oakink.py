"""OakInk novel-object split (LatentHOI's ``oakink.zip``, datasets.md §5.2): objects only.

Layout::

    ROOT/oakink_aligned/<category>_<id>.ply       (or ROOT/oakink/oakink_aligned/, or ROOT/*.ply)

100 binary little-endian PLY meshes (20 categories x 5), metres, bbox-centred, oriented like
GRAB's objects. ``.DS_Store``, ``__MACOSX/`` and ``._*`` junk is ignored. The category is the
name part before the first ``_``; each category has GRAB intents
(:data:`hoflow.data.splits.OAKINK_INTENTS`) and the prompts are ``"<intent> the <category>"``
(210 (mesh, prompt) pairs; the paper says 212, see datasets.md §8).

There is no ground-truth motion: HO-Flow evaluates its GRAB-trained model on these objects.
So :func:`load_oakink` yields one **single-frame, hand-less** Sequence per (mesh, prompt) pair
with the identity object pose and ``metadata['has_motion'] = False``; a consumer pads it.
Everything is test data: ``split='train'`` yields nothing.
"""

from __future__ import annotations

from pathlib import Path
from typing import Iterator

import numpy as np

from hoflow.data import splits as S
from hoflow.data.sequence import ObjectInfo, Sequence
from hoflow.errors import InputError


def mesh_folder(root: str | Path) -> Path:
    """The folder holding the ``<category>_<id>.ply`` meshes under ``root``."""
    root = Path(root).expanduser()
    for cand in (root / "oakink_aligned", root / "oakink" / "oakink_aligned", root):
        if cand.is_dir() and any(_is_mesh(p) for p in cand.iterdir()):
            return cand
    raise InputError(root, None, "the OakInk novel-object meshes at <root>/oakink_aligned/"
                     "<category>_<id>.ply (LatentHOI's oakink.zip)",
                     got="no .ply meshes found" if root.is_dir() else "no such folder")


def _is_mesh(p: Path) -> bool:
    return p.is_file() and p.suffix.lower() == ".ply" and not p.name.startswith(".")


def mesh_files(root: str | Path) -> list[Path]:
    """Sorted ``<category>_<id>.ply`` paths (junk files ignored)."""
    return sorted(p for p in mesh_folder(root).iterdir() if _is_mesh(p))


def load_oakink_object(path: str | Path, num_points: int = 1024, recenter: bool = True) -> ObjectInfo:
    """One mesh as ObjectInfo (name = file stem), re-centred at its bbox centre like oikit."""
    from hoflow.geometry.mesh import load_mesh

    v, f = load_mesh(path, merge_vertices=False)
    if recenter:
        v = v - 0.5 * (v.min(0) + v.max(0))
    return ObjectInfo.from_mesh(Path(path).stem, v, f, num_points=num_points, seed=0)


def oakink_pairs(root: str | Path) -> list[tuple[Path, str, str]]:
    """(mesh path, category, prompt) for every evaluated pair; unknown categories are skipped."""
    return [(p, S.oakink_category(p.stem), prompt) for p in mesh_files(root)
            for prompt in S.oakink_prompts(S.oakink_category(p.stem))]


def load_oakink(root: str | Path, split: str = "test", num_points: int = 1024,
                categories=None, progress: bool = False) -> Iterator[Sequence]:
    """Yield one single-frame, hand-less Sequence per (mesh, prompt) pair (see module doc)."""
    S.check_split(split, "oakink")
    if split == "train":
        return
    pairs = oakink_pairs(root)
    if categories is not None:
        pairs = [p for p in pairs if p[1] in set(categories)]
    cache: dict[Path, ObjectInfo] = {}
    if progress:
        from tqdm import tqdm
        pairs = tqdm(pairs, desc="oakink", unit="pair")
    for path, cat, prompt in pairs:
        if path not in cache:
            cache.clear()  # pairs of one mesh are consecutive
            cache[path] = load_oakink_object(path, num_points)
        yield Sequence(fps=20.0, text=prompt, object=cache[path],
                       object_pose=np.eye(4, dtype=np.float32)[None], hands={},
                       metadata={"dataset": "oakink", "source": str(path), "split": "test",
                                 "category": cat, "has_motion": False, "up_axis": None,
                                 "provenance": "LatentHOI novel-object split; no motion"})


def iter_sequences(root, split: str = "test", **opts) -> Iterator[Sequence]:
    """Uniform loader entry point (see :data:`hoflow.data.LOADERS`)."""
    return load_oakink(root, split=split, **opts)
