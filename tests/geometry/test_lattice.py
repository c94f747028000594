"""hoflow.geometry.lattice.signed_lattice against direct per-point queries (libigl exact
distances, fast winding numbers at every lattice point): exact where marching cubes
interpolates, a valid lower bound elsewhere, the same signs with far fewer winding numbers,
on a closed mesh, an open one (a hole: the winding number varies off the surface) and a
coarse one (long edges)."""

import igl
import numpy as np
import pytest
import trimesh

from hoflow.geometry.distance import MeshSDF
from hoflow.geometry.lattice import signed_lattice


def _mesh(kind):
    if kind == "sphere":
        m = trimesh.creation.icosphere(subdivisions=4, radius=0.04)
        return m.vertices, m.faces
    if kind == "open_cup":                       # a box with its top removed
        m = trimesh.creation.box(extents=(0.06, 0.05, 0.04))
        top = m.triangles_center[:, 2] > 0.019
        return m.vertices, m.faces[~top]
    m = trimesh.creation.box(extents=(0.08, 0.03, 0.05))   # 12 faces, 8 cm edges
    return m.vertices, m.faces


@pytest.mark.parametrize("kind", ["sphere", "open_cup", "coarse_box"])
def test_signed_lattice_matches_direct_queries(kind, monkeypatch):
    v, f = _mesh(kind)
    sdf = MeshSDF(v, f, sign="winding")
    pitch = 0.003
    lo = v.min(0) - 2 * pitch + 1e-4      # off the faces' planes: no exact ties
    dims = np.ceil((v.max(0) + 2 * pitch - lo) / pitch).astype(int) + 1
    calls = []
    real = igl.fast_winding_number

    def counting(V, F, Q):
        calls.append(len(Q))
        return real(V, F, Q)
    monkeypatch.setattr("hoflow.geometry.lattice.igl.fast_winding_number", counting)
    values = signed_lattice(sdf, lo, pitch, dims)
    ax = [lo[i] + np.arange(dims[i]) * pitch for i in range(3)]
    pts = np.stack(np.meshgrid(*ax, indexing="ij"), -1).reshape(-1, 3)
    d = np.sqrt(igl.point_mesh_squared_distance(pts, v, f)[0]).reshape(tuple(dims))
    inside = (real(v, f, pts) > 0.5).reshape(tuple(dims))
    assert ((values < 0) == inside).all()                         # same signs everywhere
    near = d <= pitch
    np.testing.assert_allclose(np.abs(values[near]), d[near], atol=1e-12)   # exact there
    assert (np.abs(values) <= d + 1e-12).all()                     # a lower bound elsewhere
    assert (np.abs(values[~near]) > pitch).all()                   # and beyond the band
    assert sum(calls) < 0.6 * values.size, (sum(calls), values.size)


def test_culling_grid_of_a_large_mesh_is_a_lower_bound():
    # the distance-transform grid (grid build no longer needs exact distances everywhere)
    s = trimesh.creation.icosphere(subdivisions=6, radius=0.05)     # 81,920 faces
    sdf = MeshSDF(s.vertices, s.faces)
    pts = np.random.default_rng(1).uniform(-0.09, 0.09, (30000, 3))
    exact = np.linalg.norm(pts, axis=1) - 0.05                      # ~ the sphere's SDF
    r = sdf.signed_distance(pts, band=0.005)
    assert (r.exact | (exact > 0.0051)).all()
    assert (r.distance[~r.exact] <= exact[~r.exact] + 1e-4).all()   # tessellation < 0.1 mm
    assert (~r.exact).mean() > 0.5
