"""GRAB-protocol preprocessing of :class:`~hoflow.data.sequence.Sequence` objects (numpy).

HO-Flow follows LatentHOI (datasets.md §3.7): cut to the first-last contact frame, resample
120 -> 20 fps as 6 phase-shifted copies (``[i::6]``), mirror left hands into right hands, and
pad to 160 frames by repeating the last frame (or truncate). Also: object motion relative to the
first frame (with the matching hand transform) and re-centring the object mesh. (The MANO PCA
expansion the loaders need is in :mod:`hoflow.hands.mano_arrays`.)

Every function returns new Sequences; inputs are never modified.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from hoflow.data.sequence import HandParams, ObjectInfo, Sequence
from hoflow.errors import InputError
from hoflow.geometry.contact import CONTACT_THRESHOLD
from hoflow.hands.mano_arrays import MANO_REST_J0



def _src(seq: Sequence) -> str:
    return str(seq.metadata.get("source", "sequence"))


# --------------------------------------------------------------------------- contact window

def contact_mask(seq: Sequence) -> np.ndarray:
    """(N,) bool: any hand in contact in that frame (from ``HandParams.contact``)."""
    masks = [h.contact for h in seq.hands.values() if h.contact is not None]
    if not masks:
        raise InputError(_src(seq), "contact", "per-frame contact labels on at least one hand",
                         got="none")
    return np.logical_or.reduce(masks)


def contact_window(mask: np.ndarray) -> tuple[int, int] | None:
    """(first, last) inclusive indices of True in a (N,) mask, gaps included; None if none."""
    idx = np.flatnonzero(np.asarray(mask, bool))
    return (int(idx[0]), int(idx[-1])) if len(idx) else None


def trim_to_contact(seq: Sequence, mask: np.ndarray | None = None) -> Sequence | None:
    """Cut to the first..last contact frame (inclusive); None if the mask has no contact."""
    win = contact_window(contact_mask(seq) if mask is None else mask)
    if win is None:
        return None
    out = seq.slice(slice(win[0], win[1] + 1))
    out.metadata["trimmed_from"] = [win[0], win[1] + 1]
    return out


def label_contact(seq: Sequence, hand_models: dict, threshold: float = CONTACT_THRESHOLD,
                  points: np.ndarray | None = None, device=None) -> Sequence:
    """Set ``HandParams.contact`` from geometry: a hand is in contact in a frame when its
    nearest vertex is closer than ``threshold`` (m) to an object point (default
    ``object.points``; the mesh vertices are denser). ``hand_models``: side -> HandModel.
    """
    import torch

    obj = torch.as_tensor(seq.object_world_points(points), device=device)
    hands = dict(seq.hands)
    for side, h in seq.hands.items():
        if side not in hand_models:
            raise InputError(_src(seq), "hand_models", f"a hand model for the '{side}' hand",
                             got=sorted(hand_models))
        with torch.no_grad():
            verts = seq.hand_vertices(hand_models[side], side, device=device).to(obj.dtype)
            dmin = torch.stack([torch.cdist(verts[i], obj[i]).min() for i in range(len(verts))])
        hands[side] = replace(h, contact=(dmin < threshold).cpu().numpy())
    return replace(seq, hands=hands, metadata=dict(seq.metadata))


# --------------------------------------------------------------------------- resampling

def _slerp_aa(aa: np.ndarray, t_src: np.ndarray, t_dst: np.ndarray) -> np.ndarray:
    """Slerp axis-angle rotations (N,J,3) sampled at t_src onto t_dst -> (M,J,3)."""
    out = np.empty((len(t_dst),) + aa.shape[1:], np.float64)
    for j in range(aa.shape[1]):
        out[:, j] = Slerp(t_src, Rotation.from_rotvec(aa[:, j]))(t_dst).as_rotvec()
    return out


def _interp(x: np.ndarray, t_src: np.ndarray, t_dst: np.ndarray) -> np.ndarray:
    flat = x.reshape(len(x), -1)
    cols = [np.interp(t_dst, t_src, flat[:, k]) for k in range(flat.shape[1])]
    return np.stack(cols, axis=1).reshape((len(t_dst),) + x.shape[1:])


def _resample_at(seq: Sequence, t_dst: np.ndarray, fps: float) -> Sequence:
    """Interpolate every per-frame field at frame-index times ``t_dst`` (float, in [0, N-1])."""
    n = seq.num_frames
    t_src = np.arange(n, dtype=np.float64)
    if n == 1:
        return seq.slice(np.zeros(len(t_dst), np.int64))
    R = Slerp(t_src, Rotation.from_matrix(seq.object_pose[:, :3, :3].astype(np.float64)))(t_dst)
    pose = np.tile(np.eye(4), (len(t_dst), 1, 1))
    pose[:, :3, :3] = R.as_matrix()
    pose[:, :3, 3] = _interp(seq.object_pose[:, :3, 3], t_src, t_dst)
    nearest = np.clip(np.rint(t_dst).astype(np.int64), 0, n - 1)
    hands = {}
    for s, h in seq.hands.items():
        rots = np.concatenate([h.global_orient[:, None], h.hand_pose.reshape(n, 15, 3)], 1)
        r = _slerp_aa(rots.astype(np.float64), t_src, t_dst)
        hands[s] = replace(h, global_orient=r[:, 0], hand_pose=r[:, 1:].reshape(-1, 45),
                           transl=_interp(h.transl, t_src, t_dst),
                           contact=None if h.contact is None else h.contact[nearest])
    return Sequence(fps=fps, text=seq.text, object=seq.object, object_pose=pose, hands=hands,
                    metadata=dict(seq.metadata))


def resample(seq: Sequence, fps: float, all_phases: bool = True) -> list[Sequence]:
    """Resample to ``fps``.

    If ``seq.fps / fps`` is an integer k, frames are *taken* (no interpolation): phase i keeps
    frames ``[i::k]``, and with ``all_phases`` the k phase-shifted copies are returned (LatentHOI
    writes 6 copies for 120 -> 20 fps). Otherwise one copy is interpolated at times
    ``0, 1/fps, ...`` (slerp for rotations, linear for translations, nearest for contact).
    ``metadata['phase']`` records the phase.
    """
    if fps <= 0:
        raise InputError(_src(seq), "fps", "a positive target frame rate", got=fps)
    ratio = seq.fps / fps
    k = int(round(ratio))
    if abs(ratio - k) < 1e-9 and k >= 1:
        out = []
        for i in range(k if all_phases else 1):
            if i >= seq.num_frames:
                break
            s = seq.slice(slice(i, None, k))
            s = replace(s, fps=float(fps), metadata={**s.metadata, "phase": i})
            out.append(s)
        return out
    m = int(np.floor((seq.num_frames - 1) / ratio + 1e-9)) + 1
    t_dst = np.arange(m) * ratio  # source frame index of each output frame
    s = _resample_at(seq, t_dst, float(fps))
    s.metadata["phase"] = 0
    return [s]


def with_fps(seq: Sequence, fps: float) -> Sequence:
    """``seq`` resampled to ``fps``: phase 0 of :func:`resample` (taken frames for an integer
    ratio, slerp / linear interpolation for a fractional one)."""
    return resample(seq, fps)[0]


# --------------------------------------------------------------------------- padding

def pad_with_last(x: np.ndarray, length: int) -> np.ndarray:
    """Truncate (N,...) to ``length`` or pad by repeating the last row."""
    if len(x) >= length:
        return x[:length]
    return np.concatenate([x, np.repeat(x[-1:], length - len(x), axis=0)], axis=0)


def pad_or_truncate(seq: Sequence, length: int) -> tuple[Sequence, int]:
    """(Sequence of exactly ``length`` frames, number of real frames). Pads with the last frame."""
    if length < 1:
        raise InputError(_src(seq), "length", "a positive frame count", got=length)
    n_valid = min(seq.num_frames, length)
    idx = pad_with_last(np.arange(seq.num_frames), length)
    out = seq.slice(idx)
    out.metadata["num_valid_frames"] = n_valid
    return out, n_valid


# --------------------------------------------------------------------------- rigid transforms

def transform_hand(h: HandParams, T: np.ndarray, side: str) -> HandParams:
    """Apply a rigid world transform T (4,4) (or per-frame (N,4,4)) to one hand's parameters.

    The hand rotates about its rest wrist J0 and then moves by ``transl``, so its wrist sits at
    ``J0 + transl``. After ``T``: orientation ``R_T @ R`` and wrist ``R_T (J0 + transl) + t_T``,
    i.e. ``transl' = R_T (J0 + transl) + t_T - J0``. J0 is ``h.rest_wrist`` if recorded, else
    MANO's zero-beta J0 (then recorded in the result, so the wrist is placed right on any
    hand model; see ``Sequence.hand_output``).
    """
    T = np.asarray(T, np.float64)
    T = np.broadcast_to(T, (h.num_frames, 4, 4)) if T.ndim == 2 else T
    j0 = (h.rest_wrist if h.rest_wrist is not None else MANO_REST_J0[side]).astype(np.float64)
    Rt, tt = T[:, :3, :3], T[:, :3, 3]
    R = Rotation.from_matrix(Rt) * Rotation.from_rotvec(h.global_orient.astype(np.float64))
    wrist = np.einsum("nij,nj->ni", Rt, j0 + h.transl) + tt
    return replace(h, global_orient=R.as_rotvec(), transl=wrist - j0, rest_wrist=j0)


def transform_sequence(seq: Sequence, T: np.ndarray) -> Sequence:
    """Apply a world transform T (4,4) or (N,4,4): new world = T @ old world."""
    T = np.asarray(T, np.float64)
    pose = (T if T.ndim == 3 else T[None]) @ seq.object_pose.astype(np.float64)
    return replace(seq, object_pose=pose.astype(np.float32),
                   hands={s: transform_hand(h, T, s) for s, h in seq.hands.items()},
                   metadata=dict(seq.metadata)).validate()


def relative_to_first_object_frame(seq: Sequence, translation_only: bool = False) -> Sequence:
    """Express the motion in the object's frame-0 pose: ``object_pose[0]`` becomes identity.

    ``translation_only`` subtracts only the frame-0 object position (world axes kept, so a
    z-up world stays z-up, as LatentHOI does for hand vertices).
    """
    T0 = seq.object_pose[0].astype(np.float64)
    inv = np.eye(4)
    if translation_only:
        inv[:3, 3] = -T0[:3, 3]
    else:
        inv[:3, :3] = T0[:3, :3].T
        inv[:3, 3] = -T0[:3, :3].T @ T0[:3, 3]
    out = transform_sequence(seq, inv)
    out.metadata["relative_to_first_object_frame"] = "translation" if translation_only else "pose"
    if not translation_only:
        out.metadata["up_axis"] = None
    return out


def recenter_object(seq: Sequence) -> Sequence:
    """Move the canonical mesh so its bounding-box centre is the origin; world motion unchanged."""
    v = seq.object.vertices.astype(np.float64)
    c = 0.5 * (v.min(0) + v.max(0))
    obj = ObjectInfo(seq.object.name, (v - c).astype(np.float32), seq.object.faces,
                     (seq.object.points - c).astype(np.float32))
    pose = seq.object_pose.astype(np.float64).copy()
    pose[:, :3, 3] += pose[:, :3, :3] @ c  # R (v - c) + (t + R c) = R v + t
    return replace(seq, object=obj, object_pose=pose.astype(np.float32),
                   metadata=dict(seq.metadata)).validate()


# --------------------------------------------------------------------------- mirroring

MIRROR_SUFFIX = "_mirrored"


def mirror_sequence(seq: Sequence) -> Sequence:
    """Mirror the whole scene across the x = 0 plane: left and right hands swap.

    Uses :mod:`hoflow.hands.mirror` for the hand and object-pose maths (x -> -x translations,
    axis-angle (x,y,z) -> (x,-y,-z), rotation matrices with row 0 and column 0 negated). The
    canonical object mesh is mirrored (x -> -x, faces re-wound) so ``world = M (R v + t)``;
    its name gets (or loses) the suffix ``_mirrored``.
    """
    from hoflow.hands import mirror as M

    hands = {}
    for s, h in seq.hands.items():
        other = "left" if s == "right" else "right"
        m = M.mirror_hand_params(h.global_orient, h.hand_pose, h.transl)
        go, hp, tr = (np.asarray(x) for x in m)
        hands[other] = replace(h, global_orient=go, hand_pose=hp.reshape(-1, 45), transl=tr,
                               rest_wrist=None if h.rest_wrist is None
                               else h.rest_wrist * np.array([-1, 1, 1], np.float32))
    S = np.diag([-1.0, 1.0, 1.0])
    v = seq.object.vertices @ S.astype(np.float32)
    # a mirrored mesh is a different shape: give it its own name (stores key objects by name)
    name = seq.object.name
    name = name[:-len(MIRROR_SUFFIX)] if name.endswith(MIRROR_SUFFIX) else name + MIRROR_SUFFIX
    obj = ObjectInfo(name, v, seq.object.faces[:, ::-1].copy(),
                     seq.object.points @ S.astype(np.float32))
    pose = np.asarray(M.mirror_object_pose(seq.object_pose), np.float32)
    meta = dict(seq.metadata)
    meta["mirrored"] = not bool(meta.get("mirrored", False))
    return Sequence(fps=seq.fps, text=seq.text, object=obj, object_pose=pose, hands=hands,
                    metadata=meta)


def split_hands_as_right(seq: Sequence) -> list[Sequence]:
    """One single-right-hand Sequence per present hand; a left hand is mirrored into a right.

    This is LatentHOI's / HO-Flow's convention (a left-hand clip is trained as a right-hand
    clip); ``metadata['is_right']`` records the original side.
    """
    out = []
    for s in seq.hands:
        one = replace(seq, hands={s: seq.hands[s]}, metadata=dict(seq.metadata))
        if s == "left":
            one = mirror_sequence(one)
        one.metadata["is_right"] = s == "right"
        out.append(one)
    return out
