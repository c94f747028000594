"""GRAB loader (Taheri et al. 2020): per-sequence npz files of pickled 0-d dicts.

Layout (datasets.md §3.1)::

    ROOT/grab/s1 ... s10/<object>_<intent>[_<n>][_Retake].npz
    ROOT/tools/object_meshes/contact_meshes/<object>.ply
    ROOT/tools/subject_meshes/{male,female}/sN_{rhand,lhand}.ply   (778-vertex MANO templates)

Every npz key is a 0-d array; ``rhand`` / ``lhand`` / ``object`` / ``contact`` hold dicts
(§3.3). They are read **without** ``np.load(allow_pickle=True)``: each member is unpickled by a
restricted unpickler that resolves only numpy array reconstruction.

Conversion to a :class:`Sequence` (§3.4):

* hands: ``global_orient``, ``transl`` as stored; ``hand_pose`` = ``fullpose`` (45-D, flat-hand
  relative) when present, else the PCA-24 ``hand_pose`` expanded with MANO's
  ``hands_components`` (needs ``HOFLOW_MANO_DIR``; flat_hand_mean=True, so no mean is added).
  GRAB fitted a *personal* template, so ``transl`` refers to that template's wrist J0. With a
  MANO folder the loader computes it (``J_regressor[0] @ sN_?hand.ply``) into ``rest_wrist``;
  without one ``rest_wrist`` stays None (wrist off by the template difference, ~1 cm) and
  ``metadata['rest_wrist']`` says so. Betas are zero (the personal shape is not MANO betas).
* object: GRAB applies the rotation transposed (``v @ R(aa) + t``), so the world-from-object
  rotation is ``R(aa)^T``.
* contact: per-frame flags per hand from ``contact['object']`` body-part codes
  (right {22, 41..55}, left {21, 26..40}); the trim window uses any code > 0 (LatentHOI).
* world frame z-up, metres; prompt from the file name: "<intent> the <object>".

Protocol (HO-Flow / LatentHOI §3.7, options below): trim to first..last contact, 120 -> 20 fps
as 6 phase-shifted copies (train; test keeps phase 0 unless ``all_phases``), test split capped
at 4 sequences per prompt. Padding to 160 frames is left to the store (``pad_to`` to do it here).
"""

from __future__ import annotations

import os
import zipfile
from pathlib import Path
from typing import Iterator

import numpy as np
from scipy.spatial.transform import Rotation

from hoflow.data import preprocess as P
from hoflow.data import splits as S
from hoflow.data.graspxl import read_pickled_npy
from hoflow.data.sequence import HandParams, ObjectInfo, Sequence
from hoflow.errors import InputError
from hoflow.hands.mano_arrays import expand_pca

RIGHT_CODES = np.array([22] + list(range(41, 56)))
LEFT_CODES = np.array([21] + list(range(26, 41)))


# --------------------------------------------------------------------------- reading

def read_grab_npz(path: str | Path) -> dict:
    """All keys of a GRAB npz as python values (0-d arrays -> str / number / dict)."""
    path = Path(path)
    out = {}
    try:
        with zipfile.ZipFile(path) as zf:
            for name in zf.namelist():
                if name.endswith(".npy"):
                    with zf.open(name) as f:
                        a = read_pickled_npy(f, f"{path}:{name}")
                    out[name[:-4]] = a.item() if isinstance(a, np.ndarray) and a.shape == () else a
    except zipfile.BadZipFile as e:
        raise InputError(path, None, "a GRAB .npz (zip) file", got=str(e)) from None
    return out


def _get(d: dict, keys: str, source) -> object:
    cur = d
    for k in keys.split("."):
        if not isinstance(cur, dict) or k not in cur:
            raise InputError(source, keys, "this key (GRAB sequence file)", got="missing")
        cur = cur[k]
    return cur


def _arr(d: dict, keys: str, source, width: int, n: int) -> np.ndarray:
    a = np.asarray(_get(d, keys, source), np.float64)
    if a.shape != (n, width):
        raise InputError(source, keys, f"shape ({n},{width})", got=a.shape)
    return a


# --------------------------------------------------------------------------- discovery

def find_sequences(root: str | Path, subjects=None) -> tuple[Path, list[Path]]:
    """(GRAB root, sorted sequence files). ``root`` may be GRAB/ or GRAB/grab/."""
    root = Path(root).expanduser()
    if (root / "grab").is_dir():
        grab_dir = root / "grab"
    elif root.name == "grab" and root.is_dir():
        grab_dir, root = root, root.parent
    else:
        raise InputError(root, None, "the GRAB folder holding grab/s1/<object>_<intent>.npz and "
                         "tools/object_meshes/contact_meshes/<object>.ply",
                         got="no grab/ subfolder" if root.is_dir() else "no such folder")
    subs = sorted((p for p in grab_dir.iterdir() if p.is_dir() and p.name.startswith("s")),
                  key=lambda p: (len(p.name), p.name))
    if subjects is not None:
        subs = [p for p in subs if p.name in set(subjects)]
    files = [f for s in subs for f in sorted(s.glob("*.npz"))]
    if not files:
        raise InputError(grab_dir, None, "sequence files grab/sN/<object>_<intent>[_n].npz",
                         got="none found")
    return root, files


def _load_object(root: Path, rel: str, name: str, num_points: int) -> ObjectInfo:
    from hoflow.geometry.mesh import load_mesh

    p = root / rel
    if not p.is_file():
        raise InputError(p, None, f"the GRAB object mesh for '{name}' (tools/object_meshes/"
                         "contact_meshes/<object>.ply under the GRAB root)", got="missing")
    v, f = load_mesh(p, merge_vertices=False)  # keep vertex ids: contact is per vertex
    return ObjectInfo.from_mesh(name, v, f, num_points=num_points, seed=0)


def _personal_wrist(root: Path, rel: str, side: str, mano: dict | None) -> np.ndarray | None:
    """J0 of the personal template: ``J_regressor[0] @ vtemp`` (None without MANO)."""
    if mano is None:
        return None
    from hoflow.geometry.mesh import load_mesh

    p = root / rel
    if not p.is_file():
        raise InputError(p, None, f"the personal {side}-hand template (tools/subject_meshes/...)",
                         got="missing")
    v, _ = load_mesh(p, merge_vertices=False)
    if len(v) != 778:
        raise InputError(p, "vertices", "778 MANO vertices", got=len(v))
    return (mano[side]["J_regressor"][0] @ v.astype(np.float64)).astype(np.float32)


# --------------------------------------------------------------------------- conversion

def read_grab_sequence(path: Path, root: Path, obj: ObjectInfo, mano: dict | None = None,
                       split: str = "all", data: dict | None = None) -> tuple[Sequence, np.ndarray]:
    """One GRAB file -> (Sequence at 120 fps, (T,) any-object-contact mask).

    ``data``: the already-read :func:`read_grab_npz` dict of ``path`` (read here if None).
    """
    d = read_grab_npz(path) if data is None else data
    n = int(np.asarray(_get(d, "n_frames", path)))
    obj_name, intent = S.parse_grab_name(path.stem)
    hands = {}
    contact = np.asarray(_get(d, "contact.object", path))
    if contact.ndim != 2 or contact.shape[0] != n:
        raise InputError(path, "contact.object", f"shape ({n}, V_obj)", got=contact.shape)
    if contact.shape[1] != len(obj.vertices):
        raise InputError(path, "contact.object", f"{len(obj.vertices)} columns (the vertex count "
                         "of the object mesh)", got=contact.shape[1])
    notes = {}
    for side, key, codes in (("right", "rhand", RIGHT_CODES), ("left", "lhand", LEFT_CODES)):
        params = _get(d, f"{key}.params", path)
        if "fullpose" in params:
            pose = _arr(d, f"{key}.params.fullpose", path, 45, n)
        else:
            if mano is None:
                raise InputError(path, f"{key}.params.hand_pose", "a MANO folder (set "
                                 "HOFLOW_MANO_DIR) to expand GRAB's PCA-24 hand pose: this file "
                                 "has no 45-D fullpose", got="no MANO configured")
            pca = np.asarray(_get(d, f"{key}.params.hand_pose", path), np.float64)
            pose = expand_pca(pca, mano[side]["hands_components"], None)
        vtemp = str(_get(d, f"{key}.vtemp", path)) if "vtemp" in d.get(key, {}) else None
        wrist = _personal_wrist(root, vtemp, side, mano) if vtemp else None
        notes[side] = "personal template J0" if wrist is not None else \
            "unknown (personal template; set HOFLOW_MANO_DIR to compute it)"
        hands[side] = HandParams(
            _arr(d, f"{key}.params.global_orient", path, 3, n), pose,
            _arr(d, f"{key}.params.transl", path, 3, n), np.zeros(10, np.float32),
            flat_hand_mean=True, pca_expanded=True, hand_model="mano", rest_wrist=wrist,
            contact=np.isin(contact, codes).any(axis=1))
    T = np.tile(np.eye(4), (n, 1, 1))
    aa = _arr(d, "object.params.global_orient", path, 3, n)
    T[:, :3, :3] = Rotation.from_rotvec(aa).as_matrix().transpose(0, 2, 1)  # v @ R == R^T v
    T[:, :3, 3] = _arr(d, "object.params.transl", path, 3, n)
    meta = {"dataset": "grab", "source": str(path), "split": split, "subject": path.parent.name,
            "gender": str(d.get("gender", "")), "motion_intent": str(d.get("motion_intent", "")),
            "intent": intent, "raw_fps": float(np.asarray(d.get("framerate", S.GRAB_RAW_FPS))),
            "up_axis": "z", "rest_wrist": notes,
            "provenance": "hand_pose = fullpose (or PCA-24 @ hands_components); object R = R(aa)^T"}
    seq = Sequence(fps=meta["raw_fps"], text=S.grab_prompt(obj_name, intent), object=obj,
                   object_pose=T, hands=hands, metadata=meta)
    return seq, (contact > 0).any(axis=1)


def _mano_arrays(mano_dir) -> dict | None:
    mano_dir = mano_dir or os.environ.get("HOFLOW_MANO_DIR")
    if not mano_dir:
        return None
    from hoflow.hands.mano_pickle import load_mano_data

    return {s: load_mano_data(Path(mano_dir).expanduser() / f"MANO_{s.upper()}.pkl")
            for s in ("right", "left")}


def load_grab(root: str | Path, split: str = "train", subjects=None, trim: bool = True,
              fps: float | None = 20.0, all_phases: bool | None = None,
              pad_to: int | None = None, max_per_prompt: int | None = None,
              mano_dir: str | None = None, num_points: int = 1024,
              progress: bool = False) -> Iterator[Sequence]:
    """Yield GRAB Sequences of ``split`` under the HO-Flow protocol.

    Args:
        split: 'train' (47 objects), 'test' (apple, mug, train, elephant) or 'all'.
        subjects: restrict to these subject folders ('s1' ...).
        trim: cut to the first..last object-contact frame (sequences without contact skipped).
        fps: resample to this rate (None: keep 120); integer ratios take frames.
        all_phases: yield every phase-shifted copy (default: True for train, False otherwise).
        pad_to: pad (repeat last frame) / truncate to this many frames (None: leave as is).
        max_per_prompt: cap of raw files per prompt (default: 4 for 'test', none otherwise).
        mano_dir: MANO folder (default ``$HOFLOW_MANO_DIR``), for PCA-only files and J0.
    """
    S.check_split(split, "grab")
    root, files = find_sequences(root, subjects)
    files = [f for f in files if split == "all" or S.grab_split(S.parse_grab_name(f.stem)[0]) == split]
    cap = max_per_prompt if max_per_prompt is not None else (
        S.PROTOCOLS["grab"].max_per_prompt_test if split == "test" else None)
    files = list(S.cap_per_prompt(files, cap, lambda f: S.grab_prompt(*S.parse_grab_name(f.stem))))
    phases = all_phases if all_phases is not None else split == "train"
    mano = _mano_arrays(mano_dir)
    objects: dict[str, ObjectInfo] = {}
    it = files
    if progress:
        from tqdm import tqdm
        it = tqdm(files, desc="grab", unit="file")
    for f in it:
        name = S.parse_grab_name(f.stem)[0]
        d = read_grab_npz(f)
        if name not in objects:
            rel = str(_get(d, "object.object_mesh", f))
            objects[name] = _load_object(root, rel, name, num_points)
        seq, mask = read_grab_sequence(f, root, objects[name], mano, S.grab_split(name), d)
        if trim:
            seq = P.trim_to_contact(seq, mask)
            if seq is None:
                continue
        copies = P.resample(seq, fps, all_phases=phases) if fps else [seq]
        for c in copies:
            yield P.pad_or_truncate(c, pad_to)[0] if pad_to else c


def iter_sequences(root, split: str = "train", **opts) -> Iterator[Sequence]:
    """Uniform loader entry point (see :data:`hoflow.data.LOADERS`)."""
    return load_grab(root, split=split, **opts)
