"""Signed distance / inside tests vs closed form, a brute-force point-triangle reference and
trimesh.proximity."""

import numpy as np
import pytest
import trimesh

from hoflow.errors import InputError
from hoflow.geometry.distance import MeshSDF, contains, is_watertight, signed_distance, to_object_frame


def _closest_on_triangles(p, a, b, c):
    """Brute force closest point of p on each triangle (Ericson, RTCD 5.1.5), vectorised."""
    ab, ac, ap = b - a, c - a, p - a
    d1, d2 = (ab * ap).sum(-1), (ac * ap).sum(-1)
    bp = p - b
    d3, d4 = (ab * bp).sum(-1), (ac * bp).sum(-1)
    cp = p - c
    d5, d6 = (ab * cp).sum(-1), (ac * cp).sum(-1)
    va, vb, vc = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2
    with np.errstate(all="ignore"):
        den = va + vb + vc
        res = a + ab * (vb / den)[:, None] + ac * (vc / den)[:, None]
        e_ab = a + (d1 / (d1 - d3))[:, None] * ab
        e_ac = a + (d2 / (d2 - d6))[:, None] * ac
        e_bc = b + ((d4 - d3) / ((d4 - d3) + (d5 - d6)))[:, None] * (c - b)
    res = np.where(((va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0))[:, None], e_bc, res)
    res = np.where(((vb <= 0) & (d2 >= 0) & (d6 <= 0))[:, None], e_ac, res)
    res = np.where(((d6 >= 0) & (d5 <= d6))[:, None], c, res)
    res = np.where(((vc <= 0) & (d1 >= 0) & (d3 <= 0))[:, None], e_ab, res)
    res = np.where(((d3 >= 0) & (d4 <= d3))[:, None], b, res)
    res = np.where(((d1 <= 0) & (d2 <= 0))[:, None], a, res)
    return res


def _cube(h):
    return trimesh.creation.box(extents=(2 * h, 2 * h, 2 * h))


def test_cube_points_at_known_signed_distances():
    # metrics.md D-1: 4 inside (3, 8, 12, 20 mm below +z), 16 above +z at known heights.
    inside = np.array([(-0.03, 0, 0.047), (-0.01, 0, 0.042), (0.01, 0, 0.038), (0.025, 0, 0.03)])
    d_mm = np.array([0.1, 1, 2, 3, 4, 4.4, 4.6, 4.9, 5.1, 6, 8, 10, 15, 20, 30, 50])
    out = np.stack([np.linspace(-0.04, 0.04, 16), np.zeros(16), 0.05 + d_mm / 1000], axis=1)
    m = _cube(0.05)
    expected = np.concatenate([[-0.003, -0.008, -0.012, -0.020], d_mm / 1000])
    for sign in ("pseudonormal", "winding"):
        sdf = MeshSDF(m.vertices, m.faces, sign=sign)
        r = sdf.signed_distance(np.concatenate([inside, out]))
        np.testing.assert_allclose(r.distance, expected, atol=1e-9)
        np.testing.assert_allclose(r.closest[:, 2], 0.05, atol=1e-9)


def test_sphere_signed_distance_matches_brute_force_and_trimesh():
    m = trimesh.creation.icosphere(subdivisions=3, radius=0.05)
    rng = np.random.default_rng(0)
    pts = rng.uniform(-0.08, 0.08, (300, 3))
    tri = m.vertices[m.faces]
    brute = np.array([np.linalg.norm(_closest_on_triangles(p, tri[:, 0], tri[:, 1], tri[:, 2]) - p,
                                     axis=1).min() for p in pts])
    inside_ref = np.linalg.norm(pts, axis=1) < 0.045  # well inside the tessellation
    ref_tm = -trimesh.proximity.signed_distance(m, pts)  # trimesh: positive inside
    for sign in ("pseudonormal", "winding"):
        r = MeshSDF(m.vertices, m.faces, sign=sign).signed_distance(pts)
        np.testing.assert_allclose(np.abs(r.distance), brute, atol=1e-9)
        assert (r.distance[inside_ref] < 0).all()
        # trimesh's closest point search is slightly approximate (measured up to ~20 um)
        np.testing.assert_allclose(r.distance, ref_tm, atol=5e-5)
        assert (np.sign(r.distance) == np.sign(ref_tm))[np.abs(ref_tm) > 1e-4].all()


def test_band_mode_gives_lower_bounds_and_exact_inside_band():
    m = trimesh.creation.icosphere(subdivisions=3, radius=0.05)
    pts = np.random.default_rng(1).uniform(-0.1, 0.1, (2000, 3))
    sdf = MeshSDF(m.vertices, m.faces)
    full = sdf.signed_distance(pts).distance
    r = sdf.signed_distance(pts, band=0.005)
    np.testing.assert_allclose(r.distance[r.exact], full[r.exact], atol=1e-12)
    assert (r.exact | (full > 0.005)).all()            # everything within the band is exact
    assert (r.distance[~r.exact] <= full[~r.exact] + 1e-12).all()
    assert (r.distance[~r.exact] >= 0.005).all()
    assert (~r.exact).sum() > 500                         # the bound actually prunes


def test_winding_sign_on_overlapping_parts():
    # Two overlapping boxes as one (non-manifold-union) mesh: ray parity gets the overlap
    # wrong; the winding number (2 there) says inside.
    a, b = _cube(0.02), _cube(0.02)
    b.apply_translation([0.02, 0, 0])
    m = trimesh.util.concatenate([a, b])
    sdf = MeshSDF(m.vertices, m.faces)
    assert sdf.sign == "winding" and not sdf.watertight
    pts = np.array([[0.01, 0, 0], [-0.01, 0.0, 0.0], [0.03, 0, 0], [0.05, 0, 0], [0, 0.03, 0]])
    assert contains(pts, m.vertices, m.faces).tolist() == [True, True, True, False, False]
    d = sdf.signed_distance(pts).distance
    assert (d[:3] < 0).all() and (d[3:] > 0).all()


def test_open_mesh_inside_test_is_robust():
    # A cube missing one face: winding number still ~1 deep inside, ~0 far outside.
    m = _cube(0.05)
    open_faces = m.faces[2:]
    assert not is_watertight(open_faces) and is_watertight(m.faces)
    inside = contains(np.array([[0, 0, 0], [0.2, 0, 0]]), m.vertices, open_faces)
    assert inside.tolist() == [True, False]


def test_batched_shapes_and_object_frame():
    m = _cube(0.05)
    pts = np.random.default_rng(2).uniform(-0.1, 0.1, (4, 7, 3))
    d = signed_distance(pts, m.vertices, m.faces)
    assert d.shape == (4, 7)
    # to_object_frame inverts world-from-object poses
    ang = 0.7
    R = np.array([[np.cos(ang), -np.sin(ang), 0], [np.sin(ang), np.cos(ang), 0], [0, 0, 1]])
    T = np.tile(np.eye(4), (4, 1, 1))
    T[:, :3, :3] = R
    T[:, :3, 3] = [0.1, -0.2, 0.3]
    world = pts @ R.T + T[0, :3, 3]
    np.testing.assert_allclose(to_object_frame(world, T), pts, atol=1e-12)


def test_bad_input():
    m = _cube(0.05)
    with pytest.raises(InputError, match="finite"):
        signed_distance(np.array([[np.nan, 0, 0]]), m.vertices, m.faces)
    with pytest.raises(InputError, match="non-empty"):
        MeshSDF(np.zeros((0, 3)), np.zeros((0, 3), int))
    with pytest.raises(InputError, match="indices"):
        MeshSDF(m.vertices, m.faces + 100)


def test_large_banded_query_uses_culling_grid_correctly():
    # >= 20k points takes the coarse-grid culling path; compare with exact distances.
    m = trimesh.creation.torus(major_radius=0.05, minor_radius=0.015)
    pts = np.random.default_rng(4).uniform(-0.09, 0.09, (30000, 3))
    sdf = MeshSDF(m.vertices, m.faces)
    full = sdf.signed_distance(pts).distance
    r = sdf.signed_distance(pts, band=0.004)
    assert sdf._grid is not None
    assert (r.exact | (full > 0.004)).all()            # inside / within the band: exact
    np.testing.assert_allclose(r.distance[r.exact], full[r.exact], atol=1e-12)
    assert (r.distance[~r.exact] <= full[~r.exact] + 1e-12).all()
    assert (~r.exact).mean() > 0.5
    # and the torus hole is outside (a sign the bounding box alone would get wrong)
    assert sdf.signed_distance(np.zeros((1, 3))).distance[0] == pytest.approx(0.035, abs=2e-3)
