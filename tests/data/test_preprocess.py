"""GRAB-protocol preprocessing checked against closed-form expectations."""

from __future__ import annotations

import importlib.util

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from hoflow.data import preprocess as P
from hoflow.data.sequence import HandParams, ObjectInfo, Sequence
from hoflow.errors import InputError
from hoflow.hands.mano_arrays import MANO_REST_J0, expand_pca, mano_pca_basis
from test_sequence import cube, make_seq


def spinning_seq(n=13, fps=30.0, omega=0.9):
    """Object spins about z at ``omega`` rad/s and moves along x at 0.1 m/s; hand likewise."""
    t = np.arange(n) / fps
    pose = np.tile(np.eye(4), (n, 1, 1))
    pose[:, :3, :3] = Rotation.from_euler("z", (omega * t)[:, None]).as_matrix()
    pose[:, 0, 3] = 0.1 * t
    go = Rotation.from_euler("x", (omega * t)[:, None]).as_rotvec()
    hp = np.zeros((n, 45)); hp[:, 5] = 0.5 * omega * t  # joint 1 bends about z
    h = HandParams(go, hp, np.stack([0.1 * t, 0 * t, 0 * t], 1),
                   contact=np.array([0, 0, 1, 1, 0, 1, 0, 0, 0, 0, 0, 0, 0], bool)[:n])
    v, f = cube()
    return Sequence(fps, "spin", ObjectInfo.from_mesh("cube", v, f), pose, {"right": h})


def test_trim_to_first_last_contact_keeps_gaps():
    seq = spinning_seq()
    out = P.trim_to_contact(seq)
    assert out.num_frames == 4  # frames 2..5 inclusive, the gap at 4 kept
    assert np.array_equal(out.object_pose, seq.object_pose[2:6])
    assert out.metadata["trimmed_from"] == [2, 6]
    assert P.trim_to_contact(seq, mask=np.zeros(13, bool)) is None
    with pytest.raises(InputError, match="contact"):
        P.contact_mask(make_seq(contact=False))


def test_integer_ratio_takes_frames_as_phase_shifted_copies():
    seq = make_seq(n=20)
    seq = Sequence(120.0, seq.text, seq.object, seq.object_pose, seq.hands, seq.metadata)
    copies = P.resample(seq, 20.0)
    assert len(copies) == 6 and [c.metadata["phase"] for c in copies] == list(range(6))
    for i, c in enumerate(copies):
        assert c.fps == 20.0 and c.num_frames == len(range(i, 20, 6))
        assert np.array_equal(c.object_pose, seq.object_pose[i::6])
        assert np.array_equal(c.hands["left"].hand_pose, seq.hands["left"].hand_pose[i::6])
    assert len(P.resample(seq, 20.0, all_phases=False)) == 1
    assert P.with_fps(seq, 60.0).num_frames == 10


def test_fractional_ratio_slerps_rotations_exactly_for_constant_spin():
    omega, seq = 0.9, spinning_seq()
    out, = P.resample(seq, 20.0)  # 30 -> 20 fps: ratio 1.5, interpolated
    t = np.arange(out.num_frames) / 20.0
    assert out.num_frames == 9  # 0 .. 0.4 s
    ref_R = Rotation.from_euler("z", (omega * t)[:, None]).as_matrix()
    np.testing.assert_allclose(out.object_pose[:, :3, :3], ref_R, atol=1e-5)
    np.testing.assert_allclose(out.object_pose[:, 0, 3], 0.1 * t, atol=1e-6)
    np.testing.assert_allclose(out.hands["right"].global_orient,
                               Rotation.from_euler("x", (omega * t)[:, None]).as_rotvec(), atol=1e-5)
    np.testing.assert_allclose(out.hands["right"].hand_pose[:, 5], 0.5 * omega * t, atol=1e-5)
    # contact: nearest source frame (t*30 = 0, 1.5->2, 3, 4.5->4 (round half even), 6 ...)
    src = np.rint(np.arange(9) * 1.5).astype(int)
    assert np.array_equal(out.hands["right"].contact, seq.hands["right"].contact[src])


def test_pad_repeats_last_frame_and_truncates():
    seq = make_seq(n=5)
    padded, n = P.pad_or_truncate(seq, 8)
    assert n == 5 and padded.num_frames == 8 and padded.metadata["num_valid_frames"] == 5
    for k in range(5, 8):
        assert np.array_equal(padded.object_pose[k], seq.object_pose[4])
        assert np.array_equal(padded.hands["right"].transl[k], seq.hands["right"].transl[4])
    cut, n = P.pad_or_truncate(seq, 3)
    assert n == 3 and np.array_equal(cut.object_pose, seq.object_pose[:3])


def _hand_point_world(h, p, side):
    """Closed form: a point p on the rest hand, rotated about J0 by global_orient, plus transl."""
    j0 = h.rest_wrist if h.rest_wrist is not None else MANO_REST_J0[side]
    return Rotation.from_rotvec(h.global_orient.astype(np.float64)).apply(p - j0) + j0 + h.transl


def test_relative_to_first_frame_moves_object_and_hands_rigidly():
    seq = make_seq(n=6)
    rel = P.relative_to_first_object_frame(seq)
    np.testing.assert_allclose(rel.object_pose[0], np.eye(4), atol=1e-5)
    inv = np.linalg.inv(seq.object_pose[0].astype(np.float64))
    np.testing.assert_allclose(rel.object_pose, inv @ seq.object_pose, atol=1e-5)
    p = np.array([0.12, -0.03, 0.04])  # any point of the rest hand
    for side in ("right", "left"):
        before = _hand_point_world(seq.hands[side], p, side)
        after = _hand_point_world(rel.hands[side], p, side)
        np.testing.assert_allclose(after, before @ inv[:3, :3].T + inv[:3, 3], atol=1e-5)
    tr = P.relative_to_first_object_frame(seq, translation_only=True)
    np.testing.assert_allclose(tr.object_pose[:, :3, 3],
                               seq.object_pose[:, :3, 3] - seq.object_pose[0, :3, 3], atol=1e-6)
    np.testing.assert_allclose(tr.object_pose[:, :3, :3], seq.object_pose[:, :3, :3], atol=1e-6)


def test_recenter_object_keeps_world_points():
    seq = make_seq(n=3)
    v = seq.object.vertices + np.array([0.3, 0.1, -0.2], np.float32)
    shifted = Sequence(seq.fps, "", ObjectInfo("c", v, seq.object.faces, seq.object.points + v[0] - seq.object.vertices[0]),
                       seq.object_pose, {})
    cen = P.recenter_object(shifted)
    np.testing.assert_allclose(cen.object.vertices.min(0), -cen.object.vertices.max(0), atol=1e-6)
    np.testing.assert_allclose(cen.object_world_points(), shifted.object_world_points(), atol=1e-5)


def test_expand_pca_matches_manual_sum(monkeypatch):
    rng = np.random.default_rng(0)
    comps, mean, c = rng.normal(size=(45, 45)), rng.normal(size=45), rng.normal(size=(4, 24))
    ref = mean + sum(c[:, [k]] * comps[k] for k in range(24))
    np.testing.assert_allclose(expand_pca(c, comps, mean), ref, atol=1e-10)
    monkeypatch.delenv("HOFLOW_MANO_DIR", raising=False)
    with pytest.raises(InputError, match="dexycb: MANO model: expected HOFLOW_MANO_DIR"):
        mano_pca_basis("right", needed_by="dexycb")


@pytest.mark.skipif(importlib.util.find_spec("hoflow.hands.mirror") is None,
                    reason="hoflow.hands.mirror not built yet")
def test_mirror_maps_geometry_across_x_plane_and_is_an_involution():
    seq = make_seq(n=4)
    m = P.mirror_sequence(seq)
    assert set(m.hands) == {"right", "left"} and m.metadata["mirrored"]
    assert m.object.name == "mug_mirrored" and P.mirror_sequence(m).object.name == "mug"
    S = np.array([-1.0, 1, 1])
    # object world points mirror exactly
    np.testing.assert_allclose(m.object_world_points(), seq.object_world_points() * S, atol=1e-5)
    # a point on the left hand maps to the mirrored point on the new right hand
    p = np.array([-0.1, 0.02, 0.03])
    before = _hand_point_world(seq.hands["left"], p, "left")
    after = _hand_point_world(m.hands["right"], p * S, "right")
    np.testing.assert_allclose(after, before * S, atol=1e-5)
    back = P.mirror_sequence(m)
    np.testing.assert_allclose(back.object_pose, seq.object_pose, atol=1e-6)
    np.testing.assert_allclose(back.hands["left"].hand_pose, seq.hands["left"].hand_pose, atol=1e-6)
    rights = P.split_hands_as_right(seq)
    assert [list(r.hands) for r in rights] == [["right"], ["right"]]
    assert [r.metadata["is_right"] for r in rights] == [True, False]


def test_label_contact_thresholds_the_nearest_hand_vertex():
    from test_sequence import _WristOnlyHand

    seq = make_seq(n=4, hands=("right",))
    h = seq.hands["right"]
    hand = _WristOnlyHand([0.0, 0.0, 0.0])
    wrist = h.rest_wrist + h.transl                      # where the single vertex lands
    pts = seq.object_world_points()
    # nearest object point to the wrist per frame, brute force
    dmin = np.linalg.norm(pts - wrist[:, None], axis=-1).min(1)
    thr = float(np.sort(dmin)[1]) + 1e-6                 # two frames inside
    out = P.label_contact(seq, {"right": hand}, threshold=thr)
    np.testing.assert_array_equal(out.hands["right"].contact, dmin < thr)
    assert out.hands["right"].contact.sum() == 2
    with pytest.raises(InputError, match="hand model"):
        P.label_contact(make_seq(n=4), {"right": hand})
