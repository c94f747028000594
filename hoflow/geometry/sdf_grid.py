"""A precomputed object SDF volume with a differentiable torch sampler (for training losses).

The grid stores exact signed distances (metres, negative inside; :class:`MeshSDF`) at the
nodes of a regular ``R^3`` lattice spanning the mesh bounding box plus ``padding``. Sampling
is trilinear (``torch.nn.functional.grid_sample``, ``align_corners=True``), so it is
differentiable with respect to the query points; the gradient approximates the surface
normal direction. Accuracy is limited by the lattice spacing near sharp features
(deps.md measured 64^3: median 0.01-0.02 mm, max ~2 mm error; sign exact for |d| > 2 mm).

Outside the lattice the value is the border value plus the distance to the lattice box, a
continuous over-estimate-free extension (an SDF grows at most 1:1 with distance).
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor

from hoflow.errors import InputError
from hoflow.geometry.distance import MeshSDF, check_mesh

__all__ = ["SDFGrid"]


class SDFGrid:
    """Object SDF volume. ``values`` (R,R,R) tensor indexed [z, y, x] (grid_sample's D,H,W);
    ``lo``/``hi`` (3,) tensors: the lattice box corners in the object frame, metres."""

    def __init__(self, values: Tensor, lo: Tensor, hi: Tensor):
        if values.ndim != 3:
            raise InputError("SDFGrid", "values", "a (D, H, W) tensor", got=tuple(values.shape))
        self.values, self.lo, self.hi = values, lo, hi

    @classmethod
    def from_mesh(cls, vertices, faces, resolution: int = 64, padding: float = 0.02,
                  device: str | torch.device = "cpu", dtype=torch.float32) -> "SDFGrid":
        """Build the volume from a (V,3)/(F,3) mesh in metres. ``resolution`` nodes per axis
        (cubic cells are not enforced: each axis spans its own extent)."""
        if resolution < 2:
            raise InputError("SDFGrid", "resolution", "an integer >= 2", got=resolution)
        v, f = check_mesh(vertices, faces, "SDFGrid")
        lo = v.min(0) - padding
        hi = v.max(0) + padding
        axes = [np.linspace(lo[i], hi[i], resolution) for i in range(3)]
        zz, yy, xx = np.meshgrid(axes[2], axes[1], axes[0], indexing="ij")
        pts = np.stack([xx, yy, zz], axis=-1)  # (D,H,W,3) in [z,y,x] order of nodes
        sdf = MeshSDF(v, f).signed_distance(pts).distance
        return cls(torch.as_tensor(sdf, dtype=dtype, device=device),
                   torch.as_tensor(lo, dtype=dtype, device=device),
                   torch.as_tensor(hi, dtype=dtype, device=device))

    def to(self, device) -> "SDFGrid":
        return SDFGrid(self.values.to(device), self.lo.to(device), self.hi.to(device))

    def sample(self, points: Tensor) -> Tensor:
        """Signed distance at (...,3) points (object frame, metres) -> (...). Differentiable."""
        if points.shape[-1] != 3:
            raise InputError("SDFGrid.sample", "points", "an (..., 3) tensor",
                             got=tuple(points.shape))
        shape = points.shape[:-1]
        p = points.reshape(-1, 3).to(self.values.dtype)
        lo, hi = self.lo, self.hi
        clamped = torch.maximum(torch.minimum(p, hi), lo)
        outside = torch.linalg.norm(p - clamped, dim=-1)
        g = 2.0 * (clamped - lo) / (hi - lo) - 1.0  # normalised (x, y, z) in [-1, 1]
        vol = self.values[None, None]               # (1,1,D,H,W)
        s = F.grid_sample(vol, g.view(1, -1, 1, 1, 3), mode="bilinear",
                          padding_mode="border", align_corners=True)
        return (s.view(-1) + outside).view(shape)

    def penetration_loss(self, points: Tensor) -> Tensor:
        """Mean of relu(-sdf) over (...,3) points: metres, 0 when nothing is inside."""
        return torch.relu(-self.sample(points)).mean()
