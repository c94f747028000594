"""Interpenetration volume: exact boolean, filled voxels at several pitches, and the
LatentHOI shell-voxel reference with its documented quirks (metrics.md §4 IV-A..IV-E)."""

import numpy as np
import pytest
import trimesh

from hoflow.errors import InputError
from hoflow.metrics import ObjectEvaluator, frame_metrics
from hoflow.metrics.volume import ObjectVolume, latenthoi_shell_volume


def _box(lo, hi):
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    m = trimesh.creation.box(extents=hi - lo)
    m.apply_translation((lo + hi) / 2)
    return m


OBJ = _box([-0.0525] * 3, [0.0525] * 3)


def _iv(hand, obj=OBJ, protocol="exact", **kw):
    return frame_metrics(hand.vertices, hand.faces, obj.vertices, obj.faces,
                         protocol=protocol, **kw)


def test_iv_a_and_a2_box_in_box():
    shallow = _box((-0.0225, -0.0225, 0.0425), (0.0225, 0.0225, 0.0875))
    deep = _box((-0.0225, -0.0225, 0.0225), (0.0225, 0.0225, 0.0675))
    half = _box((-0.0225, -0.0225, 0.0475), (0.0225, 0.0225, 0.0875))  # 0.5 cm overlap
    assert _iv(shallow).volume_cm3[0] == pytest.approx(20.25, rel=1e-5)
    assert _iv(deep).volume_cm3[0] == pytest.approx(60.75, rel=1e-5)
    # reference shell voxels: 81 voxels -> 10.125 cm^3, saturating with depth
    assert _iv(shallow, protocol="latenthoi").volume_cm3[0] == pytest.approx(10.125)
    assert _iv(deep, protocol="latenthoi").volume_cm3[0] == pytest.approx(10.125)
    assert _iv(half, protocol="latenthoi").volume_cm3[0] == pytest.approx(10.125)
    assert _iv(half).volume_cm3[0] == pytest.approx(10.125, rel=1e-5)
    # filled voxels at 5 mm: 9*9*2 = 162 voxels = 20.25 cm^3 exactly; at 1 mm also exact
    ov = ObjectVolume(OBJ.vertices, OBJ.faces)
    for pitch in (0.005, 0.001):  # faces at half-pitch offsets of the lattice
        v = ov.filled_voxels(shallow.vertices, shallow.faces, pitch) * 1e6
        assert v == pytest.approx(20.25, rel=1e-9), pitch


def test_iv_b_sphere_cap():
    r, h = 0.03, 0.01
    s = trimesh.creation.icosphere(subdivisions=5, radius=r)
    s.apply_translation([0, 0, 0.0525 + r - h])
    exact = np.pi * h ** 2 * (3 * r - h) / 3 * 1e6  # 8.37758 cm^3
    m = _iv(s)
    assert m.volume_cm3[0] == pytest.approx(exact, rel=0.01)
    assert m.depth_cm[0] == pytest.approx(1.0, abs=0.01)
    v1 = ObjectVolume(OBJ.vertices, OBJ.faces).filled_voxels(s.vertices, s.faces, 0.001) * 1e6
    assert v1 == pytest.approx(exact, rel=0.10)   # metrics.md: 8.338 at 1 mm


def test_iv_c_two_sphere_lens_several_pitches():
    R, d = 0.03, 0.04
    a = trimesh.creation.icosphere(subdivisions=5, radius=R)
    b = a.copy()
    b.apply_translation([d, 0, 0])
    exact = np.pi * (4 * R + d) * (2 * R - d) ** 2 / 12 * 1e6   # 16.7552 cm^3
    m = _iv(a, b)
    assert m.volume_cm3[0] == pytest.approx(exact, rel=0.01)
    assert m.depth_cm[0] == pytest.approx(2.0, abs=0.01)
    # IV-E symmetry of a true volume
    assert _iv(b, a).volume_cm3[0] == pytest.approx(m.volume_cm3[0], rel=1e-6)
    ov = ObjectVolume(b.vertices, b.faces)
    for pitch, tol in ((0.005, 0.05), (0.0025, 0.05), (0.001, 0.01)):
        v = ov.filled_voxels(a.vertices, a.faces, pitch) * 1e6
        assert v == pytest.approx(exact, rel=tol), pitch


def test_iv_d_enclosed_part_exact_vs_reference_zero():
    s = trimesh.creation.icosphere(subdivisions=3, radius=0.02)
    ex = _iv(s)
    assert ex.volume_cm3[0] == pytest.approx(s.volume * 1e6, rel=1e-5)        # 33.22
    assert ex.volume_cm3[0] == pytest.approx(4 / 3 * np.pi * 0.02 ** 3 * 1e6, rel=0.01)
    ref = _iv(s, protocol="latenthoi")
    assert ref.penetrating[0] and ref.volume_cm3[0] == 0.0        # the shell quirk
    assert ref.depth_cm[0] == pytest.approx(3.957, abs=1e-3)


def test_separation_shortcut_matches_full_boolean():
    obj = trimesh.creation.icosphere(subdivisions=4, radius=0.04)
    rng = np.random.default_rng(3)
    n = 24
    ov = ObjectVolume(obj.vertices, obj.faces)
    # a capsule (long side triangles: few frames certifiable) and a sphere (short edges)
    for hand in (trimesh.creation.capsule(height=0.05, radius=0.012, count=[16, 16]),
                 trimesh.creation.icosphere(subdivisions=2, radius=0.015)):
        centres = rng.normal(size=(n, 3))
        centres *= (rng.uniform(0.035, 0.07, n) / np.linalg.norm(centres, axis=1))[:, None]
        hv = hand.vertices[None] + centres[:, None]
        m = frame_metrics(hv, hand.faces, obj.vertices, obj.faces)
        full = np.array([ov.boolean(v, hand.faces)[0] * 1e6 for v in hv])
        np.testing.assert_allclose(m.volume_cm3, full, atol=1e-9)
        assert "boolean" in m.volume_method and (full > 0).any() and (full == 0).any()
    assert "skipped" in m.volume_method
    # frames with no penetrating vertex and no certificate still ran the boolean
    assert all(k in ("skipped", "boolean") for k in m.volume_method)


def test_no_penetrating_vertex_but_positive_volume():
    # A needle pokes 1 cm into a coarse box "hand" between its vertices: no hand vertex is
    # inside the object, yet the volume is 0.4 x 0.4 x 1 cm. The shortcut must not skip it.
    hand = _box((-0.05, -0.05, 0.0), (0.05, 0.05, 0.1))
    needle = _box((-0.002, -0.002, -0.05), (0.002, 0.002, 0.01))
    m = frame_metrics(hand.vertices, hand.faces, needle.vertices, needle.faces)
    assert not m.penetrating[0]
    assert m.volume_cm3[0] == pytest.approx(0.16, rel=1e-4)
    # an object wholly inside the hand, far from its surface
    bead = _box((-0.005, -0.005, 0.005), (0.005, 0.005, 0.025))
    m2 = frame_metrics(hand.vertices, hand.faces, bead.vertices, bead.faces)
    assert m2.volume_cm3[0] == pytest.approx(2.0, rel=1e-4)


def test_proxy_and_voxel_fallbacks_when_manifold_rejects_object():
    open_obj = trimesh.Trimesh(OBJ.vertices, OBJ.faces[:-2])    # missing one face (-z side)
    shallow = _box((-0.0225, -0.0225, 0.0425), (0.0225, 0.0225, 0.0875))
    ev = ObjectEvaluator(open_obj.vertices, open_obj.faces)
    assert ev.volume.manifold is None
    m = ev.evaluate(shallow.vertices, shallow.faces)
    assert m.volume_method == ["proxy"]                      # marching-cubes proxy, 2 mm
    assert m.volume_cm3[0] == pytest.approx(20.25, rel=0.03)
    vox = ObjectEvaluator(open_obj.vertices, open_obj.faces, volume_method="voxel")
    m = vox.evaluate(shallow.vertices, shallow.faces)
    assert m.volume_method == ["voxel"]
    assert m.volume_cm3[0] == pytest.approx(20.25, rel=1e-9)   # 1 mm lattice, exact here
    with pytest.raises(InputError, match="manifold"):
        ObjectEvaluator(open_obj.vertices, open_obj.faces, volume_method="boolean").evaluate(
            shallow.vertices, shallow.faces)


def test_overlapping_closed_bodies_are_united():
    # two overlapping closed boxes in one mesh: 'inside' is their union (8 x 4 x 4 cm here)
    a = _box((-0.04, -0.02, -0.02), (0.01, 0.02, 0.02))
    b = _box((-0.01, -0.02, -0.02), (0.04, 0.02, 0.02))
    obj = trimesh.util.concatenate([a, b])
    hand = _box((-0.05, -0.05, 0.01), (0.05, 0.05, 0.05))     # top 1 cm of the union
    m = frame_metrics(hand.vertices, hand.faces, obj.vertices, obj.faces)
    assert m.volume_method == ["boolean"]
    assert m.volume_cm3[0] == pytest.approx(8 * 4 * 1.0, rel=1e-5)   # not 2 x 5 x 4 x 1


def test_shell_volume_world_grid_and_units():
    # The shell counts object-surface voxel centres (integer multiples of the pitch) inside
    # the hand: a hand box covering the object's top face region to 1 cm depth.
    shallow = _box((-0.0225, -0.0225, 0.0425), (0.0225, 0.0225, 0.0875))
    v = latenthoi_shell_volume(OBJ.vertices, OBJ.faces, shallow.vertices, shallow.faces)
    assert v == pytest.approx(81 * 0.005 ** 3)      # m^3, 81 voxels
    assert _iv(shallow, protocol="latenthoi").volume_cm3[0] == pytest.approx(v * 1e6)


def test_shell_volume_face_crop_equals_full_voxelisation():
    # independent reference: trimesh voxelises the whole object, the open hand tests it
    obj = trimesh.creation.icosphere(subdivisions=3, radius=0.05)
    obj.apply_translation([0.0013, 0.0021, -0.0007])
    centres = obj.voxelized(0.005).points
    rng = np.random.default_rng(0)
    for _ in range(5):
        hand = trimesh.creation.box(extents=(0.03, 0.04, 0.05))
        hand.apply_translation(rng.normal(size=3) * 0.03)
        ref = hand.contains(centres).sum() * 0.005 ** 3
        assert latenthoi_shell_volume(obj.vertices, obj.faces, hand.vertices,
                                      hand.faces) == pytest.approx(ref, abs=1e-15)


def test_shell_voxelizer_over_poses_equals_trimesh_per_pose():
    from hoflow.metrics.volume import ShellVoxelizer
    obj = trimesh.creation.icosphere(subdivisions=2, radius=0.05)
    hand = trimesh.creation.box(extents=(0.04, 0.05, 0.06))
    sv = ShellVoxelizer(obj.vertices, obj.faces)
    rng = np.random.default_rng(5)
    for _ in range(6):
        q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
        T = np.eye(4)
        T[:3, :3] = q * np.sign(np.linalg.det(q))
        T[:3, 3] = rng.normal(size=3) * 0.1
        posed = obj.vertices @ T[:3, :3].T + T[:3, 3]
        hv = hand.vertices + posed.mean(0) + rng.normal(size=3) * 0.03
        centres = trimesh.Trimesh(posed, obj.faces).voxelized(0.005).points   # reference
        ref = trimesh.Trimesh(hv, hand.faces).contains(centres).sum() * 0.005 ** 3
        assert sv.volume(T, hv, hand.faces) == pytest.approx(ref, abs=1e-15)
