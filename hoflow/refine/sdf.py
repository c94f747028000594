"""Object signed-distance lattices with a differentiable trilinear lookup in torch ops.

:class:`SDFBank` holds one lattice per object (several objects of one batch side by side) and
answers ``sample(points, object_ids)`` for any number of points, each against its own object.

Building a lattice (:func:`build_lattice`) follows the metrics' robust path for real meshes:

1. :func:`hoflow.geometry.repair.repair_mesh` (merged vertices, consistent winding,
   overlapping bodies united), as :class:`hoflow.metrics.contact.ObjectEvaluator` does, so the
   refinement sees the solid the metrics see;
2. :class:`hoflow.geometry.distance.MeshSDF` on the repaired mesh: the sign is the
   angle-weighted pseudonormal on a clean watertight mesh, else the **generalised winding
   number** (inside where it exceeds 0.5), which is what "inside" means for an open, scanned
   or multi-part mesh. For an open mesh that sign is approximate near the holes (the winding
   number passes 0.5 smoothly there), as it is for the metrics;
3. :func:`hoflow.geometry.lattice.signed_lattice` on a cubic lattice (``pitch``, default
   2 mm, coarsened by 1.25x steps until at most ``max_points`` nodes): exact distances within
   ``exact_within`` of the surface (inside and out), a distance-transform lower bound with the
   correct sign farther away, which still points the gradient out of the object.

Lookup: trilinear interpolation of the 8 lattice nodes around each point (the gradient is the
derivative of the interpolant, differentiable almost everywhere); outside the lattice box the
value is the border value plus the distance to the box (continuous, grows 1:1 like an SDF).
Error: ``pitch^2 / (8 R)`` on a surface of curvature radius R (0.01 mm for a 4 cm sphere at
2 mm), up to ~``pitch / 2`` at sharp edges; the penetration margin absorbs it.
"""

from __future__ import annotations

import functools
import hashlib

import numpy as np
import torch
from torch import Tensor

from hoflow.errors import InputError
from hoflow.geometry.distance import MeshSDF, check_mesh
from hoflow.geometry.lattice import signed_lattice
from hoflow.geometry.repair import repair_mesh

__all__ = ["Lattice", "SDFBank", "build_lattice", "cell_table", "mesh_key", "trilinear"]


class Lattice:
    """One object's SDF lattice: ``values`` (nx,ny,nz) float64 numpy (metres, negative
    inside) at the nodes ``lo + (i,j,k) * pitch``; ``approximate``: True when the repaired
    mesh is not a closed solid (winding-number sign, approximate near holes)."""

    def __init__(self, values: np.ndarray, lo: np.ndarray, pitch: float, approximate: bool):
        if values.ndim != 3 or min(values.shape) < 2:
            raise InputError("Lattice", "values", "an (nx, ny, nz) array, each >= 2",
                             got=values.shape)
        self.values, self.lo, self.pitch = values, np.asarray(lo, np.float64), float(pitch)
        self.approximate = bool(approximate)
        self._tables: dict = {}

    def table(self, device="cpu", dtype=torch.float32) -> Tensor:
        """The :func:`cell_table` of the values as a torch tensor, built once per device and
        dtype (a refinement call per sequence would otherwise rebuild it each time)."""
        key = (str(torch.device(device)), dtype)
        if key not in self._tables:
            self._tables[key] = cell_table(torch.as_tensor(self.values, device=device,
                                                           dtype=dtype))
        return self._tables[key]


def mesh_key(vertices: np.ndarray, faces: np.ndarray) -> str:
    """A hash of a mesh's arrays: lattices are built once per distinct mesh."""
    v = np.ascontiguousarray(vertices, dtype=np.float32)
    f = np.ascontiguousarray(faces, dtype=np.int64)
    return hashlib.sha1(v.tobytes() + f.tobytes()).hexdigest()


def build_lattice(vertices, faces, pitch: float = 0.002, padding: float = 0.03,
                  exact_within: float = 0.015, max_points: int = 2_000_000,
                  name: str = "object") -> Lattice:
    """The SDF lattice of a (V,3) / (F,3) mesh in metres (see the module docstring).

    ``padding``: metres of lattice around the mesh's bounding box (where hand vertices are
    looked up exactly); ``exact_within``: band of exact distances around the surface."""
    v, f = check_mesh(vertices, faces, name, "object")
    rep = repair_mesh(v, f, name)
    sdf = MeshSDF(rep.vertices, rep.faces, source=name)
    lo = sdf.bbox[0] - padding
    size = sdf.bbox[1] - sdf.bbox[0] + 2 * padding
    while np.prod(np.ceil(size / pitch) + 1) > max_points:
        pitch *= 1.25
    dims = (np.ceil(size / pitch) + 1).astype(int)
    values = signed_lattice(sdf, lo, pitch, dims, exact_within=exact_within, exact_inside=True)
    return Lattice(values, lo, pitch, approximate=not rep.complete)


def cell_table(values: Tensor) -> Tensor:
    """8 x (nx-1)*(ny-1)*(nz-1) table of each lattice cell's corner values (corner order
    (a,b,c) in {0,1}^3, x slowest; cells x slowest) from (nx,ny,nz) node values: one column
    gather per lookup, which lands corner by corner (contiguous rows, see
    :func:`_trilinear_value_grad`)."""
    v = values
    corners = [v[a:v.shape[0] - 1 + a, b:v.shape[1] - 1 + b, c:v.shape[2] - 1 + c]
               for a in (0, 1) for b in (0, 1) for c in (0, 1)]
    return torch.stack([x.reshape(-1) for x in corners]).contiguous()


@functools.lru_cache(maxsize=64)
def _top(dims: tuple[int, int, int], dtype, device) -> Tensor:
    """(3,1) last node index per axis (made once per lattice shape, not per lookup)."""
    return torch.tensor([d - 1 for d in dims], dtype=dtype, device=device)[:, None]


def _trilinear_value_grad(table: Tensor, lo: Tensor, pitch: float, dims: tuple[int, int, int],
                          q: Tensor, gradient: bool = True) -> tuple[Tensor, Tensor | None]:
    """Value (M,) and its gradient (3,M) w.r.t. the points (None if not ``gradient``: the
    vertex selection needs values only, at half the cost) of (3,M) points ``q``, one lattice
    given as its :func:`cell_table` (see :func:`trilinear`).

    Component-major on purpose: on a CPU, torch ops on (M,3) arrays (a stride-3 column, a
    broadcast (3,) operand, a reduction over the last 3) ran 3-10x slower than the same ops
    on contiguous (M,) rows (8k points: a subtraction of two columns 11 us against 4 us, a
    norm over the last axis 75 us against 19 us), which made the lookup ~35 % slower."""
    inv = 1.0 / pitch
    u = (q - lo[:, None]) * inv                                # lattice coordinates (3,M)
    top = _top(dims, u.dtype, u.device)
    uc = torch.minimum(torch.clamp(u, min=0.0), top)
    out_vec = (u - uc) * pitch                                 # metres outside the box
    o0, o1, o2 = out_vec
    outside = torch.sqrt(o0 * o0 + o1 * o1 + o2 * o2)
    base = torch.minimum(uc.floor(), top - 1)
    fx, fy, fz = uc - base                                     # in [0,1]
    b = base.long()
    _, ny, nz = dims
    cell = (b[0] * (ny - 1) + b[1]) * (nz - 1) + b[2]
    c = table.index_select(1, cell)                            # 8 corners, (M,) rows
    # interpolate along z, then y, then x (derivatives alongside)
    z00, z01 = c[0] + fz * (c[1] - c[0]), c[2] + fz * (c[3] - c[2])
    z10, z11 = c[4] + fz * (c[5] - c[4]), c[6] + fz * (c[7] - c[6])
    y0, y1 = z00 + fy * (z01 - z00), z10 + fy * (z11 - z10)
    value = y0 + fx * (y1 - y0)
    if not gradient:
        return value + outside, None
    gx = y1 - y0
    gy = (z01 - z00) + fx * ((z11 - z10) - (z01 - z00))
    d0, d1, d2, d3 = c[1] - c[0], c[3] - c[2], c[5] - c[4], c[7] - c[6]
    gz0, gz1 = d0 + fy * (d1 - d0), d2 + fy * (d3 - d2)
    gz = gz0 + fx * (gz1 - gz0)
    inside = ((u > 0) & (u < top)).to(u.dtype)                 # clamped axes: no interior slope
    grad = torch.stack([gx, gy, gz]) * (inside * inv)
    grad = grad + out_vec * ((outside > 0) / outside.clamp_min(1e-12))
    return value + outside, grad


class _Trilinear(torch.autograd.Function):
    """Value and analytic gradient in one pass: the backward is one multiply."""

    @staticmethod
    def forward(ctx, points, table, lo, pitch, dims):
        value, grad = _trilinear_value_grad(table, lo, pitch, dims, points.t().contiguous())
        ctx.save_for_backward(grad)
        return value

    @staticmethod
    def backward(ctx, grad_out):
        (grad,) = ctx.saved_tensors
        return (grad * grad_out).t(), None, None, None, None


def trilinear(table: Tensor, lo: Tensor, pitch: float, dims: tuple[int, int, int],
              points: Tensor) -> Tensor:
    """Trilinear lookup of (P,3) ``points`` in one lattice: ``table`` its :func:`cell_table`,
    (nx,ny,nz) = ``dims`` nodes, node (i,j,k) at ``lo + (i,j,k) * pitch`` (metres). Returns
    (P,) values, differentiable w.r.t. ``points`` with the interpolant's exact derivative
    (computed with the value, in torch ops; checked by ``torch.autograd.gradcheck`` in
    tests/refine/test_sdf.py). Outside the box: the border value plus the distance to it."""
    return _Trilinear.apply(points, table, lo, pitch, dims)


class SDFBank:
    """Several objects' lattices as torch tensors on one device, for batched lookups.

    Args:
        lattices: one :class:`Lattice` per object (index = object id).
        device, dtype: where and how the values live (float32 default; float64 for gradcheck).
    """

    def __init__(self, lattices: list[Lattice], device="cpu", dtype=torch.float32):
        if not lattices:
            raise InputError("SDFBank", "lattices", "at least one lattice", got=0)
        kw = dict(device=device, dtype=dtype)
        self.flats = [x.table(device, dtype) for x in lattices]
        self.los = [torch.as_tensor(x.lo, **kw) for x in lattices]
        self.pitches = [x.pitch for x in lattices]
        self.dims = [tuple(int(d) for d in x.values.shape) for x in lattices]
        self.approximate = [x.approximate for x in lattices]

    def __len__(self) -> int:
        return len(self.flats)

    def value_grad(self, points: Tensor, object_ids: Tensor | int = 0, gradient: bool = True
                   ) -> tuple[Tensor, Tensor | None]:
        """Signed distance (P,) and its gradient (P,3) at (P,3) object-frame points, without
        autograd (the refinement's energies use the gradient directly); ``gradient=False``:
        the distances only (gradient None). (:meth:`value_grad_cm` takes and gives the
        points and gradients component-major, which is faster.)"""
        d, g = self.value_grad_cm(points.detach().t(), object_ids, gradient)
        return d, None if g is None else g.t()

    def value_grad_cm(self, q: Tensor, object_ids: Tensor | int = 0, gradient: bool = True
                      ) -> tuple[Tensor, Tensor | None]:
        """:meth:`value_grad` of (3,M) points ``q`` (x, y, z rows): distances (M,) and the
        gradient (3,M) (None if not ``gradient``)."""
        with torch.no_grad():
            q = q.detach().to(self.flats[0].dtype).contiguous()
            if isinstance(object_ids, int) or len(self.flats) == 1:
                o = object_ids if isinstance(object_ids, int) else 0
                return _trilinear_value_grad(self.flats[o], self.los[o], self.pitches[o],
                                             self.dims[o], q, gradient)
            val = torch.zeros(q.shape[1], dtype=q.dtype, device=q.device)
            grad = torch.zeros_like(q) if gradient else None
            for o in torch.unique(object_ids).tolist():
                sel = torch.nonzero(object_ids == o).flatten()
                v, g = _trilinear_value_grad(self.flats[o], self.los[o], self.pitches[o],
                                             self.dims[o], q[:, sel], gradient)
                val[sel] = v
                if gradient:
                    grad[:, sel] = g
            return val, grad

    def sample(self, points: Tensor, object_ids: Tensor | int = 0) -> Tensor:
        """Signed distance (metres, negative inside) at (P,3) object-frame ``points``, each in
        the lattice of its ``object_ids`` ((P,) int64, or one id for all) -> (P,)."""
        if points.dim() != 2 or points.shape[-1] != 3:
            raise InputError("SDFBank.sample", "points", "a (P, 3) tensor",
                             got=tuple(points.shape))
        p = points.to(self.flats[0].dtype)
        if isinstance(object_ids, int) or len(self.flats) == 1:
            o = object_ids if isinstance(object_ids, int) else 0
            return trilinear(self.flats[o], self.los[o], self.pitches[o], self.dims[o], p)
        out = torch.zeros(len(p), dtype=p.dtype, device=p.device)
        for o in torch.unique(object_ids).tolist():
            sel = torch.nonzero(object_ids == o).flatten()
            out = out.index_put((sel,), trilinear(self.flats[o], self.los[o], self.pitches[o],
                                                  self.dims[o], p[sel]))
        return out
