"""Interpenetration volume (IV) of a hand mesh and an object mesh, three ways.

1. :meth:`ObjectVolume.boolean` -- **exact**: volume of the boolean intersection
   ``sealed hand ∩ object`` (manifold3d). Both meshes must be closed 2-manifolds; the hand
   must be sealed at the wrist (``HandModel.sealed_faces()``).
   Objects made of several closed, possibly overlapping bodies are united first. Real scanned
   or CAD objects are often triangle soups that manifold3d rejects; for those the boolean runs
   against a watertight **proxy** (:attr:`ObjectVolume.proxy`: marching cubes of the object's
   winding-number SDF at :data:`PROXY_PITCH` = 2 mm, coarser for objects too large for a
   4M-point lattice (:func:`proxy_pitch`), built once per object), reported as method
   'proxy' -- a close approximation, not exact. manifold3d's rejection is detected whether it
   returns a status (3.x) or raises (4.x) (:func:`hoflow.geometry.solid.to_manifold`).
2. :meth:`ObjectVolume.filled_voxels` -- last fallback (or ``method='voxel'``): count the
   centres of a cubic lattice at ``pitch`` (default :data:`FILLED_VOXEL_PITCH` = 1 mm; centres
   at integer multiples of the pitch in the object frame) inside *both* meshes (generalised
   winding number), times pitch^3. Error ~ surface area x pitch / 2 at worst; ~1 % at 1 mm for
   centimetre overlaps (tests at several pitches). As the automatic last resort the pitch is
   coarsened to keep <= 250k lattice points per frame (a large overlap at 1 mm took minutes).
3. :func:`latenthoi_shell_volume` -- the LatentHOI / DiffH2O reference IV *as that code computes
   it with trimesh >= 3*: voxelise the posed **object** (``voxelized(0.005)``, which yields only
   the voxels its *surface* passes through), count those voxel centres inside the **open**
   hand (``trimesh.contains``), times pitch^3. Known, reproduced quirks (metrics.md §2.2):
   deep penetrations saturate at ~(object surface inside the hand) x pitch, and a hand part
   wholly inside the object, touching none of its surface, gives 0. Result in m^3.

All volumes here are m^3; callers convert to cm^3 (x 1e6) explicitly.
"""

from __future__ import annotations

import manifold3d as m3
import numpy as np
import trimesh

from hoflow.errors import InputError
from hoflow.geometry.distance import MeshSDF, check_mesh, is_watertight
from hoflow.geometry.solid import to_manifold

__all__ = ["ObjectVolume", "latenthoi_shell_volume", "ShellVoxelizer",
           "require_watertight_hand", "proxy_pitch", "FILLED_VOXEL_PITCH", "PROXY_PITCH", "LATENTHOI_PITCH"]

FILLED_VOXEL_PITCH = 0.001   # metres, fallback lattice spacing
PROXY_PITCH = 0.002          # metres, lattice of the watertight proxy of non-manifold objects
_PROXY_MAX_FACES = 20000
LATENTHOI_PITCH = 0.005      # metres, every reference caller passes 5 mm
_MAX_LATTICE_POINTS = 4_000_000
_AUTO_VOXEL_POINTS = 250_000  # per frame, when filled voxels are the automatic last resort


def _manifold(vertices: np.ndarray, faces: np.ndarray) -> m3.Manifold | None:
    """A positive-volume manifold3d solid, or None when manifold3d rejects the mesh (by a
    status in 3.x or by raising in 4.x; :func:`hoflow.geometry.solid.to_manifold`)."""
    return to_manifold(vertices, faces)


def _solid(vertices: np.ndarray, faces: np.ndarray) -> m3.Manifold | None:
    """The object as one manifold3d solid: the mesh itself, or, for several closed bodies that
    may overlap (e.g. a convex decomposition), the union of the bodies (manifold3d needs
    non-self-intersecting input, and the union is what 'inside' means). A body with negative
    volume is a cavity of another (an inward-facing inner shell): then the whole mesh is the
    solid as given."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    r = np.concatenate([faces[:, 0], faces[:, 1], faces[:, 2]])
    c = np.concatenate([faces[:, 1], faces[:, 2], faces[:, 0]])
    n = len(vertices)
    _, lab = connected_components(coo_matrix((np.ones_like(r), (r, c)), shape=(n, n)),
                                  directed=False)
    face_lab = lab[faces[:, 0]]
    bodies = np.unique(face_lab)
    if len(bodies) == 1:
        return _manifold(vertices, faces)
    parts = [to_manifold(vertices, faces[face_lab == b], allow_negative=True) for b in bodies]
    if any(p is None for p in parts):
        return None
    if any(p.volume() < 0 for p in parts):
        return _manifold(vertices, faces)
    return m3.Manifold.batch_boolean(parts, m3.OpType.Add)


def proxy_pitch(bbox: np.ndarray, pitch: float | None = None) -> float:
    """Lattice spacing (m) of the proxy of an object with (2,3) ``bbox``: :data:`PROXY_PITCH`,
    coarsened for large objects so the lattice stays within :data:`_MAX_LATTICE_POINTS`."""
    pitch = PROXY_PITCH if pitch is None else pitch
    size = np.asarray(bbox[1], float) - np.asarray(bbox[0], float)
    while np.prod(np.ceil(size / pitch + 4) + 1) > _MAX_LATTICE_POINTS:
        pitch *= 1.25
    return pitch


def _level_set_proxy(sdf: MeshSDF, pitch: float) -> m3.Manifold | None:
    import igl

    from hoflow.geometry.lattice import signed_lattice

    lo, hi = sdf.bbox[0] - 2 * pitch, sdf.bbox[1] + 2 * pitch
    dims = np.ceil((hi - lo) / pitch).astype(int) + 1
    if dims.prod() > _MAX_LATTICE_POINTS:
        return None
    # exact values near the surface (where marching cubes interpolates), bounds elsewhere
    values = signed_lattice(sdf, lo, pitch, dims)
    # the lattice border lies 2 pitches outside the object's box: outside by definition (an
    # open mesh's winding number can exceed 0.5 there, which would leave the surface open)
    for ax_ in range(3):
        idx = [slice(None)] * 3
        for end in (0, -1):
            idx[ax_] = end
            values[tuple(idx)] = np.maximum(values[tuple(idx)], pitch)
    if not (values < 0).any():
        return None
    ax = [lo[i] + np.arange(dims[i]) * pitch for i in range(3)]
    zz, yy, xx = np.meshgrid(ax[2], ax[1], ax[0], indexing="ij")
    corners = np.stack([xx.ravel(), yy.ravel(), zz.ravel()], axis=1)  # x fastest (igl order)
    v, f, _ = igl.marching_cubes(values.transpose(2, 1, 0).ravel(), corners, int(dims[0]),
                                 int(dims[1]), int(dims[2]), 0.0)
    if len(f) == 0:
        return None
    # igl repeats some vertices (where a lattice value is exactly 0): merge them, drop the
    # faces that collapse, or manifold3d sees boundary edges
    v, inv = np.unique(np.asarray(v), axis=0, return_inverse=True)
    f = inv.reshape(-1)[np.asarray(f)]
    f = f[(f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])]
    if len(f) > _PROXY_MAX_FACES:  # keep per-frame booleans cheap; MC output is manifold
        out = igl.decimate(np.asfortranarray(v), np.asfortranarray(f, dtype=np.int32),
                           _PROXY_MAX_FACES)
        if to_manifold(out[0], out[1], allow_negative=True) is not None:
            v, f = np.asarray(out[0]), np.asarray(out[1])
    # marching-cubes winding is library-defined: take the orientation with positive volume
    return _manifold(v, f) or _manifold(v, f[:, ::-1])


def require_watertight_hand(hand_faces: np.ndarray, source: str = "frame_metrics") -> None:
    """Raise :class:`InputError` unless ``hand_faces`` form a closed, oriented surface."""
    if not is_watertight(hand_faces):
        raise InputError(source, "hand_faces",
                         "a watertight hand surface for the exact volume (seal the wrist: pass "
                         "HandModel.sealed_faces(), or use protocol='latenthoi')",
                         got="a mesh with boundary or non-manifold edges")


class ObjectVolume:
    """Intersection volumes against one object mesh, in the object's own frame.

    Args:
        vertices (M,3), faces (F,3): the object, metres.
        sdf: an existing :class:`MeshSDF` of the same mesh (built if omitted).
        proxy: allow the watertight proxy when there is no exact solid.
        trust_solid: use manifold3d's solid of the mesh when it accepts it (False when
            :func:`hoflow.geometry.repair.repair_mesh` found it is not a plain solid).
    """

    def __init__(self, vertices, faces, sdf: MeshSDF | None = None, proxy: bool = True,
                 trust_solid: bool = True):
        self.vertices, self.faces = check_mesh(vertices, faces, "object")
        self.sdf = sdf if sdf is not None else MeshSDF(self.vertices, self.faces)
        # trust_solid=False: the mesh is known not to be a plain solid (e.g. it overlaps
        # itself: manifold3d accepts that and counts the overlap twice): use the proxy
        self.manifold = _solid(self.vertices, self.faces) if trust_solid else None
        self.allow_proxy = proxy
        self._proxy: m3.Manifold | None | bool = None   # False: tried and failed
        self.proxy_pitch: float | None = None          # metres, once the proxy is built

    @property
    def proxy(self) -> m3.Manifold | None:
        """Watertight stand-in for an object manifold3d rejects (built once, lazily): the
        marching-cubes zero level of the object's winding-number signed distance sampled at
        :data:`PROXY_PITCH`. Surface error ~0.1 x pitch on smooth parts; parts thinner than
        about one pitch are lost or thickened. None if it cannot be built."""
        if self._proxy is None:
            self.proxy_pitch = proxy_pitch(self.sdf.bbox)
            self._proxy = _level_set_proxy(self.sdf, self.proxy_pitch) or False
        return self._proxy or None

    def boolean(self, hand_vertices: np.ndarray, hand_faces: np.ndarray,
                allow_proxy: bool = False) -> tuple[float, str] | None:
        """IV in m^3 of a (V,3) sealed hand by a manifold3d boolean, and 'boolean' (exact) or
        'proxy' (against :attr:`proxy`); None if no solid is available."""
        solid, how = self.manifold, "boolean"
        if solid is None and allow_proxy:
            solid, how = self.proxy, "proxy"
        if solid is None:
            return None
        hand = _manifold(hand_vertices, hand_faces)
        if hand is None:
            return None
        return float((hand ^ solid).volume()), how

    def filled_voxels(self, hand_vertices: np.ndarray, hand_faces: np.ndarray,
                      pitch: float = FILLED_VOXEL_PITCH, max_points: int | None = None
                      ) -> float:
        """IV in m^3: lattice centres k*pitch inside both meshes, times pitch^3. With
        ``max_points``, a pitch giving more lattice points in the overlap of the two boxes is
        coarsened (x1.25 steps) until it fits, instead of refused."""
        if not pitch > 0:
            raise InputError("filled_voxels", "pitch", "a positive length in metres", got=pitch)
        hv = np.asarray(hand_vertices, dtype=np.float64)
        lo = np.maximum(hv.min(0), self.sdf.bbox[0])
        hi = np.minimum(hv.max(0), self.sdf.bbox[1])
        if (hi <= lo).any():
            return 0.0
        while max_points and np.prod(np.floor(hi / pitch) - np.ceil(lo / pitch) + 1) > \
                max_points:
            pitch *= 1.25
        k_lo, k_hi = np.ceil(lo / pitch).astype(int), np.floor(hi / pitch).astype(int)
        counts = np.maximum(k_hi - k_lo + 1, 0)
        if counts.prod() == 0:
            return 0.0
        if counts.prod() > _MAX_LATTICE_POINTS:
            raise InputError("filled_voxels", "pitch",
                             f"a pitch giving <= {_MAX_LATTICE_POINTS} lattice points",
                             got=f"{pitch} m -> {int(counts.prod())} points")
        axes = [np.arange(k_lo[i], k_hi[i] + 1) * pitch for i in range(3)]
        grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
        in_obj = self.sdf.contains(grid)
        if not in_obj.any():
            return 0.0
        in_hand = MeshSDF(hv, hand_faces, sign="winding").contains(grid[in_obj])
        return float(in_hand.sum()) * pitch ** 3

    def intersection(self, hand_vertices: np.ndarray, hand_faces: np.ndarray,
                     method: str = "auto", pitch: float = FILLED_VOXEL_PITCH
                     ) -> tuple[float, str]:
        """IV in m^3 and the method used ('boolean', 'proxy' or 'voxel').

        ``method``: 'auto' (exact boolean; for objects manifold3d rejects, a boolean against the
        watertight proxy; filled voxels if neither works), 'boolean' (exact only, error if
        impossible), 'voxel' (filled voxels at ``pitch``).
        """
        if method in ("auto", "boolean"):
            res = self.boolean(hand_vertices, hand_faces, allow_proxy=self.allow_proxy and
                               method == "auto")
            if res is not None:
                return res
            if method == "boolean":
                raise InputError("intersection volume", "meshes",
                                 "closed 2-manifold hand and object meshes for manifold3d",
                                 got="a mesh manifold3d rejects")
        elif method != "voxel":
            raise InputError("intersection volume", "method", "'auto', 'boolean' or 'voxel'",
                             got=method)
        # auto: the last resort must not fail or take minutes per frame on a large overlap
        cap = _AUTO_VOXEL_POINTS if method == "auto" else None
        return self.filled_voxels(hand_vertices, hand_faces, pitch, cap), "voxel"


def latenthoi_shell_volume(object_vertices, object_faces, hand_vertices, hand_faces,
                           pitch: float = LATENTHOI_PITCH) -> float:
    """Reference (LatentHOI/DiffH2O with trimesh >= 3) IV in **m^3** for one frame.

    Both meshes in the same (world) frame, metres; ``hand_faces`` are the plain open faces
    as the reference uses them. Voxel centres fall on integer multiples of ``pitch`` in
    that frame, so the value depends on where the world grid falls (as in the reference).
    """
    hand = trimesh.Trimesh(np.asarray(hand_vertices, dtype=np.float64),
                           np.asarray(hand_faces), process=False)
    lo, hi = hand.bounds
    # Speed, not semantics: trimesh's subdivide voxeliser rounds points of each face to the
    # world grid independently, so faces farther than a pitch from the hand's box cannot add
    # a voxel centre inside it; voxelising only the nearby faces gives the same centres.
    ov = np.asarray(object_vertices, dtype=np.float64)
    of = np.asarray(object_faces)
    tri = ov[of]
    near = ((tri.max(axis=1) >= lo - pitch) & (tri.min(axis=1) <= hi + pitch)).all(axis=1)
    if not near.any():
        return 0.0
    obj = trimesh.Trimesh(ov, of[near], process=False)
    centres = obj.voxelized(pitch).points  # surface-shell voxels only (trimesh >= 3)
    if len(centres) == 0:
        return 0.0
    cand = centres[((centres >= lo) & (centres <= hi)).all(axis=1)]
    if len(cand) == 0:
        return 0.0
    return float(hand.contains(cand).sum()) * pitch ** 3


class ShellVoxelizer:
    """:func:`latenthoi_shell_volume` for one object over many poses, same result, faster.

    trimesh's ``voxelized(pitch)`` subdivides the mesh until every edge is <= pitch/2 and
    rounds the vertices to the world grid. Subdivision depends only on edge lengths, which a
    rigid pose preserves, so it is done once in the object frame; each frame only transforms
    the subdivided vertices near the hand and rounds them.
    """

    def __init__(self, vertices, faces, pitch: float = LATENTHOI_PITCH):
        from trimesh.remesh import subdivide_to_size

        v, f = check_mesh(vertices, faces, "object")
        self.pitch = pitch
        self.points, _ = subdivide_to_size(v, f, max_edge=pitch / 2.0, max_iter=20)

    def volume(self, pose: np.ndarray | None, hand_vertices, hand_faces) -> float:
        """IV in m^3: (4,4) world-from-object pose (None = identity), world hand (V,3)."""
        p = self.points if pose is None else self.points @ pose[:3, :3].T + pose[:3, 3]
        hand = trimesh.Trimesh(np.asarray(hand_vertices, dtype=np.float64),
                               np.asarray(hand_faces), process=False)
        lo, hi = hand.bounds
        # a rounded centre inside the hand's box comes from a point within pitch of it
        p = p[((p >= lo - self.pitch) & (p <= hi + self.pitch)).all(axis=1)]
        if len(p) == 0:
            return 0.0
        hit = np.unique(np.round(p / self.pitch).astype(np.int64), axis=0)
        centres = hit * self.pitch
        centres = centres[((centres >= lo) & (centres <= hi)).all(axis=1)]
        if len(centres) == 0:
            return 0.0
        return float(hand.contains(centres).sum()) * self.pitch ** 3
