"""hoflow.hands.mirror: involutions, agreement with M R M computed by scipy, object poses that
map mirrored points to mirrored points, and mirrored hand geometry through two independent
skinning implementations (smplx.MANO on a mirrored random model, and the built-in hand)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from hoflow.hands.mirror import (MIRROR_MATRIX, mirror_axis_angle, mirror_hand_params,
                                 mirror_object_pose, mirror_points, mirror_rotation_matrix,
                                 mirror_transl)

M = np.diag([-1.0, 1.0, 1.0])
RNG = np.random.default_rng(0)


def random_rigid(n):
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, :3, :3] = Rotation.random(n, random_state=1).as_matrix()
    T[:, :3, 3] = RNG.normal(size=(n, 3))
    return T


def test_involutions_numpy_and_torch():
    aa = RNG.normal(size=(4, 5, 3))
    R = Rotation.random(20, random_state=2).as_matrix().reshape(4, 5, 3, 3)
    T = random_rigid(6)
    for x, fn in ((aa, mirror_axis_angle), (aa, mirror_points), (aa, mirror_transl),
                  (R, mirror_rotation_matrix), (T, mirror_object_pose)):
        y = fn(x)
        assert y.shape == x.shape and not np.allclose(y, x)
        np.testing.assert_array_equal(fn(y), x)
        xt = torch.tensor(x, dtype=torch.float32)
        yt = fn(xt)
        assert isinstance(yt, torch.Tensor) and yt.dtype == torch.float32
        torch.testing.assert_close(fn(yt), xt, rtol=0, atol=0)
        np.testing.assert_allclose(yt.numpy(), y, atol=1e-6)


def test_mirror_axis_angle_is_M_R_M_by_scipy():
    aa = np.concatenate([RNG.normal(size=(50, 3)), [[0, 0, 0], [np.pi, 0, 0], [0, 0, np.pi]]])
    want = M @ Rotation.from_rotvec(aa).as_matrix() @ M
    got = Rotation.from_rotvec(mirror_axis_angle(aa)).as_matrix()
    np.testing.assert_allclose(got, want, atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(got), 1.0, atol=1e-12)
    np.testing.assert_allclose(mirror_rotation_matrix(Rotation.from_rotvec(aa).as_matrix()),
                               want, atol=1e-12)
    np.testing.assert_array_equal(MIRROR_MATRIX, M)


def test_mirrored_object_pose_maps_mirrored_points():
    T = random_rigid(5)
    p = RNG.normal(size=(5, 30, 3))                      # canonical object points
    world = np.einsum("bij,bnj->bni", T[:, :3, :3], p) + T[:, None, :3, 3]
    Tm = mirror_object_pose(T)
    got = np.einsum("bij,bnj->bni", Tm[:, :3, :3], mirror_points(p)) + Tm[:, None, :3, 3]
    np.testing.assert_allclose(got, mirror_points(world), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(Tm[:, :3, :3]), 1.0, atol=1e-12)
    np.testing.assert_array_equal(Tm[:, 3], T[:, 3])


def test_mirror_hand_params_shapes_and_gradients():
    go = torch.randn(2, 7, 3, dtype=torch.float64, requires_grad=True)
    hp = torch.randn(2, 7, 45, dtype=torch.float64)
    tr = torch.randn(2, 7, 3, dtype=torch.float64)
    g2, h2, t2 = mirror_hand_params(go, hp, tr)
    assert g2.shape == go.shape and h2.shape == hp.shape and t2.shape == tr.shape
    torch.testing.assert_close(h2.reshape(2, 7, 15, 3), hp.reshape(2, 7, 15, 3) * torch.tensor(
        [1.0, -1.0, -1.0], dtype=torch.float64))
    _, h3, none = mirror_hand_params(go, hp.reshape(2, 7, 15, 3))
    assert none is None and h3.shape == (2, 7, 15, 3)
    torch.testing.assert_close(h3.reshape(2, 7, 45), h2)
    g2.sum().backward()
    torch.testing.assert_close(go.grad, torch.tensor([1.0, -1.0, -1.0], dtype=torch.float64).expand(2, 7, 3))
    with pytest.raises(ValueError, match="hand_pose"):
        mirror_hand_params(go, torch.zeros(2, 7, 44))
    with pytest.raises(ValueError, match=r"\(\.\.\., 3\)"):
        mirror_axis_angle(np.zeros((2, 4)))


# ------------------------------------------------------------------- mirrored hand geometry

def _mirrored_mano_arrays(right: dict) -> dict:
    """An exact mirror image of a MANO model: template x -> -x, faces re-wound, shape and pose
    correctives conjugated by M (pose feature of joint j is R_j - I, which maps to M(R_j - I)M)."""
    m = np.array([-1.0, 1.0, 1.0])
    pose_sign = np.tile(np.outer(m, m).ravel(), 15)                  # (135,)
    left = dict(right)
    left["v_template"] = right["v_template"] * m
    left["f"] = right["f"][:, ::-1].copy()
    left["shapedirs"] = right["shapedirs"] * m[None, :, None]
    left["posedirs"] = right["posedirs"] * m[None, :, None] * pose_sign[None, None, :]
    left["J"] = right["J"] * m
    return left


def test_mirrored_params_drive_mirrored_smplx_mano():
    smplx = pytest.importorskip("smplx")
    from smplx.utils import Struct

    from fixtures.mano_fixture import fake_mano_arrays

    right = fake_mano_arrays("right", seed=3)
    left = _mirrored_mano_arrays(right)
    kw = dict(use_pca=False, flat_hand_mean=True, batch_size=4, dtype=torch.float64)
    mano_r = smplx.MANO("unused", is_rhand=True, data_struct=Struct(**right), **kw)
    mano_l = smplx.MANO("unused", is_rhand=False, data_struct=Struct(**left), **kw)
    g = torch.Generator().manual_seed(0)
    go = torch.randn(4, 3, generator=g, dtype=torch.float64)
    hp = 0.6 * torch.randn(4, 45, generator=g, dtype=torch.float64)
    tr = 0.2 * torch.randn(4, 3, generator=g, dtype=torch.float64)
    betas = torch.randn(4, 10, generator=g, dtype=torch.float64)
    out_r = mano_r(global_orient=go, hand_pose=hp, transl=tr, betas=betas)
    go_l, hp_l, tr_l = mirror_hand_params(go, hp, tr)
    out_l = mano_l(global_orient=go_l, hand_pose=hp_l, transl=tr_l, betas=betas)
    # The rest wrists are mirror images, so plain x -> -x on transl is exact (module docs);
    # the 1e-7 m slack covers smplx casting the model arrays to float32 internally.
    torch.testing.assert_close(out_l.vertices, mirror_points(out_r.vertices), atol=1e-7, rtol=0)
    torch.testing.assert_close(out_l.joints, mirror_points(out_r.joints), atol=1e-7, rtol=0)
    # Sanity: the hand actually moved and the mirror is not the identity.
    assert (out_r.vertices[..., 0] - out_l.vertices[..., 0]).abs().max() > 1e-2


def _builtin_available() -> bool:
    try:
        import hoflow.hands.builtin  # noqa: F401
    except ImportError:
        return False
    return True


@pytest.mark.skipif(not _builtin_available(),
                    reason="hoflow/hands/builtin.py (BuiltinHand) is not written yet")
def test_builtin_right_pose_mirrors_to_builtin_left():
    from hoflow.hands import load_hand

    right, left = load_hand("builtin", side="right"), load_hand("builtin", side="left")
    lim = right.joint_limits.to(torch.float32)                      # (15,3,2) right-hand limits
    g = torch.Generator().manual_seed(1)
    u = torch.rand(3, 15, 3, generator=g)
    hp = (lim[..., 0] + u * (lim[..., 1] - lim[..., 0])).reshape(3, 45)
    go = torch.randn(3, 3, generator=g)
    tr = 0.1 * torch.randn(3, 3, generator=g)
    out_r = right(go, hp, tr)
    go_l, hp_l, tr_l = mirror_hand_params(go, hp, tr)
    out_l = left(go_l, hp_l, tr_l)
    torch.testing.assert_close(out_l.vertices, mirror_points(out_r.vertices), atol=1e-5, rtol=0)
    torch.testing.assert_close(out_l.joints, mirror_points(out_r.joints), atol=1e-5, rtol=0)
    torch.testing.assert_close(out_l.keypoints, mirror_points(out_r.keypoints), atol=1e-5, rtol=0)


def test_hoflow_mano_mirrors_with_the_left_shapedirs_fix(tmp_path):
    """Like the released files, the left model gets the *right* shapedirs; hoflow's MANO with
    fix_left_shapedirs=True then mirrors exactly with betas, and without the fix it does not."""
    import pickle

    from fixtures.mano_fixture import fake_mano_arrays

    from hoflow.hands.mano import MANO

    right = fake_mano_arrays("right", seed=4)
    left = _mirrored_mano_arrays(right)
    left["shapedirs"] = right["shapedirs"].copy()            # the vchoutas/smplx#48 quirk
    for name, data in (("MANO_RIGHT.pkl", right), ("MANO_LEFT.pkl", left)):
        with open(tmp_path / name, "wb") as fh:
            pickle.dump(data, fh, protocol=2)
    kw = dict(flat_hand_mean=True, dtype=torch.float64)
    mano_r = MANO.from_pickle(tmp_path / "MANO_RIGHT.pkl", **kw)
    g = torch.Generator().manual_seed(2)
    go, hp = torch.randn(3, 3, generator=g, dtype=torch.float64), 0.5 * torch.randn(3, 45, generator=g, dtype=torch.float64)
    tr, betas = 0.1 * torch.randn(3, 3, generator=g, dtype=torch.float64), torch.randn(3, 10, generator=g, dtype=torch.float64)
    out_r = mano_r(go, hp, tr, betas)
    go_l, hp_l, tr_l = mirror_hand_params(go, hp, tr)
    fixed = MANO.from_pickle(tmp_path / "MANO_LEFT.pkl", fix_left_shapedirs=True, **kw)(
        go_l, hp_l, tr_l, betas)
    torch.testing.assert_close(fixed.vertices, mirror_points(out_r.vertices), atol=1e-9, rtol=0)
    torch.testing.assert_close(fixed.joints, mirror_points(out_r.joints), atol=1e-9, rtol=0)
    unfixed = MANO.from_pickle(tmp_path / "MANO_LEFT.pkl", **kw)(go_l, hp_l, tr_l, betas)
    assert (unfixed.vertices - mirror_points(out_r.vertices)).abs().max() > 1e-3
