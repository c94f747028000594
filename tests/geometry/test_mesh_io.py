"""hoflow.geometry.mesh: round trips through every format written by trimesh, one clear
InputError per bad input, the millimetre warning, topology reports against closed-form meshes,
and surface sampling checked against analytic area fractions and box distances."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import trimesh

from hoflow.errors import InputError
from hoflow.geometry import (Mesh, UnitsWarning, center_mesh, load_mesh, sample_surface,
                             validate_mesh, watertight_report)
from hoflow.geometry.mesh import SUPPORTED_FORMATS

BOX_EXTENTS = (0.3, 0.2, 0.1)  # metres; volume 0.006 m^3, area 2*(0.06+0.03+0.02) = 0.22 m^2


def box(extents=BOX_EXTENTS, offset=(0.0, 0.0, 0.0)):
    m = trimesh.creation.box(extents=extents)
    m.apply_translation(offset)
    return m


# ---------------------------------------------------------------------- loading

@pytest.mark.parametrize("ext", ["obj", "ply", "stl", "off", "glb"])
def test_round_trip_every_format(tmp_path, ext):
    path = tmp_path / f"box.{ext}"
    box(offset=(0.1, -0.2, 0.05)).export(path)
    mesh = load_mesh(path)
    v, f = mesh  # unpacks like a pair
    assert isinstance(mesh, Mesh) and mesh.source == str(path) and not mesh.likely_millimetres
    assert v.dtype == np.float32 and f.dtype == np.int64 and f.shape == (12, 3)
    assert v.shape == (8, 3)  # STL's 36 per-face vertices are merged back to 8
    np.testing.assert_allclose(v.min(0), [-0.05, -0.3, 0.0], atol=1e-6)
    np.testing.assert_allclose(v.max(0), [0.25, -0.1, 0.1], atol=1e-6)
    rep = watertight_report(v, f)
    assert rep.watertight and rep.winding_consistent and rep.num_components == 1
    assert rep.volume == pytest.approx(0.3 * 0.2 * 0.1, rel=1e-5)


def test_multi_geometry_glb_and_obj_are_concatenated(tmp_path):
    scene = trimesh.Scene()
    scene.add_geometry(box())
    # The second part is placed by its scene-graph node transform, which must be applied.
    scene.add_geometry(box(extents=(0.1, 0.1, 0.1)),
                       transform=trimesh.transformations.translation_matrix([1.0, 0, 0]))
    scene.export(tmp_path / "scene.glb")
    (tmp_path / "two.obj").write_text(
        "o first\nv 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n"
        "o second\nv 0 0 1\nv 1 0 1\nv 0 1 1\nf 4 5 6\n")
    v, f = load_mesh(tmp_path / "scene.glb")
    assert f.shape == (24, 3)
    rep = watertight_report(v, f)
    assert rep.num_components == 2 and rep.volume == pytest.approx(0.006 + 0.001, rel=1e-5)
    np.testing.assert_allclose(v.max(0), [1.05, 0.1, 0.05], atol=1e-6)
    v2, f2 = load_mesh(tmp_path / "two.obj")
    assert f2.shape == (2, 3) and watertight_report(v2, f2).num_components == 2


def test_quads_are_triangulated(tmp_path):
    p = tmp_path / "quad.obj"
    p.write_text("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2 3 4\n")
    v, f = load_mesh(p)
    assert f.shape == (2, 3) and watertight_report(v, f).euler_number == 1  # a disc


def test_scale_multiplies_vertices(tmp_path):
    p = tmp_path / "mm.stl"
    box(extents=(300.0, 200.0, 100.0)).export(p)  # the same box, in millimetres
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        v, _ = load_mesh(p, scale=0.001)
    np.testing.assert_allclose(np.ptp(v, axis=0), BOX_EXTENTS, rtol=1e-6)


def test_millimetre_warning_and_flag(tmp_path):
    p = tmp_path / "mm.ply"
    box(extents=(300.0, 200.0, 100.0)).export(p)
    with pytest.warns(UnitsWarning, match=r"--scale 0\.001"):
        mesh = load_mesh(p)
    assert mesh.likely_millimetres and mesh.extent.max() == pytest.approx(300.0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a metre-sized object must not warn
        box().export(tmp_path / "m.ply")
        assert not load_mesh(tmp_path / "m.ply").likely_millimetres


def _one_line_error(path, match, **kw):
    with pytest.raises(InputError, match=match) as info:
        load_mesh(path, **kw)
    msg = str(info.value)
    assert "\n" not in msg and str(path) in msg
    return msg


def test_missing_file_and_directory(tmp_path):
    _one_line_error(tmp_path / "nope.obj", "no such file")
    _one_line_error(tmp_path, "directory")


def test_unsupported_format(tmp_path):
    p = tmp_path / "cloud.xyz"
    p.write_text("0 0 0\n1 1 1\n")
    _one_line_error(p, r"format: expected one of \.obj")


@pytest.mark.parametrize("ext", ["obj", "ply", "stl", "off", "glb"])
def test_empty_file(tmp_path, ext):
    p = tmp_path / f"empty.{ext}"
    p.write_bytes(b"")
    _one_line_error(p, "empty file")


def test_obj_without_faces_is_empty_mesh(tmp_path):
    p = tmp_path / "points.obj"
    p.write_text("# only vertices\nv 0 0 0\nv 1 0 0\nv 1 1 0\n")
    _one_line_error(p, "0 faces")
    p2 = tmp_path / "garbage.obj"
    p2.write_text("this is not\na mesh at all\n")
    _one_line_error(p2, "0 faces")


def test_obj_with_two_vertex_face(tmp_path):
    p = tmp_path / "edge.obj"
    p.write_text("v 0 0 0\nv 1 0 0\nv 1 1 0\nf 1 2 3\nf 1 2\n")
    _one_line_error(p, r"line 5: expected a face with >= 3 vertices")


def test_obj_with_nan_and_bad_index(tmp_path):
    p = tmp_path / "nan.obj"
    p.write_text("v 0 0 nan\nv 1 0 0\nv 1 1 0\nf 1 2 3\n")
    _one_line_error(p, "vertices: expected finite coordinates")
    q = tmp_path / "idx.obj"
    q.write_text("v 0 0 0\nv 1 0 0\nv 1 1 0\nf 1 2 9\n")
    _one_line_error(q, "expected a readable .obj mesh")


def test_unreadable_binary(tmp_path):
    p = tmp_path / "junk.ply"
    p.write_bytes(b"\x00\x01\x02garbage" * 20)
    _one_line_error(p, "expected a readable .ply mesh")


GARBAGE = {
    "random_bytes": bytes(np.random.default_rng(0).integers(0, 256, 3000, dtype=np.uint8)),
    "text": b"this is not a mesh\nat all, just words\n" * 20,
    "json": b'{"meshes": [1, 2, 3]}',
}


@pytest.mark.parametrize("ext", [e.lstrip(".") for e in SUPPORTED_FORMATS])
@pytest.mark.parametrize("kind", sorted(GARBAGE))
def test_garbage_of_every_format_is_one_clear_line(tmp_path, ext, kind):
    # regression: a garbage STL reported "No module named 'charset_normalizer'" (trimesh's
    # text decoder), a garbage .gltf "FileNotFoundError: model.gltf"
    p = tmp_path / f"junk.{ext}"
    p.write_bytes(GARBAGE[kind])
    msg = _one_line_error(p, r"expected (a readable \.\w+ mesh|at least one triangle)")
    for internal in ("charset_normalizer", "module", "model.gltf", "Traceback"):
        assert internal not in msg, msg


def test_real_binary_and_ascii_stl_still_load(tmp_path):
    m = box()
    m.export(tmp_path / "b.stl")                                     # binary
    (tmp_path / "a.stl").write_text(trimesh.exchange.stl.export_stl_ascii(m))
    for name in ("b.stl", "a.stl"):
        v, f = load_mesh(tmp_path / name)
        assert f.shape == (12, 3) and watertight_report(v, f).volume == pytest.approx(0.006,
                                                                                     rel=1e-5)
    m.export(tmp_path / "m.gltf")
    assert load_mesh(tmp_path / "m.gltf").faces.shape == (12, 3)


def test_bad_scale(tmp_path):
    p = tmp_path / "b.obj"
    box().export(p)
    with pytest.raises(InputError, match="--scale"):
        load_mesh(p, scale=-1.0)


def test_validate_mesh_arrays():
    v = np.zeros((4, 3))
    with pytest.raises(InputError, match="faces: expected triangles.*4 vertices"):
        validate_mesh(v, np.array([[0, 1, 2, 3]]))
    with pytest.raises(InputError, match="0 faces"):
        validate_mesh(v, np.zeros((0, 3), int))
    with pytest.raises(InputError, match=r"indices in \[0, 4\)"):
        validate_mesh(v, np.array([[0, 1, 4]]))
    with pytest.raises(InputError, match="vertices: expected a \\(V, 3\\)"):
        validate_mesh(np.zeros((4, 2)), np.array([[0, 1, 2]]))
    bad = v.copy()
    bad[2, 1] = np.inf
    with pytest.raises(InputError, match="NaN/inf"):
        validate_mesh(bad, np.array([[0, 1, 2]]))


# ---------------------------------------------------------------------- topology report

def test_watertight_report_closed_forms():
    m = box()
    open_box = watertight_report(m.vertices, m.faces[:-1])
    assert not open_box.watertight and open_box.volume is None and open_box.euler_number == 1
    flipped = m.faces.copy()
    flipped[0] = flipped[0, ::-1]
    rep = watertight_report(m.vertices, flipped)
    assert not rep.winding_consistent
    torus = trimesh.creation.torus(major_radius=0.05, minor_radius=0.01)
    rep_t = watertight_report(torus.vertices, torus.faces)
    assert rep_t.watertight and rep_t.euler_number == 0
    # Volume of the torus: 2 pi^2 R r^2 (the polygonal approximation is slightly smaller).
    assert rep_t.volume == pytest.approx(2 * np.pi ** 2 * 0.05 * 0.01 ** 2, rel=0.02)
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=0.04)
    rep_s = watertight_report(sphere.vertices, sphere.faces)
    assert rep_s.euler_number == 2 and rep_s.extent == pytest.approx((0.08, 0.08, 0.08), rel=1e-6)
    assert "watertight=True" in rep_s.summary()


# ---------------------------------------------------------------------- sampling

def _face_axis_of_box_point(p, half):
    """Which pair of box faces (0: x, 1: y, 2: z) a surface point lies on."""
    return np.argmax(np.abs(p) / np.asarray(half), axis=1)


def test_sampling_area_fractions_on_box():
    ext = np.array([3.0, 1.0, 1.0])  # face areas: 1 (x faces), 3 (y faces), 3 (z faces); total 14
    m = box(extents=ext)
    pts, fid = sample_surface(m.vertices, m.faces, n=40000, seed=0, return_face_ids=True)
    assert pts.shape == (40000, 3) and fid.shape == (40000,) and fid.dtype == np.int64
    # On the surface: the analytic box distance max_i(|p_i| / h_i) - 1 is 0.
    half = ext / 2
    np.testing.assert_allclose(np.max(np.abs(pts) / half, axis=1), 1.0, atol=1e-9)
    frac = np.bincount(_face_axis_of_box_point(pts, half), minlength=3) / len(pts)
    np.testing.assert_allclose(frac, [2 / 14, 6 / 14, 6 / 14], atol=0.01)  # ~4 sigma
    # Each sampled point lies in the triangle its face id names.
    closest, dist, tri_id = trimesh.proximity.closest_point(m, pts[:200].astype(np.float64))
    assert dist.max() < 1e-9
    assert np.mean(tri_id == fid[:200]) > 0.97  # ties only for points on shared edges


def test_sampling_uniform_within_triangle():
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], dtype=np.float64)
    pts = sample_surface(v, np.array([[0, 1, 2]]), n=40000, seed=3)
    assert pts.dtype == np.float64
    x, y = pts[:, 0], pts[:, 1]
    assert (x >= 0).all() and (y >= 0).all() and (x + y <= 1 + 1e-12).all()
    # Uniform density: E[x] = E[y] = 1/3, P(x + y < 1/2) = 1/4 (area ratio of the sub-triangle).
    assert abs(x.mean() - 1 / 3) < 0.006 and abs(y.mean() - 1 / 3) < 0.006
    assert abs(np.mean(x + y < 0.5) - 0.25) < 0.01


def test_sampling_is_seeded():
    m = trimesh.creation.icosphere(subdivisions=2)
    a, fa = sample_surface(m.vertices, m.faces, n=1024, seed=7, return_face_ids=True)
    b, fb = sample_surface(m.vertices, m.faces, n=1024, seed=7, return_face_ids=True)
    c = sample_surface(m.vertices, m.faces, n=1024, seed=8)
    assert np.array_equal(a, b) and np.array_equal(fa, fb) and not np.allclose(a, c)
    assert np.array_equal(a, sample_surface(m.vertices, m.faces, n=1024, seed=7))
    g1 = sample_surface(m.vertices, m.faces, n=16, seed=np.random.default_rng(7))
    assert np.array_equal(g1, sample_surface(m.vertices, m.faces, n=16, seed=7))
    with pytest.raises(InputError, match="positive area"):
        sample_surface(np.zeros((3, 3)), np.array([[0, 1, 2]]), n=4)


# ---------------------------------------------------------------------- centring

def test_center_mesh_modes():
    m = box(offset=(0.5, -1.0, 2.0))
    v = m.vertices.astype(np.float32)
    c, off = center_mesh(v, "bbox")
    np.testing.assert_allclose(off, [0.5, -1.0, 2.0], atol=1e-6)
    np.testing.assert_allclose(c + off, v, atol=1e-6)
    assert c.dtype == np.float32
    # A 2 x 1 rectangle with an extra vertex at (1, 0): vertex mean (1, 0.4), area centroid (1, 0.5).
    rv = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [2, 1, 0], [0, 1, 0]], dtype=np.float64)
    rf = np.array([[0, 1, 4], [1, 3, 4], [1, 2, 3]])
    np.testing.assert_allclose(center_mesh(rv, "centroid")[1], [1.0, 0.4, 0.0], atol=1e-12)
    np.testing.assert_allclose(center_mesh(rv, "area", faces=rf)[1], [1.0, 0.5, 0.0], atol=1e-12)
    with pytest.raises(InputError, match="mode"):
        center_mesh(rv, "middle")


# ---------------------------------------------------------------------- real object meshes

from _paths import SHARED_DATA  # noqa: E402


@pytest.mark.shared_data
@pytest.mark.skipif(not SHARED_DATA.is_dir(), reason=f"{SHARED_DATA} is absent")
def test_real_object_meshes_load_in_metres():
    paths = (sorted(SHARED_DATA.glob("oakink_novel/**/*.ply"))[:5]
             + sorted(SHARED_DATA.glob("graspxl_example/**/*.obj"))[:5])
    if not paths:
        pytest.skip(f"no .ply/.obj meshes under {SHARED_DATA}")
    for p in paths:
        with warnings.catch_warnings():
            warnings.simplefilter("error", UnitsWarning)  # both datasets are in metres
            v, f = load_mesh(p)
        assert len(f) > 0 and np.isfinite(v).all()
        assert 0.01 < np.ptp(v, axis=0).max() < 1.0  # hand-held objects, 1 cm .. 1 m
        pts, fid = sample_surface(v, f, n=1024, seed=0, return_face_ids=True)
        assert pts.shape == (1024, 3) and fid.max() < len(f)
        # Samples lie on the mesh (trimesh's exact point-triangle distance as the reference).
        _, dist, _ = trimesh.proximity.closest_point(trimesh.Trimesh(v, f, process=False), pts[:64])
        assert dist.max() < 1e-6
