"""GraspXL (MANO subset) loader: ``mano_<k>.npy`` trajectories + ``<id>.obj`` meshes.

Layout (datasets.md §6.1), either as unzipped::

    ROOT/mano_dataset_1/<scale>/<object_id>/mano_1.npy, mano_2.npy, ...   (also _2, _3)
    ROOT/object_dataset/<scale>/<object_id>/<object_id>.obj

or LatentHOI's merged form ``ROOT/<scale>/<object_id>/{<object_id>.obj, mano_*.npy}``.
``<scale>`` is small / medium / large.

Each ``mano_<k>.npy`` is a 0-d object array holding ``{'right_hand': {trans, rot, pose},
<object_id>: {trans, rot, angle}}`` (float32, T frames at 100 Hz, world z-up with a support
surface at z = 0.5). Conversion to a :class:`Sequence` (§6.2):

* ``hand_pose = pose + hands_mean`` (the file is relative to MANO's mean, flat_hand_mean=False;
  hoflow stores the absolute pose), ``global_orient = rot``, ``transl = trans``, zero betas,
  ``rest_wrist`` = MANO's zero-beta J0 (``trans`` is the simulated wrist minus that J0);
* object pose ``R(rot) v + trans`` (standard, not transposed);
* fps 100, ``metadata['up_axis'] = 'z'``; no contact labels (GraspXL stores none).

Files are read without executing pickles: the object array is unpickled by a restricted
unpickler that only resolves numpy array reconstruction (:class:`NumpyOnlyUnpickler`).
Split (§6.4): files sorted by (dataset part, scale, object id, k); the first ``num_test``
(LatentHOI: 5,000) are 'test', the rest 'train'. Sequences whose ``angle`` is non-zero are
skipped like LatentHOI does.
"""

from __future__ import annotations

import io
import pickle
import re
from pathlib import Path
from typing import Iterator

import numpy as np
from scipy.spatial.transform import Rotation

from hoflow.data import splits as S
from hoflow.data.sequence import HandParams, ObjectInfo, Sequence
from hoflow.errors import InputError
from hoflow.hands.mano_arrays import MANO_REST_J0, MANO_RIGHT_HANDS_MEAN

SCALES = ("small", "medium", "large")
DEFAULT_PROMPT = "lift the object"


# --------------------------------------------------------------------------- safe pickled .npy

class NumpyOnlyUnpickler(pickle.Unpickler):
    """Unpickler resolving only numpy array reconstruction and plain containers.

    ``np.save`` of a dict pickles ndarrays via ``numpy._core.multiarray._reconstruct``,
    ``numpy.ndarray`` and ``numpy.dtype``; nothing else is needed, so nothing else (e.g.
    ``os.system``) can be called while loading a dataset file.
    """

    def find_class(self, module: str, name: str):
        if module in _NUMPY_MODULES and name in ("_reconstruct", "scalar"):
            return getattr(_multiarray, name)
        if module == "numpy" and name in ("ndarray", "dtype"):
            return getattr(np, name)
        if module in ("builtins", "__builtin__") and name in _SAFE_BUILTINS:
            return _SAFE_BUILTINS[name]
        if (module, name) == ("_codecs", "encode"):  # protocol-2 bytes
            return _latin1_encode
        raise pickle.UnpicklingError(f"refusing to load global '{module}.{name}' "
                                     "(only numpy arrays and dicts are allowed)")


try:
    from numpy._core import multiarray as _multiarray  # numpy >= 2
except ImportError:  # pragma: no cover - numpy 1.x
    from numpy.core import multiarray as _multiarray  # type: ignore[no-redef]
_NUMPY_MODULES = ("numpy.core.multiarray", "numpy._core.multiarray")
_SAFE_BUILTINS = {"dict": dict, "list": list, "tuple": tuple, "set": set, "object": object,
                  "frozenset": frozenset, "complex": complex}


def _latin1_encode(obj, encoding="latin1"):
    if not isinstance(obj, str) or encoding.lower().replace("-", "") not in ("latin1", "utf8", "ascii"):
        raise pickle.UnpicklingError(f"_codecs.encode with encoding {encoding!r} is not allowed")
    return obj.encode(encoding)


def read_pickled_npy(f, source: str):
    """Read one ``.npy`` stream; an object array is unpickled with numpy-only globals.

    Returns the array (``.item()`` of a 0-d object array gives the stored dict).
    """
    fmt = np.lib.format
    try:
        version = fmt.read_magic(f)
        header = fmt.read_array_header_1_0 if version == (1, 0) else fmt.read_array_header_2_0
        shape, fortran, dtype = header(f)
    except (ValueError, EOFError) as e:
        raise InputError(source, None, "a .npy array file", got=str(e)) from None
    if not dtype.hasobject:
        data = np.frombuffer(f.read(), dtype=dtype, count=int(np.prod(shape)))
        return data.reshape(shape, order="F" if fortran else "C")
    try:
        return NumpyOnlyUnpickler(io.BytesIO(f.read()), encoding="latin1").load()
    except (pickle.UnpicklingError, EOFError, ValueError, TypeError, AttributeError) as e:
        raise InputError(source, None, "a pickled dict of numpy arrays", got=str(e)) from None


def _item(arr, source: str) -> dict:
    if isinstance(arr, np.ndarray) and arr.dtype == object and arr.shape == ():
        arr = arr.item()
    if not isinstance(arr, dict):
        raise InputError(source, None, "a 0-d object array holding a dict",
                         got=type(arr).__name__)
    return arr


def _field(d: dict, key: str, source: str, shape: tuple, where: str) -> np.ndarray:
    if key not in d:
        raise InputError(source, f"{where}['{key}']", "this key (GraspXL MANO file)",
                         got=f"keys {sorted(d)}")
    a = np.asarray(d[key], np.float32)
    if a.ndim != len(shape) or any(s is not None and s != x for s, x in zip(shape, a.shape)):
        raise InputError(source, f"{where}['{key}']", f"shape {shape}", got=a.shape)
    return a


# --------------------------------------------------------------------------- file discovery

def _k(p: Path) -> int:
    m = re.fullmatch(r"mano_(\d+)\.npy", p.name)
    return int(m.group(1)) if m else 0


def find_motion_files(root: str | Path) -> list[Path]:
    """All ``mano_<k>.npy`` files under ``root`` in the split order (see module docstring)."""
    root = Path(root).expanduser()
    if not root.is_dir():
        raise InputError(root, None, "a GraspXL folder holding mano_dataset_1/<scale>/<object_id>/"
                         "mano_1.npy and object_dataset/<scale>/<object_id>/<object_id>.obj",
                         got="no such folder")
    parts = sorted(p for p in root.glob("mano_dataset_*") if p.is_dir()) or [root]
    files = []
    for part in parts:
        for scale in SCALES:
            files += [(part.name, scale, f.parent.name, _k(f), f)
                      for f in (part / scale).glob("*/mano_*.npy")]
    if not files:
        raise InputError(root, None, "GraspXL motion files at <root>/mano_dataset_1/<scale>/"
                         "<object_id>/mano_1.npy (scale: small, medium or large)",
                         got="no mano_*.npy found")
    return [f[-1] for f in sorted(files)]


def mesh_path(root: str | Path, npy: Path) -> Path:
    """The object mesh for a motion file: object_dataset/<scale>/<id>/<id>.obj (or alongside)."""
    oid, scale = npy.parent.name, npy.parent.parent.name
    beside = npy.parent / f"{oid}.obj"
    if beside.is_file():
        return beside
    p = Path(root).expanduser() / "object_dataset" / scale / oid / f"{oid}.obj"
    if not p.is_file():
        raise InputError(npy, "object mesh", f"the GraspXL object mesh at {p}", got="missing")
    return p


# --------------------------------------------------------------------------- conversion

def read_graspxl_file(path: str | Path, obj: ObjectInfo, prompt: str = DEFAULT_PROMPT,
                      split: str = "all") -> Sequence | None:
    """Convert one ``mano_<k>.npy``; None if its ``angle`` is non-zero (skipped as LatentHOI)."""
    path = Path(path)
    with open(path, "rb") as f:
        d = _item(read_pickled_npy(f, str(path)), str(path))
    oid = path.parent.name
    okeys = [k for k in d if k != "right_hand"]
    if "right_hand" not in d or not okeys:
        raise InputError(path, None, "keys 'right_hand' and the object id", got=sorted(d))
    okey = oid if oid in d else okeys[0]
    hand, o = d["right_hand"], d[okey]
    t = _field(hand, "trans", str(path), (None, 3), "right_hand").shape[0]
    rot = _field(hand, "rot", str(path), (t, 3), "right_hand")
    pose = _field(hand, "pose", str(path), (t, 45), "right_hand")
    trans = _field(hand, "trans", str(path), (t, 3), "right_hand")
    otrans = _field(o, "trans", str(path), (t, 3), okey)
    orot = _field(o, "rot", str(path), (t, 3), okey)
    if "angle" in o and np.any(np.asarray(o["angle"]) != 0):
        return None
    T = np.tile(np.eye(4), (t, 1, 1))
    T[:, :3, :3] = Rotation.from_rotvec(orot.astype(np.float64)).as_matrix()
    T[:, :3, 3] = otrans
    h = HandParams(rot, pose.astype(np.float64) + MANO_RIGHT_HANDS_MEAN, trans,
                   np.zeros(10, np.float32), flat_hand_mean=True, pca_expanded=True,
                   hand_model="mano", rest_wrist=MANO_REST_J0["right"])
    meta = {"dataset": "graspxl", "source": str(path), "split": split, "object_id": oid,
            "scale": path.parent.parent.name, "up_axis": "z",
            "support_z": S.GRASPXL_SUPPORT_Z, "raw_fps": S.GRASPXL_FPS,
            "provenance": "hand_pose = pose + MANO_RIGHT hands_mean; object R(rot) v + trans"}
    return Sequence(fps=S.GRASPXL_FPS, text=prompt, object=obj, object_pose=T,
                    hands={"right": h}, metadata=meta)


def load_object(path: Path, name: str, num_points: int = 1024) -> ObjectInfo:
    from hoflow.geometry.mesh import load_mesh

    v, f = load_mesh(path, merge_vertices=False)
    return ObjectInfo.from_mesh(name, v, f, num_points=num_points, seed=0)


def load_graspxl(root: str | Path, split: str = "all", max_files: int | None = None,
                 num_test: int = S.GRASPXL_NUM_TEST_FILES, prompt: str = DEFAULT_PROMPT,
                 num_points: int = 1024, fps: float | None = None, pad_to: int | None = None,
                 progress: bool = False) -> Iterator[Sequence]:
    """Yield GraspXL Sequences of ``split`` ('train' | 'test' | 'all').

    Args:
        root: the GraspXL folder (see module docstring for the layouts).
        max_files: stop after this many files of the split (None: all).
        num_test: the first ``num_test`` files (sorted) form the test split (LatentHOI 5,000).
        prompt: the text stored with every sequence (GraspXL has none; HO-Flow's is unstated).
        num_points: object surface samples per mesh (seeded, cached per object).
        fps: resample to this rate, phase 0 only (None: keep 100 Hz as HO-Flow; LatentHOI
            takes every 5th frame, i.e. ``fps=20``).
        pad_to: pad (repeat last frame) / truncate to this many frames (HO-Flow: 160).
    """
    from hoflow.data import preprocess as P

    S.check_split(split, "graspxl")
    files = find_motion_files(root)
    chosen = [(i, f) for i, f in enumerate(files)
              if split == "all" or S.graspxl_split(i, num_test) == split]
    if max_files is not None:
        chosen = chosen[:max_files]
    cache: dict[Path, ObjectInfo] = {}
    it = chosen
    if progress:
        from tqdm import tqdm
        it = tqdm(chosen, desc="graspxl", unit="file")
    for i, f in it:
        mp = mesh_path(root, f)
        if mp not in cache:
            cache.clear()  # files are grouped by object: keep one mesh in memory
            cache[mp] = load_object(mp, f.parent.name, num_points)
        seq = read_graspxl_file(f, cache[mp], prompt, S.graspxl_split(i, num_test))
        if seq is None:
            continue
        if fps:
            seq = P.resample(seq, fps, all_phases=False)[0]
        yield P.pad_or_truncate(seq, pad_to)[0] if pad_to else seq


def iter_sequences(root, split: str = "all", **opts) -> Iterator[Sequence]:
    """Uniform loader entry point (see :data:`hoflow.data.LOADERS`)."""
    return load_graspxl(root, split=split, **opts)
