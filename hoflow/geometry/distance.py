"""Signed distance, inside tests and closest points of query points against a triangle mesh.

Convention: metres; signed distance is **negative inside** the mesh, positive outside.

:class:`MeshSDF` builds its acceleration structures once per mesh (an igl AABB tree for
closest points, a scipy KD-tree over the vertices for a cheap distance lower bound) and then
answers any number of query batches. Typical use: build it on an object's *canonical* mesh and
move hand vertices into the object frame with the inverse 6-DoF pose of each frame
(:func:`to_object_frame`), instead of rebuilding per frame.

Sign methods (``sign=``):

* ``"winding"``: generalised winding number (libigl), robust on non-watertight, multi-part and
  self-overlapping meshes (a point is inside when its winding number is > 0.5). The fast
  (Barnes-Hut) winding number is used everywhere, and the exact one re-checks points within
  1 mm of the surface or with an ambiguous value, where the fast approximation can flip.
* ``"pseudonormal"``: angle-weighted pseudonormal of the closest feature (libigl); exact and
  fastest, but only valid on a clean watertight, consistently oriented, single-body mesh.
* ``"auto"`` (default): pseudonormal when the mesh passes those checks, else winding.

``band``: metrics only need exact distances for points that are inside or within a contact
threshold of the surface. With ``band=b``, points that are provably outside and farther than
``b`` get a *lower bound* of their distance (>= b), closest point NaN and face -1. The bound comes
from the vertex KD-tree: ``d_true >= d_nearest_vertex - longest_edge``; for large queries
(>= 20k points) from a coarse grid of distance bounds built once per mesh (exact near the
surface, a distance transform farther out; ``d_true >= b_cell_centre - half_cell_diagonal``).
"""

from __future__ import annotations

from dataclasses import dataclass

import igl
import numpy as np
from scipy.spatial import cKDTree

from hoflow.errors import InputError

__all__ = ["MeshSDF", "SignedDistanceResult", "signed_distance", "contains", "to_object_frame",
           "check_mesh", "is_watertight"]

# Exact winding number re-check zone: fast winding number sign errors measured in deps.md are
# below 0.3 mm from the surface, so 1 mm is a safe margin.
_EXACT_WN_BAND = 0.001
# Banded queries with at least this many points use a lazily built coarse SDF grid
# (_GRID_RES cells along the longest axis, _GRID_MARGIN m around the mesh) to skip far points.
_GRID_MIN_QUERY = 20000
_GRID_RES = 48
_GRID_MARGIN = 0.03
_GRID_EXACT_WITHIN = 0.02  # m: outside cells nearer than this get exact distances


def check_mesh(vertices, faces, source: str = "mesh", name: str = "mesh") -> tuple[np.ndarray,
                                                                                   np.ndarray]:
    """Validate and convert a triangle mesh: (V,3) float64 finite vertices, (F,3) int64 faces."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces)
    if v.ndim != 2 or v.shape[1] != 3 or v.shape[0] == 0:
        raise InputError(source, f"{name} vertices", "a non-empty (V, 3) array", got=v.shape)
    if f.ndim != 2 or f.shape[1] != 3 or f.shape[0] == 0:
        raise InputError(source, f"{name} faces", "a non-empty (F, 3) triangle array",
                         got=f.shape)
    if not np.issubdtype(f.dtype, np.integer):
        raise InputError(source, f"{name} faces", "integer vertex indices", got=f.dtype)
    if not np.isfinite(v).all():
        raise InputError(source, f"{name} vertices", "finite values", got="NaN/inf")
    if f.min() < 0 or f.max() >= v.shape[0]:
        raise InputError(source, f"{name} faces", f"indices in [0, {v.shape[0]})",
                         got=f"[{f.min()}, {f.max()}]")
    return np.ascontiguousarray(v), np.ascontiguousarray(f, dtype=np.int64)


def is_watertight(faces: np.ndarray) -> bool:
    """True when every directed edge appears once and its reverse once (closed, oriented)."""
    f = np.asarray(faces, dtype=np.int64)
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    key = e[:, 0] * (int(f.max()) + 1) + e[:, 1]
    rkey = e[:, 1] * (int(f.max()) + 1) + e[:, 0]
    uniq, counts = np.unique(key, return_counts=True)
    if (counts != 1).any():
        return False
    return bool(np.isin(rkey, uniq, assume_unique=False).all())


def _num_bodies(faces: np.ndarray, num_vertices: int) -> int:
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    f = faces
    rows = np.concatenate([f[:, 0], f[:, 1], f[:, 2]])
    cols = np.concatenate([f[:, 1], f[:, 2], f[:, 0]])
    g = coo_matrix((np.ones_like(rows), (rows, cols)), shape=(num_vertices, num_vertices))
    used = np.unique(f)
    n, labels = connected_components(g, directed=False)
    return int(np.unique(labels[used]).size)


def _check_points(points, source: str = "points") -> np.ndarray:
    p = np.asarray(points, dtype=np.float64)
    if p.ndim < 1 or p.shape[-1] != 3:
        raise InputError(source, "points", "an (..., 3) array", got=p.shape)
    if not np.isfinite(p).all():
        raise InputError(source, "points", "finite values", got="NaN/inf")
    return p


@dataclass
class SignedDistanceResult:
    """Per query point (same leading shape ``S`` as the query): ``distance`` S, metres, negative
    inside; ``closest`` S+(3,) closest surface point (NaN where only a bound was computed);
    ``face`` S int64 index of the closest face (-1 where only a bound was computed);
    ``exact`` S bool, False where ``distance`` is a lower bound (``band`` mode)."""

    distance: np.ndarray
    closest: np.ndarray
    face: np.ndarray
    exact: np.ndarray


class MeshSDF:
    """Signed-distance / inside queries against one fixed triangle mesh.

    Args:
        vertices: (V,3) metres.  faces: (F,3) integer.
        sign: 'auto' | 'winding' | 'pseudonormal' (see module docstring).
    """

    def __init__(self, vertices, faces, sign: str = "auto", source: str = "mesh"):
        self.vertices, self.faces = check_mesh(vertices, faces, source)
        self.source = source
        clean = is_watertight(self.faces) and _num_bodies(self.faces, len(self.vertices)) == 1
        if clean:  # outward orientation: positive signed volume
            v = self.vertices[self.faces]
            clean = float(np.einsum("ij,ij->i", v[:, 0], np.cross(v[:, 1], v[:, 2])).sum()) > 0
        self.watertight = clean
        if sign == "auto":
            sign = "pseudonormal" if clean else "winding"
        if sign not in ("winding", "pseudonormal"):
            raise InputError(source, "sign", "'auto', 'winding' or 'pseudonormal'", got=sign)
        self.sign = sign
        self._tree = igl.AABB()
        self._tree.init(self.vertices, self.faces)
        self._kd = cKDTree(self.vertices[np.unique(self.faces)])
        tri = self.vertices[self.faces]
        edges = np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=-1)
        self._max_edge = float(edges.max())
        self.bbox = np.stack([self.vertices.min(0), self.vertices.max(0)])
        self._grid = None

    # -- inside test -------------------------------------------------------------------------
    def winding_number(self, points, fast: bool = False) -> np.ndarray:
        """Generalised winding number at (...,3) points -> (...). Fast (Barnes-Hut) everywhere;
        exact near the surface unless ``fast`` (sign errors then possible within ~0.3 mm)."""
        p = _check_points(points, self.source)
        flat = p.reshape(-1, 3)
        w = np.zeros(len(flat))
        inb = self._in_bbox(flat, 1e-9)
        if inb.any():
            q = flat[inb]
            wq = igl.fast_winding_number(self.vertices, self.faces, q)
            if fast:
                w[inb] = wq
                return w.reshape(p.shape[:-1])
            d2 = self._tree.squared_distance(self.vertices, self.faces, q)[0]
            redo = (d2 < _EXACT_WN_BAND ** 2) | (np.abs(wq - 0.5) < 0.25)
            if redo.any():
                wq[redo] = igl.winding_number(self.vertices, self.faces, q[redo])
            w[inb] = wq
        return w.reshape(p.shape[:-1])

    def contains(self, points, fast: bool = False) -> np.ndarray:
        """(...,3) points -> (...) bool, True strictly inside (winding number > 0.5)."""
        return self.winding_number(points, fast) > 0.5

    def _in_bbox(self, flat: np.ndarray, margin: float) -> np.ndarray:
        lo, hi = self.bbox[0] - margin, self.bbox[1] + margin
        return ((flat >= lo) & (flat <= hi)).all(axis=1)

    # -- distances ---------------------------------------------------------------------------
    def unsigned_distance(self, points) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(...,3) -> (distance (...), closest (...,3), face (...)) exact unsigned, metres."""
        p = _check_points(points, self.source)
        flat = p.reshape(-1, 3)
        d2, face, closest = self._tree.squared_distance(self.vertices, self.faces, flat)
        return (np.sqrt(np.maximum(d2, 0)).reshape(p.shape[:-1]), closest.reshape(p.shape),
                face.reshape(p.shape[:-1]))

    def signed_distance(self, points, band: float | None = None, fast_sign: bool = False
                        ) -> SignedDistanceResult:
        """Signed distance of (...,3) points (metres, negative inside); see ``band`` above.
        ``fast_sign`` (winding sign only): skip the exact winding re-check near the surface."""
        p = _check_points(points, self.source)
        flat = p.reshape(-1, 3)
        n = len(flat)
        dist = np.zeros(n)
        closest = np.full((n, 3), np.nan)
        face = np.full(n, -1, dtype=np.int64)
        exact = np.ones(n, dtype=bool)
        if band is None:
            cand = np.ones(n, dtype=bool)
        elif n >= _GRID_MIN_QUERY:
            far, bound = self._grid_cull(flat, band)
            cand = ~far
            dist[far] = bound[far]
            exact[far] = False
        else:
            # Lower bound from the nearest vertex: any surface point is within max_edge of one.
            reach = band + self._max_edge
            dv, _ = self._kd.query(flat, k=1)
            near = dv <= reach
            inside = np.zeros(n, dtype=bool)
            idx_far_inb = np.flatnonzero(~near & self._in_bbox(flat, 0.0))
            if idx_far_inb.size:  # far from the surface the fast winding number is reliable
                w = igl.fast_winding_number(self.vertices, self.faces, flat[idx_far_inb])
                inside[idx_far_inb] = w > 0.5
            cand = near | inside
            far = ~cand
            dist[far] = np.maximum(dv[far] - self._max_edge, band)
            exact[far] = False
        idx = np.flatnonzero(cand)
        if idx.size:
            q = flat[idx]
            if self.sign == "pseudonormal":
                s, fi, c, _ = igl.signed_distance(
                    q, self.vertices, self.faces, igl.SignedDistanceType.SIGNED_DISTANCE_TYPE_PSEUDONORMAL)
            else:
                d2, fi, c = self._tree.squared_distance(self.vertices, self.faces, q)
                s = np.sqrt(np.maximum(d2, 0))
                s = np.where(self.contains(q, fast_sign), -s, s)
            dist[idx], face[idx], closest[idx] = s, fi, c
        shape = p.shape[:-1]
        return SignedDistanceResult(dist.reshape(shape), closest.reshape(p.shape),
                                    face.reshape(shape), exact.reshape(shape))


    # -- culling grid for large banded queries -------------------------------------------------
    def _build_grid(self):
        """(lo (3,), cell size h, dims (3,), (D0,D1,D2) distance bounds at cell centres: exact
        at outside centres within _GRID_EXACT_WITHIN of the surface, a distance-transform
        lower bound farther out, negative inside; :func:`hoflow.geometry.lattice.
        signed_lattice`). Exact distances and winding numbers at all 110k centres took 7 s
        on a 327k-face mesh, far centres being the slowest queries; this ~1 s."""
        from hoflow.geometry.lattice import signed_lattice

        lo = self.bbox[0] - _GRID_MARGIN
        size = self.bbox[1] - self.bbox[0] + 2 * _GRID_MARGIN
        h = max(float(size.max()) / _GRID_RES, 1e-4)
        dims = np.maximum(np.ceil(size / h).astype(int), 1)
        values = signed_lattice(self, lo + 0.5 * h, h, dims, exact_within=_GRID_EXACT_WITHIN,
                                exact_inside=False)
        return lo, h, dims, values

    def _grid_cull(self, flat: np.ndarray, band: float) -> tuple[np.ndarray, np.ndarray]:
        """(far mask, distance lower bound) from a coarse grid of distance lower bounds at
        cell centres (negative at inside ones): the SDF is 1-Lipschitz, so every point of a
        cell whose centre bound s has s - h*sqrt(3)/2 > band is outside and farther than the
        band. Built once (lazily) by :meth:`_build_grid`."""
        if self._grid is None:
            self._grid = self._build_grid()
        lo, h, dims, values = self._grid
        ijk = np.floor((flat - lo) / h).astype(np.int64)
        in_grid = ((ijk >= 0) & (ijk < dims)).all(axis=1)
        bound = np.zeros(len(flat))
        # outside the grid box: distance to the mesh's bounding box is a lower bound
        out = ~in_grid
        gap = np.maximum(np.maximum(self.bbox[0] - flat[out], flat[out] - self.bbox[1]), 0)
        bound[out] = np.linalg.norm(gap, axis=1)
        g = ijk[in_grid]
        bound[in_grid] = values[g[:, 0], g[:, 1], g[:, 2]] - h * np.sqrt(3) / 2
        return bound > band, bound


def signed_distance(points, vertices, faces, sign: str = "auto") -> np.ndarray:
    """One-shot signed distance (metres, negative inside) of (...,3) points to a mesh."""
    return MeshSDF(vertices, faces, sign=sign).signed_distance(points).distance


def contains(points, vertices, faces) -> np.ndarray:
    """One-shot winding-number inside test of (...,3) points -> (...) bool."""
    return MeshSDF(vertices, faces, sign="winding").contains(points)


def to_object_frame(points, poses) -> np.ndarray:
    """World points (N,P,3) -> object frame, given world-from-object poses (N,4,4)."""
    p = np.asarray(points, dtype=np.float64)
    T = np.asarray(poses, dtype=np.float64)
    R, t = T[:, :3, :3], T[:, :3, 3]
    # inverse(T) p = R^T (p - t); einsum with R (not R^T) indices does the transpose.
    return np.einsum("nji,npj->npi", R, p - t[:, None, :])
