"""Object decimation for the 'latenthoi' protocol (the reference decimates to 1000 faces):
``igl.decimate`` on oriented manifold meshes, vertex clustering on anything else."""

from __future__ import annotations

import igl
import numpy as np

from hoflow.geometry.distance import check_mesh

__all__ = ["decimate_mesh"]


def _oriented_manifold(faces: np.ndarray) -> bool:
    """Each undirected edge in at most 2 faces, each directed edge at most once."""
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    if len(np.unique(e, axis=0)) != len(e):
        return False
    _, counts = np.unique(np.sort(e, axis=1), axis=0, return_counts=True)
    return bool((counts <= 2).all())


def _cluster_decimate(v: np.ndarray, f: np.ndarray, target: int) -> tuple[np.ndarray, np.ndarray]:
    """Vertex clustering on a cubic grid: the finest cell size giving <= ``target`` faces
    (bisection). Robust on any triangle soup."""
    def at(cell: float):
        key = np.floor(v / cell).astype(np.int64)
        _, inv = np.unique(key, axis=0, return_inverse=True)
        inv = inv.reshape(-1)
        cnt = np.bincount(inv)
        nv = np.stack([np.bincount(inv, weights=v[:, k]) / cnt for k in range(3)], axis=1)
        g = inv[f]
        g = g[(g[:, 0] != g[:, 1]) & (g[:, 1] != g[:, 2]) & (g[:, 0] != g[:, 2])]
        g = np.unique(g, axis=0)
        return nv, g
    lo, hi = 1e-5, float(np.ptp(v, axis=0).max())
    best = at(hi)
    for _ in range(20):
        mid = np.sqrt(lo * hi)
        nv, g = at(mid)
        if len(g) <= target:
            hi, best = mid, (nv, g)
        else:
            lo = mid
    return best


def decimate_mesh(vertices, faces, target_faces: int) -> tuple[np.ndarray, np.ndarray]:
    """Reduce a mesh to about ``target_faces`` triangles: ``igl.decimate`` (shortest edge
    collapse, midpoint placement) on oriented manifold meshes, vertex clustering otherwise
    (igl.decimate can run for minutes or exhaust memory on triangle soups); then trimesh fixes
    winding/normals. Unchanged if already small enough."""
    import trimesh

    v, f = check_mesh(vertices, faces, "object")
    if len(f) <= target_faces:
        return v, f
    u = g = None
    if _oriented_manifold(f):
        try:
            out = igl.decimate(np.asfortranarray(v), np.asfortranarray(f, dtype=np.int32),
                               int(target_faces))
            u, g = np.asarray(out[0], dtype=np.float64), np.asarray(out[1], dtype=np.int64)
        except Exception:  # noqa: BLE001 - fall through to clustering
            u = g = None
    if g is None or len(g) == 0 or len(g) > target_faces:
        u, g = _cluster_decimate(v, f, target_faces)
    if len(g) == 0:
        return v, f
    m = trimesh.Trimesh(u, g, process=True)
    m.fix_normals()
    return np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces, dtype=np.int64)
