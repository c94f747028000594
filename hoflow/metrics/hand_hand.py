"""Hand-hand interpenetration of two hands in the same frame: depth (ID_hh) and volume (IV_hh).

Per frame (both hands' vertices in one world frame, metres; closed surfaces:
``HandModel.sealed_faces()``):

* ``depth_cm`` (ID_hh of a frame, cm): how deep the deepest vertex of either hand lies inside
  the other, ``max(0, max_v -sd_L(v in R), max_v -sd_R(v in L))`` with ``sd_X`` the signed
  distance to hand X's surface (negative inside).
* ``volume_cm3`` (IV_hh of a frame, cm^3): the volume of ``sealed right ∩ sealed left``, a
  manifold3d boolean (exact for the closed polyhedra); filled 1 mm voxels (centres inside both
  surfaces, generalised winding number) where manifold3d rejects a hand mesh.
* ``penetrating``: depth > 0 or volume > 0.

Speed, not semantics: only vertices inside the other hand's bounding box can be inside it,
so only those get signed distances (none: depth 0 without building a distance structure). A
frame is *provably separated* (volume 0 without a boolean) when the two bounding boxes do not
overlap, or when no vertex is inside the other hand and every triangle of each hand has a
vertex farther from the other hand's surface (exact unsigned distance) than the triangle's
longest edge: every point of a triangle is within that edge length of each of its vertices,
so no triangle reaches the other surface, and as neither hand has a vertex inside the other,
neither contains the other.

Per sequence (:func:`reduce_hand_hand`), as IV / ID of hand-object contact: ``IV_hh`` and
``ID_hh`` are the means over penetrating frames (0 if none); ``penetrating_frames_hh`` the
share of frames that penetrate. Both protocols use this computation (the LatentHOI reference
has no hand-hand metric); ``latenthoi`` evaluates its 50 frames. A sequence with fewer than two
hands has none: :data:`MISSING` (NaN; ``null`` in JSON).

>>> hh = hand_hand_frames(v_right, hand_r.sealed_faces(), v_left, hand_l.sealed_faces())
>>> reduce_hand_hand(hh)["IV_hh"]          # cm^3
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from hoflow.errors import InputError
from hoflow.geometry.distance import MeshSDF, check_mesh
from hoflow.geometry.solid import to_manifold

__all__ = ["HandHandFrames", "hand_hand_frames", "reduce_hand_hand", "MISSING", "UNITS"]

UNITS = {"IV_hh": "cm^3", "ID_hh": "cm", "penetrating_frames_hh": "fraction (0-1)"}
MISSING = {"IV_hh": float("nan"), "ID_hh": float("nan"), "penetrating_frames_hh": float("nan")}
VOXEL_PITCH = 0.001          # m, fallback lattice spacing
_VOXEL_MAX_POINTS = 250_000  # per frame: the fallback pitch is coarsened to stay below


@dataclass
class HandHandFrames:
    """Per-frame hand-hand arrays, each (N,): ``volume_cm3`` (NaN where not computed:
    ``volume=False``), ``depth_cm``, ``penetrating`` (bool); ``method`` per frame: 'boolean',
    'voxel', 'separated' (provably 0) or 'none' (volume not requested)."""

    volume_cm3: np.ndarray
    depth_cm: np.ndarray
    penetrating: np.ndarray
    method: list = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.depth_cm)


def _frames(v, name: str) -> np.ndarray:
    a = np.asarray(v, dtype=np.float64)
    a = a[None] if a.ndim == 2 else a
    if a.ndim != 3 or a.shape[-1] != 3 or a.shape[1] == 0:
        raise InputError("hand_hand_frames", name, "a (V,3) or (N,V,3) array", got=a.shape)
    if not np.isfinite(a).all():
        raise InputError("hand_hand_frames", name, "finite values", got="NaN/inf")
    return a


def _voxel_volume(sa: MeshSDF, sb: MeshSDF, lo: np.ndarray, hi: np.ndarray) -> float:
    """m^3: lattice centres k*pitch in [lo, hi] inside both surfaces, times pitch^3."""
    pitch = VOXEL_PITCH
    while np.prod(np.floor(hi / pitch) - np.ceil(lo / pitch) + 1) > _VOXEL_MAX_POINTS:
        pitch *= 1.25
    k_lo, k_hi = np.ceil(lo / pitch).astype(int), np.floor(hi / pitch).astype(int)
    if (k_hi < k_lo).any():
        return 0.0
    axes = [np.arange(k_lo[i], k_hi[i] + 1) * pitch for i in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    ina = sa.contains(grid)
    return float(sb.contains(grid[ina]).sum()) * pitch ** 3 if ina.any() else 0.0


def _inside_depth(points: np.ndarray, v: np.ndarray, f: np.ndarray) -> float:
    """Deepest of ``points`` (P,3) inside the closed mesh (v, f), metres (0 if none inside);
    only points inside its bounding box are queried."""
    lo, hi = v.min(0), v.max(0)
    cand = points[((points > lo) & (points < hi)).all(1)]
    if len(cand) == 0:
        return 0.0
    sd = MeshSDF(v, f, source="hand").signed_distance(cand).distance
    return max(0.0, -float(sd.min()))


def _separated(a, fa, b, fb) -> bool:
    """True when no triangle of either hand can reach the other's surface (module docstring;
    the caller has checked that no vertex is inside the other hand)."""
    import igl
    for (p, fp), (q, fq) in (((a, fa), (b, fb)), ((b, fb), (a, fa))):
        tree = igl.AABB()
        tree.init(q, fq)
        d = np.sqrt(np.maximum(tree.squared_distance(q, fq, p)[0], 0.0))
        tri = p[fp]
        longest = np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=-1).max(1)
        if not (d[fp] > longest[:, None]).any(1).all():
            return False
    return True


def hand_hand_frames(right_vertices, right_faces, left_vertices, left_faces,
                     volume: bool = True, show_progress: bool = False) -> HandHandFrames:
    """Per-frame hand-hand interpenetration (see the module docstring).

    Args:
        right_vertices, left_vertices: (N,V,3) or (V,3) vertices of each hand in one frame
            (world, or any common rigid frame), metres (the vertex counts may differ).
        right_faces, left_faces: (F,3) closed surfaces (``sealed_faces()``).
        volume: compute the volume (the boolean); False gives depths only (a cheaper gate).
        show_progress: a tqdm bar over the frames.
    """
    va, vb = _frames(right_vertices, "right_vertices"), _frames(left_vertices, "left_vertices")
    if len(va) != len(vb):
        raise InputError("hand_hand_frames", "left_vertices", f"{len(va)} frames (as right)",
                         got=len(vb))
    _, fa = check_mesh(va[0], right_faces, "hand_hand_frames", "right hand")
    _, fb = check_mesh(vb[0], left_faces, "hand_hand_frames", "left hand")
    n = len(va)
    vol = np.zeros(n) if volume else np.full(n, np.nan)
    depth = np.zeros(n)
    method = ["separated" if volume else "none"] * n
    it = range(n)
    if show_progress:
        from tqdm import tqdm
        it = tqdm(it, desc="hand-hand", unit="frame", leave=False)
    for i in it:
        a, b = va[i], vb[i]
        lo, hi = np.maximum(a.min(0), b.min(0)), np.minimum(a.max(0), b.max(0))
        if (hi <= lo).any():
            continue                                   # boxes apart: nothing can overlap
        depth[i] = max(_inside_depth(a, b, fb), _inside_depth(b, a, fa))
        if not volume or (depth[i] == 0 and _separated(a, fa, b, fb)):
            continue
        ma, mb = to_manifold(a, fa), to_manifold(b, fb)
        if ma is not None and mb is not None:
            vol[i], method[i] = float((ma ^ mb).volume()), "boolean"
        else:
            vol[i] = _voxel_volume(MeshSDF(a, fa), MeshSDF(b, fb), lo, hi)
            method[i] = "voxel"
    vol_cm3 = vol * 1e6
    pen = (depth > 0) | (np.nan_to_num(vol_cm3) > 0)
    return HandHandFrames(vol_cm3, depth * 100.0, pen, method)


def reduce_hand_hand(hh: HandHandFrames) -> dict:
    """Sequence values: ``IV_hh`` (cm^3) and ``ID_hh`` (cm), means over penetrating frames (0 if
    none; IV_hh NaN when volumes were not computed), ``penetrating_frames_hh`` (0-1)."""
    pen = hh.penetrating
    if not pen.any():
        iv = 0.0 if not np.isnan(hh.volume_cm3).all() else float("nan")
        return {"IV_hh": iv, "ID_hh": 0.0, "penetrating_frames_hh": 0.0}
    return {"IV_hh": float(np.mean(hh.volume_cm3[pen])), "ID_hh": float(np.mean(hh.depth_cm[pen])),
            "penetrating_frames_hh": float(pen.mean())}
