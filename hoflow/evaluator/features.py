"""Motion features of the text-motion evaluator: one function for stores and motion files.

Every frame of a :class:`hoflow.data.Sequence` is expressed in its **scene frame**, the
object's own frame at frame 0 (``p_scene = R_0^T (p_world - t_0)`` with ``object_pose[0] =
[R_0 | t_0]``), so a generated sample (already in that frame) and its ground truth (in the
dataset's world frame) give the same features. Per kept frame (frames ``0, s, 2s, ...`` for
``frame_step`` s; D = :data:`FEATURE_DIM` = 137 values, metres / unitless):

=========  =====  ==========================================================================
columns    count  meaning
=========  =====  ==========================================================================
0:3        3      object translation relative to frame 0, scene frame, m (``R_0^T(t_t-t_0)``)
3:9        6      object rotation relative to frame 0 (``R_0^T R_t``), 6D: its first two
                  columns (:func:`hoflow.rotations.matrix_to_rot6d`)
9:72       63     right hand: 21 keypoints (manopth order: wrist, thumb x4, index x4, middle
                  x4, ring x4, little x4), scene frame, m, flattened (x, y, z per keypoint)
72         1      right hand present (1) or absent (0; its 63 columns are then zeros)
73:136     63     left hand keypoints, as the right
136        1      left hand present
=========  =====  ==========================================================================

Keypoints come from the built-in hand's forward kinematics and skinning
(``load_hand("builtin", side)``; fingertips are skin vertices) on the sequence's MANO-convention
parameters via :meth:`Sequence.hand_output` (which honours ``rest_wrist``), whatever model the
parameters were made for. No velocities: the motion encoder's temporal convolutions see
neighbouring frames.
"""

from __future__ import annotations

import functools

import numpy as np

from hoflow.errors import InputError

__all__ = ["FEATURE_DIM", "HAND_SLOTS", "KEYPOINTS", "motion_features", "pad_features",
           "yaw_rotate", "feature_columns"]

HAND_SLOTS = ("right", "left")
KEYPOINTS = 21
_HAND_COLS = 3 * KEYPOINTS + 1          # 63 keypoint coordinates + presence
FEATURE_DIM = 9 + len(HAND_SLOTS) * _HAND_COLS


def feature_columns() -> dict[str, slice]:
    """Name -> column slice of the feature layout (see the module docstring)."""
    cols = {"object_transl": slice(0, 3), "object_rot6d": slice(3, 9)}
    for k, s in enumerate(HAND_SLOTS):
        o = 9 + k * _HAND_COLS
        cols[f"{s}_keypoints"] = slice(o, o + 3 * KEYPOINTS)
        cols[f"{s}_present"] = slice(o + 3 * KEYPOINTS, o + _HAND_COLS)
    return cols


@functools.lru_cache(maxsize=4)
def _builtin_hand(side: str, device: str):
    from hoflow.hands import load_hand
    return load_hand("builtin", side=side).to(device).eval()


def motion_features(seq, frame_step: int = 2, hands: dict | None = None,
                    device: str = "cpu") -> np.ndarray:
    """(T', D) float32 features of ``seq`` (T' = ceil(N / frame_step), D = 137; layout and
    units in the module docstring).

    Args:
        seq: a :class:`hoflow.data.Sequence` (N frames, any world frame).
        frame_step: keep frames 0, s, 2s, ... (>= 1).
        hands: optional {side: HandModel} (default: the built-in hand of each side).
        device: where the hand model runs.
    """
    import torch

    if not isinstance(frame_step, int) or frame_step < 1:
        raise InputError("motion_features", "frame_step", "an integer >= 1", got=frame_step)
    idx = np.arange(0, seq.num_frames, frame_step)
    pose = seq.object_pose.astype(np.float64)
    r0, t0 = pose[0, :3, :3], pose[0, :3, 3]
    rot = np.einsum("ji,njk->nik", r0, pose[idx, :3, :3])           # R_0^T R_t
    out = np.zeros((len(idx), FEATURE_DIM), np.float32)
    out[:, 0:3] = (pose[idx, :3, 3] - t0) @ r0                       # R_0^T (t_t - t_0)
    out[:, 3:9] = np.concatenate([rot[:, :, 0], rot[:, :, 1]], axis=1)
    for k, side in enumerate(HAND_SLOTS):
        if side not in seq.hands:
            continue
        model = (hands or {}).get(side) or _builtin_hand(side, str(device))
        with torch.no_grad():
            kp = seq.slice(idx).hand_output(model, side, device=device).keypoints
        kp = kp.detach().cpu().double().numpy()                      # (T', 21, 3) world
        o = 9 + k * _HAND_COLS
        out[:, o:o + 3 * KEYPOINTS] = ((kp - t0) @ r0).reshape(len(idx), -1)
        out[:, o + 3 * KEYPOINTS] = 1.0
    return out


def pad_features(feats: list[np.ndarray], length: int | None = None
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Stack (T_i, D) feature arrays into (B, T, D), padding each by repeating its last frame
    (the store's padding protocol) -> (features, lengths (B,) int64). ``length``: T (default
    the longest; longer arrays are cut)."""
    if not feats:
        raise InputError("pad_features", "feats", "at least one feature array", got=0)
    t = int(length or max(len(f) for f in feats))
    out = np.zeros((len(feats), t, feats[0].shape[1]), np.float32)
    lengths = np.zeros(len(feats), np.int64)
    for i, f in enumerate(feats):
        n = min(len(f), t)
        out[i, :n] = f[:n]
        out[i, n:] = f[n - 1]
        lengths[i] = n
    return out, lengths


def yaw_rotate(x, angle):
    """Rotate features (B, T, D) torch tensor about the scene frame's z axis by ``angle``
    (B,) radians: the same motion of the object turned about its own vertical axis (the
    canonical mesh rotated by R_z: translations and keypoints become R_z p, the relative
    rotation R_z R R_z^T). Absent hands stay zero. Returns a new tensor."""
    import torch

    c, s = torch.cos(angle), torch.sin(angle)
    z, o = torch.zeros_like(c), torch.ones_like(c)
    rz = torch.stack([c, -s, z, s, c, z, z, z, o], -1).reshape(-1, 1, 3, 3).to(x.dtype)
    y = x.clone()
    y[..., 0:3] = (rz @ x[..., 0:3, None])[..., 0]
    rot = torch.stack([x[..., 3:6], x[..., 6:9]], -1)                # (B,T,3,2) columns
    # columns i = 0, 1 of R_z R R_z^T are R_z R (R_z^T e_i), R_z^T e_0 = (c, -s, 0) and
    # R_z^T e_1 = (s, c, 0): they mix R's first two columns only
    c1 = (rz @ (rot[..., 0] * c[:, None, None] - rot[..., 1] * s[:, None, None])[..., None])[..., 0]
    c2 = (rz @ (rot[..., 0] * s[:, None, None] + rot[..., 1] * c[:, None, None])[..., None])[..., 0]
    y[..., 3:6], y[..., 6:9] = c1, c2
    for k in range(len(HAND_SLOTS)):
        o = 9 + k * _HAND_COLS
        kp = x[..., o:o + 3 * KEYPOINTS].reshape(*x.shape[:2], KEYPOINTS, 3)
        y[..., o:o + 3 * KEYPOINTS] = (rz[:, :, None] @ kp[..., None])[..., 0].reshape(
            *x.shape[:2], 3 * KEYPOINTS)
    return y
