"""The canonical hand-object interaction ``Sequence`` and its ``.npz`` motion file.

Every dataset loader produces a :class:`Sequence`; every consumer (store, models, metrics,
viewer, ``hoflow generate``) takes one. Arrays are numpy; units are **metres** and seconds.

Conventions
-----------
* **World frame**: hoflow keeps each dataset's own world frame (no axis swap) and records its
  up axis in ``metadata["up_axis"]``: ``"z"`` for GRAB, GraspXL and the synthetic data,
  ``None`` for DexYCB (poses are in the master-camera frame, not gravity-aligned) and for
  OakInk (objects only, canonical frame). The models work object-relative, so any rigid world
  frame is fine; :func:`hoflow.data.preprocess.relative_to_first_object_frame` removes it.
* **Object**: canonical mesh ``object.vertices`` (V,3) float32 / ``object.faces`` (F,3) int64
  in the object frame, ``object.points`` (1024,3) float32 surface samples in the same frame,
  and ``object_pose`` (N,4,4) float32 **world-from-object**: ``p_world = R @ p_obj + t``.
* **Hands**: ``hands`` maps ``"right"`` / ``"left"`` to :class:`HandParams` holding MANO-convention
  parameters per frame: ``global_orient`` (N,3) axis-angle, ``hand_pose`` (N,45) axis-angle of the
  15 finger joints in MANO order, ``transl`` (N,3) m, ``betas`` (10,). The hand rotates about its
  rest wrist joint J0, then ``transl`` is added (smplx ``transl`` semantics). Loaders normalise to
  ``flat_hand_mean=True`` (``hand_pose`` is absolute w.r.t. the flat hand, the
  :class:`hoflow.hands.HandModel` convention) and ``pca_expanded=True`` (full 45-D, no PCA).
  ``rest_wrist`` (3,) optionally records J0 of the model the ``transl`` was fitted for (e.g.
  MANO's zero-beta J0 for GraspXL); :meth:`Sequence.hand_output` then shifts ``transl`` so the
  *wrist position* is preserved on a hand model with a different J0 (e.g. the built-in hand).
* **Contact**: ``HandParams.contact`` optional (N,) bool, "this hand touches the object".

A Sequence is data plus its file I/O. Resampling is :func:`hoflow.data.preprocess.resample`
(:func:`~hoflow.data.preprocess.with_fps` for one copy); viewing and rendering are
:func:`hoflow.viz.write_viewer` and :func:`hoflow.viz.render_video`.

Motion file
-----------
:meth:`Sequence.save` / :meth:`Sequence.load` write and read the ``.npz`` motion file; its
format (every key, dtype and shape) is documented in :mod:`hoflow.data.motion_file`.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from hoflow.data.motion_file import (FORMAT_VERSION, HAND_SIDES, fields_from_arrays,
                                     read_motion_file, sequence_to_arrays)
from hoflow.errors import InputError

__all__ = ["Sequence", "HandParams", "ObjectInfo", "save_motion", "load_motion",
           "sample_surface_points", "check_rigid", "FORMAT_VERSION", "HAND_SIDES", "HAND_MODELS",
           "NUM_OBJECT_POINTS"]

HAND_MODELS = ("mano", "builtin")
NUM_OBJECT_POINTS = 1024
_RIGID_TOL = 1e-3  # float32 poses composed over many frames stay well inside this


# --------------------------------------------------------------------------- helpers

def _as(arr: Any, dtype, source: str, name: str, shape: tuple) -> np.ndarray:
    """Convert to ``dtype`` and check ``shape`` (None = any size) and finiteness."""
    try:
        a = np.asarray(arr, dtype=dtype)
    except (TypeError, ValueError) as e:
        raise InputError(source, name, f"a numeric array of shape {_fmt(shape)}", got=str(e))
    if a.ndim != len(shape) or any(s is not None and s != d for s, d in zip(shape, a.shape)):
        raise InputError(source, name, f"shape {_fmt(shape)}", got=tuple(a.shape))
    if a.dtype.kind == "f" and not np.isfinite(a).all():
        raise InputError(source, name, "finite values", got=f"{int((~np.isfinite(a)).sum())} NaN/inf")
    return a


def _fmt(shape: tuple) -> str:
    return "(" + ",".join("N" if s is None else str(s) for s in shape) + ")"


def sample_surface_points(vertices: np.ndarray, faces: np.ndarray, n: int = NUM_OBJECT_POINTS,
                          seed: int = 0) -> np.ndarray:
    """Area-weighted uniform surface samples (n,3) float32, deterministic given ``seed``.

    Args: vertices (V,3) metres, faces (F,3) int. A mesh with zero area falls back to vertices.
    """
    from hoflow.geometry.mesh import face_areas, sample_surface

    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64)
    if len(f) == 0 or face_areas(v, f).sum() <= 0:
        rng = np.random.default_rng(seed)
        return v[rng.integers(0, len(v), n)].astype(np.float32)
    return sample_surface(v, f, n, seed=seed).astype(np.float32)


def check_rigid(poses: np.ndarray, source: str = "sequence", name: str = "object_pose",
                tol: float = _RIGID_TOL) -> None:
    """Raise InputError unless every (4,4) in ``poses`` (N,4,4) is a proper rigid transform."""
    R = poses[:, :3, :3].astype(np.float64)
    orth = np.abs(np.swapaxes(R, 1, 2) @ R - np.eye(3)).max(axis=(1, 2))
    det = np.linalg.det(R)
    last = np.abs(poses[:, 3] - np.array([0, 0, 0, 1])).max(axis=1)
    bad = np.nonzero((orth > tol) | (np.abs(det - 1) > tol) | (last > 1e-6))[0]
    if len(bad):
        i = int(bad[0])
        raise InputError(source, f"{name}[{i}]", "a rigid transform (R^T R = I, det R = +1, "
                         "last row 0 0 0 1)", got=f"|R^T R - I| = {orth[i]:.2g}, det = "
                         f"{det[i]:.4g}, last row {poses[i, 3].tolist()} ({len(bad)} bad frames)")


# --------------------------------------------------------------------------- dataclasses

@dataclass
class ObjectInfo:
    """The manipulated object in its canonical frame: name, mesh (metres), surface points."""

    name: str
    vertices: np.ndarray   # (V,3) float32
    faces: np.ndarray      # (F,3) int64
    points: np.ndarray     # (P,3) float32, P = 1024 by default

    @classmethod
    def from_mesh(cls, name: str, vertices, faces, num_points: int = NUM_OBJECT_POINTS,
                  seed: int = 0) -> "ObjectInfo":
        """Build with ``num_points`` seeded surface samples."""
        v = np.asarray(vertices, np.float32)
        f = np.asarray(faces, np.int64)
        return cls(name, v, f, sample_surface_points(v, f, num_points, seed))

    def validate(self, source: str = "object") -> None:
        """Check shapes, finiteness and face indices; coerce canonical dtypes in place."""
        self.vertices = _as(self.vertices, np.float32, source, "object.vertices", (None, 3))
        self.faces = _as(self.faces, np.int64, source, "object.faces", (None, 3))
        self.points = _as(self.points, np.float32, source, "object.points", (None, 3))
        if len(self.vertices) == 0 or len(self.points) == 0:
            raise InputError(source, "object", "a non-empty mesh and point set",
                             got=f"{len(self.vertices)} vertices, {len(self.points)} points")
        if len(self.faces) and (self.faces.min() < 0 or self.faces.max() >= len(self.vertices)):
            raise InputError(source, "object.faces", f"indices in [0, {len(self.vertices)})",
                             got=f"[{self.faces.min()}, {self.faces.max()}]")


@dataclass
class HandParams:
    """MANO-convention parameters of one hand over N frames (see the module docstring)."""

    global_orient: np.ndarray  # (N,3) axis-angle
    hand_pose: np.ndarray      # (N,45) axis-angle, 15 finger joints
    transl: np.ndarray         # (N,3) metres
    betas: np.ndarray = field(default_factory=lambda: np.zeros(10, np.float32))  # (10,)
    flat_hand_mean: bool = True
    pca_expanded: bool = True
    hand_model: str = "mano"
    rest_wrist: np.ndarray | None = None  # (3,) J0 that transl refers to
    contact: np.ndarray | None = None     # (N,) bool

    @property
    def num_frames(self) -> int:
        """N, the number of frames."""
        return int(np.shape(self.global_orient)[0])

    def validate(self, n: int, source: str = "sequence", side: str = "hand") -> None:
        """Check every field against ``n`` frames; coerce canonical dtypes in place."""
        self.global_orient = _as(self.global_orient, np.float32, source, f"{side}.global_orient", (n, 3))
        self.hand_pose = _as(self.hand_pose, np.float32, source, f"{side}.hand_pose", (n, 45))
        self.transl = _as(self.transl, np.float32, source, f"{side}.transl", (n, 3))
        self.betas = _as(self.betas, np.float32, source, f"{side}.betas", (10,))
        if self.rest_wrist is not None:
            self.rest_wrist = _as(self.rest_wrist, np.float32, source, f"{side}.rest_wrist", (3,))
        if self.contact is not None:
            self.contact = _as(self.contact, bool, source, f"{side}.contact", (n,))
        if self.hand_model not in HAND_MODELS:
            raise InputError(source, f"{side}.hand_model", f"one of {HAND_MODELS}",
                             got=repr(self.hand_model))
        self.flat_hand_mean, self.pca_expanded = bool(self.flat_hand_mean), bool(self.pca_expanded)
        if not self.pca_expanded:
            raise InputError(source, f"{side}.pca_expanded", "True (hand_pose must be the full "
                             "45-D axis-angle; expand PCA coefficients at load time)", got=False)

    def take(self, idx) -> "HandParams":
        """Frames ``idx`` (slice or index array) of every per-frame field."""
        return replace(self, global_orient=self.global_orient[idx], hand_pose=self.hand_pose[idx],
                       transl=self.transl[idx],
                       contact=None if self.contact is None else self.contact[idx])


@dataclass
class Sequence:
    """One hand-object interaction clip. N = number of frames. See the module docstring."""

    fps: float
    text: str
    object: ObjectInfo
    object_pose: np.ndarray                        # (N,4,4) float32 world-from-object
    hands: dict[str, HandParams] = field(default_factory=dict)
    metadata: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.validate()

    # ------------------------------------------------------------------ validation
    @property
    def num_frames(self) -> int:
        """N, the number of frames (of ``object_pose``)."""
        return int(self.object_pose.shape[0])

    def validate(self) -> "Sequence":
        """Check shapes, finiteness, rigidity and frame counts; coerce canonical dtypes."""
        src = str(self.metadata.get("source", "sequence")) if isinstance(self.metadata, dict) else "sequence"
        if not isinstance(self.metadata, dict):
            raise InputError(src, "metadata", "a dict", got=type(self.metadata).__name__)
        try:
            self.fps = float(self.fps)
        except (TypeError, ValueError):
            raise InputError(src, "fps", "a positive number", got=repr(self.fps))
        if not np.isfinite(self.fps) or self.fps <= 0:
            raise InputError(src, "fps", "a positive number", got=self.fps)
        if not isinstance(self.text, str):
            raise InputError(src, "text", "a string", got=type(self.text).__name__)
        self.object.validate(src)
        self.object_pose = _as(self.object_pose, np.float32, src, "object_pose", (None, 4, 4))
        n = self.num_frames
        if n == 0:
            raise InputError(src, "object_pose", "at least one frame", got=0)
        check_rigid(self.object_pose, src)
        for side in list(self.hands):
            if side not in HAND_SIDES:
                raise InputError(src, "hands", f"sides among {HAND_SIDES}", got=repr(side))
            h = self.hands[side]
            if h.num_frames != n:
                raise InputError(src, f"{side}.global_orient", f"{n} frames (as object_pose)",
                                 got=h.num_frames)
            h.validate(n, src, side)
        self.hands = {s: self.hands[s] for s in HAND_SIDES if s in self.hands}
        return self

    # ------------------------------------------------------------------ conveniences
    def slice(self, frames) -> "Sequence":
        """A new Sequence with frames ``frames`` (slice, index array or bool mask)."""
        if isinstance(frames, slice):
            idx = np.arange(self.num_frames)[frames]
        else:
            idx = np.asarray(frames)
            idx = np.nonzero(idx)[0] if idx.dtype == bool else idx.astype(np.int64)
        if len(idx) == 0:
            raise InputError(self.metadata.get("source", "sequence"), "frames",
                             "a non-empty frame selection", got="0 frames")
        return replace(self, object_pose=self.object_pose[idx],
                       hands={s: h.take(idx) for s, h in self.hands.items()},
                       metadata=dict(self.metadata))

    def object_world_points(self, points: np.ndarray | None = None) -> np.ndarray:
        """Object points in the world per frame: (N,P,3) float32 (default ``object.points``)."""
        p = self.object.points if points is None else np.asarray(points, np.float32)
        R, t = self.object_pose[:, :3, :3], self.object_pose[:, :3, 3]
        return (np.einsum("nij,pj->npi", R, p) + t[:, None]).astype(np.float32)

    def hand_output(self, hand_model, side: str = "right", device=None):
        """Run ``hand_model`` (a HandModel) over all frames -> HandOutput ((N,V,3) vertices ...).

        If ``rest_wrist`` is recorded, ``transl`` is shifted by ``rest_wrist - model J0`` so the
        wrist lands where the data put it even when the model's rest wrist differs.
        """
        import torch

        if side not in self.hands:
            raise InputError(self.metadata.get("source", "sequence"), "hands",
                             f"a '{side}' hand", got=list(self.hands))
        h = self.hands[side]
        if not h.flat_hand_mean:
            raise InputError(self.metadata.get("source", "sequence"), f"{side}.flat_hand_mean",
                             "True (add hands_mean to hand_pose first)", got=False)
        if getattr(hand_model, "flat_hand_mean", True) is False or getattr(hand_model, "use_pca", False):
            raise InputError(type(hand_model).__name__, "flat_hand_mean/use_pca", "a hand model "
                             "taking absolute full axis-angle poses (MANO: flat_hand_mean=True, "
                             "use_pca=False), as stored in a Sequence", got="a mean-relative or PCA model")
        dev = torch.device(device) if device is not None else hand_model.rest_joints.device
        transl = torch.as_tensor(h.transl, device=dev)
        betas = torch.as_tensor(h.betas, device=dev)[None]
        if h.rest_wrist is not None:
            # the model's own J0 for these betas: wrist of a zero pose with zero transl
            z3 = torch.zeros(1, 3, device=dev)
            j0 = hand_model(z3, torch.zeros(1, 45, device=dev), z3, betas).joints[0, 0]
            transl = transl + torch.as_tensor(h.rest_wrist, device=dev) - j0
        n = self.num_frames
        return hand_model(torch.as_tensor(h.global_orient, device=dev),
                          torch.as_tensor(h.hand_pose, device=dev), transl, betas.expand(n, 10))

    def hand_vertices(self, hand_model, side: str = "right", device=None):
        """(N,V,3) torch tensor of hand vertices in the world frame, metres."""
        return self.hand_output(hand_model, side, device).vertices

    # ------------------------------------------------------------------ motion file
    def to_arrays(self) -> dict[str, np.ndarray]:
        """The motion-file key -> array dict (see :mod:`hoflow.data.motion_file`)."""
        return sequence_to_arrays(self)

    @classmethod
    def from_arrays(cls, z, source: str = "motion file") -> "Sequence":
        """Inverse of :meth:`to_arrays` (``z``: a mapping such as an open NpzFile); a malformed
        field gives one :class:`InputError` naming the file and the field."""
        f = fields_from_arrays(z, source)
        return cls(fps=f["fps"], text=f["text"], object=ObjectInfo(**f["object"]),
                   object_pose=f["object_pose"], metadata=f["metadata"],
                   hands={s: HandParams(**h) for s, h in f["hands"].items()})

    def save(self, path: str | os.PathLike, force: bool = False) -> Path:
        """Write the motion file atomically; refuse to overwrite unless ``force``."""
        from hoflow.utils.io import atomic_save_npz
        return atomic_save_npz(path, self.to_arrays(), force=force)

    @classmethod
    def load(cls, path: str | os.PathLike) -> "Sequence":
        """Read a motion file (never unpickles: ``allow_pickle=False``); a missing, damaged or
        malformed file gives one :class:`InputError` naming it."""
        return read_motion_file(path, cls.from_arrays)


def save_motion(seq: Sequence, path: str | os.PathLike, force: bool = False) -> Path:
    """Module-level alias of :meth:`Sequence.save`."""
    return seq.save(path, force=force)


def load_motion(path: str | os.PathLike) -> Sequence:
    """Module-level alias of :meth:`Sequence.load`."""
    return Sequence.load(path)
