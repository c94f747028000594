"""manifold3d solids from triangle meshes, whatever the installed manifold3d's error style.

manifold3d 3.x returned a ``Manifold`` whose ``status()`` named the problem when the input was
not a closed 2-manifold; 4.x raises ``manifold3d.ManifoldError`` instead. :func:`to_manifold`
turns both into ``None``, so callers choose their fallback by behaviour, not by version.

manifold3d also accepts some inputs that do not describe the solid they look like: an
inside-out mesh (negative volume), or every face twice (double volume), or a double-sided mesh
(each face once per orientation: volume 0). :func:`hoflow.geometry.repair.repair_mesh` removes
those cases before a mesh gets here; :func:`to_manifold` refuses empty and negative results.
"""

from __future__ import annotations

import manifold3d as m3
import numpy as np

__all__ = ["to_manifold", "manifold_arrays", "REJECTED"]

# Exceptions manifold3d raises for input it rejects: ManifoldError (4.x); older builds raised
# RuntimeError/ValueError from the binding. Anything else (TypeError, MemoryError) is a bug or
# a resource problem and propagates.
REJECTED: tuple[type[BaseException], ...] = tuple(
    {getattr(m3, "ManifoldError", RuntimeError), RuntimeError, ValueError})


def to_manifold(vertices: np.ndarray, faces: np.ndarray, allow_negative: bool = False
                ) -> "m3.Manifold | None":
    """A manifold3d solid of (V,3) vertices (metres) and (F,3) faces, or None if manifold3d
    rejects the mesh (3.x: a status other than NoError; 4.x: ManifoldError), the result is
    empty, or its volume is not positive (inside-out; unless ``allow_negative``)."""
    v = np.asarray(vertices, dtype=np.float32).reshape(-1, 3)
    f = np.asarray(faces).reshape(-1, 3)
    if len(f) == 0 or len(v) == 0:   # e.g. what a failed decimation returns
        return None
    try:
        mesh = m3.Mesh(vert_properties=np.ascontiguousarray(v),
                       tri_verts=np.ascontiguousarray(f, dtype=np.uint32))
        man = m3.Manifold(mesh)
        status = getattr(man, "status", None)
        if status is not None and status() != m3.Error.NoError:
            return None
        if man.is_empty():
            return None
        if not allow_negative and not man.volume() > 0:
            return None
    except REJECTED:
        return None
    return man


def manifold_arrays(man: "m3.Manifold") -> tuple[np.ndarray, np.ndarray]:
    """(V,3) float64 vertices and (F,3) int64 faces of a manifold3d solid."""
    mesh = man.to_mesh()
    return (np.asarray(mesh.vert_properties)[:, :3].astype(np.float64),
            np.asarray(mesh.tri_verts).astype(np.int64))
