import torch
from scipy.spatial.transform import Rotation

from hoflow.hands.lbs import lbs  # noqa: F401  (ensures the hands package imports)
from hoflow.rotations import axis_angle_to_matrix
from hoflow.training.augment import RandomRotation, random_rotations, rotate_batch


def _mano_like_wrist_and_point(go, transl, j0, p_local):
    """World position of a point rigidly attached to the wrist: R_go (p - J0) + J0 + transl."""
    R = axis_angle_to_matrix(go)
    return (R @ (p_local - j0)[..., None])[..., 0] + j0 + transl


def test_rotation_is_rigid_for_hand_and_object():
    torch.manual_seed(0)
    B, F = 3, 5
    batch = {
        "object_rot": axis_angle_to_matrix(torch.randn(B, F, 3)),
        "object_transl": torch.randn(B, F, 3),
        "right_global_orient": torch.randn(B, F, 3),
        "right_transl": torch.randn(B, F, 3),
        "right_hand_pose": torch.randn(B, F, 45),
    }
    j0 = torch.tensor([0.0957, 0.0064, 0.0062])
    R = torch.from_numpy(Rotation.random(B, random_state=1).as_matrix()).float()
    out = rotate_batch(batch, R, {"right": j0})
    p_obj = torch.randn(7, 3)
    world = (batch["object_rot"][:, :, None] @ p_obj[:, :, None])[..., 0] + \
        batch["object_transl"][:, :, None]
    world2 = (out["object_rot"][:, :, None] @ p_obj[:, :, None])[..., 0] + \
        out["object_transl"][:, :, None]
    torch.testing.assert_close(world2, (R[:, None, None] @ world[..., None])[..., 0],
                               atol=1e-5, rtol=0)
    p_local = torch.tensor([0.05, 0.02, -0.01])
    h = _mano_like_wrist_and_point(batch["right_global_orient"], batch["right_transl"], j0,
                                   p_local)
    h2 = _mano_like_wrist_and_point(out["right_global_orient"], out["right_transl"], j0,
                                    p_local)
    torch.testing.assert_close(h2, (R[:, None] @ h[..., None])[..., 0], atol=1e-5, rtol=0)
    assert torch.equal(out["right_hand_pose"], batch["right_hand_pose"])


def test_random_rotations_are_uniform_and_orthonormal():
    R = random_rotations(4000, torch.Generator().manual_seed(0), dtype=torch.float64)
    eye = torch.eye(3, dtype=torch.float64).expand_as(R)
    torch.testing.assert_close(R.transpose(1, 2) @ R, eye, atol=1e-10, rtol=0)
    assert torch.allclose(torch.det(R), torch.ones(4000, dtype=torch.float64))
    # Haar measure: E[R] = 0 and E[trace R] = 0
    assert R.mean(0).abs().max() < 0.05


def test_hook_about_z_keeps_height():
    batch = {"object_transl": torch.randn(2, 4, 3), "object_rot": torch.eye(3).expand(2, 4, 3, 3)}
    out = RandomRotation({}, axis="z")(batch, torch.Generator().manual_seed(0))
    torch.testing.assert_close(out["object_transl"][..., 2], batch["object_transl"][..., 2])
