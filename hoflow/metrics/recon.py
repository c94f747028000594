"""Reconstruction errors of a predicted motion against ground truth (HO-Flow appendix).

* :func:`joint_error_mm` E_j: mean over frames and the 21 keypoints of the l2 error, mm.
  Use the same keypoint convention for both (``HandOutput.keypoints``: manopth order).
* :func:`vertex_error_mm` E_v: the same over the mesh vertices (778 for MANO), mm.
* :func:`object_translation_error_mm` E_o: mean l2 error of the object translations, mm.
* :func:`object_chamfer_cm2` CD_o: squared nearest-neighbour distances between predicted and GT
  world-frame object point clouds (1024 points per frame), averaged per direction and
  **summed over both directions**, averaged over frames, cm^2 (halving it, as some codebases do,
  gives half the value).

All inputs in metres.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from hoflow.errors import InputError

__all__ = ["joint_error_mm", "vertex_error_mm", "object_translation_error_mm",
           "object_chamfer_cm2", "posed_points"]


def _pair(pred, gt, name: str, last: tuple) -> tuple[np.ndarray, np.ndarray]:
    p, g = np.asarray(pred, dtype=np.float64), np.asarray(gt, dtype=np.float64)
    if p.shape != g.shape or tuple(p.shape[-len(last):]) != last:
        raise InputError("recon", name, f"prediction and ground truth of equal shape (..., "
                         f"{', '.join(map(str, last))})", got=f"{p.shape} vs {g.shape}")
    if p.shape[-1] != 3 or p.size == 0:
        raise InputError("recon", name, "non-empty (..., 3) arrays", got=p.shape)
    if not (np.isfinite(p).all() and np.isfinite(g).all()):
        raise InputError("recon", name, "finite values", got="NaN/inf")
    return p, g


def joint_error_mm(pred_keypoints, gt_keypoints) -> float:
    """E_j: (N,21,3) vs (N,21,3) metres -> mm."""
    p, g = _pair(pred_keypoints, gt_keypoints, "keypoints", (21, 3))
    return float(np.linalg.norm(p - g, axis=-1).mean() * 1000)


def vertex_error_mm(pred_vertices, gt_vertices) -> float:
    """E_v: (N,V,3) vs (N,V,3) metres -> mm."""
    p, g = _pair(pred_vertices, gt_vertices, "vertices", (3,))
    return float(np.linalg.norm(p - g, axis=-1).mean() * 1000)


def object_translation_error_mm(pred_transl, gt_transl) -> float:
    """E_o: (N,3) translations (or (N,4,4) poses, translation taken) metres -> mm."""
    p, g = np.asarray(pred_transl, float), np.asarray(gt_transl, float)
    if p.ndim == 3 and p.shape[-2:] == (4, 4):
        p, g = p[:, :3, 3], g[:, :3, 3]
    p, g = _pair(p, g, "object translation", (3,))
    return float(np.linalg.norm(p - g, axis=-1).mean() * 1000)


def posed_points(points, poses) -> np.ndarray:
    """Canonical (P,3) object points + (N,4,4) world-from-object poses -> (N,P,3) world."""
    pts, T = np.asarray(points, float), np.asarray(poses, float)
    return np.einsum("nij,pj->npi", T[:, :3, :3], pts) + T[:, None, :3, 3]


def object_chamfer_cm2(pred_points, gt_points) -> float:
    """CD_o: (N,P,3) vs (N,Q,3) world-frame clouds, metres -> cm^2 (sum of both directions'
    mean squared nearest-neighbour distance, mean over frames)."""
    p, g = np.asarray(pred_points, float), np.asarray(gt_points, float)
    if p.ndim != 3 or g.ndim != 3 or len(p) != len(g) or p.shape[-1] != 3 or g.shape[-1] != 3:
        raise InputError("recon", "object points", "(N, P, 3) and (N, Q, 3) clouds, same N",
                         got=f"{p.shape} vs {g.shape}")
    if not (np.isfinite(p).all() and np.isfinite(g).all()):
        raise InputError("recon", "object points", "finite values", got="NaN/inf")
    total = 0.0
    for a, b in zip(p, g):
        d_ab = cKDTree(b).query(a)[0]
        d_ba = cKDTree(a).query(b)[0]
        total += (d_ab ** 2).mean() + (d_ba ** 2).mean()
    return float(total / len(p) * 1e4)
