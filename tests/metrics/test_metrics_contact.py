"""Per-frame CR / ID / penetrating and the reductions vs metrics.md §4 closed-form cases."""

import numpy as np
import pytest
import trimesh

from hoflow.errors import InputError
from hoflow.metrics import ObjectEvaluator, frame_metrics, frame_metrics_posed
from hoflow.metrics.contact import (FrameMetrics, evaluation_frames, ivu, mesh_area_cm2,
                                    moving_frames, object_displacement, phy, reduce_hand)


def _box(lo, hi):
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    m = trimesh.creation.box(extents=hi - lo)
    m.apply_translation((lo + hi) / 2)
    return m


def _d1_points():
    inside = np.array([(-0.03, 0, 0.047), (-0.01, 0, 0.042), (0.01, 0, 0.038), (0.025, 0, 0.03)])
    d_mm = np.array([0.1, 1, 2, 3, 4, 4.4, 4.6, 4.9, 5.1, 6, 8, 10, 15, 20, 30, 50])
    out = np.stack([np.linspace(-0.04, 0.04, 16), np.zeros(16), 0.05 + d_mm / 1000], axis=1)
    return inside, out


# A point set is all CR/ID need; give it dummy (degenerate) faces for the latenthoi protocol
# whose volume step needs a mesh (IV on these points is not under test here).
def _point_metrics(points, obj, protocol, thr=None):
    ev = ObjectEvaluator(obj.vertices, obj.faces, protocol=protocol, contact_threshold=thr)
    ev.protocol = ev.protocol.__class__(**{**ev.protocol.__dict__, "volume": "none"})
    return ev.evaluate(points, np.array([[0, 1, 2]]))


def test_d1_depth_and_contact_ratios():
    cube = _box([-0.05] * 3, [0.05] * 3)
    inside, out = _d1_points()
    pts = np.concatenate([inside, out])
    ref = _point_metrics(pts, cube, "latenthoi")          # unsigned < 5 mm, gated
    assert ref.penetrating[0] and ref.depth_cm[0] == pytest.approx(2.0, abs=1e-7)
    assert ref.contact_ratio[0] == pytest.approx(9 / 20)
    assert _point_metrics(pts, cube, "latenthoi", 0.0045).contact_ratio[0] == pytest.approx(7 / 20)
    ex = _point_metrics(pts, cube, "exact")               # signed <= 4.5 mm
    assert ex.contact_ratio[0] == pytest.approx(10 / 20)
    assert ex.depth_cm[0] == pytest.approx(2.0, abs=1e-7)
    assert _point_metrics(pts, cube, "exact", 0.005).contact_ratio[0] == pytest.approx(12 / 20)
    assert _point_metrics(pts, cube, "exact", 0.00045).contact_ratio[0] == pytest.approx(5 / 20)


def test_d2_reference_gating_quirk():
    cube = _box([-0.05] * 3, [0.05] * 3)
    _, out = _d1_points()
    ref = _point_metrics(out, cube, "latenthoi")
    assert not ref.penetrating[0]
    assert ref.contact_ratio[0] == 0 and ref.depth_cm[0] == 0 and ref.volume_cm3[0] == 0
    ex = _point_metrics(out, cube, "exact", 0.005)  # ungated signed 5 mm: 8/16
    assert ex.contact_ratio[0] == pytest.approx(8 / 16)


def test_iv_a_contact_and_depth_both_protocols():
    obj = _box([-0.0525] * 3, [0.0525] * 3)
    hand = _box((-0.0225, -0.0225, 0.0425), (0.0225, 0.0225, 0.0875))
    ref = frame_metrics(hand.vertices, hand.faces, obj.vertices, obj.faces, protocol="latenthoi")
    assert ref.contact_ratio[0] == 0.0 and ref.depth_cm[0] == pytest.approx(1.0)
    ex = frame_metrics(hand.vertices, hand.faces, obj.vertices, obj.faces,
                       contact_threshold=0.005)
    assert ex.contact_ratio[0] == pytest.approx(0.5) and ex.depth_cm[0] == pytest.approx(1.0)


def test_batch_posed_matches_per_frame_world_vertices():
    obj = trimesh.creation.icosphere(subdivisions=3, radius=0.04)
    hand = trimesh.creation.capsule(height=0.06, radius=0.01, count=[12, 12])
    rng = np.random.default_rng(0)
    n = 6
    poses = np.tile(np.eye(4), (n, 1, 1))
    for i in range(n):
        q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
        poses[i, :3, :3] = q * np.sign(np.linalg.det(q))
        poses[i, :3, 3] = rng.normal(size=3) * 0.1
    offsets = np.linspace(0.03, 0.06, n)  # from deep to out of contact
    hv_local = hand.vertices[None] + np.stack([[o, 0, 0] for o in offsets])[:, None]
    world_hand = np.einsum("nij,nvj->nvi", poses[:, :3, :3], hv_local) + poses[:, None, :3, 3]
    world_obj = np.einsum("nij,mj->nmi", poses[:, :3, :3], obj.vertices) + poses[:, None, :3, 3]
    a = frame_metrics_posed(world_hand, hand.faces, obj.vertices, obj.faces, poses)
    b = frame_metrics(world_hand, hand.faces, world_obj, obj.faces)
    c = frame_metrics(hv_local, hand.faces, obj.vertices, obj.faces)
    for k in ("volume_cm3", "depth_cm", "contact_ratio"):
        np.testing.assert_allclose(getattr(a, k), getattr(b, k), atol=1e-5)
        np.testing.assert_allclose(getattr(a, k), getattr(c, k), atol=1e-5)
    assert a.penetrating.tolist() == b.penetrating.tolist()
    assert a.penetrating[0] and not a.penetrating[-1] and a.volume_cm3[-1] == 0


def test_reductions_agg1_and_phy1_ivu():
    fm = FrameMetrics(volume_cm3=np.array([0, 2.0, 0, 4.0, 0]),
                      depth_cm=np.array([0, 0.4, 0, 0.2, 0]),
                      contact_ratio=np.array([0, 0.10, 0, 0.20, 0]),
                      penetrating=np.array([False, True, False, True, False]))
    r = reduce_hand(fm, "latenthoi")
    assert r["IV"] == pytest.approx(3.0) and r["ID"] == pytest.approx(0.3)
    assert r["CR"] == pytest.approx(0.15)
    assert reduce_hand(fm, "exact")["CR"] == pytest.approx(0.06)  # over all frames
    none = FrameMetrics(*(np.zeros(3),) * 3, penetrating=np.zeros(3, bool))
    assert reduce_hand(none, "latenthoi") == {"IV": 0, "ID": 0, "CR": 0, "penetrating_frames": 0}
    # PHY-1
    z = np.array([0, 0, 0.02, 0.04, 0.045, 0.075])
    poses = np.tile(np.eye(4), (6, 1, 1))
    poses[:, 2, 3] = z
    disp = object_displacement(np.random.default_rng(0).normal(size=(50, 3)), poses)
    np.testing.assert_allclose(disp, [0, 0, 0.02, 0.02, 0.005, 0.03], atol=1e-12)
    mov = moving_frames(disp, "latenthoi")
    assert np.flatnonzero(mov).tolist() == [2, 3, 5]
    cr_r = np.array([0, 0.05, 0.03, 0.012, 0.10, 0.015])
    cr_l = np.array([0, 0, 0, 0, 0, 0.01])
    assert phy(cr_r, cr_l, mov, "sum_2pct") == pytest.approx(2 / 3)
    assert phy(cr_r, cr_l, mov, "either_1pct") == pytest.approx(1.0)
    assert phy(cr_r, cr_l, None, "either_1pct") == pytest.approx(5 / 6)
    assert np.isnan(phy(cr_r, cr_l, np.zeros(6, bool), "sum_2pct"))
    assert moving_frames(disp, "exact", frame_dt=0.05).tolist() == (disp / 0.05 > 0.0625).tolist()
    # IVU-1
    assert ivu(2, 1, 0.10, 0.05, 360, 360) == pytest.approx(0.055556, abs=1e-6)
    assert np.isnan(ivu(0, 0, 0, 0, 360, 360))


def test_helpers():
    assert evaluation_frames(160, "latenthoi").tolist()[:3] == [0, 3, 6]
    assert len(evaluation_frames(160, "latenthoi")) == 50
    assert evaluation_frames(160, "latenthoi")[-1] == 159
    assert len(evaluation_frames(160, "exact")) == 160
    cube = _box([-0.05] * 3, [0.05] * 3)
    assert mesh_area_cm2(cube.vertices, cube.faces) == pytest.approx(600.0)


def test_bad_input():
    obj = _box([-0.05] * 3, [0.05] * 3)
    hand = trimesh.creation.icosphere(subdivisions=2, radius=0.02)
    hv = np.stack([hand.vertices] * 3)
    with pytest.raises(InputError, match="matching"):
        frame_metrics(hv, hand.faces, np.stack([obj.vertices] * 2), obj.faces)
    bad = hv.copy()
    bad[1, 3, 0] = np.nan
    with pytest.raises(InputError, match="finite"):
        frame_metrics(bad, hand.faces, obj.vertices, obj.faces)
    with pytest.raises(InputError, match="non-empty"):
        frame_metrics(np.zeros((0, 3)), hand.faces, obj.vertices, obj.faces)
    with pytest.raises(InputError, match="non-empty"):
        frame_metrics(hv, hand.faces, np.zeros((0, 3)), obj.faces)
    with pytest.raises(InputError, match="watertight"):
        frame_metrics(hv, hand.faces[1:], obj.vertices, obj.faces)   # open hand, exact IV
    with pytest.raises(InputError, match="poses"):
        frame_metrics_posed(hv, hand.faces, obj.vertices, obj.faces, np.tile(np.eye(4), (2, 1, 1)))
    with pytest.raises(InputError, match="protocol"):
        frame_metrics(hv, hand.faces, obj.vertices, obj.faces, protocol="nope")
    # open hand is fine for the reference protocol (it uses the open MANO faces)
    r = frame_metrics(hv, hand.faces[1:], obj.vertices, obj.faces, protocol="latenthoi")
    assert r.penetrating.all()


def test_latenthoi_decimation_to_1000_faces():
    from hoflow.geometry.distance import is_watertight
    from hoflow.metrics.contact import decimate_mesh
    s = trimesh.creation.icosphere(subdivisions=3, radius=0.05)           # 1280 faces
    ev = ObjectEvaluator(s.vertices, s.faces, protocol="latenthoi")
    assert len(ev.faces) <= 1000 and is_watertight(ev.faces)              # igl.decimate path
    assert trimesh.Trimesh(ev.vertices, ev.faces).volume == pytest.approx(s.volume, rel=0.05)
    # a triangle soup (every face its own vertices): vertex-clustering path
    soup_v = s.vertices[s.faces].reshape(-1, 3)
    soup_f = np.arange(len(soup_v)).reshape(-1, 3)
    v, f = decimate_mesh(soup_v, soup_f, 1000)
    assert 200 < len(f) <= 1000
    np.testing.assert_allclose(v.min(0), s.vertices.min(0), atol=5e-3)
    np.testing.assert_allclose(v.max(0), s.vertices.max(0), atol=5e-3)
    assert len(ObjectEvaluator(s.vertices, s.faces, protocol="exact").faces) == 1280
