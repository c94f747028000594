"""Kinematic-aware features vs closed-form geometry (numpy + scipy), dims, invariances, and
the decoder-target round trip. Hand model: the random-MANO fixture through the official-MANO
code path (flat_hand_mean=True, the HandModel convention)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from fixtures.mano_fixture import write_fake_mano
from hoflow.hands.mano import MANO
from hoflow.models import features as F

B, N, P = 2, 4, 20


@pytest.fixture(scope="module")
def hand(tmp_path_factory):
    path = write_fake_mano(tmp_path_factory.mktemp("mano") / "MANO_RIGHT.pkl", "right", seed=1)
    return MANO.from_pickle(path, flat_hand_mean=True, dtype=torch.float64)


def _rigid_np(rng, shape, scale=0.2) -> np.ndarray:
    """Random rigid transforms (*shape,4,4) from scipy."""
    n = int(np.prod(shape))
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, :3, :3] = Rotation.random(n, random_state=rng).as_matrix()
    T[:, :3, 3] = rng.normal(scale=scale, size=(n, 3))
    return T.reshape(*shape, 4, 4)


def _sequence(rng, dtype=torch.float64):
    """Random MANO parameters and object poses, (B,N,...) torch float64."""
    t = lambda a: torch.as_tensor(a, dtype=dtype)  # noqa: E731
    return dict(object_pose=t(_rigid_np(rng, (B, N))), canonical=t(rng.normal(scale=0.04, size=(B, P, 3))),
                global_orient=t(rng.normal(scale=0.8, size=(B, N, 3))),
                hand_pose=t(rng.normal(scale=0.3, size=(B, N, 45))),
                transl=t(rng.normal(scale=0.1, size=(B, N, 3))),
                betas=t(rng.normal(scale=0.5, size=(B, 10))))


def _rot6d_np(R: np.ndarray) -> np.ndarray:
    """Zhou et al. 6D: first two columns, column-major concatenation."""
    return np.concatenate([R[..., :, 0], R[..., :, 1]], axis=-1)


def test_dims():
    assert (F.POINT_DIM, F.OBJECT_DIM, F.HAND_DIM, F.HAND_TARGET_DIM) == (57, 9, 246, 99)


def test_point_features_closed_form():
    rng = np.random.default_rng(0)
    To = _rigid_np(rng, (B, N))
    Tj = _rigid_np(rng, (B, N, 16))
    p = rng.normal(scale=0.05, size=(B, P, 3))
    got = F.point_features(torch.tensor(p), torch.tensor(To), torch.tensor(Tj)).numpy()
    assert got.shape == (B, N, P, 57)
    for b in range(B):
        for n in range(N):
            world = p[b] @ To[b, n, :3, :3].T + To[b, n, :3, 3]
            np.testing.assert_allclose(got[b, n, :, 0:3], p[b], atol=1e-12)
            np.testing.assert_allclose(got[b, n, :, 3:6], world, atol=1e-12)
            np.testing.assert_allclose(got[b, n, :, 6:9], world - Tj[b, n, 0, :3, 3], atol=1e-12)
            homog = np.concatenate([world, np.ones((P, 1))], axis=1)
            for i in range(16):
                local = (np.linalg.inv(Tj[b, n, i]) @ homog.T).T[:, :3]
                np.testing.assert_allclose(got[b, n, :, 9 + 3 * i:12 + 3 * i], local, atol=1e-12)


def test_point_affine_reproduces_point_features():
    rng = np.random.default_rng(1)
    To, Tj = torch.tensor(_rigid_np(rng, (B, N))), torch.tensor(_rigid_np(rng, (B, N, 16)))
    p = torch.tensor(rng.normal(scale=0.05, size=(B, P, 3)))
    M, c = F.point_affine(To, Tj)
    assert M.shape == (B, N, 57, 3) and c.shape == (B, N, 57)
    via_affine = torch.einsum("bnkj,bpj->bnpk", M, p) + c[:, :, None]
    torch.testing.assert_close(via_affine, F.point_features(p, To, Tj), atol=1e-12, rtol=0)


def test_hand_descriptor_closed_form():
    rng = np.random.default_rng(2)
    To, Tj = _rigid_np(rng, (B, N)), _rigid_np(rng, (B, N, 16))
    go, hp = rng.normal(size=(B, N, 3)), rng.normal(scale=0.4, size=(B, N, 45))
    tr = rng.normal(scale=0.1, size=(B, N, 3))
    got = F.hand_descriptor(*(torch.tensor(a) for a in (go, hp, tr, To, Tj))).numpy()
    assert got.shape == (B, N, 246)
    for b in range(B):
        for n in range(N):
            aa = np.concatenate([go[b, n][None], hp[b, n].reshape(15, 3)])
            rot6 = _rot6d_np(Rotation.from_rotvec(aa).as_matrix()).reshape(-1)
            local = np.stack([np.linalg.inv(Tj[b, n, i]) @ To[b, n] for i in range(16)])
            per_joint = np.concatenate([_rot6d_np(local[:, :3, :3]), local[:, :3, 3]], 1)
            want = np.concatenate([rot6, tr[b, n], To[b, n, :3, 3] - Tj[b, n, 0, :3, 3],
                                   per_joint.reshape(-1)])
            np.testing.assert_allclose(got[b, n], want, atol=1e-10)


def test_object_descriptor_and_target_round_trip():
    rng = np.random.default_rng(3)
    To = _rigid_np(rng, (B, N))
    d = F.object_descriptor(torch.tensor(To))
    np.testing.assert_allclose(d[..., :6].numpy(), _rot6d_np(To[..., :3, :3]), atol=1e-12)
    np.testing.assert_allclose(d[..., 6:].numpy(), To[..., :3, 3], atol=1e-12)
    np.testing.assert_allclose(F.object_from_target(d).numpy(), To, atol=1e-10)

    go, hp = rng.normal(size=(B, N, 3)), rng.normal(scale=0.4, size=(B, N, 45))
    tr = rng.normal(scale=0.1, size=(B, N, 3))
    tgt = F.hand_target(torch.tensor(go), torch.tensor(hp), torch.tensor(tr))
    assert tgt.shape == (B, N, 99)
    back = F.params_from_targets(d, tgt)
    # Compare rotations as matrices (axis-angle is not unique for angles near pi).
    for ours, theirs in ((back["global_orient"], go), (back["hand_pose"], hp)):
        np.testing.assert_allclose(Rotation.from_rotvec(ours.reshape(-1, 3).numpy()).as_matrix(),
                                   Rotation.from_rotvec(theirs.reshape(-1, 3)).as_matrix(),
                                   atol=1e-9)
    np.testing.assert_allclose(back["transl"].numpy(), tr + To[..., :3, 3], atol=1e-12)


@pytest.mark.parametrize("mode", ["translation", "full"])
def test_scene_frame_moves_hand_and_object_together(hand, mode):
    """In the scene frame the object starts at the origin (and at identity for 'full'), and
    the hand given by the transformed MANO parameters is the original hand mesh moved by A."""
    s = _sequence(np.random.default_rng(4))
    A = F.scene_transform(s["object_pose"], mode)
    first = A @ s["object_pose"][:, 0]
    np.testing.assert_allclose(first[:, :3, 3].numpy(), 0.0, atol=1e-12)
    if mode == "full":
        np.testing.assert_allclose(first.numpy(), np.tile(np.eye(4), (B, 1, 1)), atol=1e-12)
    flat = lambda x: x.reshape(B * N, -1)  # noqa: E731
    betas = s["betas"][:, None].expand(B, N, 10)
    orig = hand(flat(s["global_orient"]), flat(s["hand_pose"]), flat(s["transl"]), flat(betas))
    rest_wrist = (orig.joints[:, 0] - flat(s["transl"])).reshape(B, N, 3)[:, 0]
    go, tr = F.transform_hand_params(A, s["global_orient"], s["transl"], rest_wrist)
    moved = hand(flat(go), flat(s["hand_pose"]), flat(tr), flat(betas)).vertices
    A_per_frame = A[:, None].expand(B, N, 4, 4).reshape(B * N, 4, 4).numpy()
    want = np.einsum("fij,fvj->fvi", A_per_frame[:, :3, :3], orig.vertices.numpy()) \
        + A_per_frame[:, None, :3, 3]
    np.testing.assert_allclose(moved.numpy(), want, atol=1e-9)


def test_compute_features_shapes_and_relative_frames(hand):
    s = _sequence(np.random.default_rng(5))
    f = F.compute_features(hand, s["object_pose"], s["canonical"], s["global_orient"],
                           s["hand_pose"], s["transl"], s["betas"])
    assert f.point_maps.shape == (B, N, 57, 3) and f.point_offsets.shape == (B, N, 57)
    assert f.object.shape == (B, N, 9) and f.hand.shape == (B, N, 246)
    assert f.hand_target.shape == (B, N, 99)
    t_o = s["object_pose"][..., :3, 3]
    # object translation relative to frame 0; hand translation relative to the object
    np.testing.assert_allclose(f.object[..., 6:].numpy(), (t_o - t_o[:, :1]).numpy(), atol=1e-12)
    np.testing.assert_allclose(f.transl_rel.numpy(), (s["transl"] - t_o).numpy(), atol=1e-12)
    np.testing.assert_allclose(f.hand[..., 96:99].numpy(), f.transl_rel.numpy(), atol=1e-12)


def _moved_by_random_rigid(hand, s, rng):
    """The sequence ``s`` moved as a whole by one random rigid G per sequence:
    (global_orient, transl, object_pose) after the move."""
    G = torch.tensor(_rigid_np(rng, (B,), scale=1.0))
    flat = lambda x: x.reshape(B * N, -1)  # noqa: E731
    out = hand(flat(s["global_orient"]), flat(s["hand_pose"]), flat(s["transl"]),
               flat(s["betas"][:, None].expand(B, N, 10)))
    rest_wrist = (out.joints[:, 0] - flat(s["transl"])).reshape(B, N, 3)[:, 0]
    go2, tr2 = F.transform_hand_params(G, s["global_orient"], s["transl"], rest_wrist)
    return go2, tr2, G[:, None] @ s["object_pose"]


def test_joint_frame_channels_invariant_to_global_rigid_motion(hand):
    """Moving hand and object by one rigid G leaves every hand-local quantity unchanged."""
    rng = np.random.default_rng(6)
    s = _sequence(rng)
    go2, tr2, pose2 = _moved_by_random_rigid(hand, s, rng)
    f1 = F.compute_features(hand, s["object_pose"], s["canonical"], s["global_orient"],
                            s["hand_pose"], s["transl"], s["betas"])
    f2 = F.compute_features(hand, pose2, s["canonical"], go2, s["hand_pose"], tr2, s["betas"])
    x1 = torch.einsum("bnkj,bpj->bnpk", f1.point_maps, s["canonical"]) + f1.point_offsets[:, :, None]
    x2 = torch.einsum("bnkj,bpj->bnpk", f2.point_maps, s["canonical"]) + f2.point_offsets[:, :, None]
    np.testing.assert_allclose(x2[..., 9:].numpy(), x1[..., 9:].numpy(), atol=1e-9)
    np.testing.assert_allclose(f2.hand[..., 102:].numpy(), f1.hand[..., 102:].numpy(), atol=1e-9)
    # the world-frame block does change (the test would be vacuous otherwise)
    assert (x2[..., 3:6] - x1[..., 3:6]).abs().max() > 1e-2


def test_full_scene_mode_is_invariant_to_global_rigid_motion(hand):
    """mode='full' expresses the scene in the frame-0 object frame, so a global rigid motion of
    the whole sequence changes NO input or target (why training skips rotation augmentation
    there); 'translation' keeps the world axes, so its world-frame block does change."""
    rng = np.random.default_rng(8)
    s = _sequence(rng)
    go2, tr2, pose2 = _moved_by_random_rigid(hand, s, rng)
    for mode, invariant in (("full", True), ("translation", False)):
        f1 = F.compute_features(hand, s["object_pose"], s["canonical"], s["global_orient"],
                                s["hand_pose"], s["transl"], s["betas"], mode=mode)
        f2 = F.compute_features(hand, pose2, s["canonical"], go2, s["hand_pose"], tr2,
                                s["betas"], mode=mode)
        pairs = [(f1.object, f2.object), (f1.hand, f2.hand), (f1.hand_target, f2.hand_target),
                 (f1.point_maps, f2.point_maps), (f1.point_offsets, f2.point_offsets)]
        worst = max(float((a - b).abs().max()) for a, b in pairs)
        assert (worst < 1e-8) if invariant else (worst > 1e-2), (mode, worst)


@pytest.mark.parametrize("mode", ["translation", "full"])
def test_kept_vertices_are_the_mesh_loss_target(hand, mode):
    """vertices_rel == the hand model run on the scene-frame parameters with transl_rel (what
    the mesh loss runs on the decoded parameters)."""
    s = _sequence(np.random.default_rng(7))
    f = F.compute_features(hand, s["object_pose"], s["canonical"], s["global_orient"],
                           s["hand_pose"], s["transl"], s["betas"], mode=mode)
    flat = lambda x: x.reshape(B * N, -1)  # noqa: E731
    want = hand(flat(f.global_orient), flat(s["hand_pose"]), flat(f.transl_rel),
                flat(s["betas"][:, None].expand(B, N, 10))).vertices
    np.testing.assert_allclose(f.vertices_rel.reshape(B * N, -1, 3).numpy(), want.numpy(),
                               atol=1e-9)
