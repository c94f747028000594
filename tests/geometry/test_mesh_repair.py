"""hoflow.geometry.repair and what it fixes in the metrics: one solid described many ways
(inside-out, faces listed twice, double-sided, two overlapping closed halves, an STL-style
soup, glued bodies) must give the metrics of the clean solid, checked against closed-form
box overlaps; a mesh that cannot be repaired is flagged approximate, with a warning.
manifold3d's rejection is detected whether it raises (4.x) or returns a status (3.x)."""

import igl
import manifold3d as m3
import numpy as np
import pytest
import trimesh

from hoflow.geometry.repair import MeshRepairWarning, repair_mesh
from hoflow.geometry.solid import to_manifold
from hoflow.metrics import ObjectEvaluator
from hoflow.metrics.contact import iv_method
from hoflow.metrics.volume import ObjectVolume

H = 0.0525                                        # object: the cube [-H, H]^3, metres


def _box(lo, hi):
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    m = trimesh.creation.box(extents=hi - lo)
    m.apply_translation((lo + hi) / 2)
    return m


OBJ = _box([-H] * 3, [H] * 3)
# hand: a 4.5 x 4.5 cm box entering the top face 1 cm deep: IV 20.25 cm^3, depth 1.0 cm
HAND = _box((-0.0225, -0.0225, H - 0.01), (0.0225, 0.0225, H + 0.035))
IV_REF, DEPTH_REF = 4.5 * 4.5 * 1.0, 1.0


def _halves(split=0.02):
    """The cube as two closed boxes overlapping in |x| < split (internal faces at x = +-split
    lie 0.25 cm from the hand's corner vertices at x = +-2.25 cm)."""
    a = _box((-H, -H, -H), (split, H, H))
    b = _box((-split, -H, -H), (H, H, H))
    m = trimesh.util.concatenate([a, b])
    return m.vertices, m.faces


def _glued():
    """The cube as two closed boxes sharing the wall x = 0 (same triangles, both ways)."""
    a = _box((0, -H, -H), (H, H, H))
    bv = a.vertices * [-1, 1, 1]                  # mirror: the wall maps to itself
    v = np.concatenate([a.vertices, bv])
    f = np.concatenate([a.faces, a.faces[:, ::-1] + len(a.vertices)])
    return v, f


VARIANTS = {
    "clean": (OBJ.vertices, OBJ.faces),
    "inside_out": (OBJ.vertices, OBJ.faces[:, ::-1]),
    "faces_twice": (OBJ.vertices, np.concatenate([OBJ.faces, OBJ.faces])),
    "double_sided": (OBJ.vertices, np.concatenate([OBJ.faces, OBJ.faces[:, ::-1]])),
    "one_face_flipped": (OBJ.vertices, np.concatenate([OBJ.faces[:1, ::-1], OBJ.faces[1:]])),
    "stl_soup": (OBJ.vertices[OBJ.faces].reshape(-1, 3), np.arange(36).reshape(12, 3)),
    "overlapping_halves": _halves(),
    "halves_inside_out": (_halves()[0], _halves()[1][:, ::-1]),
    "glued_halves": _glued(),
    "degenerate_extra": (OBJ.vertices, np.concatenate([OBJ.faces, [[0, 0, 1], [2, 3, 3]]])),
}


@pytest.mark.parametrize("name", sorted(VARIANTS))
def test_same_solid_described_differently_gives_the_same_metrics(name):
    v, f = VARIANTS[name]
    rep = repair_mesh(v, f)
    ref = trimesh.Trimesh(rep.vertices, rep.faces, process=False)
    assert rep.complete and ref.is_watertight and ref.is_winding_consistent, rep.problems
    assert ref.volume == pytest.approx((2 * H) ** 3, rel=1e-6)       # outward, counted once
    assert (rep.repairs == []) == (name == "clean"), rep.repairs
    ev = ObjectEvaluator(v, f)
    m = ev.evaluate(HAND.vertices, HAND.faces)
    assert m.volume_method == ["boolean"]
    assert m.volume_cm3[0] == pytest.approx(IV_REF, rel=1e-5)
    assert m.depth_cm[0] == pytest.approx(DEPTH_REF, abs=1e-6)     # depth into the union
    assert not ev.approximate_mesh and ev.mesh_repairs == rep.repairs


def test_repairs_name_what_was_done():
    said = {k: " ".join(repair_mesh(*VARIANTS[k]).repairs) for k in VARIANTS}
    assert "flipped 12 faces" in said["inside_out"]
    assert "flipped 1 faces" in said["one_face_flipped"]
    assert "dropped 12 duplicate faces" in said["faces_twice"]
    assert "made 12 double-sided faces single-sided" in said["double_sided"]
    assert "merged 28 duplicate vertices" in said["stl_soup"]
    assert "united 2 overlapping closed bodies" in said["overlapping_halves"]
    assert "dropped 2 internal double-sided walls" in said["glued_halves"]
    assert "dropped 2 degenerate faces" in said["degenerate_extra"]


def test_unrepaired_defects_were_wrong_before():
    # why each repair is needed, on the raw meshes (manifold3d, libigl winding numbers)
    man = to_manifold(*VARIANTS["faces_twice"], allow_negative=True)
    assert man is not None and man.volume() == pytest.approx(2 * (2 * H) ** 3, rel=1e-5)
    centre = np.zeros((1, 3))
    assert abs(igl.winding_number(*VARIANTS["double_sided"], centre)[0]) < 1e-9   # empty
    assert igl.winding_number(*VARIANTS["inside_out"], centre)[0] == pytest.approx(-1.0)


def test_cavity_is_kept_and_a_shell_is_not_filled():
    outer = trimesh.creation.icosphere(subdivisions=3, radius=0.05)
    inner = trimesh.creation.icosphere(subdivisions=3, radius=0.03)
    v = np.concatenate([outer.vertices, inner.vertices])
    f = np.concatenate([outer.faces, inner.faces[:, ::-1] + len(outer.vertices)])
    rep = repair_mesh(v, f)
    assert rep.complete and rep.repairs == []
    shell = outer.volume - inner.volume
    assert trimesh.Trimesh(rep.vertices, rep.faces).volume == pytest.approx(shell, rel=1e-9)
    assert ObjectVolume(rep.vertices, rep.faces).manifold.volume() == pytest.approx(shell,
                                                                                   rel=1e-4)


def test_open_inside_out_patch_is_turned_outward():
    v, f = OBJ.vertices, OBJ.faces[:-2, ::-1]                   # open box, inside out
    rep = repair_mesh(v, f)
    assert not rep.complete and "boundary edges" in rep.problems[0]
    assert float(igl.winding_number(rep.vertices, rep.faces, np.zeros((1, 3)))[0]) > 0.5


@pytest.mark.parametrize("which", ["open_box", "single_triangle"])
def test_rejected_object_falls_back_and_is_flagged(which):
    f = OBJ.faces[:-2] if which == "open_box" else OBJ.faces[:1]
    assert to_manifold(OBJ.vertices, f) is None                  # manifold3d rejects it
    with pytest.warns(MeshRepairWarning, match="approximate"):
        ev = ObjectEvaluator(OBJ.vertices, f, name=which)
    assert ev.approximate_mesh and ev.volume.manifold is None
    m = ev.evaluate(HAND.vertices, HAND.faces)
    if which == "open_box":                  # the missing face is at -z: the proxy is closed
        assert m.volume_method == ["proxy"]
        assert m.volume_cm3[0] == pytest.approx(IV_REF, rel=0.03)
    else:                                    # nothing is inside a triangle
        assert m.volume_method in (["voxel"], ["skipped"]) and m.volume_cm3[0] == 0.0


class _StatusStyle:
    """manifold3d 3.x: a rejected mesh gives an object whose status names the error."""

    def __init__(self, mesh=None):
        pass

    def status(self):
        return m3.Error.NotManifold

    def is_empty(self):
        return True

    def volume(self):
        return 0.0


class _RaiseStyle:
    """manifold3d 4.x: a rejected mesh raises ManifoldError."""

    def __init__(self, mesh=None):
        # 3.x has no ManifoldError class: raise what 4.x raises, or its stand-in there
        raise getattr(m3, "ManifoldError", RuntimeError)("Not manifold")


@pytest.mark.parametrize("fake", [_StatusStyle, _RaiseStyle])
def test_fallback_whatever_the_error_style(monkeypatch, fake):
    monkeypatch.setattr(m3, "Manifold", fake)
    assert to_manifold(OBJ.vertices, OBJ.faces) is None
    ov = ObjectVolume(OBJ.vertices, OBJ.faces)
    assert ov.manifold is None and ov.boolean(HAND.vertices, HAND.faces) is None
    # proxy needs manifold3d too: filled voxels (1 mm lattice; exact for this overlap)
    vol, how = ov.intersection(HAND.vertices, HAND.faces)
    assert how == "voxel" and vol * 1e6 == pytest.approx(IV_REF, rel=1e-9)


def test_iv_method_summary():
    assert iv_method(["boolean", "skipped", "boolean"]) == "boolean"
    assert iv_method(["skipped", "none"]) == "none"
    assert iv_method(["proxy", "voxel"]) == "mixed"
    assert iv_method(["none", "shell"]) == "shell"


def test_large_mesh_repair_is_fast():
    import time
    s = trimesh.creation.icosphere(subdivisions=7, radius=0.1)    # 327,680 faces
    t0 = time.perf_counter()
    rep = repair_mesh(s.vertices, s.faces[:, ::-1])
    assert time.perf_counter() - t0 < 15.0
    assert rep.complete and len(rep.faces) == 327680
    assert trimesh.Trimesh(rep.vertices, rep.faces).volume == pytest.approx(s.volume, rel=1e-9)


def test_double_sided_fin_keeps_both_sides():
    # a zero-thickness flap on a box edge, listed once per side: it encloses nothing, and
    # keeping both copies keeps every edge closed (one copy would leave two free edges)
    v = np.concatenate([OBJ.vertices, [[2 * H, 0.0, 2 * H]]])     # outside, off an edge
    a, b = (int(np.flatnonzero((np.abs(OBJ.vertices - c) < 1e-12).all(1))[0])
            for c in ([H, H, H], [H, -H, H]))                     # the top edge at x = +H
    flap = np.array([[a, b, len(v) - 1], [b, a, len(v) - 1]])
    rep = repair_mesh(v, np.concatenate([OBJ.faces, flap]))
    assert rep.complete and len(rep.faces) == 14 and rep.repairs == []
    assert igl.winding_number(rep.vertices, rep.faces, np.zeros((1, 3)))[0] == \
        pytest.approx(1.0)


def test_self_overlapping_body_is_flagged_not_exact():
    # two boxes sharing a vertical edge, the second turned 45 degrees about it: one
    # edge-connected closed body that overlaps itself. manifold3d accepts it and counts the
    # overlap twice; the winding number there is 2, so the mesh is flagged, not trusted.
    a = _box((-0.04, -0.02, -0.02), (0.0, 0.02, 0.02))
    b = a.copy()
    b.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 4, [0, 0, 1],
                                                              [0.0, -0.02, 0.0]))
    m = trimesh.util.concatenate([a, b])
    rep = repair_mesh(m.vertices, m.faces)
    assert any("overlapping" in p for p in rep.problems), rep.problems
    man = to_manifold(m.vertices, m.faces, allow_negative=True)
    assert man is None or man.volume() > a.volume * 1.99        # the double count
    with pytest.warns(MeshRepairWarning):
        ev = ObjectEvaluator(m.vertices, m.faces)
    assert ev.approximate_mesh and ev.volume.manifold is None      # not trusted: the proxy
