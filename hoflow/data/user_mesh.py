"""A user's object mesh -> the :class:`~hoflow.data.sequence.ObjectInfo` the models expect.

Torch-free on purpose: ``hoflow generate`` checks every mesh with this before it loads the
model and text encoder, so a missing, broken or wrongly scaled mesh fails in a fraction of a
second. :meth:`hoflow.pipeline.Pipeline.prepare_object` calls the same function.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

from hoflow.data.sequence import ObjectInfo
from hoflow.errors import InputError

__all__ = ["prepare_object", "MIN_EXTENT_M", "MAX_EXTENT_M"]

MIN_EXTENT_M, MAX_EXTENT_M = 0.01, 0.6  # hand-held objects: 1-60 cm across


def prepare_object(mesh, name: str | None = None, scale: float | None = None,
                   seed: int = 0) -> ObjectInfo:
    """A mesh path, a (vertices, faces) pair, or an ObjectInfo -> a centred ObjectInfo.

    Paths are read with :func:`hoflow.geometry.mesh.load_mesh` (metres; ``scale`` multiplies
    the vertices). The largest extent must be 1-60 cm (a millimetre file gets a ``--scale
    0.001`` hint); the mesh is centred on its bounding box, as training objects are, and gets
    1024 seeded surface points. An ObjectInfo is returned unchanged.
    """
    from hoflow.geometry.mesh import center_mesh, load_mesh, validate_mesh

    if isinstance(mesh, ObjectInfo):
        return mesh
    if isinstance(mesh, (str, Path)):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            m = load_mesh(mesh, scale=scale)
        if m.likely_millimetres:
            raise InputError(mesh, "size", "an object in metres (largest extent "
                             f"{float(np.ptp(m.vertices, 0).max()):.1f} m looks like "
                             "millimetres; pass --scale 0.001)")
        v, f = m.vertices, m.faces
        name = name or Path(mesh).stem
    else:
        v, f = validate_mesh(*mesh)
        v = v * (scale or 1.0)
    extent = float(np.ptp(v, axis=0).max())
    if not MIN_EXTENT_M <= extent <= MAX_EXTENT_M:
        raise InputError(name or "mesh", "size", "a hand-held object 1-60 cm across "
                         "(use --scale to convert units)", got=f"{extent * 100:.1f} cm")
    v, _ = center_mesh(v, "bbox")
    return ObjectInfo.from_mesh(name or "object", v.astype(np.float32), f, seed=seed)
