"""Signed distances of a mesh on a regular lattice, for marching cubes (the watertight proxy
of :mod:`hoflow.metrics.volume`): exact where marching cubes interpolates, sign elsewhere, and
far fewer winding-number queries than one per lattice point.

Marching cubes only interpolates along lattice edges whose ends differ in sign. For a closed
surface such an edge crosses it, so both ends lie within one ``pitch`` of the surface: only
those points need exact distances. Everywhere else the value only has to carry the sign and a
magnitude > pitch; it is a lower bound of the distance from a Euclidean distance transform of
the lattice cells the surface passes through.

Signs come from the generalised winding number (libigl's fast, Barnes-Hut one; > 0.5 inside).
It is constant along any path that does not touch a closed surface (and continuous off an
open one), so a point farther from the surface than the distance to a coarser lattice point
takes that point's winding number, unless that is within 0.5 +- 0.25 (near the w = 0.5 level
of an open surface's hole, where w varies): levels 2^3, 2^2, 2, 1 of the lattice, coarsest
first. On a 19 cm OakInk camera at 2 mm: a quarter of the winding numbers.
"""

from __future__ import annotations

import igl
import numpy as np
from scipy.ndimage import distance_transform_edt

__all__ = ["signed_lattice"]

_LEVELS = 3   # coarsest sign level: every 2^3 = 8th lattice point
_CLEAR = 0.25  # winding numbers within 0.5 +- this are not copied to finer points


def _surface_samples(vertices: np.ndarray, faces: np.ndarray, spacing: float) -> np.ndarray:
    """Points on the surface, every surface point within ``spacing`` of one: per face, the
    barycentric grid with ``n = ceil(longest edge / spacing)`` steps (its sub-triangles have
    edges <= spacing, and a point of a triangle is within its longest edge of a corner)."""
    tri = vertices[faces]
    longest = np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=-1).max(axis=1)
    n = np.maximum(np.ceil(longest / spacing).astype(np.int64), 1)
    out = [vertices]
    for k in np.unique(n[n > 1]):
        i, j = np.meshgrid(np.arange(k + 1), np.arange(k + 1), indexing="ij")
        keep = i + j <= k
        w = np.stack([i[keep], j[keep], k - i[keep] - j[keep]], axis=1) / k   # (B,3)
        out.append(np.einsum("bk,fkd->fbd", w, tri[n == k]).reshape(-1, 3))
    return np.concatenate(out)


def signed_lattice(sdf, lo: np.ndarray, pitch: float, dims, exact_within: float | None = None,
                   exact_inside: bool = True) -> np.ndarray:
    """Values at the points ``lo + (i, j, k) * pitch`` of a (dims[0], dims[1], dims[2])
    lattice (x, y, z) for the mesh of a :class:`hoflow.geometry.distance.MeshSDF`: the exact
    signed distance (m, negative inside, winding sign) at points within ``exact_within``
    (default ``pitch``) of the surface (outside ones only, unless ``exact_inside``); elsewhere
    the sign times a lower bound of the distance. Returns an array indexed [i, j, k]."""
    v, f = sdf.vertices, sdf.faces
    dims = tuple(int(d) for d in dims)
    lo = np.asarray(lo, dtype=np.float64)
    exact_within = pitch if exact_within is None else exact_within
    samples = _surface_samples(v, f, pitch)
    ijk = np.clip(np.floor((samples - lo) / pitch + 0.5).astype(np.int64), 0,
                  np.asarray(dims) - 1)
    occupied = np.zeros(dims, bool)
    occupied[ijk[:, 0], ijk[:, 1], ijk[:, 2]] = True
    # a surface point is within `pitch` of a sample, a sample within pitch*sqrt(3)/2 of its
    # nearest lattice point: d >= edt - pitch * (1 + sqrt(3)/2)
    dist = np.maximum(distance_transform_edt(~occupied) * pitch
                      - pitch * (1 + np.sqrt(3) / 2), 0.0)
    grid = np.stack(np.meshgrid(*[np.arange(n, dtype=np.int32) for n in dims],
                                indexing="ij"), -1)
    pts = lambda idx: lo + idx * pitch   # noqa: E731
    # exact distances near the surface first (cheap there): they let many more points
    # inherit a winding number below; `exact` marks them
    exact = dist <= max(2 * pitch, exact_within if exact_inside else 0.0)
    if exact.any():
        dist[exact] = sdf.unsigned_distance(pts(grid[exact]))[0]

    wn = np.full(dims, np.nan)          # winding number (copied along from coarser points)
    for level in range(_LEVELS, -1, -1):
        step = 2 ** level
        todo = np.zeros(dims, bool)
        todo[::step, ::step, ::step] = True
        todo &= np.isnan(wn)
        if level < _LEVELS:   # copy from the nearest point of the next coarser level
            up = 2 * step
            src = (grid // up) * up
            reach = np.linalg.norm(grid - src, axis=-1) * pitch
            w_src = wn[src[..., 0], src[..., 1], src[..., 2]]
            # the path must miss the surface (dist is a lower bound), and near an open
            # surface's w = 0.5 level (a hole) w varies: copy only clear values
            copy = todo & (dist > reach) & (np.abs(w_src - 0.5) > _CLEAR)
            wn[copy] = w_src[copy]
            todo &= ~copy
        if todo.any():
            wn[todo] = igl.fast_winding_number(v, f, pts(grid[todo]))
    inside = wn > 0.5
    near = (dist <= exact_within) & ~exact
    if not exact_inside:
        near &= ~inside
    if near.any():
        dist[near] = sdf.unsigned_distance(pts(grid[near]))[0]
    return np.where(inside, -dist, dist)
