"""DexYCB loader (Chao et al. 2021): ``meta.yml`` + ``pose.npz`` per sequence.

Layout (datasets.md §4.1)::

    ROOT/<date>-subject-NN/<YYYYMMDD_HHMMSS>/meta.yml, pose.npz
    ROOT/calibration/mano_<calib name>/mano.yml          (betas: 10 floats)
    ROOT/calibration/extrinsics_<id>/extrinsics.yml      (not needed: poses are kept in its
                                                          world = master-camera frame)
    ROOT/models/<ycb class>/textured_simple.obj

Conversion to a :class:`Sequence` (§4.2-4.7):

* ``pose_m`` (F,1,51): ``[0:3]`` global axis-angle, ``[3:48]`` 45 manopth PCA coefficients with
  ``flat_hand_mean=False``, ``[48:51]`` translation (m). Absolute finger pose =
  ``hands_mean + coeffs @ hands_components`` of the MANO model of that side (needs
  ``HOFLOW_MANO_DIR``). Betas from the subject's calibration; ``rest_wrist`` = the shaped
  hand's J0 (what manopth rotates about). Frames whose ``pose_m`` row is all zero (hand not
  annotated) are dropped, as LatentHOI does.
* ``pose_y`` (F,K,7): quaternion **(x,y,z,w)** then translation; the grasped object is
  ``ycb_ids[ycb_grasp_ind]``; world-from-object = ``[R(q) | t]``.
* Frame: the master camera (``metadata['up_axis'] = None``: not gravity-aligned), or with
  ``world='table'`` the extrinsics' AprilTag frame (tag flat on the table, z up: an inference
  shared by third-party DexYCB code, not documented by the authors). fps 30 (nominal). Left-hand sequences are mirrored into right hands when ``mirror_left`` (HO-Flow).
* Prompt "pick up <name words>" (e.g. "pick up mug"); split by object: 002_master_chef_can,
  011_banana, 025_mug, 061_foam_brick are 'test'; at most 4 test sequences per prompt.

YAML is read with a safe loader that also accepts ``!!python/tuple`` (the extrinsics files use
it); nothing executes code.
"""

from __future__ import annotations

from pathlib import Path
from typing import Iterator

import numpy as np
import yaml
from scipy.spatial.transform import Rotation

from hoflow.data import preprocess as P
from hoflow.data import splits as S
from hoflow.data.sequence import HandParams, ObjectInfo, Sequence
from hoflow.errors import InputError
from hoflow.hands.mano_arrays import expand_pca, load_mano_arrays, mano_rest_wrist


class _TupleSafeLoader(yaml.SafeLoader):
    """SafeLoader + ``!!python/tuple`` (as PyYAML's FullLoader, without its other tags)."""


_TupleSafeLoader.add_constructor(
    "tag:yaml.org,2002:python/tuple",
    lambda loader, node: tuple(loader.construct_sequence(node)))


def read_yaml(path: Path) -> dict:
    if not path.is_file():
        raise InputError(path, None, "this DexYCB file", got="missing")
    try:
        with open(path) as f:
            d = yaml.load(f, Loader=_TupleSafeLoader)
    except yaml.YAMLError as e:
        raise InputError(path, None, "valid YAML", got=" ".join(str(e).split())[:120]) from None
    if not isinstance(d, dict):
        raise InputError(path, None, "a YAML mapping", got=type(d).__name__)
    return d


def _key(d: dict, k: str, path: Path):
    if k not in d:
        raise InputError(path, k, "this key (DexYCB meta.yml)", got=f"keys {sorted(d)}")
    return d[k]


# --------------------------------------------------------------------------- discovery

def find_sequences(root: str | Path) -> tuple[Path, list[Path]]:
    """(root, sorted sequence folders holding meta.yml)."""
    root = Path(root).expanduser()
    if not (root / "calibration").is_dir() or not (root / "models").is_dir():
        raise InputError(root, None, "the DexYCB folder holding calibration/, models/ and "
                         "<date>-subject-NN/<sequence>/meta.yml + pose.npz",
                         got="no calibration/ or models/ folder" if root.is_dir() else "no such folder")
    subjects = sorted(p for p in root.glob("*-subject-*") if p.is_dir())
    seqs = [s for sub in subjects for s in sorted(sub.iterdir()) if (s / "meta.yml").is_file()]
    if not seqs:
        raise InputError(root, None, "sequences at <date>-subject-NN/<YYYYMMDD_HHMMSS>/meta.yml",
                         got="none found")
    return root, seqs


def grasped_object(meta: dict, path: Path) -> tuple[int, str]:
    """(index into ycb_ids / pose_y, YCB class name) of the grasped object."""
    ids = list(_key(meta, "ycb_ids", path))
    k = int(_key(meta, "ycb_grasp_ind", path))
    if not 0 <= k < len(ids) or int(ids[k]) not in S.YCB_CLASSES:
        raise InputError(path, "ycb_grasp_ind", f"an index into ycb_ids {ids} of a YCB id 1..21",
                         got=k)
    return k, S.YCB_CLASSES[int(ids[k])]


# --------------------------------------------------------------------------- conversion

def read_dexycb_sequence(seq_dir: Path, root: Path, obj: ObjectInfo, mano: dict,
                         split: str = "all", world: str = "camera") -> Sequence | None:
    """One sequence folder -> Sequence (None if no frame has a hand annotation).

    ``mano`` maps side -> MANO arrays (:func:`hoflow.hands.mano_arrays.load_mano_arrays`).
    ``world``: 'camera' keeps the master-camera frame; 'table' re-expresses everything in the
    AprilTag frame of the extrinsics file (tag on the table, z = up, so ``up_axis = 'z'``).
    """
    meta_path = seq_dir / "meta.yml"
    meta = read_yaml(meta_path)
    k, name = grasped_object(meta, meta_path)
    side = str(_key(meta, "mano_sides", meta_path)[0])
    calib = str(_key(meta, "mano_calib", meta_path)[0])
    mano_yml = root / "calibration" / f"mano_{calib}" / "mano.yml"
    betas = np.asarray(_key(read_yaml(mano_yml), "betas", mano_yml), np.float32)
    pose_path = seq_dir / "pose.npz"
    if not pose_path.is_file():
        raise InputError(pose_path, None, "the sequence's pose.npz", got="missing")
    with np.load(pose_path, allow_pickle=False) as z:
        if "pose_y" not in z.files or "pose_m" not in z.files:
            raise InputError(pose_path, None, "arrays pose_y and pose_m", got=z.files)
        pose_y, pose_m = z["pose_y"].astype(np.float64), z["pose_m"].astype(np.float64)
    if pose_m.ndim != 3 or pose_m.shape[2] != 51:
        raise InputError(pose_path, "pose_m", "shape (F,1,51)", got=pose_m.shape)
    if pose_y.ndim != 3 or pose_y.shape[2] != 7 or pose_y.shape[0] != pose_m.shape[0] \
            or pose_y.shape[1] <= k:
        raise InputError(pose_path, "pose_y", f"shape ({pose_m.shape[0]},K>{k},7)", got=pose_y.shape)
    m = pose_m[:, 0]
    valid = np.any(m != 0, axis=1)
    if not valid.any():
        return None
    m, y = m[valid], pose_y[valid, k]
    comps, mean = mano[side]["hands_components"], mano[side]["hands_mean"]
    T = np.tile(np.eye(4), (len(m), 1, 1))
    T[:, :3, :3] = Rotation.from_quat(y[:, :4]).as_matrix()  # scipy: scalar-last (x,y,z,w)
    T[:, :3, 3] = y[:, 4:]
    h = HandParams(m[:, :3], expand_pca(m[:, 3:48], comps, mean), m[:, 48:51], betas,
                   flat_hand_mean=True, pca_expanded=True, hand_model="mano",
                   rest_wrist=mano_rest_wrist(mano[side], betas))
    md = {"dataset": "dexycb", "source": str(seq_dir), "split": split, "ycb_class": name,
          "subject": seq_dir.parent.name, "sequence": seq_dir.name, "side": side,
          "mano_calib": calib, "num_raw_frames": int(len(pose_m)),
          "valid_frames": np.flatnonzero(valid).tolist(), "up_axis": None,
          "frame": "master camera (extrinsics world)", "fps_note": "30 nominal, ~25 effective",
          "provenance": "hand_pose = hands_mean + pca45 @ hands_components; object quat xyzw"}
    seq = Sequence(fps=S.DEXYCB_FPS, text=S.dexycb_prompt(name), object=obj, object_pose=T,
                   hands={side: h}, metadata=md)
    if world == "table":
        seq = P.transform_sequence(seq, np.linalg.inv(tag_pose(root, meta, meta_path)))
        seq.metadata.update(up_axis="z", frame="AprilTag (table) frame, z up")
    elif world != "camera":
        raise InputError("dexycb", "world", "'camera' or 'table'", got=repr(world))
    return seq


def tag_pose(root: Path, meta: dict, meta_path: Path) -> np.ndarray:
    """(4,4) world-from-tag of the sequence's extrinsics (its ``apriltag`` 12 floats)."""
    ext = root / "calibration" / f"extrinsics_{_key(meta, 'extrinsics', meta_path)}" / "extrinsics.yml"
    e = _key(read_yaml(ext), "extrinsics", ext)
    tag = np.asarray(_key(e, "apriltag", ext), np.float64)
    if tag.size != 12:
        raise InputError(ext, "extrinsics.apriltag", "12 floats (row-major 3x4)", got=tag.size)
    T = np.eye(4)
    T[:3] = tag.reshape(3, 4)
    return T


def _load_object(root: Path, name: str, num_points: int) -> ObjectInfo:
    from hoflow.geometry.mesh import load_mesh

    p = root / "models" / name / "textured_simple.obj"
    if not p.is_file():
        raise InputError(p, None, f"the YCB mesh models/{name}/textured_simple.obj", got="missing")
    v, f = load_mesh(p)
    return ObjectInfo.from_mesh(name, v, f, num_points=num_points, seed=0)


def load_dexycb(root: str | Path, split: str = "train", mirror_left: bool = True,
                pad_to: int | None = None, max_per_prompt: int | None = None,
                mano_dir: str | None = None, num_points: int = 1024, world: str = "camera",
                progress: bool = False) -> Iterator[Sequence]:
    """Yield DexYCB Sequences of ``split`` ('train' | 'test' | 'all').

    Args:
        mirror_left: mirror left-hand sequences into right hands (HO-Flow / LatentHOI).
        pad_to: pad (repeat last) / truncate to this many frames (protocol: 96; None: as is).
        max_per_prompt: cap per prompt (default 4 for 'test', none otherwise).
        mano_dir: MANO folder (default ``$HOFLOW_MANO_DIR``): required, for the PCA basis
            and the shaped wrist J0 (``rest_wrist``).
        world: 'camera' (master camera, as released) or 'table' (AprilTag frame, z up).
    """
    S.check_split(split, "dexycb")
    root, seq_dirs = find_sequences(root)
    mano = {s: load_mano_arrays(s, mano_dir, needed_by=f"DexYCB ({root})") for s in ("right", "left")}
    items = []
    for sd in seq_dirs:
        _, name = grasped_object(read_yaml(sd / "meta.yml"), sd / "meta.yml")
        if split == "all" or S.dexycb_split(name) == split:
            items.append((sd, name))
    cap = max_per_prompt if max_per_prompt is not None else (
        S.PROTOCOLS["dexycb"].max_per_prompt_test if split == "test" else None)
    items = list(S.cap_per_prompt(items, cap, lambda it: S.dexycb_prompt(it[1])))
    objects: dict[str, ObjectInfo] = {}
    if progress:
        from tqdm import tqdm
        items = tqdm(items, desc="dexycb", unit="seq")
    for sd, name in items:
        if name not in objects:
            objects[name] = _load_object(root, name, num_points)
        seq = read_dexycb_sequence(sd, root, objects[name], mano, S.dexycb_split(name), world)
        if seq is None:
            continue
        if mirror_left and "left" in seq.hands:
            seq = P.mirror_sequence(seq)
            seq.metadata["is_right"] = False
        yield P.pad_or_truncate(seq, pad_to)[0] if pad_to else seq


def iter_sequences(root, split: str = "train", **opts) -> Iterator[Sequence]:
    """Uniform loader entry point (see :data:`hoflow.data.LOADERS`)."""
    return load_dexycb(root, split=split, **opts)
